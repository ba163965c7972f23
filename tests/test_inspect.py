"""data_prep.inspect: JSON lines with boxes in the ego frame, the default ego (tests/test_agents.py pins the rule)."""

from __future__ import annotations

import json
import math
import os
import pathlib
import subprocess
import sys

import opv2v_handmade as hm
import pytest

from data_prep import inspect

REPO = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
  root = tmp_path_factory.mktemp("inspect_raw")
  hm.write(root, with_uav=True)
  return root


def _lines(capsys, raw, **kwargs):
  assert inspect.print_frames(raw, **kwargs) == 0
  return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


def _close_box(got, want):
  assert got[:6] == pytest.approx(want[:6], abs=1e-4)
  assert math.remainder(got[6] - want[6], 2 * math.pi) == pytest.approx(0, abs=1e-4)


def test_boxes_in_ego_frame(raw, capsys):
  lines = _lines(capsys, raw, ego=650, split="train")
  assert [l["timestamp"] for l in lines] == list(hm.TIMESTAMPS)
  first = lines[0]
  assert first["ego"] == 650 and first["scenario"] == hm.SCENARIO
  assert [(a["id"], a["kind"]) for a in first["agents"]] == [(641, "vehicle"), (650, "vehicle"), (hm.UAV_ID, "uav")]
  assert first["agents"][1]["pose"] == hm.POSES[650]
  boxes = {b["id"]: b for b in first["boxes"]}
  # Ego 650 stands at (20, 0, 1.8) facing +y: ego x = world y, ego y = 20 - world x.
  _close_box(boxes[7]["box"], [5.0, 9.9, -0.9, 4.4, 1.8, 1.5, math.radians(-60)])
  _close_box(boxes[8]["box"], [-3.0, 25.0, -1.0, 4.0, 2.0, 1.6, math.pi])
  _close_box(boxes[641]["box"], [0.0, 20.0, -1.05, 4.8, 2.0, 1.5, math.radians(-90)])
  assert boxes[8]["visible_to"] == [650, hm.UAV_ID]
  assert boxes[7]["visible_to"] == [641, 650, hm.UAV_ID]


def test_default_ego_is_first_vehicle_in_opencood_order(raw, capsys):
  [first, _] = _lines(capsys, raw, scenario=hm.SCENARIO)
  assert first["ego"] == 641
  boxes = {b["id"]: b["box"] for b in first["boxes"]}
  _close_box(boxes[650], [20.0, 0.0, -1.05, 4.8, 2.0, 1.5, math.radians(90)])


def test_cli_reports_bad_frame_and_prints_the_rest(raw, tmp_path):
  bad_root = tmp_path / "raw"
  hm.write(bad_root)
  (bad_root / "train" / hm.SCENARIO / "641" / "000070.yaml").write_text("lidar_pose: [0, 0, 0]\n")
  result = subprocess.run(
    [sys.executable, "-m", "data_prep.inspect", str(bad_root)],
    capture_output=True,
    text=True,
    cwd=REPO,
    timeout=120,
    env={**os.environ, "PYTHONPATH": str(REPO)},
  )
  assert result.returncode == 1
  assert [json.loads(l)["timestamp"] for l in result.stdout.splitlines()] == ["000068"]
  assert "641/000070.yaml" in result.stderr and "lidar_pose" in result.stderr
