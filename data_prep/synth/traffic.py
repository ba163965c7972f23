"""Traffic on a town's streets and lots, connected vehicles (CAVs) and hovering UAVs.

World frame as in `town`. One family of streets has a green light for the
whole scenario: its vehicles drive along their lanes (right-hand traffic) at a
per-lane speed (so they never catch up) and wrap around the ends of their
street; vehicles on the other family queue, stopped, before the junctions;
parked vehicles line the parking strips and fill angled lot stalls. Nothing
ever overlaps. Vehicle ids are stable within a scenario.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from data_prep.synth import town as town_lib

# (length, width, height) ranges and sampling weight of each vehicle class.
_CLASSES = (
  ((3.6, 4.0), (1.60, 1.75), (1.40, 1.52), 0.20),  # compact
  ((4.2, 4.9), (1.78, 1.95), (1.40, 1.55), 0.40),  # sedan
  ((4.5, 5.0), (1.90, 2.05), (1.65, 1.85), 0.25),  # SUV
  ((5.0, 5.6), (2.00, 2.15), (2.00, 2.30), 0.10),  # van
  ((6.5, 8.0), (2.30, 2.50), (2.80, 3.20), 0.05),  # box truck
)
_PAINT = np.array(
  [
    [0.92, 0.92, 0.92],
    [0.05, 0.05, 0.06],
    [0.62, 0.63, 0.65],
    [0.35, 0.36, 0.38],
    [0.70, 0.08, 0.08],
    [0.10, 0.22, 0.60],
    [0.06, 0.10, 0.25],
    [0.12, 0.35, 0.15],
    [0.85, 0.70, 0.10],
    [0.80, 0.40, 0.10],
    [0.45, 0.30, 0.20],
    [0.55, 0.75, 0.85],
  ]
)
_PAINT_WEIGHTS = np.array([0.18, 0.16, 0.14, 0.10, 0.08, 0.08, 0.05, 0.04, 0.04, 0.04, 0.04, 0.05])
FIRST_VEHICLE_ID = 100
FIRST_UAV_ID = 9000
_EDGE_MARGIN = 25.0  # vehicles wrap over [-margin, extent + margin]


@dataclasses.dataclass(frozen=True)
class Traffic:
  """All vehicles of a scenario (arrays share the leading axis N).

  A vehicle either moves with a street (``road >= 0``: its centre stays at
  ``lateral`` from the street's centre line, at street coordinate ``s``) or
  stands in a lot stall (``road == -1``: ``static_xy``, ``static_yaw``).

  Attributes:
    ids: ``(N,)`` int vehicle ids.
    sizes: ``(N, 3)`` length, width, height (m).
    colors: ``(N, 3)`` body paint.
    road: ``(N,)`` int index into `roads`, -1 for lot vehicles.
    lateral: ``(N,)`` signed offset from the street's centre line (m, positive on its left).
    s0: ``(N,)`` street coordinate at t = 0.
    direction: ``(N,)`` +1 or -1, heading along (+) or against (-) the street's base direction.
    speed: ``(N,)`` m/s along the street's base line (0 for queued and parked vehicles).
    parked: ``(N,)`` bool, stands in a parking strip or a lot.
    static_xy: ``(N, 2)`` world xy of lot vehicles (NaN for street vehicles).
    static_yaw: ``(N,)`` world yaw (rad) of lot vehicles (NaN for street vehicles).
    roads: the town's streets (`town_lib.Road`).
  """

  ids: np.ndarray
  sizes: np.ndarray
  colors: np.ndarray
  road: np.ndarray
  lateral: np.ndarray
  s0: np.ndarray
  direction: np.ndarray
  speed: np.ndarray
  parked: np.ndarray
  static_xy: np.ndarray
  static_yaw: np.ndarray
  roads: tuple

  def street_coordinates(self, t: float) -> np.ndarray:
    """``(N,)`` street coordinate s at time t (wrapped into the street's `s_range`; NaN for lot vehicles)."""
    s = np.full(len(self.ids), np.nan)
    for r, road in enumerate(self.roads):
      mine = self.road == r
      lo, hi = road.s_range
      s[mine] = lo + np.mod(self.s0[mine] + self.direction[mine] * self.speed[mine] * t - lo, hi - lo)
    return s

  def poses(self, t: float) -> tuple[np.ndarray, np.ndarray]:
    """World ground-contact positions ``(N, 3)`` (z = 0) and yaws ``(N,)`` rad in [-pi, pi) at time t (s)."""
    xy = self.static_xy.copy()
    yaw = self.static_yaw.copy()
    s = self.street_coordinates(t)
    for r, road in enumerate(self.roads):
      mine = np.flatnonzero(self.road == r)
      if not len(mine):
        continue
      point, tangent, normal = road.frame(s[mine])
      xy[mine] = point + self.lateral[mine, None] * normal
      heading = np.arctan2(tangent[:, 1], tangent[:, 0])
      yaw[mine] = heading + np.where(self.direction[mine] > 0, 0.0, np.pi)
    yaw = (yaw + np.pi) % (2 * np.pi) - np.pi
    return np.concatenate([xy, np.zeros((len(xy), 1))], axis=-1), yaw

  def speeds(self, t: float) -> np.ndarray:
    """``(N,)`` m/s along each vehicle's path at time t (the centre line's stretch times the base speed)."""
    out = self.speed.copy()
    s = self.street_coordinates(t)
    for r, road in enumerate(self.roads):
      mine = self.road == r
      out[mine] = self.speed[mine] * road.stretch(s[mine])
    return out

  def boxes_world(self, t: float) -> np.ndarray:
    """``(N, 7)`` world boxes ``(x, y, z, l, w, h, yaw)`` at time t."""
    pos, yaw = self.poses(t)
    centre = pos + np.stack([0 * yaw, 0 * yaw, self.sizes[:, 2] / 2], axis=-1)
    return np.concatenate([centre, self.sizes, yaw[:, None]], axis=-1)


def _sample_vehicle(rng):
  weights = np.array([c[3] for c in _CLASSES])
  cls = _CLASSES[rng.choice(len(_CLASSES), p=weights / weights.sum())]
  size = [rng.uniform(*cls[0]), rng.uniform(*cls[1]), rng.uniform(*cls[2])]
  paint = _PAINT[rng.choice(len(_PAINT), p=_PAINT_WEIGHTS / _PAINT_WEIGHTS.sum())]
  return size, np.clip(paint + rng.normal(0, 0.025, 3), 0, 1)


def make_traffic(rng: np.random.Generator, town: town_lib.Town, density: float = 1.0) -> Traffic:
  """Spawns moving, queued and parked vehicles; `density` scales how many."""
  rows = []  # (size, colour, road, lateral, s0, direction, speed, parked, static xy, static yaw)
  green_family = int(rng.uniform() < 0.5)
  for r, road in enumerate(town.roads):
    crossings = town.crossings_of(r)
    for direction in (1, -1):
      for lane in range(town_lib.LANES_PER_DIRECTION):
        lateral = -direction * (lane + 0.5) * town_lib.LANE_WIDTH
        if road.family == green_family:
          _spawn_moving_lane(rng, rows, r, road, lateral, direction, density)
        else:
          _spawn_queues(rng, rows, r, road, lateral, direction, crossings, density)
      lateral = -direction * (town_lib.ROAD_HALF_WIDTH - town_lib.PARKING_WIDTH / 2)
      _spawn_parked(rng, rows, r, road, lateral, crossings, density)
  for lot in town.lots:
    _spawn_lot(rng, rows, lot, density)
  n = len(rows)
  ids = FIRST_VEHICLE_ID + rng.permutation(n)
  cols = list(zip(*rows))
  return Traffic(
    ids=ids.astype(np.int64),
    sizes=np.array(cols[0]).reshape(n, 3),
    colors=np.array(cols[1]).reshape(n, 3),
    road=np.array(cols[2], dtype=np.int64),
    lateral=np.array(cols[3], dtype=np.float64),
    s0=np.array(cols[4], dtype=np.float64),
    direction=np.array(cols[5], dtype=np.float64),
    speed=np.array(cols[6], dtype=np.float64),
    parked=np.array(cols[7], dtype=bool),
    static_xy=np.array(cols[8], dtype=np.float64).reshape(n, 2),
    static_yaw=np.array(cols[9], dtype=np.float64),
    roads=town.roads,
  )


_NO_XY = (np.nan, np.nan)


def _spawn_moving_lane(rng, rows, r, road, lateral, direction, density):
  speed = rng.uniform(5.0, 12.0)
  lo, hi = road.s_range
  s = lo + rng.uniform(0, 10)
  while True:
    size, paint = _sample_vehicle(rng)
    s += size[0] / 2
    if s + size[0] / 2 + 4.0 > hi:
      break
    rows.append((size, paint, r, lateral, s, direction, speed, False, _NO_XY, np.nan))
    s += size[0] / 2 + rng.uniform(4.0, 28.0) / density


def _spawn_queues(rng, rows, r, road, lateral, direction, crossings, density):
  """Up to three stopped vehicles per lane before each junction, never reaching back into the previous one."""
  for crossing in crossings:
    count = rng.binomial(3, min(1.0, 0.45 * density))
    size, paint = _sample_vehicle(rng)
    reach = abs(lateral) + size[1] / 2
    s = crossing.s - direction * (crossing.clearance(0.0, reach) + rng.uniform(1.0, 2.5))
    for _ in range(count):
      rear = s - direction * size[0]
      reach = abs(lateral) + size[1] / 2
      if town_lib.near_crossing(crossings, np.array([rear, s]), pad=0.5, reach=reach).any():
        break
      if not (road.s_range[0] < min(rear, s) and max(rear, s) < road.s_range[1]):
        break
      rows.append((size, paint, r, lateral, s - direction * size[0] / 2, direction, 0.0, False, _NO_XY, np.nan))
      s = rear - direction * rng.uniform(1.2, 3.0)
      size, paint = _sample_vehicle(rng)


def _spawn_parked(rng, rows, r, road, lateral, crossings, density):
  s = road.s_town[0] + rng.uniform(0, 5)
  while s < road.s_town[1]:
    size, paint = _sample_vehicle(rng)
    size[1] = min(size[1], 2.1)
    lo, hi = s, s + size[0]
    if (
      rng.uniform() < 0.35 * density
      and not np.any(town_lib.near_crossing(crossings, np.array([lo, hi]), pad=4.0, reach=abs(lateral) + size[1] / 2))
      and size[0] < 6
    ):
      rows.append((size, paint, r, lateral, s + size[0] / 2, rng.choice([-1, 1]), 0.0, True, _NO_XY, np.nan))
    s = hi + rng.uniform(0.8, 3.0)


def _spawn_lot(rng, rows, lot: town_lib.ParkingLot, density):
  """Cars (no trucks) in about 70 % of a lot's stalls, nose in or out, each wholly inside the lot."""
  c, s = abs(np.cos(lot.stall_angle)), np.sin(lot.stall_angle)
  pitch = town_lib.STALL_WIDTH / s  # stall spacing along the lot
  u = -lot.length / 2 + rng.uniform(0.0, pitch)
  while True:
    size, paint = _sample_vehicle(rng)
    size[0], size[1] = min(size[0], 5.0), min(size[1], 2.1)
    size[2] = min(size[2], town_lib.CARPORT_MIN_CLEARANCE - 0.1)
    reach_u = size[0] / 2 * c + size[1] / 2 * s
    reach_v = size[0] / 2 * s + size[1] / 2 * c
    if u < -lot.length / 2 + reach_u + 0.3:
      u += pitch
      continue
    if u > lot.length / 2 - reach_u - 0.3:
      break
    if reach_v < town_lib.LOT_DEPTH / 2 - 0.2 and rng.uniform() < min(1.0, 0.7 * density):
      xy = lot.to_world(u, 0.0)
      yaw = lot.yaw + lot.stall_angle + (np.pi if rng.uniform() < 0.5 else 0.0)
      rows.append((size, paint, -1, 0.0, 0.0, 1.0, 0.0, True, tuple(xy), float((yaw + np.pi) % (2 * np.pi) - np.pi)))
    u += pitch


@dataclasses.dataclass(frozen=True)
class UavPlan:
  """Hover plan of one UAV: follows a CAV at a fixed offset plus slow drift, tilting a little.

  Attributes:
    uav_id: agent id.
    cav_index: index into the scenario's CAV list that it follows.
    offset: ``(2,)`` world xy offset from that CAV (m).
    drift_amp, drift_freq, drift_phase: ``(2,)`` sinusoidal drift per axis.
    follow: the heading is relative to the followed CAV's (else a world heading).
    yaw0, yaw_rate: heading (degrees; relative to the CAV's when `follow`) and its drift (degrees per second).
    altitude: mean height above the ground (m).
    bob_amp, bob_freq, bob_phase: sinusoidal height drift (m, Hz, rad).
    tilt_amp, tilt_freq, tilt_phase: ``(2,)`` sinusoidal roll and pitch (degrees, Hz, rad).
  """

  uav_id: int
  cav_index: int
  offset: np.ndarray
  drift_amp: np.ndarray
  drift_freq: np.ndarray
  drift_phase: np.ndarray
  follow: bool
  yaw0: float
  yaw_rate: float
  altitude: float
  bob_amp: float
  bob_freq: float
  bob_phase: float
  tilt_amp: np.ndarray
  tilt_freq: np.ndarray
  tilt_phase: np.ndarray

  def position_xy(self, cav_xy: np.ndarray, t: float) -> np.ndarray:
    """World xy ``(2,)`` at time t given the followed CAV's xy at t."""
    drift = self.drift_amp * np.sin(2 * np.pi * self.drift_freq * t + self.drift_phase)
    return cav_xy + self.offset + drift

  def height(self, t: float) -> float:
    """Height above the ground (m) at time t."""
    return float(self.altitude + self.bob_amp * np.sin(2 * np.pi * self.bob_freq * t + self.bob_phase))

  def roll_pitch_deg(self, t: float) -> np.ndarray:
    """``(2,)`` body roll and pitch (degrees) at time t."""
    return self.tilt_amp * np.sin(2 * np.pi * self.tilt_freq * t + self.tilt_phase)

  def yaw_deg(self, cav_yaw_deg: float, t: float) -> float:
    """World heading (degrees, in [-180, 180)) at time t given the followed CAV's heading."""
    base = cav_yaw_deg if self.follow else 0.0
    return float((base + self.yaw0 + self.yaw_rate * t + 180.0) % 360.0 - 180.0)


def choose_cavs(rng, traffic: Traffic, town: town_lib.Town, count: int, radius: float) -> np.ndarray:
  """Indices into `traffic` of `count` on-road (non-parked) vehicles within `radius` of each other.

  The first CAV is picked near the town centre so that no CAV wraps around
  the town edge within a scenario.
  """
  pos, _ = traffic.poses(0.0)
  centre = town.extent / 2 + rng.uniform(-0.15, 0.15, 2) * town.extent
  cand = np.flatnonzero(~traffic.parked)
  if len(cand) < count:
    raise ValueError(f"town has only {len(cand)} on-road vehicles; {count} CAVs requested")
  d_centre = np.linalg.norm(pos[cand, :2] - centre, axis=1)
  anchor = cand[np.argsort(d_centre)[int(rng.integers(0, min(5, len(cand))))]]
  d_anchor = np.linalg.norm(pos[cand, :2] - pos[anchor, :2], axis=1)
  near = cand[(d_anchor < radius) & (cand != anchor)]
  if len(near) >= count - 1:
    others = rng.choice(near, size=count - 1, replace=False)
  else:
    others = cand[np.argsort(d_anchor)[1:count]]
  return np.concatenate([[anchor], others]).astype(np.int64)


def plan_uavs(
  rng,
  count: int,
  num_cavs: int,
  max_offset: float,
  *,
  heading: str = "free",
  yaw_spread: float = 180.0,
  altitude: float = 50.0,
  altitude_spread: float = 0.0,
  max_tilt_deg: float = 4.0,
) -> list[UavPlan]:
  """Hover plans for `count` UAVs spread over the CAVs.

  Args:
    heading: 'free' (a uniform world heading) or 'follow' (the CAV's heading plus U(-yaw_spread, yaw_spread)).
    altitude, altitude_spread: each UAV's mean height is U(altitude - spread, altitude + spread) (m).
    max_tilt_deg: roll and pitch each swing with an amplitude of up to this many degrees (at least a third of it).
  """
  if heading not in ("free", "follow"):
    raise ValueError(f"uav_heading must be 'free' or 'follow', got {heading!r}")
  plans = []
  for k in range(count):
    radius = rng.uniform(3.0, max_offset)
    angle = rng.uniform(0, 2 * np.pi)
    spread = 180.0 if heading == "free" else yaw_spread
    plans.append(
      UavPlan(
        uav_id=FIRST_UAV_ID + k,
        cav_index=k % num_cavs,
        offset=radius * np.array([np.cos(angle), np.sin(angle)]),
        drift_amp=rng.uniform(0.3, 1.5, 2),
        drift_freq=rng.uniform(0.05, 0.2, 2),
        drift_phase=rng.uniform(0, 2 * np.pi, 2),
        follow=heading == "follow",
        yaw0=float(rng.uniform(-spread, spread)),
        yaw_rate=float(rng.uniform(-5, 5)),
        altitude=float(rng.uniform(altitude - altitude_spread, altitude + altitude_spread)),
        bob_amp=float(rng.uniform(0.1, 0.5)),
        bob_freq=float(rng.uniform(0.05, 0.2)),
        bob_phase=float(rng.uniform(0, 2 * np.pi)),
        tilt_amp=rng.uniform(max_tilt_deg / 3, max_tilt_deg, 2),
        tilt_freq=rng.uniform(0.1, 0.4, 2),
        tilt_phase=rng.uniform(0, 2 * np.pi, 2),
      )
    )
  return plans
