"""`python -m gair_jax.experiments table2` on `tiny`: every method trains, evaluates and gets a row."""

from __future__ import annotations

import json
import os
import shutil
import signal

import pytest

from configs.experiments import table2 as table2_config
from data_prep.synth import generator
from gair_jax.evaluate import matches
from gair_jax.experiments import records
from gair_jax.experiments import table2
from gair_jax.experiments import tables
from gair_jax.models.fusion import where2comm
from gair_jax.train import preemption
from gair_jax.train import train


@pytest.mark.slow
def test_table2_tiny_runs_every_method_and_resumes(tiny_tfds, copy_tiny_table2):
  """The session's `tiny_table2` run (conftest) wrote a row per method; a rerun on a copy trains nothing."""
  workdir = copy_tiny_table2
  config = table2_config.get_config("tiny")
  config.ours.data_dir = str(tiny_tfds)
  markdown = workdir / "table2.md"
  rows = json.loads((workdir / "table2.json").read_text())
  assert [r["method"] for r in rows] == list(config.methods)
  assert {r["fusion"] for r in rows} == {"pyramid", "v2vnet", "v2xvit", "cobevt", "where2comm"}
  # The same test frames and boxes for every method.
  assert len({(r["num_frames"], r["num_gt"]) for r in rows}) == 1
  study = table2.Table2(config, workdir)
  text = markdown.read_text()
  lines = {line for line in text.splitlines() if line.startswith("| ")}
  eval_c = config.ours.eval
  ours_set = matches.load_matches(study.eval_dir("opencood_air", "v2v2u"))
  heal_set = matches.load_matches(study.eval_dir("heal", "v2v2u"))
  for row in rows:
    assert row["params"] > row["fusion_params"] > 0
    # The same epochs for every training: ours' two stages and each baseline's one.
    trainings = 2 if row["method"] == "opencood_air" else 1
    assert row["steps"] == trainings * config.baseline_steps and len(row["epochs"]) == trainings
    assert row["images_seen"]["uav"] > 0 and row["summary_seconds"] > 0 < row["summary_cpu_seconds"]
    assert row["dataset"] == records.dataset_identity(tiny_tfds) and "matches" not in row
    # A row's AP and intervals are its evaluation's (the intervals recomputed from the recorded match set on the
    # same resamples), printed in % in the method's line of the AP table.
    results = json.loads((study.eval_dir(row["method"], "v2v2u") / "eval" / "results.json").read_text())
    assert row["ap"]["v2v2u"] == results["ap"]
    assert row["ap_ci95"]["v2v2u"] == results["ap_ci95"]
    cells = tables.results_cells(results, [(m, t) for m in ("bev", "3d") for t in ("0.3", "0.5", "0.7")])
    assert any(line.startswith(f"| {row['label']} | {' | '.join(cells)} | ") for line in lines), row["label"]
    # AP by who sees the object and by heading, with the evaluation's label counts and APs.
    for record, subsets in table2.SUBSET_RECORDS.items():
      for subset in subsets:
        assert row[record][subset]["num_gt"] == results[record]["num_gt"][subset]
        for mode, threshold in table2.SUBSET_METRICS:
          cell, want = row[record][subset]["ap"][f"{mode}@{threshold}"], results[record]["ap"][subset][mode]
          assert (None if cell is None else cell["ap"]) == pytest.approx(want[threshold])
    assert sum(row["heading"][s]["num_gt"] for s in matches.HEADING_SUBSETS) == results["num_gt"]
    # The paired differences to ours and to HEAL: the same resamples as `tables.paired_cells` of the match sets.
    own = matches.load_matches(study.eval_dir(row["method"], "v2v2u"))
    for reference, reference_set in (("opencood_air", ours_set), ("heal", heal_set)):
      if reference == row["method"]:
        assert reference not in row["paired"]
        continue
      want = tables.paired_cells(
        own, reference_set, table2.PAIRED_METRICS, eval_c.bootstrap_samples, eval_c.bootstrap_seed
      )
      assert row["paired"][reference] == want
      assert f"| {row['label']} | {' | '.join(want)} |" in lines
  for heading in ("## Δ to OpenCOOD-Air (ours)", "## Δ to HEAL", "## AP by who sees the object"):
    assert heading in text
  assert "| HEAL | — | — | — |" in lines  # HEAL against itself
  assert "seen by a vehicle: BEV AP@0.7" in text and "seen only by a UAV: BEV AP@0.5" in text
  # Where2comm counts what its collaborators sent (tiny's few steps may leave it sending nothing), at most its
  # whole multi-level map; every other method sends its whole map.
  sent = {r["fusion"]: r["bytes_sent_per_agent"] for r in rows}
  model = table2_config.baseline_config("tiny", "where2comm", config.baseline_steps).model
  assert 0 <= sent.pop("where2comm") <= 4 * where2comm.map_values(model.fusion, *table2.bev_grid(model))
  assert set(sent.values()) == {None}
  assert "(measured) |" in text
  for label in ("OpenCOOD-Air (ours)", "HEAL", "V2VNet", "V2X-ViT", "CoBEVT", "Where2comm"):
    assert f"| {label} |" in text
  assert (workdir / "table2.png").stat().st_size > 1000
  # A second run trains nothing: every checkpoint stays as it was.
  stamps = {p: p.stat().st_mtime_ns for p in workdir.glob("**/summary.json")}
  assert len(stamps) == 2 + len(table2_config.BASELINES)
  table2.run(config, workdir)
  assert {p: p.stat().st_mtime_ns for p in workdir.glob("**/summary.json")} == stamps


@pytest.mark.slow
def test_table2_is_written_from_its_records_once_the_checkpoints_are_gone(tiny_tfds, copy_tiny_table2):
  """A workdir whose every method is recorded needs no checkpoint; a changed budget names record and field."""
  workdir = copy_tiny_table2
  config = table2_config.get_config("tiny")
  config.ours.data_dir = str(tiny_tfds)
  table2.run(config, workdir)
  assert sorted(p.stem for p in (workdir / "records" / "table2").glob("*.json")) == sorted(config.methods)
  before = json.loads((workdir / "table2.json").read_text())
  for trained in ("stage1", "stage2", "merged", "baselines"):
    shutil.rmtree(workdir / trained)
  (workdir / "table2.json").unlink()
  table2.run(config, workdir)
  assert json.loads((workdir / "table2.json").read_text()) == before
  assert not (workdir / "merged").exists() and not (workdir / "baselines").exists()
  # Every record keeps what the table needs: its match sets (packed), and the identity of its data.
  record = json.loads((workdir / "records" / "table2" / "heal.json").read_text())
  assert record["dataset"] == records.dataset_identity(tiny_tfds)
  assert set(record["payload"]["matches"]) == set(config.combinations)
  # A record of other data never shares the table; and no method trains beside one.
  path = workdir / "records" / "table2" / "v2vnet.json"
  other = {**json.loads(path.read_text()), "dataset": {"name": "opv2v_air", "version": "2.0.0"}}
  path.write_text(json.dumps(other))
  with pytest.raises(
    ValueError, match=r"two different datasets.*opencood_air\.json was made from .*v2vnet\.json from .*2\.0\.0"
  ):
    table2.run(config, workdir)
  (workdir / "records" / "table2" / "heal.json").unlink()
  with pytest.raises(ValueError, match=r"v2vnet\.json: made from dataset .*2\.0\.0.*but the data now is"):
    table2.run(config, workdir)
  assert not (workdir / "baselines").exists()  # refused before HEAL trained again
  config.baseline_steps += 1
  with pytest.raises(ValueError, match=r"table2/opencood_air\.json: .*config\.baseline_steps is 2 in the record"):
    table2.run(config, workdir)


@pytest.mark.slow
def test_an_interrupted_baseline_is_carried_and_resumes_in_a_fresh_workdir(tiny_tfds, copy_tiny_table2, monkeypatch):
  """SIGTERM during HEAL's training carries its checkpoint beside the records; a new workdir resumes from it."""
  workdir = copy_tiny_table2
  config = table2_config.get_config("tiny")
  config.ours.data_dir = str(tiny_tfds)
  config.methods = ("heal",)
  table2.run(config, workdir)  # records every method where the cached fixture predates records
  (workdir / "records" / "table2" / "heal.json").unlink()
  shutil.rmtree(workdir / "baselines" / "heal")
  real, calls = train.global_batch, []

  def global_batch(local_batch, sharding):  # the shape probe, then one call per step: stop during step 1 of 2
    calls.append(None)
    if len(calls) == 2:
      os.kill(os.getpid(), signal.SIGTERM)
    return real(local_batch, sharding)

  monkeypatch.setattr(train, "global_batch", global_batch)
  with pytest.raises(preemption.TrainingInterrupted):
    table2.run(config, workdir)
  carried = workdir / "records" / "unfinished" / "table2" / "heal"
  assert config.baseline_steps == 2
  assert json.loads((carried / "carry.json").read_text())["step"] == 1
  assert [p.name for p in (carried / "checkpoints").iterdir()] == ["1"]
  monkeypatch.setattr(train, "global_batch", real)
  shutil.rmtree(workdir / "baselines" / "heal")  # another machine: nothing of the run in its workdir
  table2.run(config, workdir)
  logged = [
    json.loads(line)["step"] for line in (workdir / "baselines/heal/train/metrics.jsonl").read_text().splitlines()
  ]
  assert sorted(set(logged)) == list(range(1, config.baseline_steps + 1))
  assert not carried.exists()
  row = next(r for r in json.loads((workdir / "table2.json").read_text()) if r["method"] == "heal")
  assert row["steps"] == config.baseline_steps and row["train_seconds"] > 0


def test_a_baseline_in_a_fresh_workdir_makes_the_dataset_before_training(tmp_path, monkeypatch):
  """Ours recorded elsewhere, a new workdir: the baseline's run generates and builds the data first, once."""
  config = table2_config.get_config("tiny")  # no ours.data_dir: the workdir makes its own dataset
  study = table2.Table2(config, tmp_path)
  calls = []

  def step(name: str, marker):
    def run():
      calls.append(name)
      marker.parent.mkdir(parents=True, exist_ok=True)
      marker.write_text(json.dumps({"world_version": generator.WORLD_VERSION}))  # as this world's steps write it

    return run

  monkeypatch.setattr(study.ours, "generate", step("generate", study.ours.raw / "generate_stats.json"))
  monkeypatch.setattr(study.ours, "build", step("build", study.ours.tfds / "build_done.json"))
  monkeypatch.setattr(study, "train_baseline", lambda name: calls.append(f"train {name}"))
  monkeypatch.setattr(study, "evaluate_baseline", lambda name, combination: calls.append(f"evaluate {name}"))
  study._run_baseline("heal")
  assert calls == ["generate", "build", "train heal", "evaluate heal"]
  calls.clear()
  study._run_baseline("v2vnet")
  assert calls == ["train v2vnet", "evaluate v2vnet"]


def test_a_baselines_seconds_restart_with_its_training_and_add_up_over_resumes(tmp_path, monkeypatch):
  """A training from step 0 drops the seconds a deleted earlier run left; one resumed from a checkpoint adds."""
  config = table2_config.get_config("tiny")
  study = table2.Table2(config, tmp_path)
  monkeypatch.setattr(study.ours, "prepare_data", lambda: None)
  monkeypatch.setattr(study, "train_baseline", lambda name: None)
  monkeypatch.setattr(study, "evaluate_baseline", lambda name, combination: None)
  stale = 17_431.0
  study.timings_path.write_text(json.dumps({"heal": stale, "v2vnet": stale}))
  assert study._run_baseline("heal") < stale
  resumed = study._baseline_dir("v2vnet") / "train" / "checkpoints" / "5"
  resumed.mkdir(parents=True)
  (resumed / "commit_success.txt").write_text("")
  assert study._run_baseline("v2vnet") >= stale
  assert json.loads(study.timings_path.read_text())["v2vnet"] >= stale
