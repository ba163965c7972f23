"""Average precision of 3D box detections, as OpenCOOD's ``eval_utils`` defines it.

For each frame, predictions are visited in descending score order and each one
greedily takes the still unmatched ground-truth box of highest IoU (BEV or 3D,
from ``gair_jax.evaluate.iou``); it is a true positive if that IoU is at least the
threshold, and the ground truth is then used up. Precision and recall follow
over the ranked list of all frames' detections, and AP is the VOC2010
all-point interpolated area under the precision/recall curve (``voc_ap``).

Ranking (``sort``): ``'global'`` ranks all detections of all frames by score
(HEAL's default, OpenCOOD's ``--global_sort_detections``); ``'per_frame'``
keeps OpenCOOD's default order, the frames' lists (each sorted by score)
concatenated frame after frame. Ties in score keep that concatenated order.

Conventions for the edge cases:
- predictions whose score is NaN are dropped before matching;
- a frame without predictions adds only its ground truth, a frame without
  ground truth adds only false positives;
- if the whole set has no ground truth, recall is 0 everywhere and AP is 0.0;
- a box of zero length, width (or height, in 3D) overlaps nothing, so such a
  prediction is a false positive and such a ground truth is never matched.

Boxes are ``(x, y, z, l, w, h, yaw)``; predictions and ground truth of one
frame must be in the same frame of reference (usually the ego frame).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import dataclasses

import numpy as np

from gair_jax.evaluate import iou

IOU_MODES = ("bev", "3d")
SORT_MODES = ("global", "per_frame")

# Box pairs per IoU call; smaller calls are padded to a power of two, so only
# a handful of shapes are ever compiled.
_PAIR_CHUNK = 1 << 16
_MIN_PAIR_BUCKET = 256


@dataclasses.dataclass(frozen=True)
class PrecisionRecall:
  """Ranked detections of a whole set at one IoU threshold.

  Attributes:
    iou_threshold: the IoU a match needs.
    ap: VOC all-point average precision.
    scores: ``(D,)`` scores of all kept detections in rank order.
    true_positive: ``(D,)`` bool, whether each ranked detection matched.
    precision: ``(D,)`` precision of the top ``d + 1`` detections.
    recall: ``(D,)`` recall of the top ``d + 1`` detections (0 without ground truth).
    num_gt: number of ground-truth boxes in the set.
  """

  iou_threshold: float
  ap: float
  scores: np.ndarray
  true_positive: np.ndarray
  precision: np.ndarray
  recall: np.ndarray
  num_gt: int


def voc_ap(recall, precision) -> float:
  """VOC2010 all-point AP: area under the monotone envelope of precision over recall.

  Args:
    recall: ``(D,)`` non-decreasing recall of the ranked detections.
    precision: ``(D,)`` precision of the ranked detections.

  Returns:
    ``sum_i (r_i - r_{i-1}) * max_{j >= i} p_j`` with ``r`` padded by 0 and 1
    and ``p`` by 0 and 0, summed where recall changes.
  """
  recall = np.concatenate([[0.0], np.asarray(recall, np.float64), [1.0]])
  precision = np.concatenate([[0.0], np.asarray(precision, np.float64), [0.0]])
  envelope = np.maximum.accumulate(precision[::-1])[::-1]
  steps = np.flatnonzero(recall[1:] != recall[:-1]) + 1
  return float(np.sum((recall[steps] - recall[steps - 1]) * envelope[steps]))


def match_indices(ious, iou_threshold: float) -> np.ndarray:
  """Greedy matching of one frame (OpenCOOD ``caluclate_tp_fp``), as the ground truth each prediction takes.

  Args:
    ious: ``(N, M)`` IoU of N predictions, in descending score order, with M
      ground-truth boxes.
    iou_threshold: a prediction is a true positive when its best still
      unmatched ground truth has IoU ``>= iou_threshold``.

  Returns:
    ``(N,)`` int64: the column of the ground truth each prediction matched, -1
    for a false positive.
  """
  ious = np.asarray(ious, np.float64)
  unmatched = np.ones(ious.shape[1], dtype=bool)
  matched = np.full(ious.shape[0], -1, np.int64)
  for row in range(ious.shape[0]):
    if not unmatched.any():
      break
    candidates = np.where(unmatched, ious[row], -np.inf)
    best = int(np.argmax(candidates))
    if candidates[best] >= iou_threshold:
      matched[row] = best
      unmatched[best] = False
  return matched


def match_detections(ious, iou_threshold: float) -> np.ndarray:
  """``(N,)`` bool true positives of one frame: ``match_indices(ious, iou_threshold) >= 0``."""
  return match_indices(ious, iou_threshold) >= 0


def _as_boxes(value, index: int, field: str) -> np.ndarray:
  boxes = np.asarray(value, dtype=np.float32)
  if boxes.size == 0:
    return boxes.reshape(0, 7)
  if boxes.ndim != 2 or boxes.shape[1] != 7:
    raise ValueError(
      f"gair_jax/evaluate/metrics.py: frames[{index}]['{field}'] has shape {boxes.shape}; expected (N, 7)"
    )
  return boxes


def checked_frame(frame: Mapping, index: int):
  """``(pred_boxes (N, 7), pred_scores (N,), gt_boxes (M, 7))`` of a frame.

  Predictions with a NaN score are dropped, the others sorted by descending score.
  """
  for field in ("pred_boxes", "pred_scores", "gt_boxes"):
    if field not in frame:
      raise ValueError(f"gair_jax/evaluate/metrics.py: frames[{index}] has no '{field}' (keys: {sorted(frame)})")
  pred_boxes = _as_boxes(frame["pred_boxes"], index, "pred_boxes")
  gt_boxes = _as_boxes(frame["gt_boxes"], index, "gt_boxes")
  scores = np.asarray(frame["pred_scores"], dtype=np.float64).reshape(-1)
  if scores.shape[0] != pred_boxes.shape[0]:
    raise ValueError(
      f"gair_jax/evaluate/metrics.py: frames[{index}]['pred_scores'] has {scores.shape[0]} "
      f"entries but 'pred_boxes' has {pred_boxes.shape[0]} boxes"
    )
  keep = ~np.isnan(scores)
  order = np.argsort(-scores[keep], kind="stable")
  return pred_boxes[keep][order], scores[keep][order], gt_boxes


def _pair_ious(boxes_a: np.ndarray, boxes_b: np.ndarray, mode: str) -> np.ndarray:
  """Elementwise IoU ``(P,)`` of ``(P, 7)`` pairs, in fixed-size jitted chunks."""
  elementwise = iou.bev_iou_elementwise if mode == "bev" else iou.iou3d_elementwise
  out = np.zeros(boxes_a.shape[0], np.float32)
  for start in range(0, boxes_a.shape[0], _PAIR_CHUNK):
    chunk_a, chunk_b = boxes_a[start : start + _PAIR_CHUNK], boxes_b[start : start + _PAIR_CHUNK]
    size = chunk_a.shape[0]
    bucket = max(_MIN_PAIR_BUCKET, 1 << (size - 1).bit_length())
    pad = ((0, bucket - size), (0, 0))
    padded = elementwise(np.pad(chunk_a, pad), np.pad(chunk_b, pad))
    out[start : start + size] = np.asarray(padded)[:size]
  return out


def frame_ious(frames, mode: str):
  """``(N_f, M_f)`` IoU matrices of every `checked_frame` triple, all pairs of the set computed in one pass."""
  shapes = [(pred.shape[0], gt.shape[0]) for pred, _, gt in frames]
  pairs_a = [np.repeat(pred, gt.shape[0], axis=0) for pred, _, gt in frames]
  pairs_b = [np.tile(gt, (pred.shape[0], 1)) for pred, _, gt in frames]
  flat = _pair_ious(
    np.concatenate(pairs_a + [np.zeros((0, 7), np.float32)]),
    np.concatenate(pairs_b + [np.zeros((0, 7), np.float32)]),
    mode,
  )
  matrices, start = [], 0
  for num_pred, num_gt in shapes:
    matrices.append(flat[start : start + num_pred * num_gt].reshape(num_pred, num_gt))
    start += num_pred * num_gt
  return matrices


def precision_recall(
  frames: Sequence[Mapping], iou_thresholds: Sequence[float] = (0.3, 0.5, 0.7), mode: str = "bev", sort: str = "global"
) -> dict[float, PrecisionRecall]:
  """Precision/recall curves and AP of a detection set, one per IoU threshold.

  Args:
    frames: one mapping per frame with ``pred_boxes (N, 7)``, ``pred_scores
      (N,)`` and ``gt_boxes (M, 7)`` (NumPy), predictions and ground truth in
      the same frame of reference.
    iou_thresholds: IoU a match needs, one result each.
    mode: ``'bev'`` (rotated top-view IoU) or ``'3d'`` (volumetric IoU).
    sort: ``'global'`` or ``'per_frame'`` ranking (see the module docstring).

  Returns:
    ``{threshold: PrecisionRecall}``.
  """
  if mode not in IOU_MODES:
    raise ValueError(f"gair_jax/evaluate/metrics.py: mode must be one of {IOU_MODES}; got {mode!r}")
  if sort not in SORT_MODES:
    raise ValueError(f"gair_jax/evaluate/metrics.py: sort must be one of {SORT_MODES}; got {sort!r}")
  checked = [checked_frame(frame, index) for index, frame in enumerate(frames)]
  ious = frame_ious(checked, mode)
  scores = np.concatenate([s for _, s, _ in checked] + [np.zeros(0)])
  rank = np.argsort(-scores, kind="stable") if sort == "global" else np.arange(scores.shape[0])
  num_gt = sum(gt.shape[0] for _, _, gt in checked)

  results = {}
  for threshold in iou_thresholds:
    matched = [match_detections(matrix, threshold) for matrix in ious]
    true_positive = np.concatenate(matched + [np.zeros(0, bool)])[rank]
    tp_count = np.cumsum(true_positive)
    precision = tp_count / np.arange(1, true_positive.shape[0] + 1)
    recall = tp_count / num_gt if num_gt else np.zeros(true_positive.shape[0])
    results[threshold] = PrecisionRecall(
      iou_threshold=threshold,
      ap=voc_ap(recall, precision) if num_gt else 0.0,
      scores=scores[rank],
      true_positive=true_positive,
      precision=precision,
      recall=recall,
      num_gt=num_gt,
    )
  return results


def evaluate_detections(
  frames: Sequence[Mapping], iou_thresholds: Sequence[float] = (0.3, 0.5, 0.7), mode: str = "bev", sort: str = "global"
) -> dict[float, float]:
  """AP of a detection set at each IoU threshold, ``{threshold: AP}``.

  Arguments as ``precision_recall``, which also gives the curves.
  """
  curves = precision_recall(frames, iou_thresholds, mode=mode, sort=sort)
  return {threshold: curve.ap for threshold, curve in curves.items()}
