"""Town layout: a street grid with lanes, sidewalks, grass and building blocks.

World frame: CARLA world axes (x, y on the ground, z up), ground plane at
z = 0. Roads are infinite straight strips; "x-roads" run along the world x
axis at fixed y (`road_ys`), "y-roads" run along y at fixed x (`road_xs`).
The town spans ``[0, extent_x] x [0, extent_y]``; the blocks between roads
hold buildings (axis-aligned boxes standing on the ground).

Cross-section of a road, from its centre line outwards (each side):
two 3.5 m driving lanes, a 2.5 m parking strip, then a sidewalk.
"""

from __future__ import annotations

import dataclasses

import numpy as np

LANE_WIDTH = 3.5
LANES_PER_DIRECTION = 2
PARKING_WIDTH = 2.5
ROAD_HALF_WIDTH = LANE_WIDTH * LANES_PER_DIRECTION + PARKING_WIDTH  # 9.5 m
SIDEWALK_WIDTH = 3.0

# Albedos (linear RGB in [0, 1]).
_ASPHALT = np.array([0.20, 0.20, 0.21])
_SIDEWALK = np.array([0.58, 0.57, 0.54])
_GRASS = np.array([0.22, 0.40, 0.15])
_WHITE_MARK = np.array([0.85, 0.85, 0.82])
_YELLOW_MARK = np.array([0.85, 0.70, 0.15])
_BUILDING_PALETTE = np.array(
  [
    [0.76, 0.70, 0.58],
    [0.62, 0.33, 0.25],
    [0.60, 0.60, 0.62],
    [0.85, 0.84, 0.80],
    [0.35, 0.45, 0.56],
    [0.40, 0.37, 0.35],
    [0.80, 0.66, 0.45],
    [0.55, 0.50, 0.60],
  ]
)


@dataclasses.dataclass(frozen=True)
class Buildings:
  """Building boxes in the world frame (all arrays share the leading axis N).

  Attributes:
    centers: ``(N, 3)`` box centres (z = height / 2).
    half_sizes: ``(N, 3)`` half extents along the box's own x, y, z.
    yaws: ``(N,)`` radians about world z.
    albedos: ``(N, 3)`` facade colour.
    floor_heights: ``(N,)`` metres between window rows.
    window_spacings: ``(N,)`` metres between window columns.
  """

  centers: np.ndarray
  half_sizes: np.ndarray
  yaws: np.ndarray
  albedos: np.ndarray
  floor_heights: np.ndarray
  window_spacings: np.ndarray


@dataclasses.dataclass(frozen=True)
class Town:
  """A generated town.

  Attributes:
    road_xs: ``(Rx,)`` x of the centre lines of the roads running along y.
    road_ys: ``(Ry,)`` y of the centre lines of the roads running along x.
    extent: ``(2,)`` the town spans ``[0, extent[0]] x [0, extent[1]]``.
    buildings: the building boxes.
    texture_seed: seeds the ground's procedural noise.
  """

  road_xs: np.ndarray
  road_ys: np.ndarray
  extent: np.ndarray
  buildings: Buildings
  texture_seed: int


def make_town(rng: np.random.Generator, blocks: int) -> Town:
  """Lays out a ``blocks x blocks`` grid with varied block sizes and buildings."""
  if blocks < 1:
    raise ValueError(f"town blocks must be >= 1, got {blocks}")
  pitches_x = rng.uniform(52.0, 75.0, size=blocks)
  pitches_y = rng.uniform(52.0, 75.0, size=blocks)
  road_xs = np.concatenate([[0.0], np.cumsum(pitches_x)])
  road_ys = np.concatenate([[0.0], np.cumsum(pitches_y)])
  parts = [[] for _ in range(6)]
  margin = ROAD_HALF_WIDTH + SIDEWALK_WIDTH
  for i in range(blocks):
    for j in range(blocks):
      x0, x1 = road_xs[i] + margin, road_xs[i + 1] - margin
      y0, y1 = road_ys[j] + margin, road_ys[j + 1] - margin
      _fill_block(rng, x0, x1, y0, y1, parts)
  centers, half_sizes, yaws, albedos, floors, windows = (np.asarray(p, dtype=np.float64) for p in parts)
  buildings = Buildings(
    centers.reshape(-1, 3),
    half_sizes.reshape(-1, 3),
    yaws.reshape(-1),
    albedos.reshape(-1, 3),
    floors.reshape(-1),
    windows.reshape(-1),
  )
  return Town(road_xs, road_ys, np.array([road_xs[-1], road_ys[-1]]), buildings, int(rng.integers(0, 2**31 - 1)))


def _fill_block(rng, x0, x1, y0, y1, parts) -> None:
  """Splits one block interior into lots and puts a building on most of them."""
  if rng.uniform() < 0.12:  # a park: grass only
    return
  split_x = x1 - x0 >= y1 - y0
  length = (x1 - x0) if split_x else (y1 - y0)
  n_lots = int(rng.integers(1, 4))
  cuts = np.sort(rng.uniform(0.25, 0.75, size=n_lots - 1)) if n_lots > 1 else np.array([])
  edges = np.concatenate([[0.0], cuts, [1.0]]) * length
  for a, b in zip(edges[:-1], edges[1:]):
    if rng.uniform() < 0.1:
      continue
    n_sub = int(rng.integers(1, 3))
    sub_edges = np.linspace(0.0, 1.0, n_sub + 1)
    for c, d in zip(sub_edges[:-1], sub_edges[1:]):
      if split_x:
        lx0, lx1 = x0 + a, x0 + b
        ly0, ly1 = y0 + c * (y1 - y0), y0 + d * (y1 - y0)
      else:
        lx0, lx1 = x0 + c * (x1 - x0), x0 + d * (x1 - x0)
        ly0, ly1 = y0 + a, y0 + b
      gap = rng.uniform(0.5, 4.0, size=4)
      bx0, bx1, by0, by1 = lx0 + gap[0], lx1 - gap[1], ly0 + gap[2], ly1 - gap[3]
      if bx1 - bx0 < 4.0 or by1 - by0 < 4.0:
        continue
      height = float(np.clip(rng.gamma(3.0, 5.5), 5.0, 40.0))
      parts[0].append([(bx0 + bx1) / 2, (by0 + by1) / 2, height / 2])
      parts[1].append([(bx1 - bx0) / 2, (by1 - by0) / 2, height / 2])
      parts[2].append(0.0)
      base = _BUILDING_PALETTE[rng.integers(len(_BUILDING_PALETTE))]
      parts[3].append(np.clip(base * rng.uniform(0.85, 1.15) + rng.normal(0, 0.03, 3), 0, 1))
      parts[4].append(rng.uniform(3.0, 3.8))
      parts[5].append(rng.uniform(2.2, 3.6))


def intersection_zone(town: Town, along_x: bool, s: np.ndarray, pad: float = 0.0) -> np.ndarray:
  """Whether coordinate ``s`` along a road lies inside a crossing road (+ pad).

  Args:
    along_x: the road runs along x (so crossings are at ``road_xs``).
    s: ``(N,)`` coordinate along the road (world x if ``along_x`` else y).
  """
  crossings = town.road_xs if along_x else town.road_ys
  d = np.min(np.abs(np.asarray(s)[..., None] - crossings), axis=-1)
  return d < ROAD_HALF_WIDTH + pad


def ground_albedo(town: Town, x: np.ndarray, y: np.ndarray) -> np.ndarray:
  """Ground colour at world points.

  Args:
    x, y: ``(N,)`` world coordinates on the ground plane.

  Returns:
    ``(N, 3)`` albedo: asphalt with lane marks and crosswalks on roads,
    paving on sidewalks, grass elsewhere, all with mild procedural noise.
  """
  x = np.asarray(x, dtype=np.float64)
  y = np.asarray(y, dtype=np.float64)
  dx_all = x[:, None] - town.road_xs[None, :]  # offsets from y-roads
  dy_all = y[:, None] - town.road_ys[None, :]  # offsets from x-roads
  ix = np.argmin(np.abs(dx_all), axis=1)
  iy = np.argmin(np.abs(dy_all), axis=1)
  off_y_road = np.take_along_axis(dx_all, ix[:, None], 1)[:, 0]  # lateral offset on a y-road
  off_x_road = np.take_along_axis(dy_all, iy[:, None], 1)[:, 0]  # lateral offset on an x-road
  on_y_road = np.abs(off_y_road) < ROAD_HALF_WIDTH
  on_x_road = np.abs(off_x_road) < ROAD_HALF_WIDTH
  road = on_x_road | on_y_road
  near = np.minimum(np.abs(off_y_road), np.abs(off_x_road))
  sidewalk = ~road & (near < ROAD_HALF_WIDTH + SIDEWALK_WIDTH)

  noise = _value_noise(x, y, town.texture_seed, cell=0.7)
  out = np.empty(x.shape + (3,))
  out[:] = _GRASS * (0.8 + 0.4 * noise)[:, None]
  out[road] = _ASPHALT * (0.95 + 0.1 * noise[road])[:, None]
  tiles = (np.abs(np.mod(x, 1.5)) < 0.06) | (np.abs(np.mod(y, 1.5)) < 0.06)
  side_col = _SIDEWALK * (0.95 + 0.1 * noise)[:, None] * np.where(tiles, 0.8, 1.0)[:, None]
  out[sidewalk] = side_col[sidewalk]

  inter = on_x_road & on_y_road
  for lateral, along, on in ((off_x_road, x, on_x_road & ~inter), (off_y_road, y, on_y_road & ~inter)):
    a = np.abs(lateral)
    centre = on & (a < 0.2)
    lane_sep = on & (np.abs(a - LANE_WIDTH) < 0.08) & (np.mod(along, 9.0) < 3.0)
    edge = on & (np.abs(a - LANE_WIDTH * LANES_PER_DIRECTION) < 0.1)
    out[centre & (a > 0.06)] = _YELLOW_MARK
    out[lane_sep | edge] = _WHITE_MARK
  # Zebra crosswalks just before each intersection.
  for lateral, cross_off, on in ((off_x_road, off_y_road, on_x_road), (off_y_road, off_x_road, on_y_road)):
    c = np.abs(cross_off)
    zebra = (
      on
      & (c > ROAD_HALF_WIDTH + 0.5)
      & (c < ROAD_HALF_WIDTH + 3.5)
      & (np.abs(lateral) < LANE_WIDTH * LANES_PER_DIRECTION)
      & (np.mod(lateral, 1.2) < 0.6)
    )
    out[zebra] = _WHITE_MARK * 0.95
  return out


def _value_noise(x, y, seed: int, cell: float) -> np.ndarray:
  """Deterministic blocky noise in [0, 1] from hashed integer cell coordinates."""
  ix = np.floor(x / cell).astype(np.int64)
  iy = np.floor(y / cell).astype(np.int64)
  h = (ix * 73856093) ^ (iy * 19349663) ^ (seed * 83492791)
  h = (h ^ (h >> 13)) * 1274126177
  h = h ^ (h >> 16)
  return (h & 0xFFFF).astype(np.float64) / 65535.0
