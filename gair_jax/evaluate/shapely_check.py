"""Shapely cross-check of the evaluation's box IoU (`eval.shapely_check_frames`).

The matching (`gair_jax.evaluate.metrics.frame_ious`) computes the rotated BEV
and 3D IoU of every detection/label pair of a frame in vectorised jnp
(`gair_jax.evaluate.iou`, float32). Each evaluation recomputes that of every
pair of its first `eval.shapely_check_frames` frames (the matched pairs among
them) from Shapely polygons in float64, and stops with an error naming the
frame, the pair and both values where they differ by more than `TOLERANCE`:
a wrong IoU would make every AP of the run wrong without any other sign.
`results.json`'s `shapely_check` records the frames, the pairs, how many of
them overlap and the largest difference of each mode.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import shapely

from gair_jax import geometry
from gair_jax.evaluate import metrics

TOLERANCE = 1e-4


def shapely_ious(boxes_a: np.ndarray, boxes_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Reference `(bev, 3d)` IoU `(P,)` in float64 of `(P, 7)` box pairs (one frame, any), from Shapely polygons."""
  boxes_a, boxes_b = np.asarray(boxes_a, np.float64), np.asarray(boxes_b, np.float64)
  poly_a = shapely.polygons(geometry.box_corners(boxes_a)[:, :4, :2])
  poly_b = shapely.polygons(geometry.box_corners(boxes_b)[:, :4, :2])
  inter = shapely.area(shapely.intersection(poly_a, poly_b))
  area_a, area_b = shapely.area(poly_a), shapely.area(poly_b)
  union = area_a + area_b - inter
  bev = np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)
  top = np.minimum(boxes_a[:, 2] + boxes_a[:, 5] / 2, boxes_b[:, 2] + boxes_b[:, 5] / 2)
  bottom = np.maximum(boxes_a[:, 2] - boxes_a[:, 5] / 2, boxes_b[:, 2] - boxes_b[:, 5] / 2)
  inter_volume = inter * np.maximum(top - bottom, 0.0)
  union_volume = area_a * boxes_a[:, 5] + area_b * boxes_b[:, 5] - inter_volume
  iou_3d = np.divide(inter_volume, union_volume, out=np.zeros_like(inter), where=union_volume > 0)
  return bev, iou_3d


def check_frames(frames: Sequence[Mapping], num_frames: int, tolerance: float = TOLERANCE) -> dict[str, Any]:
  """Compares the jnp IoU of every pair of the first `num_frames` frames with Shapely's.

  Args:
    frames: `metrics.checked_frame` inputs (`pred_boxes (N, 7)`, `pred_scores (N,)`, `gt_boxes (M, 7)`, ego frame).
    num_frames: how many frames, from the first; 0 = none.
    tolerance: the largest absolute IoU difference accepted.

  Returns:
    `{'frames', 'pairs', 'overlapping_pairs', 'max_abs_diff': {'bev', '3d'}, 'tolerance'}`.

  Raises:
    RuntimeError: naming the frame, the prediction and label indices (in descending score order) and both
      IoUs, for the pair of largest difference above `tolerance`.
  """
  checked = [metrics.checked_frame(frame, i) for i, frame in enumerate(frames[: max(int(num_frames), 0)])]
  record = {"frames": len(checked), "pairs": 0, "overlapping_pairs": 0, "max_abs_diff": {}, "tolerance": tolerance}
  references = []
  for pred, _, gt in checked:
    pairs_a, pairs_b = np.repeat(pred, len(gt), axis=0), np.tile(gt, (len(pred), 1))
    references.append(dict(zip(("bev", "3d"), shapely_ious(pairs_a, pairs_b))))
  for mode in ("bev", "3d"):
    largest = 0.0
    for number, (matrix, reference) in enumerate(zip(metrics.frame_ious(checked, mode), references)):
      if not matrix.size:
        continue
      difference = np.abs(matrix.reshape(-1).astype(np.float64) - reference[mode])
      worst = int(np.argmax(difference))
      if difference[worst] > tolerance:
        pred_index, gt_index = divmod(worst, matrix.shape[1])
        raise RuntimeError(
          f"gair_jax/evaluate/shapely_check.py: {mode} IoU of frame {number}, prediction {pred_index} and "
          f"label {gt_index}: jnp {matrix.reshape(-1)[worst]:.6f}, Shapely {reference[mode][worst]:.6f} "
          f"(difference {difference[worst]:.2e} > {tolerance:g}); the evaluation's IoU is wrong"
        )
      largest = max(largest, float(difference.max()))
      if mode == "bev":
        record["pairs"] += int(matrix.size)
        record["overlapping_pairs"] += int(np.count_nonzero(reference[mode] > 0))
    record["max_abs_diff"][mode] = largest
  return record
