"""Bootstrap intervals of AP over scenarios, and paired differences of two methods on the same frames.

Frames of one scenario are correlated (the same world, a few tenths of a
second apart), so a resample draws *scenarios* with replacement, as many as
the split has, and takes all frames of each drawn scenario as often as it was
drawn. A resample is then a weight per frame, its scenario's multiplicity
(`resample_weights`).

Matching is within a frame (`gair_jax.evaluate.matches`), so a duplicated
frame duplicates its detections' true/false-positive flags; and with the
global score ranking the copies of a detection sit side by side. The VOC AP of
the resampled set is then the AP of the original ranking with each detection
counted ``w`` times (`weighted_ap`): cumulative true positives and detections
are weighted cumulative sums, recall steps by ``w / num_gt`` at a true
positive and, since the copies of a true positive raise precision and those
of a false positive only lower it, the precision envelope at the collapsed
points equals the one of the expanded list (exactly, but for detections of
one frame with equal scores, which the expanded list would interleave). The
curve matters only at true positives, where the weighted counts are
per-frame counts times the weights: all resamples are two matrix products
and a few ``(B, P)`` array operations for ``P`` true positives.
Only the global ranking resamples this way (`metrics.SORT_MODES`: per frame,
a resample's order depends on the order of the drawn frames).

The interval is the percentile one: the 2.5th and 97.5th percentiles of the
``B`` resampled APs (``confidence = 0.95``). A paired difference of methods
A and B evaluated on the same frames uses the same resamples for both (same
scenarios, same ``seed``): its interval is the percentiles of ``AP_A - AP_B``
over those resamples, and it excludes zero when both ends have the same sign.

Use from a study (two evaluations of the same frames, each with its
``eval/matches.npz``)::

  from gair_jax.evaluate import bootstrap, matches
  ours, heal = matches.load_matches(ours_workdir), matches.load_matches(heal_workdir)
  diff = bootstrap.paired_difference(ours, heal, "bev", 0.7, samples=1000, seed=0)
  row = f"{bootstrap.format_interval(diff.difference, diff.low, diff.high)}{' *' if diff.excludes_zero else ''}"
  cell = bootstrap.ap_interval(ours, "bev", 0.7, samples=1000, seed=0)   # APInterval: ap, low, high
"""

from __future__ import annotations

from collections.abc import Sequence
import dataclasses
from typing import Any

import numpy as np

from gair_jax.evaluate.matches import MatchSet

CONFIDENCE = 0.95
# Elements of one (resamples, detections) block.
_BLOCK_ELEMENTS = 1 << 20


@dataclasses.dataclass(frozen=True)
class APInterval:
  """An AP (fraction) and its bootstrap interval ``[low, high]``."""

  ap: float
  low: float
  high: float


@dataclasses.dataclass(frozen=True)
class PairedDifference:
  """``AP_a - AP_b`` of two methods on the same frames and its bootstrap interval ``[low, high]``."""

  mode: str
  iou_threshold: float
  subset: str
  ap_a: float
  ap_b: float
  difference: float
  low: float
  high: float
  samples: int

  @property
  def excludes_zero(self) -> bool:
    """Whether the interval lies wholly above or below zero."""
    return self.low > 0.0 or self.high < 0.0


def resample_weights(scenarios: Sequence[str], samples: int, seed: int) -> np.ndarray:
  """``(samples, F)`` float64 frame weights of ``samples`` scenario resamples.

  Args:
    scenarios: ``(F,)`` scenario of each frame.
    samples: number of resamples ``B``.
    seed: seeds the draws; the same seed and the same set of scenario names
      give the same resamples, whatever the method evaluated.

  Returns:
    Row ``b``: how often resample ``b`` drew each frame's scenario (``S``
    scenarios drawn with replacement out of the ``S`` the frames have).
  """
  names, of_frame = np.unique(np.asarray(scenarios, str), return_inverse=True)
  if samples < 1 or not len(names):
    raise ValueError(
      f"gair_jax/evaluate/bootstrap.py: need samples >= 1 and one scenario at least; got {samples} and {len(names)}"
    )
  rng = np.random.default_rng(seed)
  counts = rng.multinomial(len(names), np.full(len(names), 1.0 / len(names)), size=samples)
  return counts[:, of_frame.reshape(-1)].astype(np.float64)


def _counts_at_true_positives(matches: MatchSet, rank: np.ndarray, ranked_tp: np.ndarray):
  """Per-frame counts at each true positive of a ranking: ``(tp_frame (P,), detections (P, F), hits (P, F))``.

  ``detections[p, f]`` / ``hits[p, f]``: detections / true positives of frame
  ``f`` ranked at or before the ``p``-th true positive.
  """
  frames = matches.det_frame[rank]
  tp_at = np.flatnonzero(ranked_tp)
  tp_frame = frames[tp_at]
  detections = np.zeros((len(tp_at), matches.num_frames))
  by_frame = np.argsort(frames, kind="stable")
  bounds = np.searchsorted(frames[by_frame], np.arange(matches.num_frames + 1))
  for f in range(matches.num_frames):
    detections[:, f] = np.searchsorted(by_frame[bounds[f] : bounds[f + 1]], tp_at, side="right")
  hits = np.zeros_like(detections)
  hits[np.arange(len(tp_at)), tp_frame] = 1.0
  return tp_frame, detections, np.cumsum(hits, axis=0)


def weighted_ap(matches: MatchSet, mode: str, iou_threshold: float, weights, subset: str = "all") -> np.ndarray:
  """``(B,)`` VOC AP of each row of frame ``weights`` ``(B, F)``, globally ranked (see the module docstring).

  Only the points of the precision/recall curve at true positives count (a
  false positive's point is dominated by the true positive before it, and
  recall steps only at true positives), and there the weighted cumulative
  counts are per-frame counts times the frame weights: two ``(B, F) @ (F, P)``
  products for ``P`` true positives, whatever the number of detections.
  A row of ones gives the set's AP (`MatchSet.curve`); a row with no ground
  truth of the subset gives 0.0.
  """
  weights = np.asarray(weights, np.float64)
  if weights.ndim != 2 or weights.shape[1] != matches.num_frames:
    raise ValueError(
      f"gair_jax/evaluate/bootstrap.py: weights have shape {weights.shape}; expected (B, {matches.num_frames})"
    )
  true_positive, counted = matches.flags(mode, iou_threshold, subset)
  rank = matches.ranking("global")
  rank = rank[counted[rank]]
  ranked_tp = true_positive[rank]
  out = np.zeros(weights.shape[0])
  if not ranked_tp.any():
    return out
  tp_frame, detections, hits = _counts_at_true_positives(matches, rank, ranked_tp)
  num_gt = weights @ matches.num_gt_per_frame(subset).astype(np.float64)
  block = max(1, _BLOCK_ELEMENTS // len(tp_frame))
  for start in range(0, weights.shape[0], block):
    w = weights[start : start + block]
    cum_tp, cum_det = w @ hits.T, w @ detections.T
    precision = np.divide(cum_tp, cum_det, out=np.zeros_like(cum_tp), where=cum_det > 0)
    envelope = np.maximum.accumulate(precision[:, ::-1], axis=1)[:, ::-1]
    gt = num_gt[start : start + block]
    area = np.sum(w[:, tp_frame] * envelope, axis=1)
    out[start : start + block] = np.divide(area, gt, out=np.zeros_like(area), where=gt > 0)
  return out


def _percentiles(values: np.ndarray, confidence: float) -> tuple[float, float]:
  if not 0.0 < confidence < 1.0:
    raise ValueError(f"gair_jax/evaluate/bootstrap.py: confidence must be in (0, 1); got {confidence}")
  tail = 50.0 * (1.0 - confidence)
  low, high = np.percentile(values, [tail, 100.0 - tail])
  return float(low), float(high)


def ap_interval(
  matches: MatchSet,
  mode: str,
  iou_threshold: float,
  subset: str = "all",
  samples: int = 1000,
  seed: int = 0,
  confidence: float = CONFIDENCE,
) -> APInterval:
  """The AP of a subset (globally ranked) and its scenario-bootstrap interval."""
  ap = float(weighted_ap(matches, mode, iou_threshold, np.ones((1, matches.num_frames)), subset)[0])
  weights = resample_weights(matches.frame_scenario, samples, seed)
  return APInterval(ap, *_percentiles(weighted_ap(matches, mode, iou_threshold, weights, subset), confidence))


def ap_intervals(
  matches: MatchSet, subsets: Sequence[str] = ("all",), samples: int = 1000, seed: int = 0, confidence=CONFIDENCE
) -> dict[str, dict[str, dict[str, APInterval]]]:
  """``{subset: {mode: {str(threshold): APInterval}}}`` for every mode and threshold of ``matches``.

  Every entry uses the same resamples.
  """
  weights = resample_weights(matches.frame_scenario, samples, seed)
  ones = np.ones((1, matches.num_frames))
  out: dict[str, dict[str, dict[str, APInterval]]] = {}
  for subset in subsets:
    out[subset] = {}
    for mode in matches.modes:
      out[subset][mode] = {}
      for threshold in matches.iou_thresholds:
        ap = float(weighted_ap(matches, mode, threshold, ones, subset)[0])
        bounds = _percentiles(weighted_ap(matches, mode, threshold, weights, subset), confidence)
        out[subset][mode][str(threshold)] = APInterval(ap, *bounds)
  return out


def check_same_frames(a: MatchSet, b: MatchSet) -> None:
  """Raises ValueError, saying what differs, unless ``a`` and ``b`` scored the same frames and ground truth."""
  checks = (
    ("frame count", a.num_frames == b.num_frames),
    ("scenarios", np.array_equal(a.frame_scenario, b.frame_scenario)),
    ("example indices", np.array_equal(a.frame_example, b.frame_example)),
    ("ground-truth frames", np.array_equal(a.gt_frame, b.gt_frame)),
    ("ground-truth boxes", a.gt_boxes.shape == b.gt_boxes.shape and np.array_equal(a.gt_boxes, b.gt_boxes)),
  )
  differ = [name for name, same in checks if not same]
  if differ:
    raise ValueError(
      f"gair_jax/evaluate/bootstrap.py: a paired comparison needs the same frames and labels, but the two "
      f"match sets differ in: {', '.join(differ)} ({a.num_frames} vs {b.num_frames} frames, "
      f"{len(a.gt_frame)} vs {len(b.gt_frame)} GT boxes)"
    )


def paired_difference(
  a: MatchSet,
  b: MatchSet,
  mode: str = "bev",
  iou_threshold: float = 0.7,
  subset: str = "all",
  samples: int = 1000,
  seed: int = 0,
  confidence: float = CONFIDENCE,
) -> PairedDifference:
  """``AP_a - AP_b`` on the same frames, with the interval from the same scenario resamples for both.

  Raises:
    ValueError: the two sets are not of the same frames (`check_same_frames`).
  """
  check_same_frames(a, b)
  ones = np.ones((1, a.num_frames))
  weights = resample_weights(a.frame_scenario, samples, seed)
  ap_a = float(weighted_ap(a, mode, iou_threshold, ones, subset)[0])
  ap_b = float(weighted_ap(b, mode, iou_threshold, ones, subset)[0])
  deltas = weighted_ap(a, mode, iou_threshold, weights, subset) - weighted_ap(b, mode, iou_threshold, weights, subset)
  low, high = _percentiles(deltas, confidence)
  return PairedDifference(mode, float(iou_threshold), subset, ap_a, ap_b, ap_a - ap_b, low, high, int(samples))


def paired_mean_difference(
  a: MatchSet,
  b: MatchSet,
  metrics: Sequence[tuple[str, float]],
  samples: int = 1000,
  seed: int = 0,
  confidence: float = CONFIDENCE,
) -> tuple[float, float, float]:
  """``(difference, low, high)`` of ``mean_m AP_a(m) - mean_m AP_b(m)`` over ``metrics`` (``(mode, IoU)`` pairs,
  e.g. a selection score), its interval from the same scenario resamples for every metric and both sets.

  Raises:
    ValueError: the two sets are not of the same frames (`check_same_frames`).
  """
  check_same_frames(a, b)
  ones = np.ones((1, a.num_frames))
  weights = resample_weights(a.frame_scenario, samples, seed)

  def mean_ap(match_set: MatchSet, w: np.ndarray) -> np.ndarray:
    return np.mean([weighted_ap(match_set, mode, float(t), w) for mode, t in metrics], axis=0)

  difference = float((mean_ap(a, ones) - mean_ap(b, ones))[0])
  low, high = _percentiles(mean_ap(a, weights) - mean_ap(b, weights), confidence)
  return difference, low, high


def format_interval(value: float, low: float, high: float, digits: int = 1) -> str:
  """``'41.9 [38.2, 45.0]'``: a fraction and its interval in percent, for tables."""
  return f"{100 * value:.{digits}f} [{100 * low:.{digits}f}, {100 * high:.{digits}f}]"


def intervals_record(intervals: dict[str, dict[str, dict[str, APInterval]]]) -> dict[str, Any]:
  """`ap_intervals`' result as JSON: ``{subset: {mode: {threshold: [low, high]}}}``."""
  return {
    subset: {mode: {t: [i.low, i.high] for t, i in per_mode.items()} for mode, per_mode in per_subset.items()}
    for subset, per_subset in intervals.items()
  }
