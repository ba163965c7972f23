"""Records of finished methods (`gair_jax.experiments.records`): round trip, config check, clear errors."""

from __future__ import annotations

import json
import pathlib

import pytest

from configs.experiments import pose_noise as pose_noise_config
from configs.experiments import table2 as table2_config
from gair_jax.experiments import carry
from gair_jax.experiments import records


def test_a_record_round_trips_with_its_provenance(tmp_path):
  config = records.recorded_config(table2_config.get_config("tiny"))
  store = records.Records(tmp_path, "table2")
  assert store.get("heal", config) is None
  path = store.put("heal", config, {"ap": {"bev": {"0.7": 0.25}}})
  assert path == tmp_path / "table2" / "heal.json"
  assert store.get("heal", config) == {"ap": {"bev": {"0.7": 0.25}}}
  record = json.loads(path.read_text())
  assert record["study"] == "table2" and record["method"] == "heal"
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
  assert base.ours.eval.eval.send_threshold is None
  assert "send_threshold" not in records.recorded_config(base)["ours"]["eval"]["eval"]
  other = table2_config.get_config("tiny")
  other.ours.eval.eval.send_threshold = 0.2
  assert records.recorded_config(other)["ours"]["eval"]["eval"]["send_threshold"] == 0.2


def test_a_record_under_another_config_names_the_file_and_the_field(tmp_path):
  config = table2_config.get_config("tiny")
  store = records.Records(tmp_path, "table2")
  store.put("v2vnet", records.recorded_config(config), {"ap": {}})
  config.baseline_steps += 1
  with pytest.raises(ValueError, match=r"v2vnet\.json: .*config\.baseline_steps is 2 in the record, 3 now"):
    store.get("v2vnet", records.recorded_config(config))
  store.path("cobevt").write_text("{not json")
  with pytest.raises(ValueError, match=r"cobevt\.json: not a table2 record"):
    store.get("cobevt", records.recorded_config(config))


def test_directory_is_the_configs_from_the_repository_root_or_the_workdirs(tmp_path, monkeypatch):
  assert records.directory(table2_config.get_config("tiny"), tmp_path) == tmp_path / "records"
  monkeypatch.chdir(tmp_path)  # not the repository: the records are found all the same
  small = table2_config.get_config()
  repository = pathlib.Path(__file__).resolve().parents[1]
  assert records.directory(small, tmp_path) == repository / "results"
  assert (records.directory(small, tmp_path) / "table2" / "heal.json").exists()
  small.records_dir = str(tmp_path / "elsewhere")
  assert records.directory(small, tmp_path) == tmp_path / "elsewhere"


def test_a_carried_run_goes_back_only_into_an_empty_run_and_under_its_config(tmp_path):
  train_dir, dest = tmp_path / "train", tmp_path / "records" / "unfinished" / "table2" / "heal"
  for step in (250, 500):
    (train_dir / "checkpoints" / str(step)).mkdir(parents=True)
    (train_dir / "checkpoints" / str(step) / "commit_success.txt").write_text("ok")
  (train_dir / "checkpoints" / "750.orbax-checkpoint-tmp").mkdir()  # an unfinished save is never carried
  (train_dir / "metrics.jsonl").write_text('{"step": 500}\n')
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
  carry.discard(dest)
  assert not dest.exists()
