"""Anchors, target assignment and box coding of the anchor head (OpenCOOD's ``VoxelPostprocessor``).

All jnp, jittable and vmappable over a batch. Boxes are ``(x, y, z, l, w, h,
yaw)`` in the ego frame; anchor grids are ``(Hf, Wf, A, 7)`` with rows = ego y
and cols = ego x, matching the head output ``(B, Hf, Wf, A, ...)``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from gair_jax.models import fusion
from gair_jax.models import lift_splat
from gair_jax.models import uav_geometry


def feature_grid(model_config: ml_collections.ConfigDict):
  """Head feature grid of the vehicle BEV grid: ``(Hf, Wf, cell_x, cell_y, x_min, y_min)``.

  The head sees the vehicle BEV grid downsampled by the BEV backbone and by
  the fusion (`output_stride`; Pyramid Fusion's first level, HEAL: 256 cells /
  2 = 128 at 0.8 m).
  """
  enc = model_config.veh_encoder
  fusion_stride = fusion.get(model_config.fusion.name).output_stride(model_config.fusion)
  stride = int(np.prod(enc.bev.strides)) * int(fusion_stride)
  nx, ny = lift_splat.grid_shape(enc.xbound), lift_splat.grid_shape(enc.ybound)
  if nx % stride or ny % stride:
    raise ValueError(f"model config: veh_encoder grid {ny}x{nx} is not divisible by the head stride {stride}")
  return (ny // stride, nx // stride, enc.xbound[2] * stride, enc.ybound[2] * stride, enc.xbound[0], enc.ybound[0])


def make_anchors(model_config: ml_collections.ConfigDict) -> jax.Array:
  """``(Hf, Wf, A, 7)`` anchors: one per yaw in ``anchor.yaws_deg`` at every cell centre."""
  hf, wf, cx, cy, x0, y0 = feature_grid(model_config)
  a = model_config.anchor
  xs = x0 + cx * (np.arange(wf) + 0.5)
  ys = y0 + cy * (np.arange(hf) + 0.5)
  yaws = np.deg2rad(np.asarray(a.yaws_deg, np.float64))
  gy, gx, gyaw = np.meshgrid(ys, xs, yaws, indexing="ij")
  size = np.broadcast_to(np.array([a.z, a.l, a.w, a.h]), gx.shape + (4,))
  anchors = np.concatenate([gx[..., None], gy[..., None], size, gyaw[..., None]], axis=-1)
  return jnp.asarray(anchors, jnp.float32)


def standup_bev(boxes: jax.Array) -> jax.Array:
  """Axis-aligned BEV bounds ``(..., 4)`` = ``(x_min, y_min, x_max, y_max)`` of rotated boxes."""
  c, s = jnp.abs(jnp.cos(boxes[..., 6])), jnp.abs(jnp.sin(boxes[..., 6]))
  half_x = 0.5 * (c * boxes[..., 3] + s * boxes[..., 4])
  half_y = 0.5 * (s * boxes[..., 3] + c * boxes[..., 4])
  return jnp.stack(
    [boxes[..., 0] - half_x, boxes[..., 1] - half_y, boxes[..., 0] + half_x, boxes[..., 1] + half_y], axis=-1
  )


def nearest_axis_bev(boxes: jax.Array) -> jax.Array:
  """Axis-aligned BEV bounds ``(..., 4)`` of boxes turned to the nearest axis (OpenPCDet's "nearest BEV").

  A box within 45 deg of the x axis keeps ``(l, w)`` along ``(x, y)``; otherwise
  it is taken as ``(w, l)``: the bounds of the box rotated to yaw 0 or 90 deg.
  """
  off_x_axis = jnp.abs(limit_period(boxes[..., 6], 0.5, np.pi)) >= np.pi / 4
  size_x = jnp.where(off_x_axis, boxes[..., 4], boxes[..., 3])
  size_y = jnp.where(off_x_axis, boxes[..., 3], boxes[..., 4])
  return jnp.stack(
    [
      boxes[..., 0] - 0.5 * size_x,
      boxes[..., 1] - 0.5 * size_y,
      boxes[..., 0] + 0.5 * size_x,
      boxes[..., 1] + 0.5 * size_y,
    ],
    axis=-1,
  )


# `targets.matching`: how anchors and labels are compared for the assignment. Unset = "standup", OpenCOOD's
# and HEAL's rule (`VoxelPostprocessor.generate_label`: the IoU of the axis-aligned boxes enclosing each box);
# "nearest_bev" = OpenPCDet's (`boxes3d_nearest_bev_iou`) and mmdetection3d's: each box turned to its nearest
# axis first, so a car at 45 or 60 deg overlaps the anchor of its nearer axis as an aligned car does.
MATCHING_BOUNDS = {"standup": standup_bev, "nearest_bev": nearest_axis_bev}


def matching_bounds(targets_config: ml_collections.ConfigDict):
  """The bounds function of ``targets.matching`` (unset = "standup"); ValueError naming the field otherwise."""
  matching = targets_config.get("matching") or "standup"
  if matching not in MATCHING_BOUNDS:
    raise ValueError(f"model config: targets.matching must be one of {sorted(MATCHING_BOUNDS)}, got {matching!r}")
  return MATCHING_BOUNDS[matching]


def standup_iou(a: jax.Array, b: jax.Array) -> jax.Array:
  """IoU ``(K, M)`` of axis-aligned boxes ``(K, 4)`` and ``(M, 4)`` (metric areas)."""
  lo = jnp.maximum(a[:, None, :2], b[None, :, :2])
  hi = jnp.minimum(a[:, None, 2:], b[None, :, 2:])
  inter = jnp.prod(jnp.clip(hi - lo, 0.0), axis=-1)
  area_a = jnp.prod(a[:, 2:] - a[:, :2], axis=-1)
  area_b = jnp.prod(b[:, 2:] - b[:, :2], axis=-1)
  union = area_a[:, None] + area_b[None, :] - inter
  return inter / jnp.maximum(union, 1e-9)


def encode_boxes(boxes: jax.Array, anchors: jax.Array) -> jax.Array:
  """OpenCOOD residuals ``(..., 7)``.

  ``(dx/d, dy/d, dz/h_a, log l/l_a, log w/w_a, log h/h_a, dyaw)``, ``d = sqrt(l_a^2 + w_a^2)``.
  """
  diag = jnp.sqrt(anchors[..., 3] ** 2 + anchors[..., 4] ** 2)
  return jnp.stack(
    [
      (boxes[..., 0] - anchors[..., 0]) / diag,
      (boxes[..., 1] - anchors[..., 1]) / diag,
      (boxes[..., 2] - anchors[..., 2]) / anchors[..., 5],
      jnp.log(boxes[..., 3] / anchors[..., 3]),
      jnp.log(boxes[..., 4] / anchors[..., 4]),
      jnp.log(boxes[..., 5] / anchors[..., 5]),
      boxes[..., 6] - anchors[..., 6],
    ],
    axis=-1,
  )


def limit_period(value, offset: float, period: float):
  """OpenCOOD's ``limit_period``: maps into ``[-offset * period, (1 - offset) * period)``."""
  return value - jnp.floor(value / period + offset) * period


def decode_boxes(reg: jax.Array, anchors: jax.Array, dir_logits=None, dir_offset: float = 0.7853) -> jax.Array:
  """Inverse of `encode_boxes`; with ``dir_logits (..., 2)`` the yaw's half-turn comes from the bin.

  With direction bins: ``yaw = limit_period(yaw - off, 0, pi) + off + pi * bin``,
  then wrapped to ``[-pi, pi)`` (OpenCOOD's post-processing).
  """
  diag = jnp.sqrt(anchors[..., 3] ** 2 + anchors[..., 4] ** 2)
  yaw = reg[..., 6] + anchors[..., 6]
  if dir_logits is not None:
    period = 2 * np.pi / dir_logits.shape[-1]
    label = jnp.argmax(dir_logits, axis=-1).astype(reg.dtype)
    yaw = limit_period(yaw - dir_offset, 0.0, period) + dir_offset + period * label
    yaw = limit_period(yaw, 0.5, 2 * np.pi)
  return jnp.stack(
    [
      reg[..., 0] * diag + anchors[..., 0],
      reg[..., 1] * diag + anchors[..., 1],
      reg[..., 2] * anchors[..., 5] + anchors[..., 2],
      jnp.exp(reg[..., 3]) * anchors[..., 3],
      jnp.exp(reg[..., 4]) * anchors[..., 4],
      jnp.exp(reg[..., 5]) * anchors[..., 5],
      yaw,
    ],
    axis=-1,
  )


def direction_bin(yaw: jax.Array, dir_offset: float = 0.7853, num_bins: int = 2) -> jax.Array:
  """Direction class ``floor(limit_period(yaw - off, 0, 2 pi) / (2 pi / bins))`` (int32)."""
  period = 2 * np.pi / num_bins
  index = jnp.floor(limit_period(yaw - dir_offset, 0.0, 2 * np.pi) / period)
  return jnp.clip(index, 0, num_bins - 1).astype(jnp.int32)


def assign_targets(
  anchors: jax.Array, gt_boxes: jax.Array, gt_mask: jax.Array, model_config: ml_collections.ConfigDict
) -> dict:
  """OpenCOOD's label assignment for one sample.

  Args:
    anchors: ``(Hf, Wf, A, 7)`` from `make_anchors`.
    gt_boxes: ``(M, 7)`` ego-frame boxes (padded); gt_mask: ``(M,)`` bool.
    model_config: the ``model`` config (``targets`` thresholds, dir offset).

  Returns:
    ``labels (Hf, Wf, A)`` int32: 1 positive (BEV IoU > pos threshold with some
    GT, or the best anchor of a GT with IoU > 0; the IoU of the boxes' axis-aligned
    bounds of `targets.matching`, `MATCHING_BOUNDS`), 0 negative (IoU <
    neg threshold with every GT), -1 ignored; ``reg_targets (Hf, Wf, A, 7)``
    (`encode_boxes` of the matched GT, zero where not positive);
    ``dir_targets (Hf, Wf, A)`` int32 (`direction_bin` of the matched GT yaw).
  """
  t = model_config.targets
  grid_shape = anchors.shape[:-1]
  flat = anchors.reshape(-1, 7)
  num_anchors, num_gt = flat.shape[0], gt_boxes.shape[0]
  if num_gt == 0:
    return {
      "labels": jnp.zeros(grid_shape, jnp.int32),
      "reg_targets": jnp.zeros(grid_shape + (7,)),
      "dir_targets": jnp.zeros(grid_shape, jnp.int32),
    }
  safe_gt = jnp.where(gt_mask[:, None], gt_boxes, jnp.array([0, 0, 0, 1, 1, 1, 0], gt_boxes.dtype))
  bounds = matching_bounds(t)
  iou = standup_iou(bounds(flat), bounds(safe_gt))
  iou = jnp.where(gt_mask[None, :], iou, 0.0)
  best_gt = jnp.argmax(iou, axis=1)
  best_iou = jnp.max(iou, axis=1)
  by_threshold = best_iou > t.pos_threshold
  negative = best_iou < t.neg_threshold
  best_anchor = jnp.argmax(iou, axis=0)
  forced_ok = gt_mask & (iou[best_anchor, jnp.arange(num_gt)] > 0)
  forced_index = jnp.where(forced_ok, best_anchor, num_anchors)
  forced = jnp.zeros((num_anchors,), bool).at[forced_index].set(True, mode="drop")
  forced_gt = (
    jnp.zeros((num_anchors,), jnp.int32).at[forced_index].set(jnp.arange(num_gt, dtype=jnp.int32), mode="drop")
  )
  positive = by_threshold | forced
  matched = jnp.where(by_threshold, best_gt, forced_gt)
  matched_boxes = safe_gt[matched]
  labels = jnp.where(positive, 1, jnp.where(negative, 0, -1)).astype(jnp.int32)
  reg = jnp.where(positive[:, None], encode_boxes(matched_boxes, flat), 0.0)
  direction = jnp.where(positive, direction_bin(matched_boxes[:, 6], t.dir_offset, t.num_dir_bins), 0)
  return {
    "labels": labels.reshape(grid_shape),
    "reg_targets": reg.reshape(grid_shape + (7,)),
    "dir_targets": direction.reshape(grid_shape).astype(jnp.int32),
  }


def depth_bin_targets(depth_m: jax.Array, model_config: ml_collections.ConfigDict, group: str) -> jax.Array:
  """LID bin targets ``(..., Hd, Wd)`` int32 (-1 = no depth) of ``group`` ('veh' or 'uav').

  ``depth_m (..., H, W)`` metres (0 = unknown) is sampled at the frustum's
  pixels ``[s//2::s, s//2::s]``, ``s`` the image feature stride (HEAL's ``4::8``).
  """
  if group not in ("veh", "uav"):
    raise ValueError(f"depth_bin_targets: group must be 'veh' or 'uav', got {group!r}")
  enc = uav_geometry.encoder_config(model_config, group)
  s = int(enc.image.downsample)
  sampled = depth_m[..., s // 2 :: s, s // 2 :: s]
  return lift_splat.lid_bin_index(sampled, enc.ddiscr)
