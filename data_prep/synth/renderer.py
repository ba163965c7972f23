"""Vectorised NumPy ray casting of a town scene: RGB, depth and instance ids.

Scene content, all in the world frame (ground plane z = 0):
  * the ground, coloured by `town.ground_albedo`, with cast shadows of every
    box looked up in a world-space `ShadowMap`;
  * `Solids`: yaw-oriented boxes: buildings (facade with a window grid, flat
    roof), vehicles (paint, glass band, wheels, head/tail lights), foliage
    (tree trunks and canopies, mottled) and plain structures (carport roofs
    and posts).
Lambert shading with a per-scenario sun (`Lighting`), a sky gradient and light
distance haze. Occlusion is exact: every ray keeps its nearest hit.

Speed: each box is tested only against the rays inside its projected screen
rectangle (corners clipped at the near plane), so the cost scales with the
pixels a box covers, not pixels x boxes; ray-box tests work one axis at a time
and pixels are shaded in cache-sized chunks. None of it changes a pixel:
`tests/test_renderer.py` casts every ray against every box and compares, and a
change of the output bytes is a new `generator.WORLD_VERSION`.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from data_prep.synth import camera as camera_lib
from data_prep.synth import town as town_lib
from gair_jax import geometry

_NEAR = 0.05
_BATCH_MAX_PIXELS = 4096  # boxes covering at most this many pixels are cast in one batch
_SHADE_CHUNK = 65536  # pixels shaded together
_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]])
_GLASS = np.array([0.09, 0.11, 0.14])
_TYRE = np.array([0.05, 0.05, 0.05])
_HEADLIGHT = np.array([0.95, 0.95, 0.85])
_TAILLIGHT = np.array([0.70, 0.05, 0.05])
_WINDOW = np.array([0.14, 0.18, 0.24])
_ROOF = np.array([0.42, 0.41, 0.40])

# `Solids.kind` values.
BUILDING = 0
VEHICLE = 1
FOLIAGE = town_lib.FOLIAGE
STRUCTURE = town_lib.STRUCTURE


@dataclasses.dataclass(frozen=True)
class Solids:
  """Boxes to render (arrays share the leading axis N), world frame.

  Attributes:
    centers: ``(N, 3)``; half_sizes: ``(N, 3)`` along the box's own axes;
    yaws: ``(N,)`` rad; albedos: ``(N, 3)``.
    kind: ``(N,)`` int styling class: `BUILDING`, `VEHICLE`, `FOLIAGE` or `STRUCTURE`.
    instance: ``(N,)`` int, value written to the instance buffer (vehicle id + 1; 0 for everything else).
    floor_heights, window_spacings: ``(N,)`` building facade pattern (ignored for vehicles).
  """

  centers: np.ndarray
  half_sizes: np.ndarray
  yaws: np.ndarray
  albedos: np.ndarray
  kind: np.ndarray
  instance: np.ndarray
  floor_heights: np.ndarray
  window_spacings: np.ndarray

  @property
  def is_vehicle(self) -> np.ndarray:
    """``(N,)`` bool."""
    return self.kind == VEHICLE

  @functools.cached_property
  def cos_sin_yaws(self) -> tuple[np.ndarray, np.ndarray]:
    """``(N,)`` cosines and sines of the yaws, computed once per set of solids."""
    return np.cos(self.yaws), np.sin(self.yaws)

  @functools.cached_property
  def float32(self) -> dict[str, np.ndarray]:
    """The fields shading reads, as float32 (``centers``, ``half_sizes``, ``cos``, ``sin``, ``albedos``,
    ``floor_heights``, ``window_spacings``), computed once per set of solids."""
    cos_yaw, sin_yaw = self.cos_sin_yaws
    fields = dict(
      centers=self.centers,
      half_sizes=self.half_sizes,
      cos=cos_yaw,
      sin=sin_yaw,
      albedos=self.albedos,
      floor_heights=self.floor_heights,
      window_spacings=self.window_spacings,
    )
    return {name: np.asarray(value, np.float32) for name, value in fields.items()}

  @property
  def boxes(self) -> np.ndarray:
    """``(N, 7)`` boxes ``(x, y, z, l, w, h, yaw)``."""
    return np.concatenate([self.centers, 2 * self.half_sizes, self.yaws[:, None]], axis=1)


def static_solids(town: town_lib.Town) -> Solids:
  """A town's buildings, then its props (trees, carports), as solids."""
  b, p = town.buildings, town.props
  nb, npr = len(b.yaws), len(p.yaws)
  return Solids(
    centers=np.concatenate([b.centers, p.centers]).reshape(-1, 3),
    half_sizes=np.concatenate([b.half_sizes, p.half_sizes]).reshape(-1, 3),
    yaws=np.concatenate([b.yaws, p.yaws]),
    albedos=np.concatenate([b.albedos, p.albedos]).reshape(-1, 3),
    kind=np.concatenate([np.full(nb, BUILDING), p.kind]).astype(np.int64),
    instance=np.zeros(nb + npr, np.int64),
    floor_heights=np.concatenate([b.floor_heights, np.ones(npr)]),
    window_spacings=np.concatenate([b.window_spacings, np.ones(npr)]),
  )


def make_solids(
  static: Solids, vehicle_boxes: np.ndarray, vehicle_colors: np.ndarray, vehicle_ids: np.ndarray
) -> Solids:
  """`static` solids plus vehicles (``(M, 7)`` world boxes, ``(M, 3)`` paint, ``(M,)`` ids), vehicles last."""
  m = len(vehicle_boxes)
  return Solids(
    centers=np.concatenate([static.centers, vehicle_boxes[:, :3]]),
    half_sizes=np.concatenate([static.half_sizes, vehicle_boxes[:, 3:6] / 2]),
    yaws=np.concatenate([static.yaws, vehicle_boxes[:, 6]]),
    albedos=np.concatenate([static.albedos, vehicle_colors]),
    kind=np.concatenate([static.kind, np.full(m, VEHICLE)]),
    instance=np.concatenate([static.instance, np.asarray(vehicle_ids, np.int64) + 1]),
    floor_heights=np.concatenate([static.floor_heights, np.ones(m)]),
    window_spacings=np.concatenate([static.window_spacings, np.ones(m)]),
  )


def subset(solids: Solids, keep: np.ndarray) -> Solids:
  """The solids selected by a boolean or index array."""
  return Solids(*(getattr(solids, f.name)[keep] for f in dataclasses.fields(Solids)))


@dataclasses.dataclass(frozen=True)
class Lighting:
  """Per-scenario lighting.

  Attributes:
    sun_dir: ``(3,)`` unit world vector toward the sun.
    ambient, sun: light intensities.
    tint: ``(3,)`` colour of the sunlight.
    sky_horizon, sky_zenith: ``(3,)`` sky colours.
  """

  sun_dir: np.ndarray
  ambient: float
  sun: float
  tint: np.ndarray
  sky_horizon: np.ndarray
  sky_zenith: np.ndarray


def random_lighting(rng: np.random.Generator) -> Lighting:
  elevation = np.deg2rad(rng.uniform(25.0, 70.0))
  azimuth = rng.uniform(0, 2 * np.pi)
  sun_dir = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
  return Lighting(
    sun_dir=sun_dir,
    ambient=float(rng.uniform(0.35, 0.5)),
    sun=float(rng.uniform(0.6, 0.85)),
    tint=np.clip(1.0 + rng.normal(0, 0.04, 3), 0.9, 1.1),
    sky_horizon=np.clip(np.array([0.78, 0.84, 0.90]) + rng.normal(0, 0.03, 3), 0, 1),
    sky_zenith=np.clip(np.array([0.35, 0.55, 0.85]) + rng.normal(0, 0.04, 3), 0, 1),
  )


@dataclasses.dataclass(frozen=True)
class ShadowMap:
  """Boolean world-space map of the ground in shadow.

  Attributes:
    origin: ``(2,)`` world xy of cell (0, 0)'s corner; cells index ``[ix, iy]``.
    resolution: metres per cell.
    mask: ``(Nx, Ny)`` bool, True where the sun is blocked.
  """

  origin: np.ndarray
  resolution: float
  mask: np.ndarray

  @classmethod
  def empty(cls, lo_xy, hi_xy, resolution: float) -> ShadowMap:
    shape = np.ceil((np.asarray(hi_xy) - np.asarray(lo_xy)) / resolution).astype(int)
    return cls(np.asarray(lo_xy, dtype=np.float64), resolution, np.zeros(tuple(shape), bool))

  def with_boxes(self, boxes: np.ndarray, sun_dir: np.ndarray) -> ShadowMap:
    """A copy with the ground shadows of ``(N, 7)`` world boxes (above z = 0) added.

    A box's shadow is its footprint swept along the sun's ground shift
    ``-top * sun_xy / sun_z``: a point p is shadowed when ``p - lam * shift`` lies
    in the footprint for some lam in [bottom / top, 1] (a box standing on the
    ground: [0, 1]; a canopy or roof casts a shadow detached from its footprint).
    Every box is tested on the cells of its shadow's bounding rectangle, all
    boxes' (cell, box) pairs in one batch.
    """
    mask = self.mask.copy()
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    shift_per_m = -sun_dir[:2] / max(sun_dir[2], 1e-3)
    top = boxes[:, 2] + boxes[:, 5] / 2
    lam_min = np.maximum(boxes[:, 2] - boxes[:, 5] / 2, 0.0) / np.maximum(top, 1e-6)
    shift = top[:, None] * shift_per_m  # (N, 2)
    corners = geometry.box_corners(boxes)[:, :4, :2]  # (N, 4, 2)
    pts = np.concatenate([corners + lam_min[:, None, None] * shift[:, None], corners + shift[:, None]], axis=1)
    lo = np.maximum(np.floor((pts.min(1) - self.origin) / self.resolution).astype(int), 0)
    hi = np.minimum(np.ceil((pts.max(1) - self.origin) / self.resolution).astype(int), mask.shape)
    extent = np.maximum(hi - lo, 0)  # (N, 2) cells along i and j
    sizes = extent[:, 0] * extent[:, 1]
    box = np.repeat(np.arange(len(boxes)), sizes)
    offset = np.arange(sizes.sum()) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    i = lo[box, 0] + offset // extent[box, 1]
    j = lo[box, 1] + offset % extent[box, 1]
    px = self.origin[0] + (i + 0.5) * self.resolution - boxes[box, 0]
    py = self.origin[1] + (j + 0.5) * self.resolution - boxes[box, 1]
    c, s = np.cos(boxes[box, 6]), np.sin(boxes[box, 6])
    lx, ly = c * px + s * py, -s * px + c * py
    sx, sy = c * shift[box, 0] + s * shift[box, 1], -s * shift[box, 0] + c * shift[box, 1]
    lam_lo, lam_hi = lam_min[box], np.ones(len(box))
    for q, sq, h in ((lx, sx, boxes[box, 3] / 2), (ly, sy, boxes[box, 4] / 2)):
      parallel = np.abs(sq) < 1e-9  # the sun's shift has no component along this axis
      with np.errstate(divide="ignore", invalid="ignore"):
        a, b = (q - h) / sq, (q + h) / sq
      lam_lo = np.where(parallel, lam_lo, np.maximum(lam_lo, np.minimum(a, b)))
      lam_hi = np.where(parallel, np.where(np.abs(q) <= h, lam_hi, -1.0), np.minimum(lam_hi, np.maximum(a, b)))
    shadowed = lam_lo <= lam_hi
    mask[i[shadowed], j[shadowed]] = True
    return ShadowMap(self.origin, self.resolution, mask)

  def lookup(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bool ``(N,)``: world ground points in shadow (False outside the map)."""
    i = np.floor((x - self.origin[0]) / self.resolution).astype(np.int64)
    j = np.floor((y - self.origin[1]) / self.resolution).astype(np.int64)
    ok = (i >= 0) & (j >= 0) & (i < self.mask.shape[0]) & (j < self.mask.shape[1])
    out = np.zeros(i.shape, bool)
    out[ok] = self.mask[i[ok], j[ok]]
    return out


@dataclasses.dataclass(frozen=True)
class Scene:
  """Everything a render needs at one timestamp."""

  town: town_lib.Town
  solids: Solids
  lighting: Lighting
  shadows: ShadowMap


@dataclasses.dataclass(frozen=True)
class Render:
  """One camera image.

  Attributes:
    rgb: ``(H, W, 3)`` uint8.
    depth: ``(H, W)`` float32 metres along the optical axis (OpenCV z); inf = sky.
    instance: ``(H, W)`` uint16 vehicle id + 1, 0 = no vehicle.
  """

  rgb: np.ndarray
  depth: np.ndarray
  instance: np.ndarray


def intersect_box(origin: np.ndarray, dirs: np.ndarray, center: np.ndarray, half: np.ndarray, yaw) -> np.ndarray:
  """Ray parameter of the first hit of rays ``origin + t * dirs`` with boxes.

  Args:
    origin: ``(3,)`` or ``(R, 3)`` ray origins.
    dirs: ``(R, 3)`` ray directions.
    center, half: ``(3,)`` (one box for all rays) or ``(R, 3)`` (one box per ray).
    yaw: scalar or ``(R,)`` radians.

  Returns:
    ``(R,)`` t > 0 of the entry point, inf where the ray misses.
  """
  return _intersect_rotated(origin, dirs, center, half, np.cos(yaw), np.sin(yaw))


def _intersect_rotated(origin, dirs, center, half, c, s) -> np.ndarray:
  """`intersect_box` with the yaws given by their cosines `c` and sines `s` (same shapes as `yaw`)."""
  o = origin - center
  o_local = (c * o[..., 0] + s * o[..., 1], -s * o[..., 0] + c * o[..., 1], o[..., 2])
  d_local = (c * dirs[:, 0] + s * dirs[:, 1], -s * dirs[:, 0] + c * dirs[:, 1], dirs[:, 2])
  t_near = t_far = None
  for axis in range(3):  # one axis at a time: no (R, 3) temporaries
    d = d_local[axis]
    inv = 1.0 / np.where(np.abs(d) < 1e-12, 1e-12, d)
    h = half[..., axis]
    t1 = (-h - o_local[axis]) * inv
    t2 = (h - o_local[axis]) * inv
    lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
    t_near = lo if t_near is None else np.maximum(t_near, lo)
    t_far = hi if t_far is None else np.minimum(t_far, hi)
  return np.where((t_far >= t_near) & (t_near > 1e-6), t_near, np.inf)


def ground_hits(origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
  """``(R,)`` ray parameter of the hit with the ground plane z = 0 (inf if none)."""
  with np.errstate(divide="ignore", invalid="ignore"):
    t = -origin[2] / dirs[:, 2]
  return np.where((dirs[:, 2] < 0) & (t > 0), t, np.inf)


def _screen_rects(cam: camera_lib.PinholeCamera, solids: Solids) -> np.ndarray:
  """``(N, 4)`` inclusive pixel rectangles ``[row0, row1, col0, col1]`` (row0 > row1 = not visible)."""
  n = len(solids.yaws)
  if n == 0:
    return np.zeros((0, 4), np.int64)
  m = np.linalg.inv(cam.world_from_opencv)
  corners = geometry.box_corners(solids.boxes) @ m[:3, :3].T + m[:3, 3]  # (N, 8, 3) camera frame
  a, b = corners[:, _EDGES[:, 0]], corners[:, _EDGES[:, 1]]
  za, zb = a[..., 2], b[..., 2]
  crosses = (za - _NEAR) * (zb - _NEAR) < 0
  with np.errstate(divide="ignore", invalid="ignore"):
    lam = np.where(crosses, (_NEAR - za) / (zb - za), 0.0)
  clipped = a + lam[..., None] * (b - a)
  pts = np.concatenate([corners, clipped], axis=1)
  valid = np.concatenate([corners[..., 2] >= _NEAR, crosses], axis=1)
  z = np.where(valid, pts[..., 2], 1.0)
  k = cam.intrinsic
  u = k[0, 0] * pts[..., 0] / z + k[0, 2]
  v = k[1, 1] * pts[..., 1] / z + k[1, 2]
  big = 1e9
  u_lo = np.where(valid, u, big).min(1)
  u_hi = np.where(valid, u, -big).max(1)
  v_lo = np.where(valid, v, big).min(1)
  v_hi = np.where(valid, v, -big).max(1)
  col0 = np.clip(np.floor(u_lo - 0.5), 0, cam.width)
  col1 = np.clip(np.ceil(u_hi - 0.5), -1, cam.width - 1)
  row0 = np.clip(np.floor(v_lo - 0.5), 0, cam.height)
  row1 = np.clip(np.ceil(v_hi - 0.5), -1, cam.height - 1)
  return np.stack([row0, row1, col0, col1], axis=1).astype(np.int64)


def cast_camera(cam: camera_lib.PinholeCamera, solids: Solids):
  """Nearest hits of a camera's rays.

  Boxes covering few pixels are tested together in one batch of
  (pixel, box) pairs; large ones one at a time on their screen rectangle.

  Returns:
    origin ``(3,)``, dirs ``(H, W, 3)`` world rays, depth ``(H, W)`` (inf = sky),
    and hit ``(H, W)`` int: solid index, -1 ground, -2 sky.
  """
  origin, flat_dirs = cam.rays()
  dirs = flat_dirs.reshape(cam.height, cam.width, 3)
  depth = ground_hits(origin, flat_dirs).reshape(cam.height, cam.width)
  hit = np.where(np.isfinite(depth), -1, -2)
  rects = _screen_rects(cam, solids)
  rows, cols = rects[:, 1] - rects[:, 0] + 1, rects[:, 3] - rects[:, 2] + 1
  on_screen = (rows > 0) & (cols > 0)
  area = np.where(on_screen, rows * cols, 0)
  small = np.flatnonzero(on_screen & (area <= _BATCH_MAX_PIXELS))
  if len(small):
    sizes = area[small]
    obj = np.repeat(small, sizes)
    offset = np.arange(sizes.sum()) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    pix = (rects[obj, 0] + offset // cols[obj]) * cam.width + rects[obj, 2] + offset % cols[obj]
    cos_yaw, sin_yaw = solids.cos_sin_yaws
    t = _intersect_rotated(
      origin, flat_dirs[pix], solids.centers[obj], solids.half_sizes[obj], cos_yaw[obj], sin_yaw[obj]
    )
    found = np.isfinite(t)
    pix, obj, t = pix[found], obj[found], t[found]
    flat_depth, flat_hit = depth.reshape(-1), hit.reshape(-1)
    before = flat_depth.copy()
    np.minimum.at(flat_depth, pix, t)
    wins = (t == flat_depth[pix]) & (t < before[pix])
    flat_hit[pix[wins]] = obj[wins]
  for i in np.flatnonzero(on_screen & (area > _BATCH_MAX_PIXELS)):
    r0, r1, c0, c1 = rects[i]
    window = dirs[r0 : r1 + 1, c0 : c1 + 1]
    t = intersect_box(origin, window.reshape(-1, 3), solids.centers[i], solids.half_sizes[i], solids.yaws[i]).reshape(
      window.shape[:2]
    )
    d_win = depth[r0 : r1 + 1, c0 : c1 + 1]
    closer = t < d_win
    d_win[closer] = t[closer]
    hit[r0 : r1 + 1, c0 : c1 + 1][closer] = i
  return origin, dirs, depth, hit


def render(scene: Scene, cam: camera_lib.PinholeCamera) -> Render:
  """Renders one camera: shaded RGB, optical-axis depth and the instance buffer."""
  origin, dirs, depth, hit = cast_camera(cam, scene.solids)
  flat_dirs = dirs.reshape(-1, 3)
  flat_depth = depth.reshape(-1)
  flat_hit = hit.reshape(-1)
  ray_lengths = camera_lib.pixel_ray_lengths(cam)
  rgb = np.empty((flat_hit.size, 3), np.uint8)
  for start in range(0, flat_hit.size, _SHADE_CHUNK):
    chunk = slice(start, start + _SHADE_CHUNK)
    rgb[chunk] = _shade(scene, origin, flat_dirs[chunk], flat_depth[chunk], flat_hit[chunk], ray_lengths[chunk])
  instance = np.zeros(flat_hit.size, np.uint16)
  boxes = np.flatnonzero(flat_hit >= 0)
  instance[boxes] = scene.solids.instance[flat_hit[boxes]].astype(np.uint16)
  return Render(
    rgb.reshape(cam.height, cam.width, 3), depth.astype(np.float32), instance.reshape(cam.height, cam.width)
  )


def _shade(
  scene: Scene, origin: np.ndarray, dirs: np.ndarray, depth: np.ndarray, hit: np.ndarray, ray_lengths: np.ndarray
) -> np.ndarray:
  """``(P, 3)`` uint8 colours of P pixels from their world rays ``(P, 3)``, depth, hit and ray lengths ``(P,)``.

  Every pixel is shaded on its own, so an image is shaded in chunks that keep the temporaries in cache; shading
  is float32 throughout (hit points to a fraction of a millimetre within a town, colours to far below one
  step of the uint8 output).
  """
  origin = np.asarray(origin, np.float32)
  dirs, depth, ray_lengths = (np.asarray(a, np.float32) for a in (dirs, depth, ray_lengths))
  colour = np.empty((hit.size, 3), np.float32)
  tint = scene.lighting.tint.astype(np.float32)
  sky = np.flatnonzero(hit == -2)
  colour[sky] = _sky(scene.lighting, dirs[sky, 2] / ray_lengths[sky])
  ground = np.flatnonzero(hit == -1)
  if len(ground):
    t = depth[ground]
    gx = origin[0] + t * dirs[ground, 0]
    gy = origin[1] + t * dirs[ground, 1]
    lit = ~scene.shadows.lookup(gx, gy)
    albedo = town_lib.ground_albedo(scene.town, gx, gy)
    light = np.float32(scene.lighting.ambient) + np.float32(scene.lighting.sun * scene.lighting.sun_dir[2]) * lit
    colour[ground] = albedo * (light[:, None] * tint)
  boxes = np.flatnonzero(hit >= 0)
  if len(boxes):
    idx = hit[boxes]
    p = origin + depth[boxes, None] * dirs[boxes]
    albedo, normal = _surface(scene.solids, idx, p)
    lambert = np.clip(normal @ scene.lighting.sun_dir.astype(np.float32), 0.0, None)
    light = scene.lighting.ambient * (0.85 + 0.15 * normal[:, 2]) + scene.lighting.sun * lambert
    colour[boxes] = albedo * (light[:, None] * tint)
  # Haze on every hit (none on the sky). Ray directions have unit optical-axis z; their lengths are those of
  # the camera-frame directions. Adding 0 * (...) to a sky pixel leaves it as it is.
  with np.errstate(invalid="ignore"):
    dist = depth * ray_lengths
    haze = np.where(hit != -2, 1.0 - np.exp(dist * np.float32(-1.0 / 900.0)), np.float32(0.0))
  colour += haze[:, None] * (scene.lighting.sky_horizon.astype(np.float32) - colour)
  return np.round(255.0 * np.sqrt(np.clip(colour, 0, 1))).astype(np.uint8)


def _sky(lighting: Lighting, up: np.ndarray) -> np.ndarray:
  """``(N, 3)`` sky colour of rays whose unit directions have world z `up` ``(N,)``."""
  w = np.clip(up * 2.5, 0, 1)[:, None]
  return (1 - w) * lighting.sky_horizon + w * lighting.sky_zenith


def _surface(solids: Solids, idx: np.ndarray, p_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Albedo ``(K, 3)`` and world normal ``(K, 3)`` (float32) at float32 hit points ``(K, 3)`` on solids ``idx``."""
  f32 = solids.float32
  half = f32["half_sizes"][idx]
  c, s = f32["cos"][idx], f32["sin"][idx]
  rel = p_world - f32["centers"][idx]
  local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], -1)
  q = local / half
  axis = np.argmax(np.abs(q), axis=1)
  sign = np.sign(q[np.arange(len(q)), axis])
  n_local = np.zeros_like(q)
  n_local[np.arange(len(q)), axis] = sign
  normal = np.stack([c * n_local[:, 0] - s * n_local[:, 1], s * n_local[:, 0] + c * n_local[:, 1], n_local[:, 2]], -1)
  albedo = f32["albedos"][idx]  # a fancy-indexed copy: styling below writes into it
  height = local[:, 2] + half[:, 2]  # metres above the box bottom
  kind = solids.kind[idx]
  veh = kind == VEHICLE
  side = axis < 2
  # Foliage: mottled, coarse leaf clumps.
  leaves = kind == FOLIAGE
  if leaves.any():
    mottle = town_lib.value_noise(
      p_world[leaves, 0] + p_world[leaves, 2], p_world[leaves, 1] - p_world[leaves, 2], 7, 0.6
    )
    albedo[leaves] *= (0.7 + 0.6 * mottle)[:, None]
  # Buildings: window grid on facades, grey flat roofs.
  b = kind == BUILDING
  along = np.where(axis == 0, local[:, 1] + half[:, 1], local[:, 0] + half[:, 0])
  fz = np.mod(height / f32["floor_heights"][idx], 1.0)
  fa = np.mod(along / f32["window_spacings"][idx], 1.0)
  window = b & side & (fz > 0.35) & (fz < 0.8) & (fa > 0.2) & (fa < 0.75) & (height > 1.0)
  albedo[window] = _WINDOW
  roof = b & (axis == 2)
  albedo[roof] = 0.5 * albedo[roof] + 0.5 * _ROOF
  # Vehicles: tyres and bumpers low, a glass band high, lights front and back.
  zf = height / (2 * half[:, 2])
  cabin = np.where(axis == 1, np.abs(q[:, 0]) < 0.55, np.abs(q[:, 1]) < 0.85)
  glass = veh & side & cabin & (zf > 0.6) & (zf < 0.92)
  albedo[glass] = _GLASS
  low = veh & side & (zf < 0.18)
  albedo[low] = 0.3 * albedo[low]
  wheel_r = 0.33
  wheel_x = np.abs(np.abs(local[:, 0]) - 0.62 * half[:, 0])
  wheel = veh & (axis == 1) & (wheel_x**2 + (height - wheel_r) ** 2 < wheel_r**2)
  albedo[wheel] = _TYRE
  lamp = veh & (axis == 0) & (zf > 0.3) & (zf < 0.45) & (np.abs(q[:, 1]) > 0.6)
  albedo[lamp & (sign > 0)] = _HEADLIGHT
  albedo[lamp & (sign < 0)] = _TAILLIGHT
  return albedo, normal
