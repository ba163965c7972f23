"""The altitude study (`python -m gair_jax.experiments altitude`) on `tiny`, on a copy of the tiny Table II workdir."""

from __future__ import annotations

import json
import pathlib

import pytest
import yaml

from configs.experiments import altitude as altitude_config
from gair_jax.experiments import altitude as altitude_lib

BOB_M = 0.5  # a UAV bobs by up to this much around its mean height (presets.SynthConfig)


def _uav_heights(raw: pathlib.Path) -> list[float]:
  """The z (m) of every UAV's lidar pose in every yaml of ``raw``."""
  heights = []
  for path in sorted(raw.glob("*/*/*/*.yaml")):
    meta = yaml.safe_load(path.read_text())
    if meta.get("agent_type") == "uav":
      heights.append(float(meta["lidar_pose"][2]))
  return heights


@pytest.mark.slow
def test_altitude_study_tests_every_model_at_every_altitude_on_the_same_labels(
  copy_tiny_table2, tiny_tfds, forbid_reruns
):
  config = altitude_config.get_config("tiny")
  config.ours.data_dir = str(tiny_tfds)
  workdir = copy_tiny_table2
  md = altitude_lib.run(config, workdir)
  data = json.loads((workdir / "altitude.json").read_text())
  altitudes = [float(a) for a in config.altitudes]
  models = [*config.methods, altitude_lib.RANGE]
  assert [(r["model"], r["altitude"]) for r in data["rows"]] == [(m, a) for m in models for a in altitudes]
  assert data["checks"] == {
    "same_frames_and_labels": True,
    "uav_poses_differ_between_altitudes": True,
    "default_altitude_is_main_test_split": True,
  }
  assert len({r["inputs_sha256"]["gt_boxes"] for r in data["rows"]}) == 1
  reference = data["reference_altitude"]  # the preset's 50 m, where the models were trained
  assert reference == 50.0
  assert all(r["paired_to_reference"] is None for r in data["rows"] if r["altitude"] == reference)
  assert all(len(r["paired_to_reference"]) == 2 for r in data["rows"] if r["altitude"] != reference)
  text = md.read_text()
  for row in data["rows"]:
    assert f"| {row['label']} | {row['altitude']:g} |" in text
  assert (workdir / "altitude.png").stat().st_size > 0
  # Only the UAVs moved: every UAV of test_A flies at A (within its bob), the range model's between 40 and 60 m.
  for altitude in altitudes:
    heights = _uav_heights(workdir / "altitude" / f"test_{altitude:g}" / "raw")
    assert heights and max(abs(h - altitude) for h in heights) <= BOB_M + 1e-3
  heights = _uav_heights(workdir / "altitude" / "train_range" / "raw")
  low, high = config.range_altitude - config.range_spread, config.range_altitude + config.range_spread
  assert heights and low - BOB_M <= min(heights) and max(heights) <= high + BOB_M
  # A rerun finds everything done: no generation, build, training or evaluation.
  forbid_reruns()
  altitude_lib.run(config, workdir)
  assert json.loads((workdir / "altitude.json").read_text())["rows"] == data["rows"]
