"""Where2comm's bandwidth study (`python -m gair_jax.experiments bandwidth`) on `tiny`, on a copy of the
session's tiny Table II workdir."""

from __future__ import annotations

import json
import shutil

import pytest

from configs import eval as eval_config
from configs.experiments import bandwidth as bandwidth_config
from configs.experiments import table2 as table2_config
from gair_jax.evaluate import evaluate
from gair_jax.experiments import bandwidth as bandwidth_lib
from gair_jax.experiments import records
from gair_jax.experiments import tables


def test_send_threshold_replaces_where2comms_and_is_refused_for_whole_map_fusions():
  where2comm = table2_config.baseline_config("tiny", "where2comm", 4).model
  assert eval_config.get_config("tiny").eval.send_threshold is None
  assert evaluate.model_at_send_threshold(where2comm, None, "ckpt") is where2comm
  changed = evaluate.model_at_send_threshold(where2comm, 0.4, "ckpt")
  assert changed.fusion.threshold == 0.4 and where2comm.fusion.threshold == 0.01
  assert changed.to_dict() == {**where2comm.to_dict(), "fusion": {**where2comm.fusion.to_dict(), "threshold": 0.4}}
  heal = table2_config.baseline_config("tiny", "heal", 4).model
  with pytest.raises(ValueError, match=r"eval\.send_threshold is 0\.4, but the model in ckpt \(fusion 'pyramid'\)"):
    evaluate.model_at_send_threshold(heal, 0.4, "ckpt")


def test_config_checks_name_the_field(tmp_path):
  for field, value in (("thresholds", (0.1, 0.1)), ("thresholds", (1.5,)), ("thresholds", ())):
    bad = bandwidth_config.get_config("tiny")
    bad[field] = value
    with pytest.raises(ValueError, match=f"bandwidth.py: field {field}"):
      bandwidth_lib.Bandwidth(bad, tmp_path)


@pytest.mark.slow
def test_bandwidth_tiny_sends_less_above_a_higher_threshold_and_resumes(tiny_tfds, copy_tiny_table2):
  """Each threshold evaluated on the same frames, fewer bytes above a higher one; a rerun evaluates
  nothing; the table comes back from the record alone."""
  workdir = copy_tiny_table2
  config = bandwidth_config.get_config("tiny")
  config.ours.data_dir = str(tiny_tfds)
  markdown = bandwidth_lib.run(config, workdir)
  data = json.loads((workdir / "bandwidth.json").read_text())
  rows = data["rows"]
  assert [r["threshold"] for r in rows] == sorted(config.thresholds)
  assert [r["trained"] for r in rows] == [True, False]
  sent = [r["bytes_per_agent"] for r in rows]
  assert sent[0] >= sent[1] >= 0
  assert all(0.0 <= r["sent_percent"] <= 100.0 for r in rows)
  for r in rows:  # each row's AP is its threshold's evaluation
    results = json.loads((workdir / "bandwidth" / f"threshold{r['threshold']:g}" / "eval" / "results.json").read_text())
    assert r["ap"] == results["ap"] and r["ap_ci95"] == results["ap_ci95"]
  # The whole-map methods are the reference rows (Table II's records of the tiny workdir).
  assert {r["method"] for r in data["references"]} == set(table2_config.METHODS) - {"where2comm"}
  text = markdown.read_text()
  assert "| 0.01 (trained) |" in text and "| 0.5 |" in text and "| HEAL | " in text
  cells = " | ".join(tables.ap_cells(rows[1]["ap"], tables.METRICS, rows[1]["ap_ci95"]))
  assert f" | {cells} |" in text and "[" in cells  # every AP with its interval
  assert data["dataset"] == records.dataset_identity(tiny_tfds)
  assert (workdir / "bandwidth.png").stat().st_size > 1000
  results = sorted((workdir / "bandwidth").glob("*/eval/results.json"))
  assert len(results) == 2
  assert {json.loads(p.read_text())["communication"]["send_threshold"] for p in results} == {0.01, 0.5}
  stamps = {p: p.stat().st_mtime_ns for p in workdir.glob("**/results.json")}
  bandwidth_lib.run(config, workdir)
  assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
  for trained in ("baselines", "bandwidth"):
    shutil.rmtree(workdir / trained)
  (workdir / "bandwidth.json").unlink()
  bandwidth_lib.run(config, workdir)
  assert json.loads((workdir / "bandwidth.json").read_text()) == data
  # Without its own record and without the checkpoint, the study names the Table II record to delete.
  (workdir / "records" / "bandwidth" / "where2comm.json").unlink()
  with pytest.raises(FileNotFoundError, match=r"delete \S*records/table2/where2comm\.json to train it again"):
    bandwidth_lib.run(config, workdir)
