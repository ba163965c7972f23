"""Post-processing on hand-made head outputs, and the evaluate command end to end."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from gair_jax import postprocess
from gair_jax.models import anchors as anchors_lib

# A 16 x 16 cell grid of 1.6 m over [-12.8, 12.8]^2, anchors at yaw 0 and 90 deg.
CELL = 1.6
GRID = 16
SETTINGS = postprocess.PostprocessSettings(
    score_threshold=0.2, nms_threshold=0.15, max_extent=6.0,
    detection_range=(-12.8, -12.8, -3.0, 12.8, 12.8, 1.0), top_k=64, max_detections=16)
GT_BOXES = np.array([
    [3.1, -4.2, -0.9, 4.2, 1.8, 1.5, 0.3],
    [-6.0, 5.5, -1.1, 3.9, 1.7, 1.6, 1.9],
    [8.4, 8.0, -1.0, 4.5, 1.9, 1.7, -2.6],
], np.float32)


def _anchors():
  """``(GRID, GRID, 2, 7)`` anchors, rows along y and columns along x as ``make_anchors``."""
  centres = -12.8 + CELL * (np.arange(GRID) + 0.5)
  gy, gx, yaw = np.meshgrid(centres, centres, np.deg2rad([0.0, 90.0]), indexing='ij')
  size = np.broadcast_to(np.array([-1.0, 3.9, 1.6, 1.56]), gx.shape + (4,))
  return jnp.asarray(np.concatenate([gx[..., None], gy[..., None], size, yaw[..., None]], -1), jnp.float32)


def _perfect_outputs(anchors, boxes):
  """Head outputs ``(1, GRID, GRID, 2, ...)`` that encode ``boxes`` exactly at their nearest anchors.

  Each box is written into the anchor at its cell whose yaw is closest (mod pi)
  and also, with a lower score, into a neighbour cell, so NMS has duplicates to
  remove; every other anchor has logit -8.
  """
  logits = np.full(anchors.shape[:3], -8.0, np.float32)
  reg = np.zeros(anchors.shape, np.float32)
  dir_logits = np.zeros(anchors.shape[:3] + (2,), np.float32)
  for box in boxes:
    row, col = (int(np.clip((v + 12.8) // CELL, 0, GRID - 1)) for v in (box[1], box[0]))
    yaw_mod = box[6] % np.pi
    slot = int(min(yaw_mod, np.pi - yaw_mod) > np.pi / 4)
    neighbour = col + 1 if col + 1 < GRID else col - 1
    for (r, c), logit in (((row, col), 6.0), ((row, neighbour), 2.0)):
      anchor = anchors[r, c, slot]
      reg[r, c, slot] = np.asarray(anchors_lib.encode_boxes(jnp.asarray(box), anchor))
      bin_index = int(anchors_lib.direction_bin(jnp.asarray(box[6])))
      dir_logits[r, c, slot, bin_index] = 3.0
      logits[r, c, slot] = logit
  return {'cls_logits': jnp.asarray(logits)[None], 'reg': jnp.asarray(reg)[None],
          'dir_logits': jnp.asarray(dir_logits)[None]}


@pytest.fixture(scope='module')
def perfect_detections():
  anchors = _anchors()
  outputs = _perfect_outputs(anchors, GT_BOXES)
  return {k: np.asarray(v[0]) for k, v in postprocess.postprocess(outputs, anchors, SETTINGS).items()}


def test_postprocess_recovers_encoded_boxes(perfect_detections):
  det = perfect_detections
  assert det['boxes'].shape == (SETTINGS.max_detections, 7)
  # Each box was written twice (logits 6 and 2); NMS keeps one copy of each.
  assert det['mask'].sum() == len(GT_BOXES)
  kept = det['boxes'][det['mask']]
  np.testing.assert_allclose(det['scores'][det['mask']], 1 / (1 + np.exp(-6.0)), rtol=1e-5)
  for box in GT_BOXES:
    match = np.argmin(np.linalg.norm(kept[:, :2] - box[:2], axis=-1))
    np.testing.assert_allclose(kept[match, :6], box[:6], atol=1e-4)
    yaw_error = (kept[match, 6] - box[6] + np.pi) % (2 * np.pi) - np.pi
    assert abs(yaw_error) < 1e-4
  assert not det['boxes'][~det['mask']].any()


def test_postprocess_drops_large_low_and_out_of_range_boxes():
  anchors = _anchors()
  bad = np.array([
      [0.0, 0.0, -1.0, 7.0, 1.8, 1.5, 0.0],     # x extent 7 m > 6 m
      [0.0, 6.0, -2.9, 4.0, 1.8, 1.5, 0.0],     # bottom at -3.65 m, below z_min
      [13.4, 0.0, -1.0, 4.0, 1.8, 1.5, 0.0],    # centre beyond x_max = 12.8
      [12.7, -8.0, -1.0, 4.0, 1.8, 1.5, 0.0],   # centre inside (corners outside): kept
  ], np.float32)
  outputs = _perfect_outputs(anchors, bad)
  det = {k: np.asarray(v[0]) for k, v in postprocess.postprocess(outputs, anchors, SETTINGS).items()}
  kept = det['boxes'][det['mask']]
  assert len(kept) == 1
  np.testing.assert_allclose(kept[0, :2], [12.7, -8.0], atol=1e-4)
