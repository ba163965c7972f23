"""Unit tests of the loss terms (gair_jax.train.losses, models.head_losses, the fusions' auxiliary losses) on small tensors."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from configs import common
from gair_jax.models import head_losses
from gair_jax.models.fusion import pyramid
from gair_jax.models.fusion import v2vnet
from gair_jax.train import losses


@pytest.fixture(scope="module")
def loss_config() -> ml_collections.ConfigDict:
  return common.base_config("tiny").loss


def _focal_by_hand(logit: float, target: int, alpha=0.25, gamma=2.0) -> float:
  p = 1.0 / (1.0 + math.exp(-logit))
  if target:
    return alpha * (1 - p) ** gamma * -math.log(p)
  return (1 - alpha) * p**gamma * -math.log(1 - p)


def test_sigmoid_focal_loss_matches_hand_computation():
  logits = jnp.array([2.0, -1.0, 0.3, -3.0])
  targets = jnp.array([1.0, 0.0, 0.0, 1.0])
  got = head_losses.sigmoid_focal_loss(logits, targets, 0.25, 2.0)
  want = [_focal_by_hand(float(x), int(t)) for x, t in zip(logits, targets)]
  np.testing.assert_allclose(got, want, rtol=1e-6)


def test_weighted_focal_cls_weights_and_normalises_per_sample(loss_config):
  # Sample 0: 2 positives, 1 negative, 1 ignored; sample 1: no positive.
  logits = jnp.array([[2.0, -1.0, 0.3, 5.0], [0.5, -0.5, 1.0, 0.0]])
  labels = jnp.array([[1, 1, 0, -1], [0, 0, -1, 0]])
  got = head_losses.weighted_focal_cls(logits, labels, loss_config)
  f = _focal_by_hand
  sample0 = (2.0 * f(2.0, 1) + 2.0 * f(-1.0, 1) + f(0.3, 0)) / 2.0
  sample1 = (f(0.5, 0) + f(-0.5, 0) + f(0.0, 0)) / 1.0
  np.testing.assert_allclose(got, sample0 + sample1, rtol=1e-6)


def test_softmax_focal_loss_ignores_negative_targets():
  logits = jnp.array([[1.0, 0.0, -1.0], [0.0, 0.0, 0.0]])
  got = head_losses.softmax_focal_loss(logits, jnp.array([0, -1]), 0.25, 2.0)
  p0 = math.exp(1.0) / (math.exp(1.0) + 1.0 + math.exp(-1.0))
  np.testing.assert_allclose(got, [-0.25 * (1 - p0) ** 2 * math.log(p0), 0.0], rtol=1e-6)


def test_smooth_l1_quadratic_below_beta_linear_above():
  beta = 1.0 / 9.0
  got = head_losses.smooth_l1(jnp.array([0.05, -0.05, 1.0, -2.0]), beta)
  np.testing.assert_allclose(
    got, [0.5 * 0.05**2 / beta, 0.5 * 0.05**2 / beta, 1.0 - beta / 2, 2.0 - beta / 2], rtol=1e-6
  )


def test_sin_difference_gives_sin_of_yaw_error():
  a = jnp.array([0.3, -1.2, 2.5])
  b = jnp.array([0.1, 1.0, -2.9])
  pred = jnp.zeros((3, 7)).at[:, 6].set(a)
  target = jnp.zeros((3, 7)).at[:, 6].set(b)
  p, t = head_losses.add_sin_difference(pred, target)
  np.testing.assert_allclose(p[:, 6] - t[:, 6], jnp.sin(a - b), atol=1e-6)
  np.testing.assert_array_equal(p[:, :6], pred[:, :6])


def _detection_inputs(num_pos: int, yaw_shift: float = 0.0):
  """B=1, 2x2 grid, 2 anchors; the first `num_pos` anchors positive."""
  rng = np.random.default_rng(0)
  labels = np.zeros((1, 2, 2, 2), np.int32)
  labels.reshape(-1)[:num_pos] = 1
  reg_targets = rng.normal(size=(1, 2, 2, 2, 7)).astype(np.float32)
  reg = reg_targets.copy()
  reg[..., 6] += yaw_shift
  out = {
    "cls_logits": jnp.asarray(rng.normal(size=(1, 2, 2, 2)), jnp.float32),
    "reg": jnp.asarray(reg),
    "dir_logits": jnp.asarray(rng.normal(size=(1, 2, 2, 2, 2)), jnp.float32),
  }
  targets = {
    "labels": jnp.asarray(labels),
    "reg_targets": jnp.asarray(reg_targets),
    "dir_targets": jnp.zeros((1, 2, 2, 2), jnp.int32),
  }
  return out, targets


def test_regression_loss_ignores_a_half_turn_of_yaw(loss_config):
  out, targets = _detection_inputs(num_pos=3, yaw_shift=np.pi)
  terms = head_losses.detection_terms(out, targets, loss_config)
  np.testing.assert_allclose(terms["reg"], 0.0, atol=1e-10)
  out, targets = _detection_inputs(num_pos=3, yaw_shift=0.5)
  terms = head_losses.detection_terms(out, targets, loss_config)
  beta = 1.0 / loss_config.reg_sigma**2
  want = float(head_losses.smooth_l1(jnp.sin(jnp.float32(0.5)), beta))  # 3 positives, each / 3
  np.testing.assert_allclose(terms["reg"], want, rtol=1e-5)


def test_zero_positives_are_safe(loss_config):
  out, targets = _detection_inputs(num_pos=0)
  anchors = jnp.ones((2, 2, 2, 7))

  def total(o):
    terms = head_losses.detection_terms(o, targets, loss_config)
    z = losses.z_align_loss(o["reg"], targets["reg_targets"], targets["labels"], anchors)
    return terms["cls"] + terms["reg"] + terms["dir"] + z, (terms, z)

  (value, (terms, z)), grads = jax.value_and_grad(total, has_aux=True)(out)
  assert np.isfinite(float(value)) and float(terms["cls"]) > 0
  assert float(terms["reg"]) == 0.0 and float(terms["dir"]) == 0.0 and float(z) == 0.0
  assert all(np.all(np.isfinite(g)) for g in jax.tree.leaves(grads))
  offset = losses.offset_loss(jnp.ones((1, 1, 3)), jnp.zeros((1, 1, 3)), jnp.zeros((1, 1), bool), 1.0)
  assert float(offset) == 0.0


def test_z_align_uses_calibrated_tz():
  # Anchors z = -1, h = 1.5; the frozen head predicts ground-level residuals.
  anchors = jnp.zeros((2, 2, 2, 7)).at[..., 2].set(-1.0).at[..., 5].set(1.5)
  t_z_raw = jnp.arange(8, dtype=jnp.float32).reshape(1, 2, 2, 2) * 0.1
  reg = jnp.zeros((1, 2, 2, 2, 7)).at[..., 2].set(t_z_raw)
  delta_z = jnp.array([50.0])  # the UAV is 50 m above its reference vehicle
  # Ground truth in the UAV frame: ground-level z minus 50 m, off by 0.3 m.
  z_gt = (t_z_raw * 1.5 - 1.0) - 50.0 + 0.3
  reg_targets = jnp.zeros((1, 2, 2, 2, 7)).at[..., 2].set((z_gt + 1.0) / 1.5)
  labels = jnp.zeros((1, 2, 2, 2), jnp.int32).at[0, 0, :, 0].set(1)
  calibrated = losses.calibrate_tz(reg, delta_z, anchors)
  np.testing.assert_allclose(calibrated[..., 2], t_z_raw - 50.0 / 1.5, rtol=1e-6)
  np.testing.assert_array_equal(losses.calibrate_tz(reg, jnp.zeros(1), anchors), reg)
  np.testing.assert_allclose(losses.z_align_loss(calibrated, reg_targets, labels, anchors), 0.3, rtol=1e-4)
  # Without the calibration the error is the whole 50 m offset.
  np.testing.assert_allclose(losses.z_align_loss(reg, reg_targets, labels, anchors), 49.7, rtol=1e-4)


def test_offset_loss_averages_valid_uavs():
  pred = jnp.array([[[0.5, -3.0, 50.0], [9.0, 9.0, 9.0]]])
  gt = jnp.array([[[0.0, 0.0, 48.0], [0.0, 0.0, 0.0]]])
  got = losses.offset_loss(pred, gt, jnp.array([[True, False]]), beta=1.0)
  np.testing.assert_allclose(got, (0.5 * 0.25 + 2.5 + 1.5) / 3.0, rtol=1e-6)


def test_occupancy_labels_or_positives_and_all_negatives():
  labels = -np.ones((4, 4, 2), np.int32)
  labels[:2, :2] = 0  # top-left block free
  labels[0, 2] = [1, -1]  # top-right block has one positive
  labels[2:, :2] = 0
  labels[3, 1, 1] = -1  # bottom-left block: one ignored anchor
  labels[2:, 2:] = [0, 1]  # bottom-right: every cell positive
  level0 = pyramid.occupancy_labels(jnp.asarray(labels), (4, 4))
  assert int(level0[0, 2]) == 1 and int(level0[0, 0]) == 0 and int(level0[3, 1]) == -1
  level1 = pyramid.occupancy_labels(jnp.asarray(labels), (2, 2))
  np.testing.assert_array_equal(level1, [[0, 1], [-1, 1]])
  with pytest.raises(ValueError, match="does not evenly pool"):
    pyramid.occupancy_labels(jnp.asarray(labels), (3, 3))


@pytest.mark.slow
def test_occupancy_and_depth_losses_skip_padded_agents(loss_config):
  rng = np.random.default_rng(1)
  anchor_labels = jnp.asarray(rng.integers(-1, 2, size=(1, 2, 4, 4, 2)), jnp.int32)
  occupancy = tuple(jnp.asarray(rng.normal(size=(1, 2, s, s)), jnp.float32) for s in (4, 2, 1))
  mask = jnp.array([[True, False]])
  both = pyramid.occupancy_loss(occupancy, anchor_labels, mask, loss_config)
  alone = pyramid.occupancy_loss(tuple(o[:, :1] for o in occupancy), anchor_labels[:, :1], mask[:, :1], loss_config)
  np.testing.assert_allclose(both, alone, rtol=1e-6)
  depth_logits = jnp.asarray(rng.normal(size=(1, 2, 1, 2, 2, 5)), jnp.float32)
  depth_targets = jnp.asarray(rng.integers(-1, 5, size=(1, 2, 1, 2, 2)), jnp.int32)
  d_both = losses.depth_loss(depth_logits, depth_targets, mask, loss_config)
  d_alone = losses.depth_loss(depth_logits[:, :1], depth_targets[:, :1], mask[:, :1], loss_config)
  np.testing.assert_allclose(d_both, d_alone, rtol=1e-6)


def test_single_terms_are_each_present_agents_detection_loss_averaged(loss_config):
  """HEAL's supervise_single: agent i's head on agent i's targets; absent agents add nothing."""
  rng = np.random.default_rng(2)
  agents = [_detection_inputs(num_pos=k, yaw_shift=0.3 * k) for k in (1, 3, 2)]
  stack = lambda parts: jnp.stack(parts, axis=1)  # (1, ...) per agent -> (1, 3, ...)
  out = {f"single_{k}": stack([o[k] for o, _ in agents]) for k in ("cls_logits", "reg", "dir_logits")}
  targets = {k: stack([t[k] for _, t in agents]) for k in ("labels", "reg_targets", "dir_targets")}
  # The absent third slot holds garbage predictions and targets.
  out["single_cls_logits"] = out["single_cls_logits"].at[:, 2].set(jnp.asarray(rng.normal(size=(1, 2, 2, 2)) * 50))
  mask = jnp.array([[True, True, False]])
  terms = v2vnet.single_terms(out, targets, mask, loss_config)
  each = [head_losses.detection_terms(o, t, loss_config) for o, t in agents[:2]]
  for name in ("cls", "reg", "dir"):
    np.testing.assert_allclose(terms[name], (each[0][name] + each[1][name]) / 2, rtol=1e-6)
  with pytest.raises(ValueError, match="anchor grid"):
    v2vnet.single_terms(out, {**targets, "labels": targets["labels"][:, :, :1]}, mask, loss_config)


def test_own_frame_boxes_put_a_uavs_boxes_at_the_vehicles_height():
  boxes = jnp.zeros((1, 2, 3, 7)).at[..., 2].set(-49.2)
  to_ego = jnp.broadcast_to(jnp.eye(4), (1, 2, 4, 4)).at[:, :, 2, 3].set(jnp.array([48.0, 47.5]))
  batch = {"uav_gt_boxes": boxes, "uav_agent_to_ego": to_ego, "veh_gt_boxes": boxes, "veh_agent_to_ego": to_ego}
  lifted = losses.own_frame_boxes(batch, "uav")
  np.testing.assert_allclose(lifted[0, :, :, 2], [[-1.2] * 3, [-1.7] * 3], rtol=1e-6)
  np.testing.assert_array_equal(lifted[..., [0, 1, 3, 4, 5, 6]], boxes[..., [0, 1, 3, 4, 5, 6]])
  np.testing.assert_array_equal(losses.own_frame_boxes(batch, "veh"), boxes)
