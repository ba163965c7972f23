"""What AP needs of an evaluated split, matched once: every detection's match, every object's visibility.

Greedy matching (`metrics.match_indices`) happens within a frame, so once each
detection knows which ground truth it took (at each IoU mode and threshold) the
AP of the split, of a subset of its objects (`SUBSETS`) or of any re-weighting
of its frames (a bootstrap resample, `gair_jax.evaluate.bootstrap`) follows
from counts over the ranked detections, without the boxes. Evaluation saves
this as ``eval/matches.npz`` beside ``results.json`` (`MatchSet.save`), so a
later paired comparison between two evaluations of the same frames needs no
model run.

Objects by who sees them (the sample's agents, `docs/data_format.md` §3
``gt_seen_by_vehicle`` / ``gt_seen_by_uav``): ``vehicle_seen`` = visible to a
camera of at least one vehicle of the team; ``uav_only`` = visible to a UAV
and to no vehicle. AP of a subset scores its objects only: a detection
matched to an object outside the subset is left out (neither a true nor a
false positive), an unmatched detection stays a false positive, as KITTI and
COCO treat ignored ground truth.

Objects by heading in the ego frame (from ``gt_boxes``, so every saved match
set has them): ``aligned`` = within `geometry.OFF_GRID_DEG` of one of the ego's
axes, ``angled`` = farther from all four (`geometry.off_grid`, the world
summary's off-grid boxes). OpenCOOD's anchors lie along the axes (0° and 90°),
so this split shows how much of a method's AP rests on aligned cars.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import dataclasses
import pathlib

import numpy as np

from gair_jax import geometry
from gair_jax.evaluate import metrics

MATCHES_FILE = "matches.npz"
VISIBILITY_SUBSETS = ("vehicle_seen", "uav_only")
HEADING_SUBSETS = ("aligned", "angled")
SUBSETS = ("all", *VISIBILITY_SUBSETS, *HEADING_SUBSETS)
VISIBILITY_FIELDS = ("gt_seen_by_vehicle", "gt_seen_by_uav")


@dataclasses.dataclass(frozen=True)
class MatchSet:
  """Matched detections of ``F`` frames: ``D`` detections, ``G`` ground-truth boxes.

  Detections are each frame's, sorted by descending score (`metrics.checked_frame`),
  frame after frame; ground truth is each frame's in its order, frame after frame.

  Attributes:
    modes: IoU modes of ``det_match``'s first axis (``'bev'``, ``'3d'``).
    iou_thresholds: ``(T,)`` IoU thresholds of its second axis.
    frame_scenario: ``(F,)`` str, the scenario of each frame: the bootstrap's resampling unit.
    frame_example: ``(F,)`` int64, each frame's example index in its split (-1: unknown).
    det_frame: ``(D,)`` int64 frame of each detection.
    det_score: ``(D,)`` float64 score.
    det_match: ``(len(modes), T, D)`` int64, the index into the ``gt_*`` arrays of
      the ground truth each detection matched, -1 for a false positive.
    gt_frame: ``(G,)`` int64 frame of each ground-truth box.
    gt_boxes: ``(G, 7)`` float32 boxes (as evaluated, the ego frame): two match
      sets are of the same frames when these agree.
    gt_seen_by_vehicle: ``(G,)`` bool, visible to a vehicle of the team.
    gt_seen_by_uav: ``(G,)`` bool, visible to a UAV of the team.
    has_visibility: whether the two flags came with the frames (else both all
      False and only the ``'all'`` subset exists).
  """

  modes: tuple[str, ...]
  iou_thresholds: tuple[float, ...]
  frame_scenario: np.ndarray
  frame_example: np.ndarray
  det_frame: np.ndarray
  det_score: np.ndarray
  det_match: np.ndarray
  gt_frame: np.ndarray
  gt_boxes: np.ndarray
  gt_seen_by_vehicle: np.ndarray
  gt_seen_by_uav: np.ndarray
  has_visibility: bool

  @property
  def num_frames(self) -> int:
    return len(self.frame_scenario)

  def subset_mask(self, subset: str) -> np.ndarray:
    """``(G,)`` bool, the ground truth of a `SUBSETS` entry."""
    if subset not in SUBSETS:
      raise ValueError(f"gair_jax/evaluate/matches.py: subset must be one of {SUBSETS}; got {subset!r}")
    if subset == "all":
      return np.ones(len(self.gt_frame), bool)
    if subset in HEADING_SUBSETS:
      angled = geometry.off_grid(self.gt_boxes[:, 6]) if len(self.gt_boxes) else np.zeros(0, bool)
      return angled if subset == "angled" else ~angled
    if not self.has_visibility:
      raise ValueError(
        f"gair_jax/evaluate/matches.py: subset {subset!r} needs the frames' {VISIBILITY_FIELDS}, "
        "which this match set was built without"
      )
    if subset == "vehicle_seen":
      return self.gt_seen_by_vehicle.copy()
    return self.gt_seen_by_uav & ~self.gt_seen_by_vehicle

  def flags(self, mode: str, iou_threshold: float, subset: str = "all") -> tuple[np.ndarray, np.ndarray]:
    """``(true_positive (D,), counted (D,))`` bool of each detection against a subset's ground truth.

    ``counted`` is False for a detection matched to ground truth outside the
    subset (left out of the subset's ranking).
    """
    match = self.det_match[self._mode_index(mode), self._threshold_index(iou_threshold)]
    matched = match >= 0
    in_subset = self.subset_mask(subset)[np.maximum(match, 0)] if len(self.gt_frame) else np.zeros_like(matched)
    true_positive = matched & in_subset
    return true_positive, ~matched | true_positive

  def num_gt_per_frame(self, subset: str = "all") -> np.ndarray:
    """``(F,)`` int64 ground-truth boxes of a subset in each frame."""
    return np.bincount(self.gt_frame[self.subset_mask(subset)], minlength=self.num_frames).astype(np.int64)

  def ranking(self, sort: str = "global") -> np.ndarray:
    """``(D,)`` detection order: by descending score over the set (``'global'``, ties in frame order) or
    frame after frame (``'per_frame'``), as `metrics.precision_recall` ranks."""
    if sort not in metrics.SORT_MODES:
      raise ValueError(f"gair_jax/evaluate/matches.py: sort must be one of {metrics.SORT_MODES}; got {sort!r}")
    if sort == "per_frame":
      return np.arange(len(self.det_score))
    return np.argsort(-self.det_score, kind="stable")

  def curve(
    self, mode: str, iou_threshold: float, subset: str = "all", sort: str = "global"
  ) -> metrics.PrecisionRecall:
    """The precision/recall curve and AP of a subset (``'all'``: `metrics.precision_recall`'s)."""
    true_positive, counted = self.flags(mode, iou_threshold, subset)
    rank = self.ranking(sort)
    rank = rank[counted[rank]]
    num_gt = int(self.num_gt_per_frame(subset).sum())
    ranked_tp = true_positive[rank]
    tp_count = np.cumsum(ranked_tp)
    precision = tp_count / np.arange(1, len(rank) + 1)
    recall = tp_count / num_gt if num_gt else np.zeros(len(rank))
    return metrics.PrecisionRecall(
      iou_threshold=float(iou_threshold),
      ap=metrics.voc_ap(recall, precision) if num_gt else 0.0,
      scores=self.det_score[rank],
      true_positive=ranked_tp,
      precision=precision,
      recall=recall,
      num_gt=num_gt,
    )

  def save(self, path) -> None:
    """Writes the set as a ``.npz`` (`load_matches` reads it)."""
    fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
    fields["modes"] = np.asarray(self.modes, str)
    fields["iou_thresholds"] = np.asarray(self.iou_thresholds, np.float64)
    fields["frame_scenario"] = np.asarray(self.frame_scenario, str)
    fields["has_visibility"] = np.asarray(self.has_visibility)
    np.savez_compressed(path, **fields)

  def _mode_index(self, mode: str) -> int:
    if mode not in self.modes:
      raise ValueError(f"gair_jax/evaluate/matches.py: mode {mode!r} is not among the matched modes {self.modes}")
    return self.modes.index(mode)

  def _threshold_index(self, iou_threshold: float) -> int:
    hits = np.flatnonzero(np.isclose(self.iou_thresholds, float(iou_threshold), rtol=0.0, atol=1e-9))
    if not hits.size:
      raise ValueError(
        f"gair_jax/evaluate/matches.py: IoU threshold {iou_threshold} is not among the matched "
        f"thresholds {self.iou_thresholds}"
      )
    return int(hits[0])


def _visibility(frame: Mapping, index: int, num_gt: int) -> tuple[np.ndarray, np.ndarray] | None:
  """A frame's ``(seen_by_vehicle, seen_by_uav)`` ``(M,)`` flags, or None when it has neither."""
  present = [field in frame for field in VISIBILITY_FIELDS]
  if not any(present):
    return None
  if not all(present):
    raise ValueError(f"gair_jax/evaluate/matches.py: frames[{index}] has one of {VISIBILITY_FIELDS} but not both")
  flags = tuple(np.asarray(frame[field], bool).reshape(-1) for field in VISIBILITY_FIELDS)
  for field, value in zip(VISIBILITY_FIELDS, flags):
    if value.shape != (num_gt,):
      raise ValueError(
        f"gair_jax/evaluate/matches.py: frames[{index}]['{field}'] has {value.shape[0]} entries "
        f"but 'gt_boxes' has {num_gt} boxes"
      )
  return flags


def match_frames(
  frames: Sequence[Mapping],
  iou_thresholds: Sequence[float] = (0.3, 0.5, 0.7),
  modes: Sequence[str] = metrics.IOU_MODES,
  scenarios: Sequence[str] | None = None,
  examples: Sequence[int] | None = None,
) -> MatchSet:
  """Matches every frame's detections at every mode and threshold.

  Args:
    frames: one mapping per frame with ``pred_boxes (N, 7)``, ``pred_scores
      (N,)`` and ``gt_boxes (M, 7)`` as `metrics.precision_recall` takes them,
      and optionally ``gt_seen_by_vehicle`` and ``gt_seen_by_uav`` ``(M,)``
      bool (both or neither; every frame or none).
    iou_thresholds: ``(T,)`` IoU a match needs.
    modes: IoU modes (`metrics.IOU_MODES`).
    scenarios: ``(F,)`` scenario of each frame; None = each frame its own.
    examples: ``(F,)`` example index of each frame in its split; None = unknown (-1).

  Returns:
    The `MatchSet`.
  """
  for mode in modes:
    if mode not in metrics.IOU_MODES:
      raise ValueError(f"gair_jax/evaluate/matches.py: mode must be one of {metrics.IOU_MODES}; got {mode!r}")
  num_frames = len(frames)
  for name, values in (("scenarios", scenarios), ("examples", examples)):
    if values is not None and len(values) != num_frames:
      raise ValueError(f"gair_jax/evaluate/matches.py: {len(values)} {name} for {num_frames} frames")
  checked = [metrics.checked_frame(frame, index) for index, frame in enumerate(frames)]
  visibility = [_visibility(frame, index, len(gt)) for index, (frame, (_, _, gt)) in enumerate(zip(frames, checked))]
  has_visibility = num_frames > 0 and all(v is not None for v in visibility)
  if not has_visibility and any(v is not None for v in visibility):
    raise ValueError(f"gair_jax/evaluate/matches.py: some frames have {VISIBILITY_FIELDS} and others do not")

  num_pred = np.array([len(scores) for _, scores, _ in checked], np.int64)
  num_gt = np.array([len(gt) for _, _, gt in checked], np.int64)
  gt_offset = np.concatenate([[0], np.cumsum(num_gt)[:-1]]).astype(np.int64)
  det_match = np.full((len(modes), len(iou_thresholds), int(num_pred.sum())), -1, np.int64)
  for m, mode in enumerate(modes):
    ious = metrics.frame_ious(checked, mode)
    for t, threshold in enumerate(iou_thresholds):
      per_frame = [metrics.match_indices(matrix, threshold) for matrix in ious]
      local = np.concatenate(per_frame + [np.zeros(0, np.int64)])
      offsets = np.repeat(gt_offset, num_pred)
      det_match[m, t] = np.where(local >= 0, local + offsets, -1)

  def flag(which: int) -> np.ndarray:
    if not has_visibility:
      return np.zeros(int(num_gt.sum()), bool)
    return np.concatenate([v[which] for v in visibility] + [np.zeros(0, bool)])

  return MatchSet(
    modes=tuple(modes),
    iou_thresholds=tuple(float(t) for t in iou_thresholds),
    frame_scenario=np.asarray(
      [str(s) for s in scenarios] if scenarios is not None else [str(i) for i in range(num_frames)], str
    ).reshape(num_frames),
    frame_example=np.asarray(examples if examples is not None else np.full(num_frames, -1), np.int64).reshape(
      num_frames
    ),
    det_frame=np.repeat(np.arange(num_frames, dtype=np.int64), num_pred),
    det_score=np.concatenate([scores for _, scores, _ in checked] + [np.zeros(0)]).astype(np.float64),
    det_match=det_match,
    gt_frame=np.repeat(np.arange(num_frames, dtype=np.int64), num_gt),
    gt_boxes=np.concatenate([gt for _, _, gt in checked] + [np.zeros((0, 7), np.float32)]).astype(np.float32),
    gt_seen_by_vehicle=flag(0),
    gt_seen_by_uav=flag(1),
    has_visibility=bool(has_visibility),
  )


def load_matches(path) -> MatchSet:
  """The `MatchSet` an evaluation saved: ``path`` is the ``.npz``, the ``eval/`` folder or the workdir above it.

  Raises:
    FileNotFoundError: naming the file looked for and the command that writes it.
  """
  path = pathlib.Path(path)
  candidates = [path] if path.suffix == ".npz" else [path / MATCHES_FILE, path / "eval" / MATCHES_FILE]
  found = next((c for c in candidates if c.is_file()), None)
  if found is None:
    raise FileNotFoundError(
      f"no {MATCHES_FILE} at {' or '.join(str(c) for c in candidates)}; evaluation writes it: "
      "python -m gair_jax.evaluate --config configs/eval.py --workdir DIR"
    )
  return read_matches(found, str(found))


def read_matches(file, where: str) -> MatchSet:
  """The `MatchSet` of an ``.npz`` written by `MatchSet.save` (a path or a binary file object; ``where``
  names it in errors)."""
  with np.load(file, allow_pickle=False) as data:
    fields = {name: data[name] for name in data.files}
  missing = sorted({f.name for f in dataclasses.fields(MatchSet)} - set(fields))
  if missing:
    raise ValueError(f"{where}: missing fields {missing}; re-run the evaluation that wrote it")
  fields["modes"] = tuple(str(m) for m in fields["modes"])
  fields["iou_thresholds"] = tuple(float(t) for t in fields["iou_thresholds"])
  fields["has_visibility"] = bool(fields["has_visibility"])
  return MatchSet(**fields)
