"""Traffic on a town's roads, connected vehicles (CAVs) and hovering UAVs.

World frame as in `town`. One axis of roads has a green light for the whole
scenario: its vehicles drive along their lanes at a per-lane speed (so they
never catch up) and wrap around the town edges; vehicles on the other axis
queue, stopped, before the intersections; parked vehicles line the parking
strips. Nothing ever overlaps. Vehicle ids are stable within a scenario.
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

  Attributes:
    ids: ``(N,)`` int vehicle ids.
    sizes: ``(N, 3)`` length, width, height (m).
    colors: ``(N, 3)`` body paint.
    along_x: ``(N,)`` bool, the vehicle's road runs along world x.
    lateral: ``(N,)`` fixed world coordinate across the road (y if along_x).
    s0: ``(N,)`` coordinate along the road at t = 0.
    direction: ``(N,)`` +1 or -1, heading along (+) or against (-) the road axis.
    speed: ``(N,)`` m/s (0 for queued and parked vehicles).
    parked: ``(N,)`` bool, stands in a parking strip.
    wrap: ``(2,)`` along-road interval over which moving vehicles wrap.
  """

  ids: np.ndarray
  sizes: np.ndarray
  colors: np.ndarray
  along_x: np.ndarray
  lateral: np.ndarray
  s0: np.ndarray
  direction: np.ndarray
  speed: np.ndarray
  parked: np.ndarray
  wrap: np.ndarray

  def poses(self, t: float) -> tuple[np.ndarray, np.ndarray]:
    """World ground-contact positions ``(N, 3)`` (z = 0) and yaws ``(N,)`` rad at time t (s)."""
    lo, hi = self.wrap
    s = lo + np.mod(self.s0 + self.direction * self.speed * t - lo, hi - lo)
    x = np.where(self.along_x, s, self.lateral)
    y = np.where(self.along_x, self.lateral, s)
    yaw = np.where(
      self.along_x, np.where(self.direction > 0, 0.0, np.pi), np.where(self.direction > 0, np.pi / 2, -np.pi / 2)
    )
    return np.stack([x, y, np.zeros_like(x)], axis=-1), yaw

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
  rows = []  # (size, colour, along_x, lateral, s0, direction, speed, parked)
  green_along_x = bool(rng.uniform() < 0.5)
  for along_x in (True, False):
    roads = town.road_ys if along_x else town.road_xs
    extent = town.extent[0] if along_x else town.extent[1]
    crossings = town.road_xs if along_x else town.road_ys
    lo, hi = -_EDGE_MARGIN, extent + _EDGE_MARGIN
    for centre in roads:
      for direction in (1, -1):
        for lane in range(town_lib.LANES_PER_DIRECTION):
          lateral = centre + direction * (lane + 0.5) * town_lib.LANE_WIDTH
          if along_x == green_along_x:
            _spawn_moving_lane(rng, rows, along_x, lateral, direction, lo, hi, density)
          else:
            _spawn_queues(rng, rows, along_x, lateral, direction, crossings, density)
        lateral = centre + direction * (town_lib.ROAD_HALF_WIDTH - town_lib.PARKING_WIDTH / 2)
        _spawn_parked(rng, rows, town, along_x, lateral, extent, density)
  n = len(rows)
  ids = FIRST_VEHICLE_ID + rng.permutation(n)
  cols = list(zip(*rows))
  return Traffic(
    ids=ids.astype(np.int64),
    sizes=np.array(cols[0]).reshape(n, 3),
    colors=np.array(cols[1]).reshape(n, 3),
    along_x=np.array(cols[2], dtype=bool),
    lateral=np.array(cols[3], dtype=np.float64),
    s0=np.array(cols[4], dtype=np.float64),
    direction=np.array(cols[5], dtype=np.float64),
    speed=np.array(cols[6], dtype=np.float64),
    parked=np.array(cols[7], dtype=bool),
    wrap=np.array([-_EDGE_MARGIN, max(town.extent) + _EDGE_MARGIN]),
  )


def _spawn_moving_lane(rng, rows, along_x, lateral, direction, lo, hi, density):
  speed = rng.uniform(5.0, 12.0)
  s = lo + rng.uniform(0, 10)
  while True:
    size, paint = _sample_vehicle(rng)
    s += size[0] / 2
    if s + size[0] / 2 + 4.0 > hi:
      break
    rows.append((size, paint, along_x, lateral, s, direction, speed, False))
    s += size[0] / 2 + rng.uniform(4.0, 28.0) / density


def _spawn_queues(rng, rows, along_x, lateral, direction, crossings, density):
  for crossing in crossings:
    count = rng.binomial(3, min(1.0, 0.45 * density))
    s = crossing - direction * (town_lib.ROAD_HALF_WIDTH + rng.uniform(1.0, 2.5))
    for _ in range(count):
      size, paint = _sample_vehicle(rng)
      rows.append((size, paint, along_x, lateral, s - direction * size[0] / 2, direction, 0.0, False))
      s -= direction * (size[0] + rng.uniform(1.2, 3.0))


def _spawn_parked(rng, rows, town, along_x, lateral, extent, density):
  s = rng.uniform(0, 5)
  while s < extent:
    size, paint = _sample_vehicle(rng)
    size[1] = min(size[1], 2.1)
    lo, hi = s, s + size[0]
    if (
      rng.uniform() < 0.35 * density
      and not np.any(town_lib.intersection_zone(town, along_x, np.array([lo, hi]), pad=4.0))
      and size[0] < 6
    ):
      rows.append((size, paint, along_x, lateral, s + size[0] / 2, rng.choice([-1, 1]), 0.0, True))
    s = hi + rng.uniform(0.8, 3.0)


@dataclasses.dataclass(frozen=True)
class UavPlan:
  """Hover plan of one UAV: follows a CAV at a fixed offset plus slow drift.

  Attributes:
    uav_id: agent id.
    cav_index: index into the scenario's CAV list that it follows.
    offset: ``(2,)`` world xy offset from that CAV (m).
    drift_amp, drift_freq, drift_phase: ``(2,)`` sinusoidal drift per axis.
    yaw0, yaw_rate: heading relative to the followed CAV's heading (degrees) and its
      drift (degrees per second).
  """

  uav_id: int
  cav_index: int
  offset: np.ndarray
  drift_amp: np.ndarray
  drift_freq: np.ndarray
  drift_phase: np.ndarray
  yaw0: float
  yaw_rate: float

  def position_xy(self, cav_xy: np.ndarray, t: float) -> np.ndarray:
    """World xy ``(2,)`` at time t given the followed CAV's xy at t."""
    drift = self.drift_amp * np.sin(2 * np.pi * self.drift_freq * t + self.drift_phase)
    return cav_xy + self.offset + drift

  def yaw_deg(self, cav_yaw_deg: float, t: float) -> float:
    """World heading (degrees, in [-180, 180)) at time t given the followed CAV's heading."""
    return float((cav_yaw_deg + self.yaw0 + self.yaw_rate * t + 180.0) % 360.0 - 180.0)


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


def plan_uavs(rng, count: int, num_cavs: int, max_offset: float, yaw_spread: float = 180.0) -> list[UavPlan]:
  """Hover plans for `count` UAVs spread over the CAVs; headings within `yaw_spread` degrees of the CAV's."""
  plans = []
  for k in range(count):
    radius = rng.uniform(3.0, max_offset)
    angle = rng.uniform(0, 2 * np.pi)
    plans.append(
      UavPlan(
        uav_id=FIRST_UAV_ID + k,
        cav_index=k % num_cavs,
        offset=radius * np.array([np.cos(angle), np.sin(angle)]),
        drift_amp=rng.uniform(0.3, 1.5, 2),
        drift_freq=rng.uniform(0.05, 0.2, 2),
        drift_phase=rng.uniform(0, 2 * np.pi, 2),
        yaw0=float(rng.uniform(-yaw_spread, yaw_spread)),
        yaw_rate=float(rng.uniform(-5, 5)),
      )
    )
  return plans
