"""`python -m gair_jax.experiments compression` on `tiny`, from a copy of the session's tiny Table II workdir.

The merged model there is the 1x row; the 1x control and each other ratio
train only their compressor (two steps) from it and are evaluated on the same
two test frames.
Compiled with XLA's optimisations off, as conftest's `tiny_table2`.
"""

from __future__ import annotations

import json

from flax import traverse_util
import numpy as np
import pytest

from configs.experiments import compression as compression_config
from gair_jax import checkpoint
from gair_jax.evaluate import matches
from gair_jax.experiments import compression
from gair_jax.experiments import table2
from gair_jax.experiments import tables


@pytest.fixture
def study(tiny_tfds, copy_tiny_table2):
  config = compression_config.get_config("tiny")
  config.ours.data_dir = str(tiny_tfds)
  yield config, copy_tiny_table2, compression.run(config, copy_tiny_table2)


def _flat(tree) -> dict:
  return traverse_util.flatten_dict(tree, sep="/")


@pytest.mark.slow
def test_compression_tiny_writes_table_iv_and_resumes(study):
  config, workdir, markdown = study
  assert markdown == workdir / "compression.md"
  rows = json.loads((workdir / "compression.json").read_text())
  assert list(config.ratios) == [1, 64] and config.trained_ratio_1
  assert [(r["ratio"], r["trained"]) for r in rows] == [(1, False), (1, True), (64, True)]
  # The same test frames and boxes in every row; APs are fractions.
  assert len({(r["num_frames"], r["num_gt"]) for r in rows}) == 1
  assert rows[0]["num_frames"] == config.ours.eval.max_frames
  # Each row's AP is its evaluation's: the merged model's own for 1x, the compressor's for the others.
  evaluations = ("eval_v2v2u", "compression/ratio_1_trained/eval_v2v2u", "compression/ratio_64/eval_v2v2u")
  for row, folder in zip(rows, evaluations):
    assert row["ap"] == json.loads((workdir / folder / "eval" / "results.json").read_text())["ap"]
  # Bytes sent: H x W x C / ratio values; float16 is half of float32.
  model = checkpoint.load_variables(workdir / "merged")[1].model
  assert rows[0]["bytes_float32"] == table2.bytes_per_agent(model)
  for row in rows:
    assert row["bytes_float32"] * row["ratio"] == rows[0]["bytes_float32"]
    assert row["bytes_float16"] * 2 == row["bytes_float32"]
  assert rows[1]["message_shape"] == [32, 32, 16] and rows[1]["stride"] == 1
  assert rows[2]["message_shape"] == [16, 16, 1] and rows[2]["stride"] == 2
  # 1x is the merged model itself; the control and every other ratio trained the same number of steps.
  assert rows[0]["checkpoint"] == str(workdir / "merged") and rows[0]["steps"] == 0
  assert [r["steps"] for r in rows[1:]] == [config.steps] * 2

  text = markdown.read_text()
  for label in ("| 1x (original) |", "| 1x (trained, not compressed) |", "| 64x (1/2 resolution) |", "| 42 / 24 |"):
    assert label in text
  assert "kept (% of 1x (original)) | kept (% of 1x (trained, not compressed)) |" in text
  main_table, paired_table = text.split("## Δ to each 1x row")
  table = [line for line in main_table.splitlines() if line.startswith("| ") and not line.startswith("| compression")]
  assert len(table) == 3
  for line in table:
    assert line.count("|") == 14 and "nan" not in line, line
  # The paper has no control row: its paper cells are empty; the original's are the paper's 1x.
  assert table[0].endswith("| 71 / 57 | 100 / 100 |") and table[1].endswith("| — | — |")
  # Every AP with its interval; every row's paired difference to each 1x row (itself: —).
  assert f"| {' | '.join(tables.ap_cells(rows[2]['ap'], [('bev', '0.5')], rows[2]['ap_ci95']))} |" in table[2]
  eval_c = config.ours.eval
  sets = [matches.load_matches(workdir / folder) for folder in evaluations]
  for r, own in zip(rows, sets):
    want = [
      c
      for ref, ref_set in zip(rows[:2], sets[:2])
      for c in (
        ["—", "—"]
        if ref is r
        else tables.paired_cells(
          own, ref_set, compression.PAIRED_METRICS, eval_c.bootstrap_samples, eval_c.bootstrap_seed
        )
      )
    ]
    assert f"| {r['label']} | {' | '.join(want)} |" in paired_table
  assert (workdir / "compression.png").stat().st_size > 1000

  # Only the compressor trained: every merged group is bit-identical, params and batch statistics.
  merged, _, _ = checkpoint.load_variables(workdir / "merged")
  for ratio, folder in ((1, "ratio_1_trained"), (64, "ratio_64")):
    train_dir = workdir / "compression" / folder / "train"
    trained, run_config, _ = checkpoint.load_variables(train_dir)
    assert run_config.model.compression_ratio == ratio
    assert run_config.model.compressor_at_ratio_1 == (ratio == 1)
    assert (run_config.data.max_vehicles, run_config.data.max_uavs) == tuple(config.train_agents)
    assert set(trained["params"]) == set(merged["params"]) | {"compressor"}
    for collection in ("params", "batch_stats"):
      want = _flat({k: v for k, v in merged[collection].items()})
      got = _flat({k: v for k, v in trained[collection].items() if k != "compressor"})
      assert want.keys() == got.keys()
      for path, value in want.items():
        assert np.array_equal(got[path], value), f"{ratio}x: {collection}/{path} moved"
    summary = json.loads((train_dir / "summary.json").read_text())
    assert summary["warm_start"]["copied_from_init_workdir"] == sorted(merged["params"])
    assert summary["warm_start"]["fresh"] == ["compressor"]
    status = {r["name"]: r["status"] for r in summary["parameter_groups"]}
    assert status.pop("compressor") == "trainable" and set(status.values()) == {"frozen"}

  # A second run trains and evaluates nothing.
  outputs = [*workdir.glob("compression/**/summary.json"), *workdir.glob("compression/**/results.json")]
  outputs += [workdir / "eval_v2v2u" / "eval" / "results.json", workdir / "merged" / "merge_done.json"]
  assert len(outputs) == 6
  stamps = {p: p.stat().st_mtime_ns for p in outputs}
  compression.run(config, workdir)
  assert {p: p.stat().st_mtime_ns for p in outputs} == stamps


def test_ratios_outside_the_config_raise():
  config = compression_config.get_config("tiny")
  config.ratios = (1, 0)
  with pytest.raises(ValueError, match="ratios must be distinct positive integers"):
    compression.run(config, "unused")
