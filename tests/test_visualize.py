"""Box projection on hand-made cameras, the feature-map plot, and the raw-scene plot of a generated frame."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import numpy as np
import PIL.Image
import pytest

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


def _write_predictions(eval_dir) -> pathlib.Path:
  """Frame 0 of an evaluation with two detections and three labels, through the evaluation's own writer."""
  from gair_jax.evaluate import predictions

  frame = {
    "pred_boxes": np.array([[10.0, 2.0, 0.8, 4.5, 2.0, 1.6, 0.3], [-5.0, 8.0, 0.8, 4.2, 1.9, 1.5, -1.2]]),
    "pred_scores": np.array([0.91, 0.35]),
    "gt_boxes": np.array(
      [
        [10.2, 2.1, 0.8, 4.5, 2.0, 1.6, 0.25],
        [-5.3, 8.2, 0.8, 4.2, 1.9, 1.5, -1.1],
        [20.0, -15.0, 0.8, 4.0, 1.8, 1.5, 0],
      ]
    ),
    "gt_seen_by_vehicle": np.array([True, True, False]),
    "gt_seen_by_uav": np.array([True, False, True]),
  }
  ego_pose = np.array([100.0, -20.0, 0.3, 0.0, 45.0, 0.0])
  return predictions.save_frame(eval_dir, 0, frame, ego_pose, example=7, scenario="scenario_a")


def test_predictions_command_draws_a_saved_frame(tmp_path, capsys):
  from gair_jax import visualize
  from gair_jax.evaluate import predictions

  assert set(visualize.FIELD_SHAPES) == {*predictions.FIELDS, "example", "scenario"}
  npz = _write_predictions(tmp_path / "eval")
  assert npz == tmp_path / "eval" / "predictions" / "frame_0.npz"
  out = tmp_path / "figures" / "frame0.png"
  assert visualize.main(["predictions", str(npz), "--out", str(out), "--range", "25.6"]) == 0
  assert f"wrote {out}" in capsys.readouterr().out
  with PIL.Image.open(out) as image:
    assert image.size == (int(visualize.FIGURE_SIDE * plots.DPI), int((visualize.FIGURE_SIDE + 0.5) * plots.DPI))

  fig = visualize.predictions_figure(visualize.read_predictions(npz), bev_half_range=25.6)
  ax = fig.axes[0]
  assert ax.get_title() == "scenario_a example 7: 2 predictions, 3 GT (1 seen only by a UAV)"
  assert ax.get_xlim() == (-25.6, 25.6) and ax.get_ylim() == (-25.6, 25.6)
  legend = {text.get_text() for text in ax.get_legend().get_texts()}
  assert {"ground truth (3)", "prediction (2)", "vehicle"} <= legend
  assert [text.get_text() for text in ax.texts] == ["0.91", "0.35", "ego"]


def test_predictions_command_names_the_file_and_the_missing_field(tmp_path, capsys):
  from gair_jax import visualize

  with np.load(_write_predictions(tmp_path / "eval")) as saved:
    arrays = {name: saved[name] for name in saved.files if name != "pred_scores"}
  bad = tmp_path / "no_scores.npz"
  np.savez(bad, **arrays)
  out = tmp_path / "bad.png"
  assert visualize.main(["predictions", str(bad), "--out", str(out)]) == 2
  error = capsys.readouterr().err
  assert error.startswith(f"error: {bad}: pred_scores: missing")
  assert not out.exists()

  arrays["pred_scores"] = np.zeros(3, np.float32)  # three scores for two boxes
  np.savez(bad, **arrays)
  with pytest.raises(visualize.PredictionsFileError) as raised:
    visualize.read_predictions(bad)
  assert str(raised.value).startswith(f"{bad}: pred_scores: shape (3,), expected ('N',)")

  not_npz = tmp_path / "frame_1.npz"
  not_npz.write_text("not an archive")
  assert visualize.main(["predictions", str(not_npz), "--out", str(out)]) == 2
  assert capsys.readouterr().err.startswith(f"error: {not_npz}: file: not a readable predictions .npz")
