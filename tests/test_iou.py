"""Rotated BEV / 3D IoU and rotated NMS of gair_jax.evaluate.iou, checked against Shapely."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely

from gair_jax import geometry
from gair_jax.evaluate import iou
from gair_jax.evaluate import shapely_check

TOLERANCE = 1e-4
PI = np.pi


def _box(x=0.0, y=0.0, z=0.0, l=4.0, w=2.0, h=1.5, yaw=0.0):
  return [x, y, z, l, w, h, yaw]


def _hard_cases():
  """Pairs chosen to break naive clipping; returns float32 ``(P, 7)`` twice."""
  pairs = []
  for yaw in (0.0, 0.3, PI / 2, -PI / 2, PI, -PI, 3 * PI / 2, 2 * PI, -2.7):
    pairs.append((_box(yaw=yaw), _box(yaw=yaw)))  # identical
    pairs.append((_box(yaw=yaw), _box(yaw=yaw + PI)))  # identical footprint, flipped heading
    far = _box(300.0, -250.0, 1.0, yaw=yaw)
    pairs.append((far, far))  # identical, far from the origin
  pairs += [
    (_box(), _box(x=4.0)),  # shared edge, touching from outside
    (_box(), _box(y=2.0)),
    (_box(), _box(x=2.0)),  # shared edge segment inside, half overlap
    (_box(), _box(y=1.0, w=2.0)),
    (_box(), _box(x=4.0, y=2.0)),  # touching corners
    (_box(), _box(x=2.0 + np.sqrt(2.0), y=1.0, l=2.0, w=2.0, yaw=PI / 4)),  # corner on an edge
    (_box(), _box(x=0.5, y=0.2, l=1.0, w=0.5, yaw=0.3)),  # one inside the other
    (_box(x=0.5, y=0.2, l=1.0, w=0.5, yaw=0.3), _box()),
    (_box(), _box(l=4.0, w=2.0, yaw=PI / 2)),  # cross
    (_box(l=2.0, w=2.0), _box(l=2.0, w=2.0, yaw=PI / 4)),  # octagon (8 vertices)
    (_box(l=2.0, w=2.0, yaw=0.1), _box(x=1e-3, l=2.0, w=2.0, yaw=PI / 4 + 0.1)),
    (_box(), _box(x=1.0, yaw=PI)),  # parallel edges, shifted
    (_box(), _box(x=1.0, y=0.5, yaw=-PI)),
    (_box(yaw=PI / 2), _box(y=1.0, yaw=-PI / 2)),
    (_box(), _box(x=1.0, y=1.0, l=2.0, w=2.0)),  # colinear edges with a corner on the boundary
    (_box(), _box(x=1e-6, yaw=1e-6)),  # almost identical
    (_box(l=1e-6, w=1e-6), _box(l=1e-6, w=1e-6)),  # near-zero size, identical
    (_box(l=1e-6, w=2.0), _box()),
    (_box(l=1e-3, w=1e-3), _box(x=1e-4, l=1e-3, w=1e-3, yaw=0.5)),
    (_box(l=0.0), _box()),  # zero size
    (_box(l=0.0, w=0.0), _box(l=0.0, w=0.0)),
    (_box(h=0.0), _box()),
    (_box(), _box(x=100.0, y=-80.0)),  # far apart
    (_box(300.0, 0.0, 0.0), _box(300.7, 0.4, 0.3, yaw=0.2)),  # large coordinates
    (_box(-300.0, 300.0, 2.0, yaw=1.0), _box(-300.2, 300.1, 2.5, yaw=1.3)),
    (_box(z=0.0, h=2.0), _box(z=1.0, h=2.0)),  # half height overlap
    (_box(z=0.0, h=2.0), _box(z=2.0, h=2.0)),  # touching in z
    (_box(z=0.0, h=2.0), _box(z=0.2, h=0.5)),  # nested in z
  ]
  boxes_a = np.asarray([p[0] for p in pairs], dtype=np.float32)
  boxes_b = np.asarray([p[1] for p in pairs], dtype=np.float32)
  return boxes_a, boxes_b


def _random_pairs(rng, count, spread):
  """Random pairs, most of them overlapping: b is a small perturbation of a."""
  a = np.stack(
    [
      rng.uniform(-spread, spread, count),
      rng.uniform(-spread, spread, count),
      rng.uniform(-2, 2, count),
      rng.uniform(0.3, 6.0, count),
      rng.uniform(0.3, 3.0, count),
      rng.uniform(0.3, 3.0, count),
      rng.uniform(-PI, PI, count),
    ],
    axis=1,
  )
  b = a.copy()
  b[:, :3] += rng.normal(0.0, 1.0, (count, 3))
  b[:, 3:6] *= rng.uniform(0.5, 1.5, (count, 3))
  b[:, 6] += rng.choice([0.0, PI / 2, PI], count) + rng.normal(0.0, 0.3, count)
  # A tenth of the pairs are unrelated boxes anywhere in the scene.
  unrelated = rng.random(count) < 0.1
  b[unrelated] = a[rng.permutation(count)][unrelated]
  return a.astype(np.float32), b.astype(np.float32)


def _same_footprint_pairs(rng, count):
  """Footprints equal up to float32 rounding (yaw + k*pi/2 on squares, +-1e-6 m jitter).

  Their vertices lie on the other box's edges, where rounding puts them on
  either side: the case that breaks clipping without a tolerance.
  """
  a, _ = _random_pairs(rng, count, spread=50.0)
  square = rng.random(count) < 0.5
  a[square, 3] = a[square, 4]
  b = a.copy()
  quarter_turns = rng.integers(-2, 3, count) * PI / 2
  b[:, 6] += np.where(square, quarter_turns, rng.choice([0.0, PI, -PI], count))
  b[:, :2] += rng.normal(0.0, 1e-6, (count, 2)) * (rng.random((count, 1)) < 0.5)
  return a, b.astype(np.float32)


def _touching_pairs(rng, count):
  """Boxes sharing a line with the first one: collinear edges, contact from outside, corners.

  In a's frame, b is a slid along its length (collinear long edges), put
  against a's long side from outside, moved corner to corner, or shrunk
  inside a against one long edge; half of them are also turned by an angle
  of 1e-7 to 1e-1 rad, so edges are near-parallel and cross at a shallow
  angle. Many of them are hundreds of metres from the origin.
  """
  a, _ = _random_pairs(rng, count, spread=300.0)
  length, width = a[:, 3].astype(np.float64), a[:, 4].astype(np.float64)
  b = a.astype(np.float64)
  kind = rng.integers(0, 4, count)
  side = rng.choice([-1.0, 1.0], (count, 2))
  slide = rng.uniform(-1.0, 1.0, count)
  shrink = rng.uniform(0.2, 1.0, (count, 2))
  b[:, 3:5] = np.where((kind == 3)[:, None], shrink * a[:, 3:5], b[:, 3:5])
  kinds = [kind == 0, kind == 1, kind == 2]
  along = np.select(kinds, [slide * length, slide * length, side[:, 0] * length], slide * (length - b[:, 3]) / 2)
  across = np.select(kinds, [0.0, side[:, 1] * width, side[:, 1] * width], side[:, 1] * (width - b[:, 4]) / 2)
  cos, sin = np.cos(b[:, 6]), np.sin(b[:, 6])
  b[:, 0] += cos * along - sin * across
  b[:, 1] += sin * along + cos * across
  turned = rng.random(count) < 0.5
  b[:, 6] += turned * rng.choice([-1.0, 1.0], count) * 10.0 ** rng.uniform(-7, -1, count)
  return a, b.astype(np.float32)


@pytest.fixture(scope="module")
def box_pairs():
  rng = np.random.default_rng(0)
  hard_a, hard_b = _hard_cases()
  near_a, near_b = _random_pairs(rng, 3000, spread=50.0)
  far_a, far_b = _random_pairs(rng, 500, spread=5.0)
  far_a[:, :2] += 300.0
  far_b[:, :2] += 300.0
  same_a, same_b = _same_footprint_pairs(rng, 1000)
  touch_a, touch_b = _touching_pairs(rng, 1000)
  boxes_a = np.concatenate([hard_a, near_a, far_a, same_a, touch_a])
  boxes_b = np.concatenate([hard_b, near_b, far_b, same_b, touch_b])
  return boxes_a, boxes_b, len(hard_a)


def test_bev_and_3d_iou_match_shapely(box_pairs):
  boxes_a, boxes_b, _ = box_pairs
  ref_bev, ref_3d = shapely_check.shapely_ious(boxes_a, boxes_b)
  bev = np.asarray(iou.bev_iou_elementwise(boxes_a, boxes_b))
  iou_3d = np.asarray(iou.iou3d_elementwise(boxes_a, boxes_b))
  assert bev.dtype == np.float32 and bev.shape == (len(boxes_a),)
  assert np.all(np.isfinite(bev)) and np.all(np.isfinite(iou_3d))
  assert np.max(np.abs(bev - ref_bev)) <= TOLERANCE
  assert np.max(np.abs(iou_3d - ref_3d)) <= TOLERANCE
  # Swapping the boxes of each pair integrates over the other box's edges.
  swapped = np.asarray(iou.bev_iou_elementwise(boxes_b, boxes_a))
  assert np.max(np.abs(swapped - ref_bev)) <= TOLERANCE
  # The random set really exercises partial overlaps, not just zeros.
  assert np.sum((ref_bev > 0.05) & (ref_bev < 0.95)) > 2000


def test_hard_cases_have_the_expected_values(box_pairs):
  boxes_a, boxes_b, num_hard = box_pairs
  bev = np.asarray(iou.bev_iou_elementwise(boxes_a, boxes_b))[:num_hard]
  iou_3d = np.asarray(iou.iou3d_elementwise(boxes_a, boxes_b))[:num_hard]
  boxes_a, boxes_b = boxes_a[:num_hard], boxes_b[:num_hard]
  identical = np.all(boxes_a == boxes_b, axis=1) & (boxes_a[:, 3] > 0.1)
  np.testing.assert_allclose(bev[identical], 1.0, atol=1e-5)
  np.testing.assert_allclose(iou_3d[identical], 1.0, atol=1e-5)
  zero_size = np.any(boxes_a[:, 3:5] == 0, axis=1)
  assert np.all(bev[zero_size] == 0.0) and np.all(iou_3d[zero_size] == 0.0)
  flat = boxes_a[:, 5] == 0
  assert np.all(iou_3d[flat] == 0.0) and np.all(bev[flat] > 0.99)
  radius_a = np.hypot(boxes_a[:, 3], boxes_a[:, 4]) / 2
  radius_b = np.hypot(boxes_b[:, 3], boxes_b[:, 4]) / 2
  apart = np.hypot(*(boxes_a[:, :2] - boxes_b[:, :2]).T) > radius_a + radius_b
  assert np.any(apart) and np.all(bev[apart] == 0.0) and np.all(iou_3d[apart] == 0.0)


def test_pairwise_on_hard_cases_matches_shapely(box_pairs):
  boxes_a, boxes_b, num_hard = box_pairs
  boxes_a, boxes_b = boxes_a[:num_hard], boxes_b[:num_hard]
  ref_bev, ref_3d = shapely_check.shapely_ious(np.repeat(boxes_a, num_hard, axis=0), np.tile(boxes_b, (num_hard, 1)))
  for pairwise, reference in ((iou.bev_iou, ref_bev), (iou.iou3d, ref_3d)):
    matrix = np.asarray(pairwise(boxes_a, boxes_b))
    assert matrix.dtype == np.float32 and np.all(np.isfinite(matrix))
    np.testing.assert_allclose(matrix, reference.reshape(num_hard, num_hard), atol=TOLERANCE)


def test_iou_examples_by_hand():
  boxes_a = np.asarray([_box(), _box(), _box(z=0.0, h=2.0), _box(l=2.0, w=2.0)], np.float32)
  boxes_b = np.asarray(
    [_box(x=1.0), _box(x=2.0, yaw=PI), _box(z=1.0, h=2.0), _box(l=2.0, w=2.0, yaw=PI / 4)], np.float32
  )
  octagon = 8 * (np.sqrt(2.0) - 1)  # area of two unit-half-size squares at 45 degrees
  expected_bev = [3 / 5, 1 / 3, 1.0, octagon / (8 - octagon)]
  expected_3d = [3 / 5, 1 / 3, 1 / 3, octagon / (8 - octagon)]
  np.testing.assert_allclose(iou.bev_iou_elementwise(boxes_a, boxes_b), expected_bev, atol=1e-5)
  np.testing.assert_allclose(iou.iou3d_elementwise(boxes_a, boxes_b), expected_3d, atol=1e-5)


def test_pairwise_matches_shapely_and_is_symmetric():
  rng = np.random.default_rng(1)
  boxes_a, _ = _random_pairs(rng, 6, spread=3.0)
  boxes_b, _ = _random_pairs(rng, 6, spread=3.0)
  ref_bev, ref_3d = shapely_check.shapely_ious(np.repeat(boxes_a, 6, axis=0), np.tile(boxes_b, (6, 1)))
  for pairwise, reference in ((iou.bev_iou, ref_bev), (iou.iou3d, ref_3d)):
    matrix = np.asarray(pairwise(boxes_a, boxes_b))
    assert matrix.shape == (6, 6)
    np.testing.assert_allclose(matrix, reference.reshape(6, 6), atol=TOLERANCE)
    np.testing.assert_allclose(matrix, np.asarray(pairwise(boxes_b, boxes_a)).T, atol=1e-5)
    assert np.any(matrix > 0.05)


def test_elementwise_vmaps_over_leading_axes():
  rng = np.random.default_rng(2)
  boxes_a, boxes_b = _random_pairs(rng, 12, spread=2.0)
  boxes_a, boxes_b = boxes_a.reshape(3, 4, 7), boxes_b.reshape(3, 4, 7)
  direct = np.asarray(iou.bev_iou_elementwise(boxes_a, boxes_b))
  mapped = np.asarray(jax.vmap(iou.bev_iou_elementwise)(jnp.asarray(boxes_a), jnp.asarray(boxes_b)))
  assert direct.shape == (3, 4)
  np.testing.assert_allclose(mapped, direct, atol=1e-6)
  reference, _ = shapely_check.shapely_ious(boxes_a.reshape(-1, 7), boxes_b.reshape(-1, 7))
  np.testing.assert_allclose(direct.reshape(-1), reference, atol=TOLERANCE)


def test_bad_box_shape_raises():
  with pytest.raises(ValueError, match="iou.py.*\\(\\.\\.\\., 7\\)"):
    iou.bev_iou_elementwise(np.zeros((3, 6)), np.zeros((3, 6)))
  with pytest.raises(ValueError, match="iou.py.*\\(N, 7\\)"):
    iou.iou3d(np.zeros((2, 3, 7)), np.zeros((3, 7)))


def _greedy_nms_reference(boxes, scores, iou_threshold, score_threshold):
  """NumPy/Shapely greedy NMS (as HEAL's ``nms_rotated``): indices in descending score order."""
  polygons = shapely.polygons(geometry.box_corners(np.asarray(boxes, np.float64))[:, :4, :2])
  order = [i for i in np.argsort(-scores, kind="stable") if scores[i] > score_threshold]
  kept = []
  while order:
    best, order = order[0], order[1:]
    kept.append(best)
    if not order:
      break
    inter = shapely.area(shapely.intersection(polygons[best], polygons[order]))
    union = shapely.area(polygons[best]) + shapely.area(polygons[order]) - inter
    order = [j for j, overlap in zip(order, inter / union) if overlap <= iou_threshold]
  return kept


def test_rotated_nms_matches_greedy_reference():
  rng = np.random.default_rng(3)
  num = 64
  centres = rng.uniform(-10, 10, (8, 2))[rng.integers(0, 8, num)] + rng.normal(0, 0.8, (num, 2))
  boxes = np.concatenate(
    [
      centres,
      rng.uniform(-1, 1, (num, 1)),
      rng.uniform(3, 5, (num, 1)),
      rng.uniform(1.5, 2.2, (num, 1)),
      rng.uniform(1.4, 1.7, (num, 1)),
      rng.normal(0, 0.4, (num, 1)) + rng.choice([0, PI / 2], (num, 1)),
    ],
    axis=1,
  ).astype(np.float32)
  scores = rng.random(num).astype(np.float32)
  max_output = 16
  kept_counts = []
  for iou_threshold, score_threshold in ((0.15, -np.inf), (0.5, 0.3), (0.01, 0.0), (0.9, -np.inf)):
    expected = _greedy_nms_reference(boxes, scores, iou_threshold, score_threshold)
    kept_counts.append(len(expected))
    indices, valid = iou.rotated_nms(
      boxes, scores, iou_threshold, max_output=max_output, score_threshold=score_threshold
    )
    indices, valid = np.asarray(indices), np.asarray(valid)
    assert indices[valid].tolist() == expected[:max_output]  # truncated to the best max_output
    assert not valid[len(expected) :].any() and np.all(indices[~valid] == 0)
  assert min(kept_counts) < max_output < max(kept_counts)  # both padding and truncation happened


def test_rotated_nms_drops_nan_scores_and_keeps_top_k():
  boxes = np.asarray([_box(x=10.0 * i) for i in range(6)], np.float32)  # disjoint boxes
  scores = np.asarray([0.1, np.nan, 0.9, 0.5, 0.7, 0.3], np.float32)
  # Ranked candidates 2, 4, 3, 5, 0 (NaN dropped); only the top 3 are considered.
  indices, valid = iou.rotated_nms(boxes, scores, 0.15, max_output=4, top_k=3)
  assert np.asarray(indices).tolist() == [2, 4, 3, 0]
  assert np.asarray(valid).tolist() == [True, True, True, False]
  indices, valid = iou.rotated_nms(np.zeros((0, 7)), np.zeros(0), 0.15, max_output=3)
  assert np.asarray(indices).tolist() == [0, 0, 0] and not np.asarray(valid).any()
