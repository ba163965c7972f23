"""`python -m gair_jax.experiments ablation` on `tiny`: a CDSC-off cell trains, merges, evaluates; a rerun does nothing."""

from __future__ import annotations

import json
import pathlib

import jax
import ml_collections
import numpy as np
import pytest

from configs.experiments import ablation as ablation_config
from gair_jax import checkpoint
from gair_jax.evaluate import matches
from gair_jax.experiments import ablation
from gair_jax.experiments import stage2_runs
from gair_jax.experiments import tables

# What a finished run leaves per sub-run; a second run must touch none of them.
OUTPUTS = ("**/summary.json", "**/merge_done.json", "**/eval/results.json", "ablation/features.npz")


def _stamps(workdir) -> dict:
  return {p: p.stat().st_mtime_ns for pattern in OUTPUTS for p in workdir.glob(pattern)}


def _bits_equal(a, b) -> bool:
  leaves_a, leaves_b = jax.tree.leaves(a), jax.tree.leaves(b)
  return len(leaves_a) == len(leaves_b) and all(np.array_equal(x, y) for x, y in zip(leaves_a, leaves_b))


@pytest.mark.slow
def test_ablation_tiny_runs_every_cell_and_resumes(tiny_tfds, copy_tiny_table2):
  workdir = copy_tiny_table2
  config = ablation_config.get_config("tiny")
  config.ours.data_dir = str(tiny_tfds)
  ours_before = _stamps(workdir)
  markdown = ablation.run(config, workdir)
  after_first = _stamps(workdir)
  ablation.run(config, workdir)

  # Ours' runs (the CDSC + SOPT cell) are reused, never redone; a second run redoes nothing.
  assert all(after_first[p] == t for p, t in ours_before.items())
  assert _stamps(workdir) == after_first
  runner = ablation.Ablation(config, workdir)
  assert runner.cell_dirs(ablation_config.OURS)["stage2"] == workdir / "stage2"
  # A Table V length other than ours' stage 2's trains the CDSC + SOPT cell too, in ablation/.
  longer = ml_collections.ConfigDict(config.to_dict())
  longer.stage2_steps = config.ours.stage2_steps + 1
  own = ablation.Ablation(longer, workdir)
  assert own.cell_dirs(ablation_config.OURS)["stage2"] == workdir / "ablation" / ablation_config.OURS / "stage2"
  assert own.stage2_config(ablation_config.OURS).train.steps == config.ours.stage2_steps + 1
  longer.cells = ("cdsc0_sopt1",)
  with pytest.raises(ValueError, match="config.cells must include cdsc1_sopt1"):
    ablation.Ablation(longer, workdir).check()

  data = json.loads((workdir / "ablation.json").read_text())
  rows = data["rows"]
  assert [r["cell"] for r in rows] == list(config.cells) == ["cdsc0_sopt1", ablation_config.OURS]
  assert len(data["frames"]) == 1  # the same test frames and GT boxes in every cell
  stage2_runs.check_same_frames(rows, "Table V's cells")
  with pytest.raises(ValueError, match="different frames"):
    stage2_runs.check_same_frames([rows[0], {**rows[1], "num_gt": rows[1]["num_gt"] + 1}], "Table V's cells")
  stage1, _, _ = checkpoint.load_variables(workdir / "stage1")
  for row in rows:
    assert row["stage2_steps"] == config.ours.stage2_steps
    assert row["ap"] == json.loads((pathlib.Path(row["dirs"]["eval"]) / "eval" / "results.json").read_text())["ap"]
    assert ("offset" in row["stage2_final_metrics"]) == row["use_sopt"]
    assert ("z_align" in row["stage2_final_metrics"]) == row["use_sopt"]
    # Each cell's stage 2 started from ours' stage 1 and kept its fusion and head frozen.
    trained, run_config, _ = checkpoint.load_variables(row["dirs"]["stage2"])
    assert (run_config.model.use_cdsc, run_config.model.use_sopt) == (row["use_cdsc"], row["use_sopt"])
    assert ("cdsc" in trained["params"]) == row["use_cdsc"] and ("sopt" in trained["params"]) == row["use_sopt"]
    for group in ("fusion", "shrink", "head"):
      assert _bits_equal(trained["params"][group], stage1["params"][group]), (row["cell"], group)
    merged, merged_config, _ = checkpoint.load_variables(row["dirs"]["merged"])
    assert ("cdsc" in merged["params"]) == row["use_cdsc"] and "sopt" not in merged["params"]
    assert merged_config.model.use_cdsc == row["use_cdsc"]
  params = {r["cell"]: r["stage2_trainable_params"] for r in rows}
  assert params["cdsc0_sopt1"] < params["cdsc1_sopt1"]  # CDSC's parameters

  text = markdown.read_text()
  assert markdown == workdir / "ablation.md"
  for cdsc, sopt in (("−", "✓"), ("✓", "✓")):
    assert f"| {cdsc} | {sopt} |" in text
  assert "78 / 69 | 72 / 55" in text and "83 / 71 | 76 / 57" in text  # the paper's numbers beside ours
  assert "| 3 V only, no UAV |" in text
  # Each AP with its interval, and the CDSC-off cell's paired differences to the full model.
  eval_c = config.ours.eval
  sets = {r["cell"]: matches.load_matches(r["dirs"]["eval"]) for r in rows}
  want = tables.paired_cells(
    sets["cdsc0_sopt1"],
    sets[ablation_config.OURS],
    ablation.PAIRED_METRICS,
    eval_c.bootstrap_samples,
    eval_c.bootstrap_seed,
  )
  cells = tables.ap_cells(rows[0]["ap"], tables.METRICS, rows[0]["ap_ci95"])
  assert f"| − | ✓ | {' | '.join(cells)} | {' | '.join(want)} | 78 / 69 |" in text
  assert f"| ✓ | ✓ | {' | '.join(tables.ap_cells(rows[1]['ap'], tables.METRICS, rows[1]['ap_ci95']))} | — | — |" in text
  for png in ("ablation.png", "ablation_features.png"):
    assert (workdir / png).stat().st_size > 1000

  features = np.load(workdir / "ablation" / "features.npz")
  assert len(features["frame"]) == config.figure.num_frames
  # tiny: 32 x 32 vehicle grid, a 2x coarser UAV grid; CDSC (and the CDSC-off path) land on the vehicle grid.
  assert features["veh"].shape == (1, 32, 32, 16)
  assert features["uav_encoder"].shape == (1, 16, 16, 16)
  assert features["uav_cdsc"].shape == features["uav_cdsc_off"].shape == (1, 32, 32, 16)
  assert all(np.isfinite(features[k]).all() for k in ("veh", "uav_encoder", "uav_cdsc", "uav_cdsc_off"))
  assert np.abs(features["uav_cdsc"]).max() > 0  # the UAV is in range: its warped map is not all padding
