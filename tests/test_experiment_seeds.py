"""The seed study (`python -m gair_jax.experiments seeds`) on `tiny`, on a copy of the tiny Table II workdir."""

from __future__ import annotations

import json

import pytest

from configs.experiments import seeds as seeds_config
from gair_jax import checkpoint
from gair_jax.experiments import paper
from gair_jax.experiments import seeds as seeds_lib


@pytest.mark.slow
def test_seed_study_trains_the_pair_again_on_another_world_and_seed_and_reports_the_spread(
  copy_tiny_table2, tiny_tfds, forbid_reruns
):
  config = seeds_config.get_config("tiny")
  config.ours.data_dir = str(tiny_tfds)
  workdir = copy_tiny_table2
  md = seeds_lib.run(config, workdir)
  data = json.loads((workdir / "seeds.json").read_text())
  rows = data["rows"]
  methods = list(config.methods)
  assert [(r["world_seed"], r["training_seed"], r["method"]) for r in rows] == [
    (w, t, m) for w, t in config.runs for m in methods
  ]
  # Run (0, 0) is Table II's own: its rows are the root's records; run (1, 1) trained in its own workdir,
  # on a world of its own, with training seed 1 in every training.
  other = workdir / "seeds" / "w1_t1"
  assert {r["workdir"] for r in rows} == {str(workdir), str(other)}
  assert len({json.dumps(r["dataset"], sort_keys=True) for r in rows}) == 2
  assert (other / "raw" / "train").is_dir() and not (workdir / "seeds" / "w0_t0").exists()
  for train_dir in (other / "stage1", other / "stage2", other / "baselines" / "heal" / "train"):
    _, run_config, _ = checkpoint.load_variables(train_dir)
    assert run_config.seed == 1, train_dir
  assert sorted(p.stem for p in (other / "records" / "table2").glob("*.json")) == sorted(methods)
  # The summary spans the runs; ours - HEAL is paired within each run and judged over both.
  for method in methods:
    for metric, s in data["summary"][method].items():
      values = [r["ap"][metric.split("@")[0]][metric.split("@")[1]] for r in rows if r["method"] == method]
      assert s["runs"] == 2 and s["min"] == min(values) and s["max"] == max(values), metric
      assert s["min"] <= s["mean"] <= s["max"]
  paired = [r["minus_reference"] for r in rows if r["method"] == "opencood_air"]
  assert len(paired) == 2
  for metric, conclusion in data["conclusions"].items():
    differences = [d[metric]["difference"] for d in paired]
    if all(v > 0 for v in differences):
      expected = f"{paper.label('opencood_air')} ahead in every run"
    elif all(v < 0 for v in differences):
      expected = f"{paper.label('heal')} ahead in every run"
    else:
      expected = "the sign changes between runs"
    assert conclusion["verdict"] == expected and conclusion["runs"] == 2, metric
    assert conclusion["excludes_zero_in"] == sum(d[metric]["excludes_zero"] for d in paired)
  text = md.read_text()
  for row in rows:
    assert f"| w{row['world_seed']}_t{row['training_seed']} | {row['label']} |" in text
  assert "holds?" in text
  assert (workdir / "seeds.png").stat().st_size > 0
  # A rerun finds everything recorded: no generation, build, training or evaluation.
  forbid_reruns()
  seeds_lib.run(config, workdir)
  assert json.loads((workdir / "seeds.json").read_text())["rows"] == rows


def test_seed_study_refuses_runs_without_table2s_own():
  config = seeds_config.get_config("tiny")
  config.runs = ((1, 0), (0, 1))
  with pytest.raises(ValueError, match=r"configs/experiments/seeds.py: field runs .* needs Table II's own run"):
    seeds_lib.Seeds(config, "/nonexistent/seeds")
  config.runs = ((0, 0), (0, 0))
  with pytest.raises(ValueError, match="distinct"):
    seeds_lib.Seeds(config, "/nonexistent/seeds")
