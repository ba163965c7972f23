"""The main job end to end on the `tiny` variant: every step runs, the report and its files exist, a rerun skips."""

from __future__ import annotations

import json
import os
import pathlib
import re
import subprocess
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
STEPS = ("generate", "build", "stage1", "stage2", "merge", "eval_vehicles", "eval_v2v2u")


def _run_demo(workdir: pathlib.Path) -> str:
  result = subprocess.run(
    [sys.executable, "-m", "gair_jax.demo", "--config", "configs/demo.py:tiny", "--workdir", str(workdir)],
    cwd=REPO,
    capture_output=True,
    text=True,
    timeout=1200,
    env={**os.environ, "PYTHONPATH": str(REPO)},
  )
  assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
  return result.stdout


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
  workdir = tmp_path_factory.mktemp("demo")
  return workdir, _run_demo(workdir)


@pytest.mark.slow
def test_every_step_ran_and_wrote_its_outputs(demo_run):
  workdir, stdout = demo_run
  for step in STEPS:
    assert re.search(rf"\[demo\] {step}: [0-9.]+ s", stdout), f"step {step} did not run:\n{stdout[-2000:]}"
  timings = json.loads((workdir / "timings.json").read_text())
  assert set(STEPS) <= set(timings)
  assert all(timings[s]["seconds"] is not None and not timings[s]["skipped_last_run"] for s in STEPS)
  for summary in (workdir / "stage1" / "summary.json", workdir / "stage2" / "summary.json"):
    assert json.loads(summary.read_text())["steps"] > 0
  for combination, uavs in (("eval_vehicles", 0), ("eval_v2v2u", 2)):
    results = json.loads((workdir / combination / "eval" / "results.json").read_text())
    assert set(results["ap"]) == {"bev", "3d"}
    assert results["agents"]["max_uavs"] == uavs


@pytest.mark.slow
def test_report_links_existing_pictures(demo_run):
  workdir, _ = demo_run
  report = (workdir / "report.md").read_text()
  assert "| Vehicles (3 V) |" in report and "| V2V2U (3 V + 2 UAV) |" in report
  links = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", report)
  assert any("loss_curves" in link for link in links) and any("bev" in link for link in links)
  for link in links:
    png = workdir / link
    assert png.exists() and png.stat().st_size > 1000, link


@pytest.mark.slow
def test_second_run_skips_finished_steps(demo_run):
  workdir, _ = demo_run
  stdout = _run_demo(workdir)
  for step in STEPS:
    assert f"[demo] {step}: already done, skipped" in stdout
  assert (workdir / "report.md").exists()


def test_a_workdir_of_another_world_is_refused(tmp_path):
  import configs.demo
  from data_prep.synth import generator
  from gair_jax import demo

  job = demo.Demo(configs.demo.get_config("tiny"), tmp_path)
  assert not job._generated()  # nothing generated yet
  (tmp_path / "raw").mkdir()
  stats_path = tmp_path / "raw" / "generate_stats.json"
  stats_path.write_text(json.dumps({"world_version": generator.WORLD_VERSION}))
  assert job._generated()
  stats_path.write_text(json.dumps({"total": {}}))  # world v1 wrote no version
  with pytest.raises(ValueError, match="world_version 1"):
    job._generated()
