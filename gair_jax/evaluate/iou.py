"""Exact IoU of rotated boxes (BEV and 3D) and rotated NMS, in pure ``jax.numpy``.

Boxes are ``(x, y, z, l, w, h, yaw)`` (see ``gair_jax.geometry``): z at the box
centre, ``l`` along the box's own x axis, yaw in radians. Both boxes of a pair
must be in the same frame (any frame: ego, world, ...); the functions never
move boxes between frames.

The BEV overlap of two rotated rectangles is computed exactly by
Sutherland-Hodgman clipping of rectangle A by the four half-planes of
rectangle B, with fixed-size vertex buffers and a vertex count (each step adds
at most one vertex, so the buffer grows 4, 5, 6, 7, 8), then the shoelace
formula. Every pair is first centred at the midpoint of its two box centres so
that large world coordinates (hundreds of metres) lose no float32 precision.
Boxes with a non-positive length or width (or height, for 3D) have IoU 0
against everything, and no operation divides by zero, so no NaN appears.

All functions work on float32, are jittable, and the elementwise forms
broadcast over any leading axes and can be ``jax.vmap``-ed.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

# Clipping tolerance in float32 ulps of the pair's coordinate scale (see
# _clip_by_half_plane); rounding of the signed distances is about 4 ulps.
_TOLERANCE_ULPS = 8.0

# Counter-clockwise corner signs (+l/2, +w/2) first, as geometry.box_corners.
_CORNER_SIGNS = ((1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0))


def _corners(center, half_l, half_w, cos, sin):
  """Counter-clockwise corners ``(..., 4, 2)`` of rectangles centred at ``center (..., 2)``."""
  signs = jnp.asarray(_CORNER_SIGNS, dtype=jnp.float32)
  local_x = signs[:, 0] * half_l[..., None]  # (..., 4)
  local_y = signs[:, 1] * half_w[..., None]
  x = center[..., 0:1] + cos[..., None] * local_x - sin[..., None] * local_y
  y = center[..., 1:2] + sin[..., None] * local_x + cos[..., None] * local_y
  return jnp.stack([x, y], axis=-1)


def _compact(candidates, keep, size):
  """Packs the kept candidates into a fixed buffer, in their original order.

  Args:
    candidates: ``(..., C, 2)`` candidate vertices.
    keep: ``(..., C)`` bool, which candidates are vertices of the polygon.
    size: static buffer size V (at most ``size`` candidates are kept).

  Returns:
    ``(points (..., V, 2), count (...,))``: the kept vertices first, the
    remaining slots filled with the last kept vertex (zeros if none).
  """
  kept_so_far = jnp.cumsum(keep, axis=-1)  # (..., C)
  count = jnp.minimum(kept_so_far[..., -1], size)
  # Slot v takes kept vertex k = min(v, count - 1), which is candidate number
  # #{c : kept_so_far[c] <= k} (the candidates before it keep at most k).
  target = jnp.minimum(jnp.arange(size), jnp.maximum(count - 1, 0)[..., None])  # (..., V)
  source = jnp.sum(kept_so_far[..., None, :] <= target[..., :, None], axis=-1)
  source = jnp.minimum(source, candidates.shape[-2] - 1)
  points = jnp.take_along_axis(candidates, source[..., None], axis=-2)
  points = jnp.where((count > 0)[..., None, None], points, 0.0)
  return points, count


def _clip_by_half_plane(points, count, normal, offset, center, tolerance):
  """One Sutherland-Hodgman step: keeps the part with ``normal . (p - center) <= offset``.

  Vertices less than ``tolerance`` outside the edge count as inside. Without
  that, float32 rounding scatters the vertices that lie on the edge (shared
  edges, identical boxes) to both sides, which creates near-duplicate
  crossings and overflows the vertex buffer; with it, the outside vertices of
  the convex polygon form one run, so a step adds at most one vertex. A
  crossing is placed on the true edge, clamped to its polygon edge, so only
  polygon parts within ``tolerance`` of the edge can be kept wrongly.

  Args:
    points: ``(..., V, 2)`` convex polygon, counter-clockwise, padded as ``_compact``.
    count: ``(...,)`` number of valid vertices.
    normal: ``(..., 2)`` outward unit normal of the clipping edge.
    offset: ``(...,)`` distance of the edge from ``center``.
    center: ``(..., 2)`` centre of the clipping rectangle.
    tolerance: ``(...,)`` distance (m) outside the edge still counted as inside.

  Returns:
    The clipped polygon in a buffer one vertex longer, same layout.
  """
  signed = offset[..., None] - jnp.einsum('...vd,...d->...v', points - center[..., None, :], normal)
  prev_points = jnp.roll(points, 1, axis=-2)
  prev_signed = jnp.roll(signed, 1, axis=-1)
  valid = jnp.arange(points.shape[-2]) < count[..., None]
  inside = signed >= -tolerance[..., None]
  prev_inside = jnp.roll(inside, 1, axis=-1)
  crossing = valid & (inside != prev_inside)
  denom = jnp.where(crossing, prev_signed - signed, 1.0)
  t = jnp.where(crossing, jnp.clip(prev_signed / denom, 0.0, 1.0), 0.0)
  crossing_points = prev_points + t[..., None] * (points - prev_points)
  # Per input vertex: the crossing of the edge into it (if any), then itself (if inside).
  candidates = jnp.stack([crossing_points, points], axis=-2).reshape(
      points.shape[:-2] + (2 * points.shape[-2], 2))
  keep = jnp.stack([crossing, valid & inside], axis=-1).reshape(candidates.shape[:-1])
  return _compact(candidates, keep, points.shape[-2] + 1)


def _shoelace(points):
  """Signed area of ``(..., V, 2)`` polygons padded as ``_compact``."""
  nxt = jnp.roll(points, -1, axis=-2)
  cross = points[..., 0] * nxt[..., 1] - points[..., 1] * nxt[..., 0]
  return 0.5 * jnp.sum(cross, axis=-1)


def _intersection_area(boxes_a, boxes_b):
  """Exact BEV overlap area ``(...)`` of broadcastable ``(..., 7)`` boxes (m^2)."""
  midpoint = 0.5 * (boxes_a[..., 0:2] + boxes_b[..., 0:2])
  center_a = boxes_a[..., 0:2] - midpoint
  center_b = boxes_b[..., 0:2] - midpoint
  half_l_a, half_w_a = 0.5 * boxes_a[..., 3], 0.5 * boxes_a[..., 4]
  half_l_b, half_w_b = 0.5 * boxes_b[..., 3], 0.5 * boxes_b[..., 4]
  cos_a, sin_a = jnp.cos(boxes_a[..., 6]), jnp.sin(boxes_a[..., 6])
  cos_b, sin_b = jnp.cos(boxes_b[..., 6]), jnp.sin(boxes_b[..., 6])

  # Each clipping step adds at most one vertex, so the buffer grows 4, 5, 6, 7, 8.
  points = _corners(center_a, half_l_a, half_w_a, cos_a, sin_a)  # (..., 4, 2)
  batch_shape = points.shape[:-2]
  count = jnp.full(batch_shape, 4, dtype=jnp.int32)

  axis_u = jnp.stack([cos_b, sin_b], axis=-1)
  axis_v = jnp.stack([-sin_b, cos_b], axis=-1)
  center_b = jnp.broadcast_to(center_b, batch_shape + (2,))
  # A few float32 ulps of the largest coordinate of the centred pair.
  tolerance = _TOLERANCE_ULPS * jnp.finfo(jnp.float32).eps * jnp.maximum(
      jnp.sum(jnp.abs(center_a), axis=-1) + half_l_a + half_w_a,
      jnp.sum(jnp.abs(center_b), axis=-1) + half_l_b + half_w_b)
  tolerance = jnp.broadcast_to(tolerance, batch_shape)
  edges = ((axis_u, half_l_b), (axis_v, half_w_b), (-axis_u, half_l_b), (-axis_v, half_w_b))
  for normal, offset in edges:
    points, count = _clip_by_half_plane(
        points, count, jnp.broadcast_to(normal, batch_shape + (2,)),
        jnp.broadcast_to(offset, batch_shape), center_b, tolerance)
  return jnp.maximum(_shoelace(points), 0.0)


def _as_boxes(boxes):
  boxes = jnp.asarray(boxes, dtype=jnp.float32)
  if boxes.shape[-1:] != (7,):
    raise ValueError('gair_jax/evaluate/iou.py: boxes must have shape (..., 7) (x, y, z, l, w, h, yaw); '
                     f'got {boxes.shape}')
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
    raise ValueError('gair_jax/evaluate/iou.py: pairwise IoU needs (N, 7) and (M, 7) boxes; '
                     f'got {boxes_a.shape}, {boxes_b.shape}')
  return elementwise(boxes_a[:, None, :], boxes_b[None, :, :])


@jax.jit
def bev_iou(boxes_a, boxes_b):
  """Pairwise BEV IoU ``(N, M)`` of ``(N, 7)`` and ``(M, 7)`` boxes in one frame."""
  return _pairwise(bev_iou_elementwise, boxes_a, boxes_b)


@jax.jit
def iou3d(boxes_a, boxes_b):
  """Pairwise 3D IoU ``(N, M)`` of ``(N, 7)`` and ``(M, 7)`` boxes in one frame."""
  return _pairwise(iou3d_elementwise, boxes_a, boxes_b)


@functools.partial(jax.jit, static_argnames=('max_output', 'top_k'))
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
    raise ValueError('gair_jax/evaluate/iou.py: rotated_nms needs boxes (N, 7) and scores (N,); '
                     f'got {boxes.shape}, {scores.shape}')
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
