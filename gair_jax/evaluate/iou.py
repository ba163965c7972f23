"""Exact IoU of rotated boxes (BEV and 3D) and rotated NMS, in pure ``jax.numpy``.

Boxes are ``(x, y, z, l, w, h, yaw)`` (see ``gair_jax.geometry``): z at the box
centre, ``l`` along the box's own x axis, yaw in radians. Both boxes of a pair
must be in the same frame (any frame: ego, world, ...); the functions never
move boxes between frames.

The BEV overlap of two rotated rectangles A and B is computed exactly, without
clipping polygons. In A's frame (origin at A's centre, x along A's length) A
is ``[-a1, a1] x [-a2, a2]``, and by Fubini (or Green's theorem for the field
``(clip(x, -a1, a1), 0)``)

    Area(A ∩ B) = ∮_∂B clip(x, -a1, a1) dy,   y limited to [-a2, a2],

the boundary of B taken counter-clockwise: at each height the integral adds
the length of A's row between B's left and right edges. Along one edge of B,
``x`` is linear in ``y``, so the integrand is piecewise linear with kinks where
the edge crosses ``x = ±a1``; the trapezoid rule on the three pieces between
the kinks is exact. The four edges cost a few dozen flops and two divisions
per pair, with no vertex buffer, no sorting and no branching. The integrand is
continuous in ``x`` and the ``y`` limits are clipped continuously, so edges of B
lying on edges of A (identical boxes, shared or collinear edges, touching
corners) need no tie rule: a float32 rounding on either side changes the area
by a rounding only. Edge parameters with a near-zero denominator (edges
parallel to A's axes) only enter multiplied by the edge's tiny height, so they
cannot blow up. Pairs whose bounding circles do not meet get exactly 0. The
pair is expressed relative to A's centre, so large world coordinates (hundreds
of metres) lose no float32 precision beyond the rounding of the inputs. Boxes
with a non-positive length or width (or height, for 3D) have IoU 0 against
everything, and no operation divides by zero, so no NaN appears.

All functions work on float32, are jittable, and the elementwise forms
broadcast over any leading axes and can be ``jax.vmap``-ed.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

# Sines and cosines smaller than this in magnitude count as zero (see _safe_quotient).
_TINY = 1e-30


def _safe_quotient(numerator, denominator):
  """``numerator / denominator``, and 0 where ``|denominator| <= _TINY``."""
  ok = jnp.abs(denominator) > _TINY
  return jnp.where(ok, numerator / jnp.where(ok, denominator, 1.0), 0.0)


def _edge_integral(x_start, y_start, y_from, y_to, slope, inverse_slope, half_l_a):
  """Twice ``∫ clip(x, -a1, a1) dy`` from ``y_from`` to ``y_to`` along one edge of B.

  All quantities are in A's frame and broadcast against each other.

  Args:
    x_start: edge start point x (m).
    y_start: edge start point y (m).
    y_from: ``y_start`` clipped to ``[-a2, a2]``.
    y_to: edge end point y clipped to ``[-a2, a2]``.
    slope: ``dx/dy`` along the edge (0 for a horizontal edge, where
      ``y_from == y_to``).
    inverse_slope: ``dy/dx`` along the edge (0 for a vertical edge, where x
      is constant).
    half_l_a: ``a1``, half the length of A (m).

  Returns:
    Twice the integral (m^2): the sum of the trapezoids between the kinks.
  """
  low, high = jnp.minimum(y_from, y_to), jnp.maximum(y_from, y_to)
  kink_left = jnp.clip(y_start + (-half_l_a - x_start) * inverse_slope, low, high)
  kink_right = jnp.clip(y_start + (half_l_a - x_start) * inverse_slope, low, high)
  kink_low, kink_high = jnp.minimum(kink_left, kink_right), jnp.maximum(kink_left, kink_right)
  upward = y_to >= y_from
  kink_first = jnp.where(upward, kink_low, kink_high)
  kink_second = jnp.where(upward, kink_high, kink_low)

  def clipped_x(y):  # clip(x, -a1, a1) at height y on the edge's line
    return jnp.clip(x_start + (y - y_start) * slope, -half_l_a, half_l_a)

  value_from, value_first = clipped_x(y_from), clipped_x(kink_first)
  value_second, value_to = clipped_x(kink_second), clipped_x(y_to)
  return (
    (kink_first - y_from) * (value_from + value_first)
    + (kink_second - kink_first) * (value_first + value_second)
    + (y_to - kink_second) * (value_second + value_to)
  )


def _intersection_area(boxes_a, boxes_b):
  """Exact BEV overlap area ``(...)`` of broadcastable ``(..., 7)`` boxes (m^2).

  Per-box quantities (sines, half sizes) are computed before the pair
  broadcast, so the pairwise form takes N + M sines and cosines, not N * M.
  """
  cos_a, sin_a = jnp.cos(boxes_a[..., 6]), jnp.sin(boxes_a[..., 6])
  cos_b, sin_b = jnp.cos(boxes_b[..., 6]), jnp.sin(boxes_b[..., 6])
  half_l_a, half_w_a = 0.5 * boxes_a[..., 3], 0.5 * boxes_a[..., 4]
  half_l_b, half_w_b = 0.5 * boxes_b[..., 3], 0.5 * boxes_b[..., 4]

  # B's centre and axes in A's frame.
  offset_x = boxes_b[..., 0] - boxes_a[..., 0]
  offset_y = boxes_b[..., 1] - boxes_a[..., 1]
  center_x = cos_a * offset_x + sin_a * offset_y
  center_y = cos_a * offset_y - sin_a * offset_x
  cos_rel = cos_a * cos_b + sin_a * sin_b  # cos(yaw_b - yaw_a)
  sin_rel = cos_a * sin_b - sin_a * cos_b
  length_x, length_y = half_l_b * cos_rel, half_l_b * sin_rel  # half of B's length axis
  width_x, width_y = -half_w_b * sin_rel, half_w_b * cos_rel  # half of B's width axis
  # Counter-clockwise corners, (+l, +w) first as geometry.box_corners.
  corners = [
    (center_x + sign_l * length_x + sign_w * width_x, center_y + sign_l * length_y + sign_w * width_y)
    for sign_l, sign_w in ((1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0))
  ]
  clipped_y = [jnp.clip(y, -half_w_a, half_w_a) for _, y in corners]
  # Edges 0 and 2 run along B's length axis, 1 and 3 along its width axis.
  cot_rel, tan_rel = _safe_quotient(cos_rel, sin_rel), _safe_quotient(sin_rel, cos_rel)
  slopes = ((cot_rel, tan_rel), (-tan_rel, -cot_rel))
  twice_area = 0.0
  for edge in range(4):
    x_start, y_start = corners[edge]
    slope, inverse_slope = slopes[edge % 2]
    twice_area = twice_area + _edge_integral(
      x_start, y_start, clipped_y[edge], clipped_y[(edge + 1) % 4], slope, inverse_slope, half_l_a
    )

  radius_a = jnp.sqrt(half_l_a * half_l_a + half_w_a * half_w_a)
  radius_b = jnp.sqrt(half_l_b * half_l_b + half_w_b * half_w_b)
  apart = center_x * center_x + center_y * center_y > (radius_a + radius_b) ** 2
  smaller_area = 4.0 * jnp.minimum(half_l_a * half_w_a, half_l_b * half_w_b)
  return jnp.where(apart, 0.0, jnp.clip(0.5 * twice_area, 0.0, jnp.maximum(smaller_area, 0.0)))


def _as_boxes(boxes):
  boxes = jnp.asarray(boxes, dtype=jnp.float32)
  if boxes.shape[-1:] != (7,):
    raise ValueError(
      f"gair_jax/evaluate/iou.py: boxes must have shape (..., 7) (x, y, z, l, w, h, yaw); got {boxes.shape}"
    )
  return boxes


def _safe_ratio(numerator, denominator, valid):
  ok = valid & (denominator > 0)
  return jnp.where(ok, jnp.clip(numerator / jnp.where(ok, denominator, 1.0), 0.0, 1.0), 0.0)


@jax.jit
def bev_iou_elementwise(boxes_a, boxes_b):
  """BEV (top-view rotated rectangle) IoU of box pairs.

  Args:
    boxes_a: ``(..., 7)`` boxes ``(x, y, z, l, w, h, yaw)``.
    boxes_b: ``(..., 7)`` boxes in the same frame, broadcastable against ``boxes_a``.

  Returns:
    ``(...)`` float32 IoU in ``[0, 1]``; 0 where either box has ``l <= 0`` or ``w <= 0``.
  """
  boxes_a, boxes_b = _as_boxes(boxes_a), _as_boxes(boxes_b)
  inter = _intersection_area(boxes_a, boxes_b)
  area_a = boxes_a[..., 3] * boxes_a[..., 4]
  area_b = boxes_b[..., 3] * boxes_b[..., 4]
  valid = jnp.all(boxes_a[..., 3:5] > 0, axis=-1) & jnp.all(boxes_b[..., 3:5] > 0, axis=-1)
  return _safe_ratio(inter, area_a + area_b - inter, valid)


@jax.jit
def iou3d_elementwise(boxes_a, boxes_b):
  """3D IoU of box pairs: ``Area(A ∩ B) * Δz / (V_A + V_B - Area(A ∩ B) * Δz)``.

  ``Δz = max(0, min(z_max) - max(z_min))`` with ``z_min/max = z ∓ h/2`` (z is the
  box centre), as OpenCOOD-Air §IV-C and HEAL's ``boxes_iou3d_gpu``.

  Args:
    boxes_a: ``(..., 7)`` boxes ``(x, y, z, l, w, h, yaw)``.
    boxes_b: ``(..., 7)`` boxes in the same frame, broadcastable against ``boxes_a``.

  Returns:
    ``(...)`` float32 IoU in ``[0, 1]``; 0 where either box has a non-positive size.
  """
  boxes_a, boxes_b = _as_boxes(boxes_a), _as_boxes(boxes_b)
  inter_area = _intersection_area(boxes_a, boxes_b)
  half_h_a, half_h_b = 0.5 * boxes_a[..., 5], 0.5 * boxes_b[..., 5]
  z_top = jnp.minimum(boxes_a[..., 2] + half_h_a, boxes_b[..., 2] + half_h_b)
  z_bottom = jnp.maximum(boxes_a[..., 2] - half_h_a, boxes_b[..., 2] - half_h_b)
  inter = inter_area * jnp.maximum(z_top - z_bottom, 0.0)
  volume_a = boxes_a[..., 3] * boxes_a[..., 4] * boxes_a[..., 5]
  volume_b = boxes_b[..., 3] * boxes_b[..., 4] * boxes_b[..., 5]
  valid = jnp.all(boxes_a[..., 3:6] > 0, axis=-1) & jnp.all(boxes_b[..., 3:6] > 0, axis=-1)
  return _safe_ratio(inter, volume_a + volume_b - inter, valid)


def _pairwise(elementwise, boxes_a, boxes_b):
  boxes_a, boxes_b = _as_boxes(boxes_a), _as_boxes(boxes_b)
  if boxes_a.ndim != 2 or boxes_b.ndim != 2:
    raise ValueError(
      f"gair_jax/evaluate/iou.py: pairwise IoU needs (N, 7) and (M, 7) boxes; got {boxes_a.shape}, {boxes_b.shape}"
    )
  return elementwise(boxes_a[:, None, :], boxes_b[None, :, :])


@jax.jit
def bev_iou(boxes_a, boxes_b):
  """Pairwise BEV IoU ``(N, M)`` of ``(N, 7)`` and ``(M, 7)`` boxes in one frame."""
  return _pairwise(bev_iou_elementwise, boxes_a, boxes_b)


@jax.jit
def iou3d(boxes_a, boxes_b):
  """Pairwise 3D IoU ``(N, M)`` of ``(N, 7)`` and ``(M, 7)`` boxes in one frame."""
  return _pairwise(iou3d_elementwise, boxes_a, boxes_b)


@functools.partial(jax.jit, static_argnames=("max_output", "top_k"))
def rotated_nms(boxes, scores, iou_threshold, max_output, score_threshold=-jnp.inf, top_k=None):
  """Greedy non-maximum suppression with BEV rotated IoU (HEAL uses ``iou_threshold=0.15``).

  Candidates are the boxes with ``score > score_threshold`` (NaN scores never
  are); among the ``top_k`` best of them (all when ``None``), in descending
  score order (ties: lower index first), a box is kept unless a kept box of
  higher rank overlaps it with BEV IoU ``> iou_threshold``.

  Args:
    boxes: ``(N, 7)`` boxes ``(x, y, z, l, w, h, yaw)`` in one frame.
    scores: ``(N,)`` confidence scores.
    iou_threshold: suppression threshold on BEV IoU.
    max_output: static size of the result.
    score_threshold: candidates need a score strictly above it.
    top_k: static number of highest-scoring boxes considered (bounds the
      ``top_k x top_k`` IoU matrix); ``None`` considers all ``N``.

  Returns:
    ``(indices (max_output,) int32, valid (max_output,) bool)``: indices into
    ``boxes`` of the kept boxes in descending score order, then padding
    (index 0, ``valid`` False).
  """
  boxes = _as_boxes(boxes)
  scores = jnp.asarray(scores, dtype=jnp.float32)
  if boxes.ndim != 2 or scores.shape != boxes.shape[:1]:
    raise ValueError(
      f"gair_jax/evaluate/iou.py: rotated_nms needs boxes (N, 7) and scores (N,); got {boxes.shape}, {scores.shape}"
    )
  num = boxes.shape[0]
  k = num if top_k is None else min(top_k, num)
  if k == 0:
    return jnp.zeros(max_output, jnp.int32), jnp.zeros(max_output, bool)
  candidate = scores > score_threshold  # False for NaN
  order = jnp.argsort(jnp.where(candidate, -scores, jnp.inf), stable=True)[:k]
  ious = bev_iou(boxes[order], boxes[order])
  later = jnp.arange(k)[None, :] > jnp.arange(k)[:, None]
  suppresses = (ious > iou_threshold) & later  # (k, k): row i suppresses column j

  def visit(i, keep):
    return keep & ~(keep[i] & suppresses[i])

  keep = jax.lax.fori_loop(0, k, visit, candidate[order])
  (ranks,) = jnp.nonzero(keep, size=max_output, fill_value=0)
  valid = jnp.arange(max_output) < jnp.sum(keep)
  indices = jnp.where(valid, order[ranks], 0).astype(jnp.int32)
  return indices, valid
