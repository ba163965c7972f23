"""Box projection on hand-made cameras, the feature-map plot, and the raw-scene plot of a generated frame."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import numpy as np
import PIL.Image

from gair_jax import agents
from gair_jax import geometry
from gair_jax.evaluate import plots

REPO = pathlib.Path(__file__).resolve().parents[1]

FOCAL, CX, CY = 200.0, 160.0, 120.0
INTRINSIC = np.array([[FOCAL, 0, CX], [0, FOCAL, CY], [0, 0, 1]])


def test_box_projection_on_hand_made_camera():
  # Camera at the agent origin, 1.5 m up, looking along the agent's +x.
  cam_to_agent = geometry.camera_to_agent([0.0, 0.0, 1.5, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
  box = np.array([[10.0, 2.0, 1.5, 2.0, 1.0, 1.0, 0.0]])  # centre at the camera's height, 2 m right
  pixels, in_front = plots.project_boxes(box, cam_to_agent, INTRINSIC)
  assert in_front.tolist() == [True]
  corners = geometry.box_corners(box)[0]  # agent frame
  # OpenCV axes: right = agent y, down = -(z - 1.5), forward = agent x.
  expected_u = CX + FOCAL * corners[:, 1] / corners[:, 0]
  expected_v = CY - FOCAL * (corners[:, 2] - 1.5) / corners[:, 0]
  np.testing.assert_allclose(pixels[0, :, 0], expected_u, atol=1e-6)
  np.testing.assert_allclose(pixels[0, :, 1], expected_v, atol=1e-6)
  # Corner 0 is (+l/2, +w/2, bottom) = (11, 2.5, 1.0): right of and below the centre.
  np.testing.assert_allclose(pixels[0, 0], [CX + FOCAL * 2.5 / 11, CY + FOCAL * 0.5 / 11], atol=1e-6)


def test_box_projection_on_a_camera_turned_right_and_behind():
  # Camera yawed +90 deg (CARLA: towards the agent's +y, its right side).
  cam_to_agent = geometry.camera_to_agent([0.0, 0.0, 0.0, 0.0, 90.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
  boxes = np.array(
    [
      [0.0, 8.0, 0.0, 2.0, 2.0, 2.0, 0.0],  # straight ahead of this camera
      [0.0, -8.0, 0.0, 2.0, 2.0, 2.0, 0.0],
    ]
  )  # behind it
  pixels, in_front = plots.project_boxes(boxes, cam_to_agent, INTRINSIC)
  assert in_front.tolist() == [True, False]
  np.testing.assert_allclose(pixels[0].mean(axis=0), [CX, CY], atol=1e-6)
  shown = plots.boxes_in_image(pixels, in_front, (240, 320))
  assert shown.tolist() == [True, False]


def test_scene_shows_the_frame_from_its_default_ego(tiny_raw, tmp_path):
  from data_prep import reader
  from data_prep import visualize as scene

  split = reader.list_splits(tiny_raw)[0]
  ref = reader.list_frames(tiny_raw, split)[0]
  written = scene.render_scene(tiny_raw, split, ref.scenario, ref.timestamp, tmp_path / "scene.png")
  buildings = reader.load_yaml(ref.scenario_dir / "data_protocol.yaml")["buildings"]
  assert written["buildings"] == len(buildings) > 0
  with PIL.Image.open(written["path"]) as image:
    assert image.size == (int(scene.SCENE_FIGSIZE[0] * plots.DPI), int(scene.SCENE_FIGSIZE[1] * plots.DPI))

  frame = reader.read_frame(ref, allow_missing_depth=True)
  ego = agents.default_ego(frame["agent_ids"], frame["agent_kinds"])
  fig = scene.scene_figure(frame, buildings_world=np.asarray(buildings))
  bev, cameras = fig.axes[0], fig.axes[1:]
  assert f"ego {frame['agent_ids'][ego]} (vehicle)" in bev.get_title()
  visible = frame["box_visible"]
  seen_by_ego = visible[:, ego]
  legend = {text.get_text() for text in bev.get_legend().get_texts()}
  assert {
    f"GT visible to ego ({seen_by_ego.sum()})",
    f"GT visible to others only ({(visible.any(axis=1) & ~seen_by_ego).sum()})",
    f"GT visible to none ({(~visible.any(axis=1)).sum()})",
    "building",
    "ego",
  } <= legend
  # The ego's cameras first, then the UAVs', then the other vehicles' front cameras, six at most.
  assert len(cameras) == min(6, len(frame["camera_agent"]))
  ego_cameras = int((frame["camera_agent"] == ego).sum())
  for panel in cameras[:ego_cameras]:
    assert panel.get_title().startswith(f"agent {frame['agent_ids'][ego]} (vehicle) camera")
  uav_ids = frame["agent_ids"][frame["agent_kinds"] == agents.UAV]
  assert cameras[ego_cameras].get_title().startswith(f"agent {uav_ids[0]} (UAV) camera0")


def test_scene_command_reports_missing_frame(tiny_raw, tmp_path):
  from data_prep import reader

  split = reader.list_splits(tiny_raw)[0]
  out = tmp_path / "x.png"
  # The README's command, which hands over to `python -m data_prep.visualize`.
  result = subprocess.run(
    [
      sys.executable,
      "-m",
      "gair_jax.visualize",
      "scene",
      str(tiny_raw),
      "--split",
      split,
      "--scenario",
      "no_such_scenario",
      "--timestamp",
      "000068",
      "--out",
      str(out),
    ],
    capture_output=True,
    text=True,
    cwd=REPO,
    timeout=300,
    env={**os.environ, "PYTHONPATH": str(REPO)},
  )
  assert result.returncode == 2, result.stderr
  assert "no_such_scenario" in result.stderr
  assert not out.exists()


def test_feature_map_is_drawn_with_x_up_and_y_right():
  features = np.zeros((4, 8, 2), np.float32)  # rows along y (4 cells), columns along x (8 cells)
  features[1, 6, 0] = 3.0  # y cell 1, x cell 6
  fig = plots.feature_map_figure(features, bev_range=(-8.0, -4.0, 8.0, 4.0), channels=1)
  shown = np.asarray(fig.axes[0].images[0].get_array())
  # Displayed array rows run along x (origin='lower': up), columns along y (right).
  assert shown.shape == (8, 4)
  assert np.unravel_index(shown.argmax(), shown.shape) == (6, 1)
  assert fig.axes[0].images[0].get_extent() == [-4.0, 4.0, -8.0, 8.0]
