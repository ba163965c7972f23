"""Anchors, target assignment, box coding and depth-bin targets (OpenCOOD / HEAL rules)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from configs.model import model_config
from gair_jax.models import anchors as anchor_lib

CFG = model_config("tiny")


@pytest.fixture(scope="module")
def grid():
  return anchor_lib.make_anchors(CFG)


def test_anchor_grid_layout(grid):
  # tiny: +-25.6 m, 0.8 m splat, BEV stride 2 -> 32 x 32 cells of 1.6 m; rows = y, cols = x.
  assert grid.shape == (32, 32, 2, 7)
  np.testing.assert_allclose(grid[3, 5, 0, :2], [-25.6 + 1.6 * 5.5, -25.6 + 1.6 * 3.5], atol=1e-5)
  np.testing.assert_allclose(grid[0, 0, :, 2:6], [[-1.0, 3.9, 1.6, 1.56]] * 2, atol=1e-6)
  np.testing.assert_allclose(grid[0, 0, :, 6], [0.0, np.pi / 2], atol=1e-6)


def test_box_coding_round_trip(grid):
  rng = np.random.default_rng(0)
  flat = grid.reshape(-1, 7)[:50]
  boxes = np.concatenate(
    [
      rng.uniform(-20, 20, (50, 2)),
      rng.uniform(-2, 0, (50, 1)),
      rng.uniform(3, 5, (50, 1)),
      rng.uniform(1.5, 2.2, (50, 1)),
      rng.uniform(1.3, 2.0, (50, 1)),
      rng.uniform(-3, 3, (50, 1)),
    ],
    axis=1,
  ).astype(np.float32)
  codes = anchor_lib.encode_boxes(jnp.asarray(boxes), flat)
  np.testing.assert_allclose(anchor_lib.decode_boxes(codes, flat), boxes, atol=1e-4)
  diag = np.hypot(3.9, 1.6)
  np.testing.assert_allclose(codes[:, 0], (boxes[:, 0] - flat[:, 0]) / diag, rtol=1e-5, atol=1e-6)
  np.testing.assert_allclose(codes[:, 5], np.log(boxes[:, 5] / 1.56), rtol=1e-5, atol=1e-6)


def test_decode_with_direction_bins_recovers_yaw(grid):
  flat = grid.reshape(-1, 7)[:8]
  yaws = np.array([2.5, -2.5, 0.3, -0.3, 1.2, -1.9, 3.0, 0.0], np.float32)
  boxes = np.tile(np.array([[1.0, 2.0, -1.0, 4.0, 1.8, 1.5, 0.0]], np.float32), (8, 1))
  boxes[:, 6] = yaws
  codes = np.array(anchor_lib.encode_boxes(jnp.asarray(boxes), flat))
  codes[:, 6] += np.pi * np.array([1, -1, 1, 0, -1, 1, -1, 1])  # yaw regression is mod pi
  bins = anchor_lib.direction_bin(jnp.asarray(yaws))
  decoded = anchor_lib.decode_boxes(jnp.asarray(codes), flat, jax.nn.one_hot(bins, 2))
  wrapped = (decoded[:, 6] - yaws + np.pi) % (2 * np.pi) - np.pi
  np.testing.assert_allclose(wrapped, 0.0, atol=1e-4)
  assert bool(jnp.all((decoded[:, 6] >= -np.pi) & (decoded[:, 6] < np.pi)))


def test_assignment_gives_positives_at_the_gt_box(grid):
  gt = np.zeros((4, 7), np.float32)
  # GT 0 sits on the centre of cell (row 10, col 20).
  gt[0] = [-25.6 + 1.6 * 20.5, -25.6 + 1.6 * 10.5, -0.9, 4.0, 1.7, 1.5, 0.05]
  gt[1] = [5.0, 5.0, -1.0, 4.0, 1.7, 1.5, np.pi / 2 + 0.1]
  mask = np.array([True, True, False, False])
  gt[2] = [-10.0, -10.0, -1.0, 4.0, 1.7, 1.5, 0.0]  # padding: must be ignored
  assign = jax.jit(lambda g, m: anchor_lib.assign_targets(grid, g, m, CFG))
  t = assign(jnp.asarray(gt), jnp.asarray(mask))
  labels = np.asarray(t["labels"])
  assert labels.shape == (32, 32, 2) and t["reg_targets"].shape == (32, 32, 2, 7)
  # The yaw-0 anchor matches, the 90 deg one does not.
  assert labels[10, 20, 0] == 1 and labels[10, 20, 1] != 1
  pos = np.argwhere(labels == 1)
  centres = np.asarray(grid)[labels == 1][:, :2]
  near = np.minimum(np.linalg.norm(centres - gt[0, :2], axis=1), np.linalg.norm(centres - gt[1, :2], axis=1))
  assert len(pos) >= 2 and np.all(near < 2.0)
  # The yaw-90 anchor nearest GT 1 is positive; nothing near the padded box.
  r1, c1 = int((5.0 + 25.6) / 1.6), int((5.0 + 25.6) / 1.6)
  assert labels[r1, c1, 1] == 1
  assert np.all(labels[int((-10 + 25.6) / 1.6), int((-10 + 25.6) / 1.6)] == 0)
  decoded = anchor_lib.decode_boxes(t["reg_targets"][10, 20, 0], grid[10, 20, 0])
  np.testing.assert_allclose(decoded, gt[0], atol=1e-4)
  assert int(t["dir_targets"][10, 20, 0]) == int(anchor_lib.direction_bin(jnp.float32(0.05)))
  assert np.all(np.asarray(t["reg_targets"])[labels != 1] == 0)


def test_assignment_vmaps_over_a_batch(grid):
  gt = np.zeros((2, 3, 7), np.float32)
  gt[..., 3:6] = [4.0, 1.7, 1.5]
  gt[0, 0, :2] = [0.8, 0.8]
  mask = np.array([[True, False, False], [False, False, False]])
  assign = jax.jit(jax.vmap(lambda g, m: anchor_lib.assign_targets(grid, g, m, CFG)))
  t = assign(jnp.asarray(gt), jnp.asarray(mask))
  assert t["labels"].shape == (2, 32, 32, 2)
  assert int((t["labels"][0] == 1).sum()) >= 1
  assert int((t["labels"][1] == 1).sum()) == 0 and int((t["labels"][1] == -1).sum()) == 0


def test_depth_bin_targets_lid_bins_at_the_frustum_pixels():
  enc = CFG.veh_encoder
  edges = np.asarray(anchor_lib.lift_splat.lid_depth_bins(enc.ddiscr))
  assert edges[0] == pytest.approx(2.0) and len(edges) == 16
  depth = np.zeros((2, 96, 128), np.float32)
  depth[0, 4, 4] = edges[3] + 1e-3  # sampled pixel (stride 8 -> 4::8) of cell (0, 0)
  depth[0, 12, 20] = 1000.0  # beyond d_max: last bin
  depth[0, 5, 4] = 30.0  # not a sampled pixel
  bins = np.asarray(anchor_lib.depth_bin_targets(jnp.asarray(depth), CFG, "veh"))
  assert bins.shape == (2, 12, 16)
  assert bins[0, 0, 0] == 3 and bins[0, 1, 2] == 15
  assert (bins == -1).sum() == 2 * 12 * 16 - 2
  with pytest.raises(ValueError, match="group"):
    anchor_lib.depth_bin_targets(jnp.asarray(depth), CFG, "rsu")


def _car_at(yaw_deg: float) -> np.ndarray:
  """One 4.5 x 1.86 m car (world v3's mean size) on the centre of cell (row 10, col 20)."""
  return np.array([[-25.6 + 1.6 * 20.5, -25.6 + 1.6 * 10.5, -0.9, 4.5, 1.86, 1.5, np.deg2rad(yaw_deg)]], np.float32)


@pytest.mark.parametrize("yaw_deg", [60.0, -30.0, 130.0])
def test_nearest_bev_matching_finds_positives_for_angled_cars(grid, yaw_deg):
  """A car far off the anchors' axes: standup IoU leaves it one forced positive amid negatives, while
  nearest-BEV IoU (OpenPCDet) gives it threshold positives on the anchor of its nearer axis, centred on it."""
  gt, mask = jnp.asarray(_car_at(yaw_deg)), jnp.ones((1,), bool)
  nearer = 1 if abs((yaw_deg + 90.0) % 180.0 - 90.0) > 45.0 else 0
  labels = {}
  for matching in (None, "nearest_bev"):
    cfg = model_config("tiny")
    cfg.targets.matching = matching
    labels[matching] = np.asarray(anchor_lib.assign_targets(grid, gt, mask, cfg)["labels"])
  assert (labels[None] == 1).sum() == 1  # only the forced best anchor
  assert (labels[None][10, 20] == 0).any()  # an anchor on the car's centre trained as background
  centre = anchor_lib.nearest_axis_bev(grid[10, 20, nearer][None])
  assert float(anchor_lib.standup_iou(centre, anchor_lib.nearest_axis_bev(gt))[0, 0]) > CFG.targets.pos_threshold
  assert labels["nearest_bev"][10, 20, nearer] == 1 and labels["nearest_bev"][10, 20, 1 - nearer] != 1


def test_nearest_bev_keeps_aligned_cars_as_standup(grid):
  """For boxes on the axes both rules are the same IoU, so aligned cars get the same labels."""
  gt = np.concatenate([_car_at(0.0), _car_at(90.0) + np.array([[8.0, 8.0, 0, 0, 0, 0, 0]], np.float32)])
  mask = jnp.ones((2,), bool)
  labels = {}
  for matching in (None, "nearest_bev"):
    cfg = model_config("tiny")
    cfg.targets.matching = matching
    labels[matching] = anchor_lib.assign_targets(grid, jnp.asarray(gt), mask, cfg)["labels"]
  standup, nearest = labels[None], labels["nearest_bev"]
  np.testing.assert_array_equal(np.asarray(nearest), np.asarray(standup))
  assert int((np.asarray(standup) == 1).sum()) >= 2


def test_unknown_matching_names_the_field(grid):
  cfg = model_config("tiny")
  cfg.targets.matching = "rotated"
  with pytest.raises(ValueError, match="targets.matching"):
    anchor_lib.assign_targets(grid, jnp.asarray(_car_at(0.0)), jnp.ones((1,), bool), cfg)
