"""Post-processing on hand-made head outputs, and the evaluate command end to end."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from gair_jax.evaluate import postprocess
from gair_jax.models import anchors as anchors_lib

# A 16 x 16 cell grid of 1.6 m over [-12.8, 12.8]^2, anchors at yaw 0 and 90 deg.
CELL = 1.6
GRID = 16
SETTINGS = postprocess.PostprocessSettings(
  score_threshold=0.2,
  nms_threshold=0.15,
  max_extent=6.0,
  detection_range=(-12.8, -12.8, -3.0, 12.8, 12.8, 1.0),
  top_k=64,
  max_detections=16,
)
GT_BOXES = np.array(
  [
    [3.1, -4.2, -0.9, 4.2, 1.8, 1.5, 0.3],
    [-6.0, 5.5, -1.1, 3.9, 1.7, 1.6, 1.9],
    [8.4, 8.0, -1.0, 4.5, 1.9, 1.7, -2.6],
  ],
  np.float32,
)


def _anchors():
  """``(GRID, GRID, 2, 7)`` anchors, rows along y and columns along x as ``make_anchors``."""
  centres = -12.8 + CELL * (np.arange(GRID) + 0.5)
  gy, gx, yaw = np.meshgrid(centres, centres, np.deg2rad([0.0, 90.0]), indexing="ij")
  size = np.broadcast_to(np.array([-1.0, 3.9, 1.6, 1.56]), gx.shape + (4,))
  return jnp.asarray(np.concatenate([gx[..., None], gy[..., None], size, yaw[..., None]], -1), jnp.float32)


def _perfect_outputs(anchors, boxes):
  """Head outputs ``(1, GRID, GRID, 2, ...)`` that encode ``boxes`` exactly at their nearest anchors.

  Each box is written into the anchor at its cell whose yaw is closest (mod pi)
  and also, with a lower score, into a neighbour cell, so NMS has duplicates to
  remove; every other anchor has logit -8.
  """
  logits = np.full(anchors.shape[:3], -8.0, np.float32)
  reg = np.zeros(anchors.shape, np.float32)
  dir_logits = np.zeros(anchors.shape[:3] + (2,), np.float32)
  for box in boxes:
    row, col = (int(np.clip((v + 12.8) // CELL, 0, GRID - 1)) for v in (box[1], box[0]))
    yaw_mod = box[6] % np.pi
    slot = int(min(yaw_mod, np.pi - yaw_mod) > np.pi / 4)
    neighbour = col + 1 if col + 1 < GRID else col - 1
    for (r, c), logit in (((row, col), 6.0), ((row, neighbour), 2.0)):
      anchor = anchors[r, c, slot]
      reg[r, c, slot] = np.asarray(anchors_lib.encode_boxes(jnp.asarray(box), anchor))
      bin_index = int(anchors_lib.direction_bin(jnp.asarray(box[6])))
      dir_logits[r, c, slot, bin_index] = 3.0
      logits[r, c, slot] = logit
  return {
    "cls_logits": jnp.asarray(logits)[None],
    "reg": jnp.asarray(reg)[None],
    "dir_logits": jnp.asarray(dir_logits)[None],
  }


@pytest.fixture(scope="module")
def perfect_detections():
  anchors = _anchors()
  outputs = _perfect_outputs(anchors, GT_BOXES)
  return {k: np.asarray(v[0]) for k, v in postprocess.postprocess(outputs, anchors, SETTINGS).items()}


def test_postprocess_recovers_encoded_boxes(perfect_detections):
  det = perfect_detections
  assert det["boxes"].shape == (SETTINGS.max_detections, 7)
  # Each box was written twice (logits 6 and 2); NMS keeps one copy of each.
  assert det["mask"].sum() == len(GT_BOXES)
  kept = det["boxes"][det["mask"]]
  np.testing.assert_allclose(det["scores"][det["mask"]], 1 / (1 + np.exp(-6.0)), rtol=1e-5)
  for box in GT_BOXES:
    match = np.argmin(np.linalg.norm(kept[:, :2] - box[:2], axis=-1))
    np.testing.assert_allclose(kept[match, :6], box[:6], atol=1e-4)
    yaw_error = (kept[match, 6] - box[6] + np.pi) % (2 * np.pi) - np.pi
    assert abs(yaw_error) < 1e-4
  assert not det["boxes"][~det["mask"]].any()


def test_postprocess_drops_large_low_and_out_of_range_boxes():
  anchors = _anchors()
  bad = np.array(
    [
      [0.0, 0.0, -1.0, 7.0, 1.8, 1.5, 0.0],  # x extent 7 m > 6 m
      [0.0, 6.0, -2.9, 4.0, 1.8, 1.5, 0.0],  # bottom at -3.65 m, below z_min
      [13.4, 0.0, -1.0, 4.0, 1.8, 1.5, 0.0],  # centre beyond x_max = 12.8
      [12.7, -8.0, -1.0, 4.0, 1.8, 1.5, 0.0],  # centre inside (corners outside): kept
    ],
    np.float32,
  )
  outputs = _perfect_outputs(anchors, bad)
  det = {k: np.asarray(v[0]) for k, v in postprocess.postprocess(outputs, anchors, SETTINGS).items()}
  kept = det["boxes"][det["mask"]]
  assert len(kept) == 1
  np.testing.assert_allclose(kept[0, :2], [12.7, -8.0], atol=1e-4)


def test_perfect_detections_give_ap_one(perfect_detections):
  from gair_jax.evaluate import metrics

  frames = [
    {
      "pred_boxes": perfect_detections["boxes"][perfect_detections["mask"]],
      "pred_scores": perfect_detections["scores"][perfect_detections["mask"]],
      "gt_boxes": GT_BOXES,
    }
  ]
  for mode in ("bev", "3d"):
    ap = metrics.evaluate_detections(frames, (0.3, 0.5, 0.7), mode=mode, sort="global")
    assert ap == pytest.approx({0.3: 1.0, 0.5: 1.0, 0.7: 1.0})


# ------------------------------------------------------------------ end to end


def _eval_config(data_dir):
  from configs import eval as eval_config

  config = eval_config.get_config("tiny")
  config.data.data_dir = str(data_dir)
  return config


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
  """A workdir holding a freshly initialised tiny model, saved with ``checkpoint.save_variables``.

  The variables have the shapes ``model.init`` gives on a synthetic batch (from
  ``jax.eval_shape``, no compile), params drawn from N(0, 0.05^2), BatchNorm
  statistics (0, 1). No dataset is needed.
  """
  from flax import traverse_util
  import jax

  from gair_jax import checkpoint
  from gair_jax import models
  from gair_jax.data import synthetic

  config = _eval_config(tmp_path_factory.mktemp("no_data"))
  batch = synthetic.synthetic_batch(config, 1)
  model = models.build_model(config.model)
  shapes = jax.eval_shape(lambda b: model.init({"params": jax.random.key(0)}, b, train=False), batch)
  rng = np.random.default_rng(0)

  def fill(path, leaf):
    if path[-1] == "var":
      return np.ones(leaf.shape, leaf.dtype)
    if path[-1] == "mean":
      return np.zeros(leaf.shape, leaf.dtype)
    return (0.05 * rng.standard_normal(leaf.shape)).astype(leaf.dtype)

  variables = {k: traverse_util.path_aware_map(fill, v) for k, v in shapes.items()}
  workdir = tmp_path_factory.mktemp("eval_workdir")
  checkpoint.save_variables(workdir, 7, variables, config)
  return workdir


@pytest.mark.slow
def test_evaluate_end_to_end(tiny_checkpoint, tiny_tfds, tmp_path):
  import json

  import PIL.Image

  from gair_jax import geometry
  from gair_jax.data import pipeline
  from gair_jax.evaluate import bootstrap
  from gair_jax.evaluate import evaluate
  from gair_jax.evaluate import matches
  from gair_jax.evaluate import predictions

  config = _eval_config(tiny_tfds)
  config.eval.checkpoint_dir = str(tiny_checkpoint)
  config.eval.num_plot_frames = 1
  results = evaluate.evaluate(config, tmp_path)

  num_frames = len(pipeline.build_index(pipeline.open_split(tiny_tfds, "test"), "vehicle", False))
  assert results["num_frames"] == num_frames > 0
  assert results["checkpoint"]["step"] == 7
  assert results["agents"]["max_vehicles"] == 3 and results["agents"]["max_uavs"] == 2
  assert results["sort"] == "global"
  assert results["num_gt"] > 0
  for mode in ("bev", "3d"):
    assert set(results["ap"][mode]) == {"0.3", "0.5", "0.7"}
    assert all(0.0 <= ap <= 1.0 for ap in results["ap"][mode].values())
    # A stricter IoU never gives a higher AP.
    assert results["ap"][mode]["0.3"] >= results["ap"][mode]["0.5"] >= results["ap"][mode]["0.7"]
  # Intervals from scenario resamples, AP by who sees the object (every label is seen by some agent) and by
  # heading (every label is aligned with the ego's axes or angled; tiny's world has both).
  assert results["bootstrap"]["samples"] == 1000 and results["bootstrap"]["unit"] == "scenario"
  vis, heading = results["visibility"], results["heading"]
  assert vis["num_gt"]["vehicle_seen"] + vis["num_gt"]["uav_only"] == results["num_gt"]
  assert heading["num_gt"]["aligned"] + heading["num_gt"]["angled"] == results["num_gt"]
  assert min(heading["num_gt"].values()) > 0
  saved = matches.load_matches(tmp_path)
  assert heading["num_gt"]["angled"] == int(geometry.off_grid(saved.gt_boxes[:, 6]).sum())
  for mode in ("bev", "3d"):
    for t in ("0.3", "0.5", "0.7"):
      low, high = results["ap_ci95"][mode][t]
      assert 0.0 <= low <= high <= 1.0
      for part in (vis, heading):
        for subset in part["num_gt"]:
          if not part["num_gt"][subset]:  # tiny's test frames: every label in range is seen by a vehicle
            assert part["ap"][subset][mode][t] is None and part["ap_ci95"][subset] is None
            continue
          low, high = part["ap_ci95"][subset][mode][t]
          assert 0.0 <= low <= high <= 1.0 and 0.0 <= part["ap"][subset][mode][t] <= 1.0
  eval_dir = tmp_path / "eval"
  assert json.loads((eval_dir / "results.json").read_text()) == results
  check = results["shapely_check"]
  assert check["frames"] == min(3, num_frames) and check["pairs"] > 0
  assert max(check["max_abs_diff"].values()) <= check["tolerance"] == 1e-4
  table = (eval_dir / "results.md").read_text()
  assert "| BEV (2D) |" in table and "| 3D |" in table
  assert "| seen only by a UAV |" in table and "| 10° or more off the axes |" in table and "1000 resamples" in table
  assert saved.num_frames == num_frames and saved.has_visibility
  assert saved.curve("bev", 0.5).ap == pytest.approx(results["ap"]["bev"]["0.5"])
  assert bootstrap.paired_difference(saved, saved, "3d", 0.7, samples=100).difference == 0.0
  assert set(results["plots"]) == {"frame_0_bev.png", "frame_0_camera.png", "pr_curves.png"}
  for name in results["plots"]:
    with PIL.Image.open(eval_dir / name) as image:
      assert min(image.size) > 200

  # Pose noise, a per-frame sort and fewer frames are recorded; the compile is reused.
  config.data.pose_noise_pos_std = 0.4
  config.data.pose_noise_yaw_std = 0.4
  config.eval.global_sort = False
  config.eval.max_frames = 3
  config.eval.num_plot_frames = 0
  with pytest.raises(ValueError, match="eval.bootstrap_samples is 1000, but eval.global_sort is False"):
    evaluate.evaluate(config, tmp_path / "noisy")
  config.eval.bootstrap_samples = 0
  config.eval.save_predictions = True
  noisy = evaluate.evaluate(config, tmp_path / "noisy")
  # Every frame's predictions, labels and ego pose, written out (OpenCOOD's --save_npy).
  assert noisy["predictions"] == {"dir": "predictions", "frames": noisy["num_frames"]}
  written = sorted((tmp_path / "noisy" / "eval" / "predictions").iterdir())
  assert [p.name for p in written] == [f"frame_{i}.npz" for i in range(noisy["num_frames"])]
  frames = [predictions.load_frame(p) for p in written]
  assert sum(len(f["pred_boxes"]) for f in frames) == noisy["num_detections"]
  assert sum(len(f["gt_boxes"]) for f in frames) == noisy["num_gt"]
  assert [int(f["example"]) for f in frames] == noisy["frames"]["examples"]
  for frame in frames:
    assert frame["pred_boxes"].shape == (len(frame["pred_scores"]), 7) and frame["gt_boxes"].shape[1:] == (7,)
    assert frame["ego_pose"].shape == (6,) and frame["scenario"]
    assert np.all(np.diff(frame["pred_scores"]) <= 0)
  assert noisy["num_frames"] == min(3, num_frames)
  assert noisy["pose_noise"] == {"pos_std_m": 0.4, "yaw_std_deg": 0.4}
  assert noisy["sort"] == "per_frame"
  assert noisy["plots"] == ["pr_curves.png"]
  assert noisy["bootstrap"] == {"samples": 0} and "ap_ci95" not in noisy
  if num_frames > 3:
    with pytest.raises(ValueError, match="frame count"):
      bootstrap.paired_difference(saved, matches.load_matches(tmp_path / "noisy"))


def test_evaluate_reports_missing_checkpoint(tmp_path):
  from gair_jax.evaluate import evaluate

  config = _eval_config(tmp_path / "no_data")
  with pytest.raises(FileNotFoundError, match=rf"no model to evaluate in {tmp_path / 'empty'}.*gair_jax\.train"):
    evaluate.evaluate(config, tmp_path / "empty")


def test_evaluate_reports_missing_dataset(tiny_checkpoint, tmp_path):
  from gair_jax.evaluate import evaluate

  config = _eval_config(tmp_path / "no_data")
  config.eval.checkpoint_dir = str(tiny_checkpoint)
  with pytest.raises(FileNotFoundError, match="data_prep.build"):
    evaluate.evaluate(config, tmp_path)


def test_shapely_check_passes_exact_ious_and_names_a_wrong_pair(monkeypatch):
  from gair_jax.evaluate import metrics
  from gair_jax.evaluate import shapely_check

  frame = {
    "pred_boxes": GT_BOXES + np.float32([0.3, -0.2, 0.1, 0, 0, 0, 0.2]),
    "pred_scores": np.float32([0.9, 0.8, 0.7]),
  }
  frames = [{**frame, "gt_boxes": GT_BOXES}, {**frame, "gt_boxes": GT_BOXES[:0]}]
  record = shapely_check.check_frames(frames, 5)
  assert record["frames"] == 2 and record["pairs"] == 9 and record["overlapping_pairs"] == 3
  assert max(record["max_abs_diff"].values()) <= 1e-4
  assert shapely_check.check_frames(frames, 0)["pairs"] == 0

  real = metrics.frame_ious
  monkeypatch.setattr(metrics, "frame_ious", lambda checked, mode: [m + 1e-3 for m in real(checked, mode)])
  with pytest.raises(RuntimeError, match=r"bev IoU of frame 0, prediction \d and label \d"):
    shapely_check.check_frames(frames, 1)
