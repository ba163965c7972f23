"""Town layout: two families of streets at any heading, parking lots, trees and buildings.

World frame: CARLA world axes (x, y on the ground, z up), ground plane at
z = 0. The town spans the square ``[0, extent] x [0, extent]``.

Streets come in two families: every street of family 0 runs at one heading
(drawn uniformly per town), every street of family 1 at that heading plus
90 deg plus a skew of 20 to 40 deg either way, so junctions are angled and no
street need follow a world axis. About half the streets bend: a street's
centre line is a straight base line plus a sine of 3 to 7 m amplitude across
it (`Road`). Streets of one family never meet; every street of one family
crosses every street of the other (`Crossing`).

Cross-section of a street, from its centre line outwards (each side): two
3.5 m driving lanes, a 2.5 m parking strip, then a 3 m sidewalk. Beyond the
sidewalks lie parking lots with angled stalls (`ParkingLot`, some under a
carport roof that hides their cars from above, most open ones behind a hedge
that hides them from the street's cameras), street trees whose canopies
overhang the parking strip, and buildings aligned with the nearest street;
what is left is grass.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

LANE_WIDTH = 3.5
LANES_PER_DIRECTION = 2
PARKING_WIDTH = 2.5
ROAD_HALF_WIDTH = LANE_WIDTH * LANES_PER_DIRECTION + PARKING_WIDTH  # 9.5 m
SIDEWALK_WIDTH = 3.0
CURB = ROAD_HALF_WIDTH + SIDEWALK_WIDTH  # 12.5 m: where the sidewalk ends
ROAD_MARGIN = 25.0  # streets (and their traffic) run this far beyond the town square
LOT_DEPTH = 7.0  # m across a parking lot (one row of stalls)
STALL_WIDTH = 2.7  # m between stall lines, across the stall
CARPORT_MIN_CLEARANCE = 2.5  # m under a carport roof (taller than any parked class)
CANOPY_MIN_CLEARANCE = 3.6  # m under a tree canopy (taller than any vehicle class)
LOT_TRIES_PER_SIDE = 5  # places tried for a lot along each side of a street (most find free ground)
COVERED_LOT_SHARE = 0.4  # of the lots, the share under a carport roof
HEDGED_LOT_SHARE = 0.8  # of the open (uncovered) lots, the share behind a hedge
HEDGE_HEIGHT = (1.9, 2.4)  # m: above a car's roof cameras (about 1.65 m), below a van's
HEDGE_GAP = 4.0  # m: the driveway through a hedge

# Prop kinds (`Props.kind`), also the renderer's styling classes.
FOLIAGE = 2
STRUCTURE = 3

# Albedos (linear RGB in [0, 1]).
_ASPHALT = np.array([0.20, 0.20, 0.21])
_LOT_ASPHALT = np.array([0.25, 0.25, 0.25])
_SIDEWALK = np.array([0.58, 0.57, 0.54])
_GRASS = np.array([0.22, 0.40, 0.15])
_WHITE_MARK = np.array([0.85, 0.85, 0.82])
_YELLOW_MARK = np.array([0.85, 0.70, 0.15])
_FOLIAGE = np.array([0.13, 0.30, 0.10])
_BARK = np.array([0.28, 0.20, 0.13])
_CARPORT = np.array([0.55, 0.56, 0.58])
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
class Road:
  """One street: centre line ``c(s) = origin + s * t + amplitude * sin(k * s + phase) * n``.

  ``t = (cos heading, sin heading)`` is the base direction, ``n`` its left
  normal and ``k = 2 pi / wavelength``; ``s`` (m) is the coordinate along the
  base line (arc length along a straight street, within 1.5 % of it along a bent one).

  Attributes:
    origin: ``(2,)`` world xy of ``s = 0`` on the base line.
    heading: radians of the base direction.
    amplitude, wavelength, phase: the bend (amplitude 0: straight).
    family: 0 or 1; streets of one family are parallel and never meet.
    s_range: ``(2,)`` the interval of ``s`` the street exists on (the town square plus `ROAD_MARGIN`).
    s_town: ``(2,)`` the part of ``s_range`` inside the town square.
  """

  origin: np.ndarray
  heading: float
  amplitude: float
  wavelength: float
  phase: float
  family: int
  s_range: np.ndarray
  s_town: np.ndarray

  @property
  def base_axes(self) -> tuple[np.ndarray, np.ndarray]:
    """Unit base direction ``t`` and its left normal ``n``, ``(2,)`` each."""
    t = np.array([np.cos(self.heading), np.sin(self.heading)])
    return t, np.array([-t[1], t[0]])

  def frame(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre point ``(N, 2)``, unit tangent ``(N, 2)`` and left normal ``(N, 2)`` at ``s`` ``(N,)``."""
    s = np.asarray(s, dtype=np.float64).reshape(-1)
    t, n = self.base_axes
    k = 2 * np.pi / self.wavelength
    bend = self.amplitude * np.sin(k * s + self.phase)
    slope = self.amplitude * k * np.cos(k * s + self.phase)
    point = self.origin + s[:, None] * t + bend[:, None] * n
    tangent = t + slope[:, None] * n
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    return point, tangent, np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)

  def stretch(self, s) -> np.ndarray:
    """``(N,)`` metres of centre line per metre of ``s``."""
    k = 2 * np.pi / self.wavelength
    return np.hypot(1.0, self.amplitude * k * np.cos(k * np.asarray(s, dtype=np.float64) + self.phase))

  def local(self, x, y) -> tuple[np.ndarray, np.ndarray]:
    """Street coordinates of world ground points ``(N,)``: ``s`` of the nearest centre point and the
    signed distance from it along the normal (positive on the left), exact to millimetres within 20 m."""
    # Constants as Python floats: float32 points (the renderer's shading) stay float32, float64 ones float64.
    (t0, t1), (n0, n1) = (map(float, axis) for axis in self.base_axes)
    x, y = np.asarray(x), np.asarray(y)
    if x.dtype != np.float32:
      x, y = x.astype(np.float64), y.astype(np.float64)
    dx = x - float(self.origin[0])
    dy = y - float(self.origin[1])
    s = dx * t0 + dy * t1
    lateral = dx * n0 + dy * n1
    if self.amplitude == 0.0:
      return s, lateral
    k, amplitude, phase = 2 * np.pi / self.wavelength, float(self.amplitude), float(self.phase)
    # One Newton step on d/ds |p - c(s)|^2 = 0 from the base-line foot point.
    off = lateral - amplitude * np.sin(k * s + phase)
    slope = amplitude * k * np.cos(k * s + phase)
    s = s + off * slope / (1.0 + slope**2)
    off = lateral - amplitude * np.sin(k * s + phase)
    slope = amplitude * k * np.cos(k * s + phase)
    return s, off / np.sqrt(1.0 + slope**2)


@dataclasses.dataclass(frozen=True)
class Crossing:
  """Where street `road` meets street `other`: at ``s`` along `road`, at an angle whose sine is `sin_angle`."""

  road: int
  other: int
  s: float
  sin_angle: float

  def clearance(self, pad: float = 0.0, reach: float = 0.0) -> float:
    """Distance along `road` from the crossing beyond which a point up to `reach` from this street's centre
    line (either side, so the acute corner too) stays out of the other street's carriageway (+ pad)."""
    cot = np.sqrt(max(1.0 - self.sin_angle**2, 0.0)) / self.sin_angle
    return (ROAD_HALF_WIDTH + pad) / self.sin_angle + reach * cot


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
class Props:
  """Boxes other than buildings and vehicles: tree trunks and canopies, carport roofs and posts (world frame).

  Attributes:
    centers, half_sizes: ``(N, 3)``; yaws: ``(N,)`` rad; albedos: ``(N, 3)``.
    kind: ``(N,)`` int, `FOLIAGE` or `STRUCTURE` (the renderer's styling).
  """

  centers: np.ndarray
  half_sizes: np.ndarray
  yaws: np.ndarray
  albedos: np.ndarray
  kind: np.ndarray

  @property
  def boxes(self) -> np.ndarray:
    """``(N, 7)`` world boxes ``(x, y, z, l, w, h, yaw)``."""
    return np.concatenate([self.centers, 2 * self.half_sizes, self.yaws[:, None]], axis=1).reshape(-1, 7)


@dataclasses.dataclass(frozen=True)
class ParkingLot:
  """A one-row lot beside a street, its stalls at `stall_angle` to the street.

  Lot frame: origin at `center`, u along the street (`yaw`), v away from it.

  Attributes:
    center: ``(2,)`` world xy; yaw: rad of its u axis; length: m along u (depth is `LOT_DEPTH`).
    stall_angle: rad between u and a stall's long axis (in (0, pi)).
    covered: a carport roof hides it from above.
  """

  center: np.ndarray
  yaw: float
  length: float
  stall_angle: float
  covered: bool

  def to_local(self, x, y) -> tuple[np.ndarray, np.ndarray]:
    """Lot-frame ``(u, v)`` of world ground points ``(N,)``."""
    c, s = np.cos(self.yaw), np.sin(self.yaw)
    dx, dy = np.asarray(x) - self.center[0], np.asarray(y) - self.center[1]
    return c * dx + s * dy, -s * dx + c * dy

  def to_world(self, u, v) -> np.ndarray:
    """World xy ``(N, 2)`` of lot-frame points ``(N,)``."""
    c, s = np.cos(self.yaw), np.sin(self.yaw)
    u, v = np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64)
    return np.stack([self.center[0] + c * u - s * v, self.center[1] + s * u + c * v], axis=-1)


@dataclasses.dataclass(frozen=True)
class Town:
  """A generated town.

  Attributes:
    roads: the streets (`Road`).
    crossings: every `Crossing`, once per street that meets it (both directions).
    extent: ``(2,)`` the town spans ``[0, extent[0]] x [0, extent[1]]``.
    buildings: the building boxes.
    props: tree and carport boxes.
    lots: the parking lots.
    texture_seed: seeds the ground's procedural noise.
  """

  roads: tuple
  crossings: tuple
  extent: np.ndarray
  buildings: Buildings
  props: Props
  lots: tuple
  texture_seed: int

  def crossings_of(self, road: int) -> list[Crossing]:
    return [c for c in self.crossings if c.road == road]

  @functools.cached_property
  def reach_cells(self) -> _ReachCells | None:
    """The cells within reach of each street and lot (`_ReachCells`), built once per town; None when the town
    has more streets and lots than one uint64 has bits."""
    return _ReachCells.of(self)


_CELL = 8.0  # m: side of a `_ReachCells` cell
_CELL_MARGIN = 120.0  # m: the cell grid extends this far beyond the town square


def _street_reach(road: Road) -> float:
  """How far from a street's base line its paint and sidewalks can lie (m)."""
  return CURB + 3.5 + road.amplitude


def _lot_reach(lot: ParkingLot) -> float:
  """How far from a lot's centre (per axis) its asphalt can lie (m)."""
  return float(np.hypot(lot.length / 2, LOT_DEPTH / 2))


@dataclasses.dataclass(frozen=True)
class _ReachCells:
  """A coarse world grid whose cells know which streets and lots may reach them: `ground_albedo` then tests a
  point only against those, with the same exact test as before, so the colours are the same.

  Attributes:
    origin: ``(2,)`` world xy of cell (0, 0)'s corner; cells are `_CELL` m squares indexed ``[ix, iy]``.
    bits: ``(Nx, Ny)`` uint64; bit ``r`` set where street ``r`` may reach the cell, bit ``len(roads) + l``
      where lot ``l`` may; a point off the grid is tested against every street and lot.
  """

  origin: np.ndarray
  bits: np.ndarray

  @classmethod
  def of(cls, town: Town) -> _ReachCells | None:
    if len(town.roads) + len(town.lots) > 64:
      return None
    origin = np.full(2, -_CELL_MARGIN)
    shape = np.ceil((np.asarray(town.extent) + 2 * _CELL_MARGIN) / _CELL).astype(int)
    cx = origin[0] + (np.arange(shape[0]) + 0.5) * _CELL
    cy = origin[1] + (np.arange(shape[1]) + 0.5) * _CELL
    gx, gy = np.meshgrid(cx, cy, indexing="ij")
    half_diagonal = _CELL * np.sqrt(0.5)
    bits = np.zeros(tuple(shape), np.uint64)
    for r, road in enumerate(town.roads):
      normal = road.base_axes[1]
      distance = np.abs(normal[0] * gx + normal[1] * gy - normal @ road.origin)
      bits |= (distance < _street_reach(road) + half_diagonal).astype(np.uint64) << np.uint64(r)
    for k, lot in enumerate(town.lots):
      near = (np.abs(gx - lot.center[0]) < _lot_reach(lot) + _CELL / 2) & (
        np.abs(gy - lot.center[1]) < _lot_reach(lot) + _CELL / 2
      )
      bits |= near.astype(np.uint64) << np.uint64(len(town.roads) + k)
    return cls(origin, bits)

  def lookup(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``(N,)`` uint64 bits of the cells of world points ``(N,)`` (every bit set off the grid)."""
    i = np.floor((x - self.origin[0]) * (1.0 / _CELL)).astype(np.int64)
    j = np.floor((y - self.origin[1]) * (1.0 / _CELL)).astype(np.int64)
    on = (i >= 0) & (j >= 0) & (i < self.bits.shape[0]) & (j < self.bits.shape[1])
    out = np.full(i.shape, np.uint64(2**64 - 1))
    out[on] = self.bits[i[on], j[on]]
    return out


def make_town(rng: np.random.Generator, blocks: int) -> Town:
  """Lays out a town about ``blocks`` street pitches (52-75 m) on a side: streets, lots, trees, buildings."""
  if blocks < 1:
    raise ValueError(f"town blocks must be >= 1, got {blocks}")
  side = float(np.sum(rng.uniform(52.0, 75.0, size=blocks)))
  extent = np.array([side, side])
  heading0 = rng.uniform(0.0, np.pi)
  skew = rng.choice([-1.0, 1.0]) * np.deg2rad(rng.uniform(20.0, 40.0))
  roads = []
  for family, heading in enumerate((heading0, heading0 + np.pi / 2 + skew)):
    roads.extend(_family_roads(rng, family, heading, side))
  crossings = _crossings(roads)
  texture_seed = int(rng.integers(0, 2**31 - 1))
  occupancy = _Occupancy(roads, side)
  lots = _place_lots(rng, roads, occupancy)
  props = _props(rng, roads, crossings, lots)
  buildings = _place_buildings(rng, roads, occupancy, side)
  return Town(tuple(roads), tuple(crossings), extent, buildings, props, tuple(lots), texture_seed)


def _family_roads(rng, family: int, heading: float, side: float) -> list[Road]:
  """Parallel streets at `heading`, 52-75 m apart, covering the town square."""
  t = np.array([np.cos(heading), np.sin(heading)])
  n = np.array([-t[1], t[0]])
  corners = np.array([[0, 0], [side, 0], [0, side], [side, side]], dtype=np.float64)
  centre = np.full(2, side / 2)
  across = (corners - centre) @ n
  offsets = []
  off = across.min() + rng.uniform(5.0, 40.0)
  while off < across.max() - 5.0:
    offsets.append(off)
    off += rng.uniform(52.0, 75.0)
  roads = []
  for off in offsets:
    origin = centre + off * n
    s_town = _chord(origin, t, side, 0.0)
    if s_town is None or s_town[1] - s_town[0] < 40.0:  # a corner clipped by a street: leave it to the blocks
      continue
    bent = rng.uniform() < 0.5
    roads.append(
      Road(
        origin=origin,
        heading=float(heading),
        amplitude=float(rng.uniform(3.0, 7.0)) if bent else 0.0,
        wavelength=float(rng.uniform(160.0, 260.0)),
        phase=float(rng.uniform(0, 2 * np.pi)),
        family=family,
        s_range=np.array([s_town[0] - ROAD_MARGIN, s_town[1] + ROAD_MARGIN]),
        s_town=s_town,
      )
    )
  return roads


def _chord(origin, t, side: float, margin: float) -> np.ndarray | None:
  """``(2,)`` interval of s where ``origin + s t`` lies in the square ``[-margin, side + margin]^2``, or None."""
  lo, hi = -np.inf, np.inf
  for axis in range(2):
    if abs(t[axis]) < 1e-9:
      if not -margin <= origin[axis] <= side + margin:
        return None
      continue
    a, b = (-margin - origin[axis]) / t[axis], (side + margin - origin[axis]) / t[axis]
    lo, hi = max(lo, min(a, b)), min(hi, max(a, b))
  return np.array([lo, hi]) if hi - lo > 1.0 else None


def _crossings(roads: list[Road]) -> list[Crossing]:
  """Every meeting of two streets of different families, found by sampling one centre line every metre."""
  out = []
  for i, a in enumerate(roads):
    s = np.arange(a.s_range[0] - 40.0, a.s_range[1] + 40.0, 1.0)
    point, tangent, _ = a.frame(s)
    for j, b in enumerate(roads):
      if b.family == a.family:
        continue
      sb, lat = b.local(point[:, 0], point[:, 1])
      flips = np.flatnonzero((np.sign(lat[:-1]) != np.sign(lat[1:])) & (np.abs(lat[:-1]) < 5.0))
      for f in flips:
        frac = lat[f] / (lat[f] - lat[f + 1])
        s_cross = s[f] + frac
        if not (b.s_range[0] - 20.0 <= sb[f] <= b.s_range[1] + 20.0):
          continue
        _, tb, _ = b.frame([sb[f]])
        sin_angle = abs(tangent[f, 0] * tb[0, 1] - tangent[f, 1] * tb[0, 0])
        out.append(Crossing(i, j, float(s_cross), float(max(sin_angle, 0.2))))
  return out


def near_crossing(town_crossings: list[Crossing], s: np.ndarray, pad: float, reach: float = 0.0) -> np.ndarray:
  """``(N,)`` bool: coordinates ``s`` along one street where a point up to `reach` from its centre line
  could lie within a crossing street's carriageway (+ pad)."""
  s = np.asarray(s, dtype=np.float64)
  out = np.zeros(s.shape, bool)
  for c in town_crossings:
    out |= np.abs(s - c.s) < c.clearance(pad, reach)
  return out


class _Occupancy:
  """1 m raster of the town square (plus a margin): True where something already stands or a street runs."""

  RES = 1.0
  PAD = 30.0

  def __init__(self, roads: list[Road], side: float):
    n = int(np.ceil((side + 2 * self.PAD) / self.RES))
    centres = -self.PAD + (np.arange(n) + 0.5) * self.RES
    gx, gy = np.meshgrid(centres, centres, indexing="ij")
    taken = np.zeros(gx.size, bool)
    nearest = np.full(gx.size, np.inf)
    heading = np.zeros(gx.size)
    for road in roads:
      s, lat = road.local(gx.ravel(), gy.ravel())
      taken |= np.abs(lat) < CURB + 0.5
      closer = np.abs(lat) < nearest
      _, tangent, _ = road.frame(s[closer])
      heading[closer] = np.arctan2(tangent[:, 1], tangent[:, 0])
      nearest[closer] = np.abs(lat[closer])
    self.taken = taken.reshape(n, n)
    self.heading = heading.reshape(n, n)

  def _cells(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    idx = np.floor((xy + self.PAD) / self.RES).astype(np.int64)
    ok = np.all((idx >= 0) & (idx < self.taken.shape[0]), axis=1)
    return idx[:, 0], idx[:, 1], ok

  def free(self, xy: np.ndarray) -> bool:
    """Whether every world point ``(N, 2)`` lies on a free cell inside the raster."""
    i, j, ok = self._cells(xy)
    return bool(ok.all()) and not bool(self.taken[i, j].any())

  def nearest_road_heading(self, xy: np.ndarray) -> float:
    """Heading (rad) of the street nearest to one world point ``(2,)`` (at 1 m resolution)."""
    i, j, _ = self._cells(np.asarray(xy, dtype=np.float64).reshape(1, 2))
    return float(self.heading[min(i[0], self.heading.shape[0] - 1), min(j[0], self.heading.shape[1] - 1)])

  def take(self, xy: np.ndarray) -> None:
    i, j, ok = self._cells(xy)
    self.taken[i[ok], j[ok]] = True


def _rect_points(center, yaw: float, half_u: float, half_v: float, step: float = 0.5) -> np.ndarray:
  """World points ``(N, 2)`` on a grid over a yawed rectangle, its edges included."""
  u = np.linspace(-half_u, half_u, max(2, int(np.ceil(2 * half_u / step)) + 1))
  v = np.linspace(-half_v, half_v, max(2, int(np.ceil(2 * half_v / step)) + 1))
  uu, vv = np.meshgrid(u, v, indexing="ij")
  c, s = np.cos(yaw), np.sin(yaw)
  return np.stack([center[0] + c * uu - s * vv, center[1] + s * uu + c * vv], axis=-1).reshape(-1, 2)


def _place_lots(rng, roads: list[Road], occupancy: _Occupancy) -> list[ParkingLot]:
  """A few one-row lots just beyond the sidewalks, on free ground; about 60 % under a carport."""
  lots = []
  for road in roads:
    for side in (1.0, -1.0):
      for _ in range(LOT_TRIES_PER_SIDE):
        length = float(rng.uniform(16.0, 32.0))
        s = float(rng.uniform(road.s_town[0] + 10.0, road.s_town[1] - 10.0))
        if rng.uniform() < 0.2:
          continue
        point, tangent, normal = road.frame([s])
        center = point[0] + side * (CURB + 1.5 + LOT_DEPTH / 2) * normal[0]
        yaw = float(np.arctan2(tangent[0, 1], tangent[0, 0]) + (0.0 if side > 0 else np.pi))
        footprint = _rect_points(center, yaw, length / 2 + 0.3, LOT_DEPTH / 2)
        if not occupancy.free(footprint):
          continue
        occupancy.take(_rect_points(center, yaw, length / 2 + 2.0, LOT_DEPTH / 2 + 2.0))
        angle = np.deg2rad(rng.uniform(40.0, 65.0))
        lots.append(
          ParkingLot(
            center,
            yaw,
            length,
            float(angle if rng.uniform() < 0.5 else np.pi - angle),
            rng.uniform() < COVERED_LOT_SHARE,
          )
        )
  return lots


def _props(rng, roads, crossings, lots) -> Props:
  """Carport roofs and posts over covered lots, hedges in front of most open lots, and street trees whose
  canopies overhang the parking strip."""
  rows = []  # (centre (3,), half (3,), yaw, albedo (3,), kind)
  for lot in lots:
    if not lot.covered:
      if rng.uniform() < HEDGED_LOT_SHARE:
        rows.extend(_hedge(rng, lot))
      continue
    bottom = float(rng.uniform(CARPORT_MIN_CLEARANCE + 0.2, 3.1))
    albedo = np.clip(_CARPORT * rng.uniform(0.8, 1.2) + rng.normal(0, 0.02, 3), 0, 1)
    half_u, half_v = lot.length / 2 + 0.4, LOT_DEPTH / 2 + 0.4
    rows.append(([*lot.center, bottom + 0.12], [half_u, half_v, 0.12], lot.yaw, albedo, STRUCTURE))
    for su in (-1, 1):
      for sv in (-1, 1):
        xy = lot.to_world(su * (lot.length / 2 + 0.25), sv * (LOT_DEPTH / 2 + 0.25))
        rows.append(([*xy, bottom / 2], [0.12, 0.12, bottom / 2], lot.yaw, albedo * 0.8, STRUCTURE))
  for r, road in enumerate(roads):
    mine = [c for c in crossings if c.road == r]
    for side in (1.0, -1.0):
      s = road.s_town[0] + rng.uniform(0.0, 10.0)
      while s < road.s_town[1]:
        if (
          rng.uniform() < 0.45
          and not near_crossing(mine, [s], pad=SIDEWALK_WIDTH + 1.0, reach=ROAD_HALF_WIDTH + 1.2)[0]
        ):
          point, _, normal = road.frame([s])
          trunk = point[0] + side * (ROAD_HALF_WIDTH + 0.9) * normal[0]
          half = float(rng.uniform(2.2, 3.2))
          canopy_xy = trunk - side * 0.6 * normal[0]
          if not _in_lot(lots, trunk):
            bottom = float(rng.uniform(CANOPY_MIN_CLEARANCE, 4.6))
            height = float(rng.uniform(2.5, 4.0))
            green = np.clip(_FOLIAGE * rng.uniform(0.8, 1.25) + rng.normal(0, 0.02, 3), 0, 1)
            yaw = float(rng.uniform(0, np.pi / 2))
            rows.append(([*trunk, bottom / 2 + 0.3], [0.2, 0.2, bottom / 2 + 0.3], yaw, _BARK, FOLIAGE))
            rows.append(([*canopy_xy, bottom + height / 2], [half, half, height / 2], yaw, green, FOLIAGE))
        s += rng.uniform(12.0, 24.0)
  if not rows:
    return Props(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0, np.int64))
  centers, halves, yaws, albedos, kinds = zip(*rows)
  return Props(
    np.array(centers, dtype=np.float64),
    np.array(halves, dtype=np.float64),
    np.array(yaws, dtype=np.float64),
    np.array(albedos, dtype=np.float64),
    np.array(kinds, dtype=np.int64),
  )


def _hedge(rng, lot: ParkingLot) -> list[tuple]:
  """Hedge boxes around an open lot's street side (between the sidewalk and the lot, with a driveway gap) and
  its two short ends: taller than a car's roof cameras, so the parked cars behind them are seen from above,
  through the gap or from behind the lot only."""
  height = float(rng.uniform(*HEDGE_HEIGHT))
  half_length = lot.length / 2 + 0.5
  gap = float(rng.uniform(-half_length + 4.0, half_length - 4.0))  # the driveway's centre along the lot
  green = np.clip(_FOLIAGE * rng.uniform(0.9, 1.3) + rng.normal(0, 0.02, 3), 0, 1)
  v = -(LOT_DEPTH / 2 + 0.75)  # in the 1.5 m strip between the sidewalk and the lot
  rows = []
  for u0, u1 in ((-half_length, gap - HEDGE_GAP / 2), (gap + HEDGE_GAP / 2, half_length)):
    xy = lot.to_world((u0 + u1) / 2, v)
    rows.append(([*xy, height / 2], [(u1 - u0) / 2, 0.4, height / 2], lot.yaw, green, FOLIAGE))
  # And along both short ends, from behind the front hedge (boxes that overlap would tie in depth) to the far side.
  v0, v1 = v + 0.4, LOT_DEPTH / 2
  for end in (-1.0, 1.0):
    xy = lot.to_world(end * half_length, (v0 + v1) / 2)
    rows.append(([*xy, height / 2], [0.4, (v1 - v0) / 2, height / 2], lot.yaw, green, FOLIAGE))
  return rows


def _in_lot(lots, xy: np.ndarray) -> bool:
  for lot in lots:
    u, v = lot.to_local(xy[0], xy[1])
    if abs(u) < lot.length / 2 + 1.0 and abs(v) < LOT_DEPTH / 2 + 1.0:
      return True
  return False


def _frontage(rng, roads: list[Road]) -> list[tuple[np.ndarray, float, np.ndarray, np.ndarray]]:
  """Building plots lining both sides of every street: ``(centre (2,), yaw, half sizes (2,), front-face
  midpoint (2,))``, front faces
  2.2-4.5 m behind the sidewalk, 10-30 m wide, 10-24 m deep, 1-6 m apart."""
  plots = []
  for road in roads:
    for side in (1.0, -1.0):
      s = road.s_town[0] + rng.uniform(0.0, 8.0)
      while s < road.s_town[1]:
        width, depth = rng.uniform(10.0, 30.0), rng.uniform(10.0, 24.0)
        point, tangent, normal = road.frame([s + width / 2])
        front = point[0] + side * (CURB + rng.uniform(2.2, 4.5)) * normal[0]
        center = front + side * depth / 2 * normal[0]
        yaw = float(np.arctan2(tangent[0, 1], tangent[0, 0]))
        plots.append((center, yaw, np.array([width / 2, depth / 2]), front))
        s += width + rng.uniform(1.0, 6.0)
  return plots


def _place_buildings(rng, roads: list[Road], occupancy: _Occupancy, side: float) -> Buildings:
  """Buildings lining the streets, then on the free ground left (each aligned with its nearest street), all
  inside the town square; about 1 in 8 plots is left as grass."""
  parts = [[] for _ in range(6)]
  attempts = int(0.05 * side * side)
  fill_centers = rng.uniform(0.0, side, size=(attempts, 2))
  late = np.arange(attempts)[:, None] / attempts  # big buildings first, smaller ones fill the gaps
  fill_halves = rng.uniform(4.0, np.array([16.0, 12.0]) - np.array([10.0, 7.0]) * late)
  plots = _frontage(rng, roads)
  plots += [(c, None, h, None) for c, h in zip(fill_centers, fill_halves)]
  gaps = rng.uniform(0.5, 2.0, size=(len(plots), 2))
  parks = rng.uniform(size=len(plots)) < 0.12  # the plot stays grass
  for k, (center, yaw, half, front) in enumerate(plots):
    frontage = front is not None
    if frontage:  # shrink a street plot toward its front face until it fits (corners, narrow blocks)
      for shrink in (1.0, 0.7, 0.5):
        h = half * shrink
        c = front + (center - front) * shrink
        if occupancy.free(_rect_points(c, yaw, h[0] + 0.5, h[1] + 0.5, step=1.0)):
          center, half = c, h
          break
      else:
        continue
    if not (0.0 <= center[0] <= side and 0.0 <= center[1] <= side) or not occupancy.free(center[None]):
      continue
    if not frontage:
      yaw = occupancy.nearest_road_heading(center)
      if not occupancy.free(_rect_points(center, yaw, half[0] + 0.5, half[1] + 0.5, step=1.0)):
        continue
    occupancy.take(_rect_points(center, yaw, half[0] + gaps[k, 0], half[1] + gaps[k, 1]))
    if parks[k]:
      continue
    height = float(np.clip(rng.gamma(3.0, 5.5), 5.0, 40.0))
    parts[0].append([center[0], center[1], height / 2])
    parts[1].append([half[0], half[1], height / 2])
    parts[2].append(yaw)
    base = _BUILDING_PALETTE[rng.integers(len(_BUILDING_PALETTE))]
    parts[3].append(np.clip(base * rng.uniform(0.85, 1.15) + rng.normal(0, 0.03, 3), 0, 1))
    parts[4].append(rng.uniform(3.0, 3.8))
    parts[5].append(rng.uniform(2.2, 3.6))
  centers, half_sizes, yaws, albedos, floors, windows = (np.asarray(p, dtype=np.float64) for p in parts)
  return Buildings(
    centers.reshape(-1, 3),
    half_sizes.reshape(-1, 3),
    yaws.reshape(-1),
    albedos.reshape(-1, 3),
    floors.reshape(-1),
    windows.reshape(-1),
  )


def ground_albedo(town: Town, x: np.ndarray, y: np.ndarray) -> np.ndarray:
  """Ground colour at world points.

  Args:
    x, y: ``(N,)`` world coordinates on the ground plane.

  Returns:
    ``(N, 3)`` float32 albedo: asphalt with lane marks and crosswalks on streets and
    stall lines in lots, paving on sidewalks, grass elsewhere, all with mild
    procedural noise.

  Speed: float32 throughout (millimetres at a town's scale); a point is tested
  only against the streets and lots whose reach covers its cell of the town's
  `_ReachCells`, and each street's marks are evaluated only at the points
  within reach of its base line, each lot's only near its centre.
  """
  x = np.asarray(x, dtype=np.float32)
  y = np.asarray(y, dtype=np.float32)
  nearest = np.full(x.shape, np.inf, np.float32)
  on_count = np.zeros(x.shape, np.int8)
  band_count = np.zeros(x.shape, np.int8)
  cells = town.reach_cells
  reaching = None if cells is None else cells.lookup(x, y)

  def near(bit: int) -> np.ndarray:
    """Indices of the points whose cell street or lot number `bit` may reach (all without cells)."""
    if reaching is None:
      return np.arange(x.size)
    return np.flatnonzero(reaching & np.uint64(1 << bit))

  per_road = []  # (point indices, along, |lateral|) of each street's candidates
  for r, road in enumerate(town.roads):
    normal = road.base_axes[1]
    near_road = near(r)
    # Across the street's base line.
    base_lateral = float(normal[0]) * x[near_road] + float(normal[1]) * y[near_road] - float(normal @ road.origin)
    cand = near_road[np.abs(base_lateral) < _street_reach(road)]
    along, lateral = road.local(x[cand], y[cand])
    lateral = np.abs(lateral)
    per_road.append((cand, along, lateral))
    nearest[cand] = np.minimum(nearest[cand], lateral)
    on_count[cand] += lateral < ROAD_HALF_WIDTH
    band_count[cand] += (lateral > ROAD_HALF_WIDTH + 0.5) & (lateral < ROAD_HALF_WIDTH + 3.5)
  road = on_count > 0
  sidewalk = np.flatnonzero(~road & (nearest < CURB))

  noise = value_noise(x, y, town.texture_seed, cell=0.7).astype(np.float32)
  out = np.empty(x.shape + (3,), np.float32)
  out[:] = _GRASS.astype(np.float32) * (0.8 + 0.4 * noise)[:, None]
  for k, lot in enumerate(town.lots):
    reach = _lot_reach(lot)
    near_lot = near(len(town.roads) + k)
    lx, ly = x[near_lot], y[near_lot]
    cand = near_lot[(np.abs(lx - float(lot.center[0])) < reach) & (np.abs(ly - float(lot.center[1])) < reach)]
    u, v = lot.to_local(x[cand].astype(np.float64), y[cand].astype(np.float64))
    inside = (np.abs(u) < lot.length / 2) & (np.abs(v) < LOT_DEPTH / 2)
    out[cand[inside]] = _LOT_ASPHALT * (0.95 + 0.1 * noise[cand[inside]])[:, None]
    across = u * np.sin(lot.stall_angle) - v * np.cos(lot.stall_angle)
    line = inside & (np.mod(across, STALL_WIDTH) < 0.12) & (np.abs(v) < LOT_DEPTH / 2 - 0.3)
    out[cand[line]] = _WHITE_MARK
  out[road] = _ASPHALT.astype(np.float32) * (0.95 + 0.1 * noise[road])[:, None]
  sx, sy = x[sidewalk], y[sidewalk]
  tiles = (np.abs(np.mod(sx, 1.5)) < 0.06) | (np.abs(np.mod(sy, 1.5)) < 0.06)
  out[sidewalk] = _SIDEWALK.astype(np.float32) * ((0.95 + 0.1 * noise[sidewalk]) * np.where(tiles, 0.8, 1.0))[:, None]

  for cand, along, a in per_road:
    mine = (a < ROAD_HALF_WIDTH) & (on_count[cand] == 1)  # on this street, not in a junction
    centre = mine & (a < 0.2) & (a > 0.06)
    lane_sep = mine & (np.abs(a - LANE_WIDTH) < 0.08) & (np.mod(along, 9.0) < 3.0)
    edge = mine & (np.abs(a - LANE_WIDTH * LANES_PER_DIRECTION) < 0.1)
    out[cand[centre]] = _YELLOW_MARK
    out[cand[lane_sep | edge]] = _WHITE_MARK
    # Zebra crosswalks just before each junction: across this street, beside the other one.
    own_band = (a > ROAD_HALF_WIDTH + 0.5) & (a < ROAD_HALF_WIDTH + 3.5)
    zebra = mine & (band_count[cand] - own_band > 0) & (a < LANE_WIDTH * LANES_PER_DIRECTION) & (np.mod(a, 1.2) < 0.6)
    out[cand[zebra]] = _WHITE_MARK * 0.95
  return out


def value_noise(x, y, seed: int, cell: float) -> np.ndarray:
  """Deterministic blocky noise in [0, 1] from hashed integer cell coordinates."""
  ix = np.floor(x / cell).astype(np.int64)
  iy = np.floor(y / cell).astype(np.int64)
  h = (ix * 73856093) ^ (iy * 19349663) ^ (seed * 83492791)
  h = (h ^ (h >> 13)) * 1274126177
  h = h ^ (h >> 16)
  return (h & 0xFFFF).astype(np.float64) / 65535.0
