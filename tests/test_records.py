"""Records of finished methods (`gair_jax.experiments.records`): round trip, config check, clear errors."""

from __future__ import annotations

import json
import pathlib
import shutil

import numpy as np
import pytest

from configs.experiments import pose_noise as pose_noise_config
from configs.experiments import table2 as table2_config
from data_prep.opv2v_air import Opv2vAir
from data_prep.synth import generator
from gair_jax.evaluate import matches
from gair_jax.experiments import carry
from gair_jax.experiments import records

WORLD = {"name": "opv2v_air", "version": "1.0.0", "splits_sha256": "a" * 64}
OTHER_WORLD = {"name": "opv2v_air", "version": "2.0.0", "splits_sha256": "b" * 64}


def test_a_record_round_trips_with_its_provenance(tmp_path):
  config = records.recorded_config(table2_config.get_config("tiny"))
  store = records.Records(tmp_path, "table2")
  assert store.get("heal", config) is None
  path = store.put("heal", config, {"ap": {"bev": {"0.7": 0.25}}}, WORLD)
  assert path == tmp_path / "table2" / "heal.json"
  assert store.get("heal", config) == {"ap": {"bev": {"0.7": 0.25}}}
  assert store.get("heal", config, WORLD) == {"ap": {"bev": {"0.7": 0.25}}}
  assert store.read("heal", config) == records.Record(path, WORLD, {"ap": {"bev": {"0.7": 0.25}}})
  record = json.loads(path.read_text())
  assert record["study"] == "table2" and record["method"] == "heal" and record["dataset"] == WORLD
  assert set(record["recorded"]) == {"commit", "dirty", "date_utc", "host"}
  assert not list(tmp_path.glob("**/*.tmp"))


def test_recorded_config_leaves_out_what_a_run_does_not_depend_on():
  """Which methods run, where records live and where the dataset lies change no record."""
  base = table2_config.get_config("tiny")
  other = table2_config.get_config("tiny")
  other.methods = ("heal",)
  other.records_dir = "elsewhere"
  other.ours.data_dir = "/some/tfds"
  assert records.recorded_config(base) == records.recorded_config(other)
  assert "methods" not in records.recorded_config(base) and "data_dir" not in records.recorded_config(base)["ours"]
  # Table II's own fields only: the pose-noise study's additions leave Table II's records valid.
  keys = table2_config.get_config("tiny").keys()
  assert records.recorded_config(pose_noise_config.get_config("tiny"), keys) == records.recorded_config(base)
  # An option left unset (None) is left out, so adding one to the configs keeps the records made before it;
  # once set, it is recorded.
  assert base.ours.eval.send_threshold is None
  assert "send_threshold" not in records.recorded_config(base)["ours"]["eval"]
  other = table2_config.get_config("tiny")
  other.ours.eval.send_threshold = 0.2
  assert records.recorded_config(other)["ours"]["eval"]["send_threshold"] == 0.2


def test_a_record_under_another_config_names_the_file_and_the_field(tmp_path):
  config = table2_config.get_config("tiny")
  store = records.Records(tmp_path, "table2")
  store.put("v2vnet", records.recorded_config(config), {"ap": {}}, WORLD)
  config.baseline_steps += 1
  with pytest.raises(ValueError, match=r"v2vnet\.json: .*config\.baseline_steps is 2 in the record, 3 now"):
    store.get("v2vnet", records.recorded_config(config))
  store.path("cobevt").write_text("{not json")
  with pytest.raises(ValueError, match=r"cobevt\.json: not a table2 record"):
    store.get("cobevt", records.recorded_config(config))
  # The intervals' resamples are part of the config a record is made under: other resamples, another record.
  recorded = records.recorded_config(config)
  assert recorded["ours"]["eval"]["bootstrap_samples"] == 1000
  assert recorded["ours"]["eval"]["bootstrap_seed"] == 0
  other = table2_config.get_config("tiny")
  store.put("heal", records.recorded_config(other), {"ap": {}}, WORLD)
  other.ours.eval.bootstrap_seed = 1
  with pytest.raises(ValueError, match=r"heal\.json: .*config\.ours\.eval\.bootstrap_seed is 0 in the record"):
    store.get("heal", records.recorded_config(other))


def test_a_record_of_other_data_or_of_the_old_world_is_refused_naming_file_and_data(tmp_path):
  config = records.recorded_config(table2_config.get_config("tiny"))
  store = records.Records(tmp_path, "table2")
  store.put("heal", config, {"ap": {}}, WORLD)
  with pytest.raises(ValueError, match=r"heal\.json: made from dataset .*1\.0\.0.*, but the data now is .*2\.0\.0"):
    store.get("heal", config, OTHER_WORLD)
  # A record of the old layout (no dataset, no match sets, no intervals) is never used: it says to re-run.
  old = json.loads(store.path("heal").read_text())
  del old["dataset"]
  store.path("v2vnet").write_text(json.dumps(old))
  with pytest.raises(ValueError, match=r"v2vnet\.json: made before records carried .*delete the file to run v2vnet"):
    store.get("v2vnet", config)
  # Records of two datasets never share a table: the error names both records and both identities.
  store.put("cobevt", config, {"ap": {}}, OTHER_WORLD)
  same = [store.read("heal", config), store.read("heal", config)]
  assert records.same_dataset(same) == WORLD and records.same_dataset([]) is None
  with pytest.raises(ValueError, match=r"heal\.json was made from .*1\.0\.0.*cobevt\.json from .*2\.0\.0"):
    records.same_dataset([store.read("heal", config), store.read("cobevt", config)])


def test_dataset_identity_is_the_builds_and_changes_with_its_raw_data(tiny_tfds, tmp_path):
  identity = records.dataset_identity(tiny_tfds)
  assert identity["version"] == str(Opv2vAir.VERSION) and identity["raw"]["world_versions"] == [generator.WORLD_VERSION]
  assert len(identity["raw"]["protocol_sha256"]) == 64
  assert records.dataset_identity(tiny_tfds) == identity
  # Another build (here: the same one whose raw data had another protocol, as another world or seed gives) is other data.
  other = pathlib.Path(shutil.copytree(tiny_tfds, tmp_path / "other"))
  report_path = next(other.glob("opv2v_air/*/build_report.json"))
  report = json.loads(report_path.read_text())
  report["raw"]["protocol_sha256"] = "0" * 64
  report_path.write_text(json.dumps(report))
  assert records.dataset_identity(other) != identity
  with pytest.raises(FileNotFoundError, match="no complete opv2v_air"):
    records.dataset_identity(tmp_path / "empty")


def test_a_match_set_round_trips_through_a_record():
  frames = [
    {"pred_boxes": np.array([[0, 0, 0, 4, 2, 1.5, 0.1]]), "pred_scores": np.array([0.9]), "gt_boxes": np.zeros((2, 7))},
    {"pred_boxes": np.zeros((0, 7)), "pred_scores": np.zeros(0), "gt_boxes": np.array([[5, 5, 0, 4, 2, 1.5, 0]])},
  ]
  frames[0]["gt_boxes"][:, 3:6] = (4, 2, 1.5)
  original = matches.match_frames(frames, (0.5, 0.7), scenarios=["a", "b"], examples=[3, 4])
  text = records.pack_matches(original)
  json.dumps(text)  # plain JSON text
  back = records.unpack_matches(text, "heal.json: payload.matches.v2v2u")
  for field in original.__dataclass_fields__:
    assert np.array_equal(np.asarray(getattr(back, field)), np.asarray(getattr(original, field))), field
  assert back.curve("bev", 0.5).ap == original.curve("bev", 0.5).ap


def test_directory_is_the_configs_from_the_repository_root_or_the_workdirs(tmp_path, monkeypatch):
  assert records.directory(table2_config.get_config("tiny"), tmp_path) == tmp_path / "records"
  monkeypatch.chdir(tmp_path)  # not the repository: the records are found all the same
  small = table2_config.get_config()
  repository = pathlib.Path(__file__).resolve().parents[1]
  assert records.directory(small, tmp_path) == repository / "results"
  assert (records.directory(small, tmp_path) / "README.md").exists()  # the repository's own results folder
  small.records_dir = str(tmp_path / "elsewhere")
  assert records.directory(small, tmp_path) == tmp_path / "elsewhere"


def test_a_carried_run_goes_back_only_into_an_empty_run_and_under_its_config(tmp_path):
  train_dir, dest = tmp_path / "train", tmp_path / "records" / "unfinished" / "table2" / "heal"
  for step in (250, 500):
    (train_dir / "checkpoints" / str(step)).mkdir(parents=True)
    (train_dir / "checkpoints" / str(step) / "commit_success.txt").write_text("ok")
  (train_dir / "checkpoints" / "750.orbax-checkpoint-tmp").mkdir()  # an unfinished save is never carried
  (train_dir / "metrics.jsonl").write_text('{"step": 500}\n')
  (train_dir / "cost.json").write_text('{"wall_seconds": 9.0, "cpu_seconds": 7.0, "processes": 1}\n')
  with pytest.raises(FileNotFoundError, match="no finished checkpoint"):
    carry.save(tmp_path / "empty", dest, 1.0, "abc")
  assert carry.save(train_dir, dest, 1234.56, "abc") == dest
  assert sorted(p.name for p in (dest / "checkpoints").iterdir()) == ["500"]
  assert json.loads((dest / "carry.json").read_text()) == {"step": 500, "seconds": 1234.6, "config_sha256": "abc"}
  assert carry.restore(dest, train_dir, "abc") is None  # the workdir's own run goes on
  fresh = tmp_path / "fresh" / "train"
  with pytest.raises(ValueError, match=r"carry\.json: field config_sha256"):
    carry.restore(dest, fresh, "other")
  assert carry.restore(dest, fresh, "abc")["step"] == 500
  assert (fresh / "checkpoints" / "500" / "commit_success.txt").exists() and (fresh / "metrics.jsonl").exists()
  assert (fresh / "cost.json").read_text() == (train_dir / "cost.json").read_text()  # its seconds go on adding up
  carry.discard(dest)
  assert not dest.exists()
