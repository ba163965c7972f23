"""Match sets, scenario-bootstrap intervals and paired differences (gair_jax.evaluate.matches / bootstrap)."""

from __future__ import annotations

import numpy as np
import pytest

from gair_jax.evaluate import bootstrap
from gair_jax.evaluate import matches
from gair_jax.evaluate import metrics


def _box(x=0.0, y=0.0, z=0.0, l=4.0, w=2.0, h=2.0, yaw=0.0):
  return [x, y, z, l, w, h, yaw]


def _random_frames(rng, count, with_visibility=True):
  """Frames of 0-5 GT boxes with detections near some of them (noisy) and a few far off, distinct scores."""
  frames = []
  for _ in range(count):
    num_gt = int(rng.integers(0, 6))
    gt = np.array([_box(x=12.0 * k, y=float(rng.uniform(-3, 3)), yaw=float(rng.uniform(-1, 1))) for k in range(num_gt)])
    near = gt[rng.random(num_gt) < 0.7] if num_gt else np.zeros((0, 7))
    noisy = near + rng.normal(scale=[0.6, 0.6, 0.3, 0.3, 0.2, 0.2, 0.1], size=near.shape)
    far = np.array([_box(x=-50.0 - 10 * k) for k in range(int(rng.integers(0, 3)))]).reshape(-1, 7)
    pred = np.concatenate([noisy, far]).astype(np.float32)
    frame = {"pred_boxes": pred, "pred_scores": rng.random(len(pred)), "gt_boxes": gt.reshape(-1, 7)}
    if with_visibility:
      by_vehicle = rng.random(num_gt) < 0.6
      frame["gt_seen_by_vehicle"] = by_vehicle
      frame["gt_seen_by_uav"] = ~by_vehicle | (rng.random(num_gt) < 0.5)
    frames.append(frame)
  return frames


@pytest.fixture(scope="module")
def random_set():
  """30 random frames in 9 scenarios of 1-6 frames and their match set."""
  rng = np.random.default_rng(3)
  frames = _random_frames(rng, 30)
  scenarios = [f"scenario_{k}" for k in np.sort(rng.integers(0, 9, 30))]
  return frames, scenarios, matches.match_frames(frames, (0.3, 0.5, 0.7), scenarios=scenarios)


def test_match_set_curves_are_the_metrics_curves(random_set):
  frames, _, match_set = random_set
  for mode in metrics.IOU_MODES:
    for sort in metrics.SORT_MODES:
      want = metrics.precision_recall(frames, (0.3, 0.5, 0.7), mode=mode, sort=sort)
      for threshold, curve in want.items():
        got = match_set.curve(mode, threshold, sort=sort)
        assert got.ap == pytest.approx(curve.ap, abs=1e-12) and got.num_gt == curve.num_gt
        np.testing.assert_array_equal(got.true_positive, curve.true_positive)
        np.testing.assert_allclose(got.precision, curve.precision)
    for threshold in match_set.iou_thresholds:
      ones = np.ones((1, match_set.num_frames))
      ap = metrics.precision_recall(frames, (threshold,), mode=mode)[threshold].ap
      assert bootstrap.weighted_ap(match_set, mode, threshold, ones)[0] == pytest.approx(ap, abs=1e-12)
  assert 0.0 < match_set.curve("bev", 0.5).ap < 1.0  # a case with true and false positives


def test_weighted_ap_equals_the_ap_of_each_resampled_set_built_by_a_loop(random_set):
  frames, scenarios, match_set = random_set
  weights = bootstrap.resample_weights(scenarios, 12, seed=5)
  assert weights.shape == (12, 30) and (weights.sum(axis=1) > 0).all()
  # Each row draws 9 scenarios: the frames of a scenario share its multiplicity.
  names = np.unique(scenarios)
  for row in weights:
    assert sum(row[scenarios.index(name)] for name in names) == len(names)
  for subset in matches.SUBSETS:
    for mode in metrics.IOU_MODES:
      vectorised = bootstrap.weighted_ap(match_set, mode, 0.5, weights, subset)
      for row, got in zip(weights, vectorised):
        expanded = [frame for frame, times in zip(frames, row) for _ in range(int(times))]
        if subset == "all":
          want = metrics.evaluate_detections(expanded, (0.5,), mode=mode)[0.5]
        else:
          want = matches.match_frames(expanded, (0.5,), (mode,)).curve(mode, 0.5, subset).ap
        assert got == pytest.approx(want, abs=1e-12)


def test_identical_scenarios_give_a_zero_width_interval():
  rng = np.random.default_rng(0)
  scenario = _random_frames(rng, 3)
  frames = scenario * 5
  names = [f"s{k}" for k in range(5) for _ in range(3)]
  match_set = matches.match_frames(frames, (0.5,), scenarios=names)
  interval = bootstrap.ap_interval(match_set, "bev", 0.5, samples=200, seed=1)
  # Every resample holds five copies of the same scenario: the same AP, to rounding.
  assert interval.low == pytest.approx(interval.ap, abs=1e-12) and interval.high == pytest.approx(
    interval.ap, abs=1e-12
  )
  assert interval.ap == pytest.approx(metrics.evaluate_detections(scenario, (0.5,))[0.5], abs=1e-12)


def test_interval_brackets_the_spread_of_varied_scenarios(random_set):
  _, _, match_set = random_set
  intervals = bootstrap.ap_intervals(match_set, matches.SUBSETS, samples=300, seed=0)
  assert set(intervals) == set(matches.SUBSETS)
  for per_mode in intervals.values():
    for per_threshold in per_mode.values():
      assert set(per_threshold) == {"0.3", "0.5", "0.7"}
      for interval in per_threshold.values():
        assert 0.0 <= interval.low <= interval.high <= 1.0
  bev = intervals["all"]["bev"]["0.5"]
  assert bev.low < bev.ap < bev.high  # 9 different scenarios: a real spread
  # Same seed, same draws: the same interval; another seed moves it.
  again = bootstrap.ap_interval(match_set, "bev", 0.5, samples=300, seed=0)
  assert (again.low, again.high) == (bev.low, bev.high)
  assert bootstrap.ap_interval(match_set, "bev", 0.5, samples=300, seed=1) != again


def test_paired_difference_of_a_method_with_itself_is_exactly_zero(random_set, tmp_path):
  _, _, match_set = random_set
  match_set.save(tmp_path / matches.MATCHES_FILE)
  loaded = matches.load_matches(tmp_path)
  for subset in matches.SUBSETS:
    diff = bootstrap.paired_difference(match_set, loaded, "3d", 0.3, subset=subset, samples=200)
    assert (diff.difference, diff.low, diff.high) == (0.0, 0.0, 0.0)
    assert not diff.excludes_zero


def test_paired_difference_separates_a_better_method():
  rng = np.random.default_rng(1)
  frames = _random_frames(rng, 40)
  scenarios = [f"s{k // 4}" for k in range(40)]
  perfect = [dict(f, pred_boxes=f["gt_boxes"], pred_scores=np.linspace(0.9, 0.5, len(f["gt_boxes"]))) for f in frames]
  good = matches.match_frames(perfect, (0.7,), scenarios=scenarios)
  noisy = matches.match_frames(frames, (0.7,), scenarios=scenarios)
  diff = bootstrap.paired_difference(good, noisy, "bev", 0.7, samples=500, seed=0)
  assert diff.ap_a == pytest.approx(1.0) and diff.difference == pytest.approx(1.0 - diff.ap_b)
  assert 0.0 < diff.low <= diff.difference <= diff.high and diff.excludes_zero
  reverse = bootstrap.paired_difference(noisy, good, "bev", 0.7, samples=500, seed=0)
  assert (reverse.low, reverse.high) == pytest.approx((-diff.high, -diff.low))
  assert bootstrap.format_interval(0.419, 0.382, 0.45) == "41.9 [38.2, 45.0]"


def test_paired_mean_difference_is_the_paired_difference_of_a_score_of_several_aps():
  rng = np.random.default_rng(2)
  frames = _random_frames(rng, 40)
  scenarios = [f"s{k // 4}" for k in range(40)]
  perfect = [dict(f, pred_boxes=f["gt_boxes"], pred_scores=np.linspace(0.9, 0.5, len(f["gt_boxes"]))) for f in frames]
  good = matches.match_frames(perfect, (0.5, 0.7), scenarios=scenarios)
  noisy = matches.match_frames(frames, (0.5, 0.7), scenarios=scenarios)
  one = bootstrap.paired_difference(good, noisy, "bev", 0.7, samples=300, seed=3)
  assert bootstrap.paired_mean_difference(good, noisy, [("bev", 0.7)], samples=300, seed=3) == pytest.approx(
    (one.difference, one.low, one.high)
  )
  metrics = [("bev", 0.5), ("bev", 0.7), ("3d", 0.5), ("3d", 0.7)]
  difference, low, high = bootstrap.paired_mean_difference(good, noisy, metrics, samples=300, seed=3)
  each = [bootstrap.paired_difference(good, noisy, m, t, samples=300, seed=3).difference for m, t in metrics]
  assert difference == pytest.approx(np.mean(each)) and 0.0 < low <= difference <= high
  assert bootstrap.paired_mean_difference(good, good, metrics, samples=300, seed=3) == (0.0, 0.0, 0.0)


def test_paired_difference_refuses_different_frames(random_set):
  frames, scenarios, match_set = random_set
  fewer = matches.match_frames(frames[:-1], (0.3, 0.5, 0.7), scenarios=scenarios[:-1])
  with pytest.raises(ValueError, match="frame count"):
    bootstrap.paired_difference(match_set, fewer)
  moved = [dict(f, gt_boxes=f["gt_boxes"] + 0.5) for f in frames]
  other = matches.match_frames(moved, (0.3, 0.5, 0.7), scenarios=scenarios)
  with pytest.raises(ValueError, match="ground-truth boxes"):
    bootstrap.paired_difference(match_set, other)


def test_ap_by_visibility_on_a_handmade_frame():
  # GT A seen by a vehicle, GT B only by a UAV; ranked: hit on A, a miss, hit on B.
  gt_a, gt_b = _box(), _box(x=20.0)
  frame = {
    "pred_boxes": np.array([gt_a, _box(x=-40.0), gt_b], np.float32),
    "pred_scores": np.array([0.9, 0.8, 0.7]),
    "gt_boxes": np.array([gt_a, gt_b], np.float32),
    "gt_seen_by_vehicle": np.array([True, False]),
    "gt_seen_by_uav": np.array([True, True]),
  }
  match_set = matches.match_frames([frame], (0.5,))
  # All: precision 1, 1/2, 2/3 at recall 1/2, 1/2, 1.
  assert match_set.curve("bev", 0.5).ap == pytest.approx(0.5 + 0.5 * 2 / 3)
  # Vehicle-seen: the hit on B is left out, so TP then FP over one GT.
  vehicle = match_set.curve("bev", 0.5, "vehicle_seen")
  assert vehicle.ap == pytest.approx(1.0) and vehicle.num_gt == 1
  np.testing.assert_array_equal(vehicle.true_positive, [True, False])
  # UAV-only: the hit on A is left out: FP then TP.
  uav = match_set.curve("bev", 0.5, "uav_only")
  assert uav.ap == pytest.approx(0.5) and uav.num_gt == 1
  ones = np.ones((1, 1))
  for subset, want in (("vehicle_seen", 1.0), ("uav_only", 0.5)):
    assert bootstrap.weighted_ap(match_set, "bev", 0.5, ones, subset)[0] == pytest.approx(want)


def test_ap_by_heading_on_a_handmade_frame():
  # An aligned label (yaw 90° + 9°: within 10° of an axis), an angled one (30°) and one just past the limit
  # (-100° = 80° off the ego's x: 10° from the y axis counts as angled); ranked: hit on the angled, a miss,
  # hit on the aligned; the third label is missed. Needs no visibility flags: the heading is in the boxes.
  aligned, angled, edge = (
    _box(yaw=np.deg2rad(99.0)),
    _box(x=20.0, yaw=np.deg2rad(30.0)),
    _box(x=40.0, yaw=np.deg2rad(-100.0)),
  )
  frame = {
    "pred_boxes": np.array([angled, _box(x=-40.0), aligned], np.float32),
    "pred_scores": np.array([0.9, 0.8, 0.7]),
    "gt_boxes": np.array([aligned, angled, edge], np.float32),
  }
  match_set = matches.match_frames([frame], (0.5,))
  np.testing.assert_array_equal(match_set.subset_mask("angled"), [False, True, True])
  np.testing.assert_array_equal(match_set.subset_mask("aligned"), [True, False, False])
  # Aligned: the hit on the angled label is left out: FP then TP over one label.
  assert match_set.curve("bev", 0.5, "aligned").ap == pytest.approx(0.5)
  # Angled: TP then FP over two labels, the second never found.
  angled_curve = match_set.curve("bev", 0.5, "angled")
  assert angled_curve.ap == pytest.approx(0.5) and angled_curve.num_gt == 2
  intervals = bootstrap.ap_intervals(match_set, matches.HEADING_SUBSETS, samples=10)
  assert intervals["angled"]["bev"]["0.5"].ap == pytest.approx(0.5)


def test_visibility_flags_are_all_or_nothing():
  plain = {"pred_boxes": np.zeros((0, 7)), "pred_scores": np.zeros(0), "gt_boxes": np.array([_box()])}
  no_flags = matches.match_frames([plain], (0.5,))
  assert not no_flags.has_visibility
  with pytest.raises(ValueError, match="uav_only.*gt_seen_by_vehicle"):
    no_flags.curve("bev", 0.5, "uav_only")
  flagged = dict(plain, gt_seen_by_vehicle=[True], gt_seen_by_uav=[False])
  with pytest.raises(ValueError, match="some frames"):
    matches.match_frames([plain, flagged], (0.5,))
  with pytest.raises(ValueError, match=r"frames\[0\]\['gt_seen_by_uav'\] has 2 entries"):
    matches.match_frames([dict(flagged, gt_seen_by_uav=[False, True])], (0.5,))


def test_load_matches_names_the_missing_file(tmp_path):
  with pytest.raises(FileNotFoundError, match="matches.npz.*gair_jax.evaluate"):
    matches.load_matches(tmp_path)
