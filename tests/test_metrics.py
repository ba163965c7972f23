"""AP of gair_jax.evaluate.metrics on hand-made frames whose AP is worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from gair_jax import geometry
from gair_jax.evaluate import metrics


def _box(x=0.0, y=0.0, z=0.0, l=4.0, w=2.0, h=2.0, yaw=0.0):
  return [x, y, z, l, w, h, yaw]


def _frame(pred, scores, gt):
  return {
    "pred_boxes": np.asarray(pred, np.float32).reshape(-1, 7),
    "pred_scores": np.asarray(scores, np.float32),
    "gt_boxes": np.asarray(gt, np.float32).reshape(-1, 7),
  }


GT_A, GT_B = _box(), _box(x=20.0, yaw=0.5)
FAR = _box(x=-40.0)  # overlaps no ground truth
SHIFTED = _box(x=1.0)  # IoU with GT_A: (4 - 1) / (4 + 1) = 0.6 in BEV and 3D


def test_voc_ap_all_point_interpolation():
  # Envelope of precision [1, .5, 2/3, .5] is [1, 2/3, 2/3, .5]; recall steps 0->.5 and .5->1.
  ap = metrics.voc_ap([0.5, 0.5, 1.0, 1.0], [1.0, 0.5, 2 / 3, 0.5])
  assert ap == pytest.approx(0.5 * 1 + 0.5 * 2 / 3)
  assert metrics.voc_ap([], []) == 0.0


def test_match_detections_is_greedy_by_score():
  # The first prediction takes the GT it overlaps most even though the second
  # prediction would match it better; the second then takes the other GT or nothing.
  ious = np.array([[0.6, 0.55], [0.9, 0.1], [0.2, 0.2]])
  np.testing.assert_array_equal(metrics.match_detections(ious, 0.5), [True, False, False])
  np.testing.assert_array_equal(metrics.match_detections(ious, 0.05), [True, True, False])
  assert metrics.match_detections(np.zeros((2, 0)), 0.5).tolist() == [False, False]


def test_perfect_detector_scores_one():
  frames = [_frame([GT_A, GT_B], [0.9, 0.4], [GT_A, GT_B]), _frame([GT_B], [0.7], [GT_B])]
  for mode in metrics.IOU_MODES:
    for sort in metrics.SORT_MODES:
      aps = metrics.evaluate_detections(frames, mode=mode, sort=sort)
      assert aps == pytest.approx({0.3: 1.0, 0.5: 1.0, 0.7: 1.0})


def test_empty_detector_scores_zero():
  frames = [_frame([], [], [GT_A, GT_B]), _frame(np.zeros((0, 7)), np.zeros(0), [GT_A])]
  curves = metrics.precision_recall(frames)
  assert sorted(curves) == [0.3, 0.5, 0.7]
  for curve in curves.values():
    assert curve.ap == 0.0 and curve.num_gt == 3 and curve.precision.size == 0


def test_half_right_detector_by_hand():
  # Ranked: GT_A hit (0.9), FAR miss (0.8), GT_B hit (0.7), FAR miss (0.6).
  # tp [1,0,1,0] -> recall [.5,.5,1,1], precision [1,.5,2/3,.5];
  # all-point AP = .5 * 1 + .5 * max(2/3, .5) = 5/6.
  frames = [_frame([GT_A, FAR, GT_B, FAR], [0.9, 0.8, 0.7, 0.6], [GT_A, GT_B])]
  curve = metrics.precision_recall(frames, iou_thresholds=(0.5,))[0.5]
  assert curve.ap == pytest.approx(5 / 6)
  np.testing.assert_allclose(curve.recall, [0.5, 0.5, 1.0, 1.0])
  np.testing.assert_allclose(curve.precision, [1.0, 0.5, 2 / 3, 0.5])
  np.testing.assert_allclose(curve.scores, [0.9, 0.8, 0.7, 0.6])


def test_threshold_and_mode_change_matches():
  # SHIFTED has IoU 0.6 with GT_A: a hit at 0.3 and 0.5, a miss at 0.7.
  # With GT_B found too: tp [1, 1] -> AP 1; at 0.7 tp [0, 1] with scores
  # (0.9, 0.5) -> recall [0, .5], precision [0, .5] -> AP = .5 * .5 = 1/4.
  frames = [_frame([SHIFTED, GT_B], [0.9, 0.5], [GT_A, GT_B])]
  assert metrics.evaluate_detections(frames) == pytest.approx({0.3: 1.0, 0.5: 1.0, 0.7: 0.25})
  # Raised by half its height, GT_B keeps BEV IoU 1 but has 3D IoU 1/3.
  lifted = _frame([GT_A, _box(x=20.0, z=1.0, yaw=0.5)], [0.9, 0.5], [GT_A, GT_B])
  bev_aps = metrics.evaluate_detections([lifted], mode="bev")
  assert bev_aps == pytest.approx({0.3: 1.0, 0.5: 1.0, 0.7: 1.0})
  aps_3d = metrics.evaluate_detections([lifted], mode="3d")
  assert aps_3d == pytest.approx({0.3: 1.0, 0.5: 0.5, 0.7: 0.5})


def test_global_and_per_frame_sorting_differ_by_hand():
  # Frame 1: hit 0.9, miss 0.1. Frame 2: hit 0.8.
  # per_frame: [hit .9, miss .1, hit .8] -> recall [.5,.5,1], precision [1,.5,2/3] -> AP 5/6.
  # global:    [hit .9, hit .8, miss .1] -> recall [.5,1,1], precision [1,1,2/3]   -> AP 1.
  frames = [_frame([GT_A, FAR], [0.9, 0.1], [GT_A]), _frame([GT_B], [0.8], [GT_B])]
  per_frame = metrics.evaluate_detections(frames, iou_thresholds=(0.5,), sort="per_frame")
  assert per_frame[0.5] == pytest.approx(5 / 6)
  global_sort = metrics.evaluate_detections(frames, iou_thresholds=(0.5,), sort="global")
  assert global_sort[0.5] == pytest.approx(1.0)


def test_frames_without_predictions_or_ground_truth():
  # Frame 2 has no GT: its prediction is a miss. Frame 3 has no predictions: its GT lowers recall.
  # Global ranking: [hit .9, miss .8] over 2 GT -> recall [.5,.5], precision [1,.5] -> AP .5.
  frames = [_frame([GT_A], [0.9], [GT_A]), _frame([GT_A], [0.8], []), _frame([], [], [GT_B])]
  curve = metrics.precision_recall(frames, iou_thresholds=(0.5,))[0.5]
  assert curve.ap == pytest.approx(0.5) and curve.num_gt == 2
  np.testing.assert_array_equal(curve.true_positive, [True, False])


def test_no_ground_truth_in_the_whole_set_gives_zero():
  frames = [_frame([GT_A, GT_B], [0.9, 0.8], []), _frame([], [], [])]
  curve = metrics.precision_recall(frames, iou_thresholds=(0.5,))[0.5]
  assert curve.ap == 0.0 and curve.num_gt == 0
  np.testing.assert_array_equal(curve.recall, [0.0, 0.0])
  np.testing.assert_array_equal(curve.precision, [0.0, 0.0])


def test_nan_scores_are_dropped_and_zero_size_boxes_never_match():
  # Without the NaN-scored miss and with the zero-size prediction a miss:
  # [hit .9, miss .7 (zero size), hit .6] -> recall [.5,.5,1], precision [1,.5,2/3] -> AP 5/6.
  zero_size = _box(x=20.0, l=0.0, yaw=0.5)
  frames = [_frame([GT_A, FAR, zero_size, GT_B], [0.9, np.nan, 0.7, 0.6], [GT_A, GT_B])]
  curve = metrics.precision_recall(frames, iou_thresholds=(0.5,), mode="3d")[0.5]
  assert curve.ap == pytest.approx(5 / 6) and curve.scores.shape == (3,)
  # A zero-size ground truth counts but is never found.
  frames = [_frame([GT_A, _box(l=0.0)], [0.9, 0.8], [GT_A, _box(l=0.0)])]
  assert metrics.evaluate_detections(frames, iou_thresholds=(0.5,))[0.5] == pytest.approx(0.5)


def test_bad_input_names_the_field():
  with pytest.raises(ValueError, match=r"metrics.py: frames\[0\]\['gt_boxes'\] has shape \(2, 6\)"):
    metrics.evaluate_detections([dict(_frame([GT_A], [0.5], []), gt_boxes=np.zeros((2, 6)))])
  with pytest.raises(ValueError, match=r"frames\[1\]\['pred_scores'\] has 2 entries"):
    metrics.evaluate_detections([_frame([GT_A], [0.5], [GT_A]), _frame([GT_A], [0.5, 0.4], [GT_A])])
  with pytest.raises(ValueError, match=r"frames\[0\] has no 'gt_boxes'"):
    metrics.evaluate_detections([{"pred_boxes": np.zeros((0, 7)), "pred_scores": np.zeros(0)}])
  with pytest.raises(ValueError, match="mode must be one of"):
    metrics.evaluate_detections([], mode="2d")


def _reference_ap(frames, iou_threshold, global_sort):
  """Plain-loop AP with Shapely BEV IoU, written from OpenCOOD's description."""

  def polygon(box):
    return shapely.Polygon(geometry.box_corners(np.asarray(box, np.float64))[:4, :2])

  tp, scores, num_gt = [], [], 0
  for frame in frames:
    num_gt += len(frame["gt_boxes"])
    remaining = [polygon(box) for box in frame["gt_boxes"]]
    for index in np.argsort(-frame["pred_scores"], kind="stable"):
      det = polygon(frame["pred_boxes"][index])
      ious = [det.intersection(gt).area / det.union(gt).area for gt in remaining]
      hit = bool(ious) and max(ious) >= iou_threshold
      if hit:
        remaining.pop(int(np.argmax(ious)))
      tp.append(hit)
      scores.append(frame["pred_scores"][index])
  if global_sort:
    tp = [tp[i] for i in np.argsort(-np.asarray(scores), kind="stable")]
  recall, precision, hits = [0.0], [0.0], 0
  for rank, hit in enumerate(tp, start=1):
    hits += hit
    recall.append(hits / num_gt)
    precision.append(hits / rank)
  recall.append(1.0)
  precision.append(0.0)
  for i in range(len(precision) - 2, -1, -1):
    precision[i] = max(precision[i], precision[i + 1])
  return sum((recall[i] - recall[i - 1]) * precision[i] for i in range(1, len(recall)) if recall[i] != recall[i - 1])


def test_random_frames_match_a_plain_loop_reference():
  rng = np.random.default_rng(0)
  frames = []
  for _ in range(6):
    num_gt, num_pred = rng.integers(0, 7), rng.integers(0, 7)
    gt = np.asarray(
      [_box(x=rng.uniform(-8, 8), y=rng.uniform(-8, 8), yaw=rng.uniform(-3, 3)) for _ in range(num_gt)]
    ).reshape(-1, 7)
    # Predictions: jittered copies of ground truth (some far off) and clutter.
    source = gt[rng.integers(0, num_gt, num_pred)] if num_gt else np.zeros((num_pred, 7)) + _box()
    pred = source + rng.normal(0, [0.6, 0.6, 0.2, 0.3, 0.2, 0.1, 0.2], (num_pred, 7))
    frames.append(_frame(pred, rng.random(num_pred), gt))
  for sort in metrics.SORT_MODES:
    aps = metrics.evaluate_detections(frames, sort=sort)
    for threshold, ap in aps.items():
      assert ap == pytest.approx(_reference_ap(frames, threshold, sort == "global"), abs=1e-9)
  assert len({round(ap, 6) for ap in aps.values()}) > 1  # thresholds really differ
