"""Per-agent object visibility from instance buffers, and HEAL's BEV visibility map.

An object is visible to an agent when at least `min_pixels` pixels of the
agent's instance buffers (all its cameras together) show it. The map is
256 x 256 at 0.39 m/px in the agent frame, indexed by
`gair_jax.geometry.bev_visibility_pixel`; each visible object's BEV footprint
is painted 255 (and its centre pixel always is), the rest stays 0.
"""

from __future__ import annotations

import numpy as np

from gair_jax import geometry

MAP_SIZE = 256
MAP_RESOLUTION = 0.39


def pixel_counts(instances: list[np.ndarray], ids: np.ndarray) -> np.ndarray:
  """``(N,)`` number of pixels showing each object id over all instance buffers (value = id + 1)."""
  ids = np.asarray(ids, dtype=np.int64)
  if len(ids) == 0:
    return np.zeros(0, np.int64)
  total = np.zeros(int(ids.max()) + 2, np.int64)
  for inst in instances:
    counts = np.bincount(inst.reshape(-1).astype(np.int64), minlength=total.size)
    total += counts[: total.size]
  return total[ids + 1]


def _cell_centres() -> tuple[np.ndarray, np.ndarray]:
  """Agent-frame x (per row) and y (per column) of the map's cells, inverting the trunc mapping."""
  half = MAP_SIZE // 2 - 1
  k = half - np.arange(MAP_SIZE)  # = trunc(x / res) for row index
  x = np.where(k > 0, k + 0.5, np.where(k < 0, k - 0.5, 0.0)) * MAP_RESOLUTION
  j = np.arange(MAP_SIZE) - half  # = trunc(y / res) for column index
  y = np.where(j > 0, j + 0.5, np.where(j < 0, j - 0.5, 0.0)) * MAP_RESOLUTION
  return x, y


def bev_visibility_map(boxes_agent: np.ndarray) -> np.ndarray:
  """``(256, 256)`` uint8 map with the footprints of ``(N, 7)`` agent-frame boxes painted 255."""
  out = np.zeros((MAP_SIZE, MAP_SIZE), np.uint8)
  xs, ys = _cell_centres()
  margin = MAP_RESOLUTION / 2
  for box in np.asarray(boxes_agent, dtype=np.float64).reshape(-1, 7):
    reach = np.hypot(box[3], box[4]) / 2 + MAP_RESOLUTION
    rows = np.flatnonzero(np.abs(xs - box[0]) <= reach)
    cols = np.flatnonzero(np.abs(ys - box[1]) <= reach)
    if len(rows) and len(cols):
      px, py = np.meshgrid(xs[rows] - box[0], ys[cols] - box[1], indexing="ij")
      c, s = np.cos(box[6]), np.sin(box[6])
      inside = (np.abs(c * px + s * py) <= box[3] / 2 + margin) & (np.abs(-s * px + c * py) <= box[4] / 2 + margin)
      out[np.ix_(rows, cols)] |= np.where(inside, 255, 0).astype(np.uint8)
    r, cc = geometry.bev_visibility_pixel(box[0], box[1], MAP_RESOLUTION, MAP_SIZE)
    if 0 <= r < MAP_SIZE and 0 <= cc < MAP_SIZE:
      out[r, cc] = 255
  return out
