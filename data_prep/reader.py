"""Reads OPV2V(-Air) folders: one frame = all agents of a scenario at a timestamp.

Layout and yaml keys: docs/data_format.md §1. `read_frame` returns NumPy arrays
named as the TFDS features of docs/data_format.md §2 (plus a few diagnostics),
so the TFDS builder only re-encodes them.

Conventions:
- Agents are sorted by integer id. An agent yaml's `agent_type` names its kind
  (`gair_jax.agents.KINDS`: `vehicle`, `uav` or `drone`, `rsu`); without one
  it is an RSU if its id is negative (OpenCOOD's V2XSet convention), else a
  vehicle (real OPV2V). `skip_rsus=True` leaves RSUs out of the frame (their
  ids are returned in `rsus_left_out`).
- Cameras are the yaml's `camera{i}` keys, in agent order then slot order;
  each must have its `<ts>_camera{i}.png`.
- `camera_to_agent` is built from `cords` and `lidar_pose`; the yaml
  `extrinsic` is ignored, as HEAL does.
- Objects are the union of all agents' `vehicles` by id; where several agents
  list the same id, the entry of the lowest agent id is used.
- Depth is returned in metres. The depth PNGs and visibility maps are read
  from the agent folder, or from parallel trees with the same
  `<split>/<scenario>/<agent>/` layout (`Roots`: HEAL's `OPV2V_Hetero/` for
  depth, `additional/` for visibility). A missing `_depth{i}.png` (plain OPV2V
  has none) raises `DataError` unless `allow_missing_depth=True`, which gives
  zeros (= unknown) and sets `depth_missing[k]`.
- A missing `_bev_visibility.png` makes every object visible to that agent;
  such agents are listed in `visibility_missing`. A map of another size than
  256 x 256 is resampled to it (nearest pixel), the map being taken to cover
  the same 100 m square around the agent.
- A missing `ego_speed` (unused by the model) is NaN; such agents are listed in
  `speed_missing`.

Every problem with the input raises `DataError`, whose message names the file
and the field.
"""

from __future__ import annotations

import dataclasses
import pathlib
import re
import struct
from typing import Any
import zlib

import numpy as np
import PIL.Image
import yaml

from gair_jax import agents
from gair_jax import geometry

# OPV2V's splits; `test_culvercity` is its held-out real-town test set.
SPLITS = ("train", "validate", "test", "test_culvercity")
VISIBILITY_SIZE = 256  # px, docs/data_format.md §1
VISIBILITY_RESOLUTION = 0.39  # m/px
_CARLA_DEPTH_SCALE = 1000.0 / (256**3 - 1)  # metres per unit of R + 256 G + 65536 B

_AGENT_DIR = re.compile(r"-?\d+")
_TIMESTAMP_YAML = re.compile(r"(\d+)\.yaml")
_CAMERA_KEY = re.compile(r"camera(\d+)")
# What PIL raises on a damaged PNG, beyond OSError (its usual one).
_PNG_ERRORS = (
  OSError,
  SyntaxError,
  ValueError,
  EOFError,
  IndexError,
  TypeError,
  struct.error,
  zlib.error,
  PIL.Image.DecompressionBombError,
)
# What turning a yaml value into numbers can raise: strings, mappings, ragged or
# self-referencing lists, integers beyond float64.
_NUMBER_ERRORS = (TypeError, ValueError, OverflowError, RecursionError)
# What parsing can raise beyond YAMLError: tag constructors (integers over
# Python's digit limit, impossible dates) and nesting too deep.
_YAML_ERRORS = (yaml.YAMLError, ValueError, TypeError, OverflowError, RecursionError)


class DataError(ValueError):
  """Bad raw input; `file` and `field` say where."""

  def __init__(self, file, field: str, problem: str):
    self.file = str(file)
    self.field = field
    self.problem = problem
    super().__init__(f"{self.file}: field {field!r}: {problem}")

  def __reduce__(self):
    """Pickles by its three parts, so that a DataError crosses from a build's worker processes."""
    return type(self), (self.file, self.field, self.problem)


class _YamlLoader(yaml.CSafeLoader if hasattr(yaml, "CSafeLoader") else yaml.SafeLoader):
  """Safe yaml loader that also reads `1e-05`-style floats as numbers.

  YAML 1.1 (PyYAML) requires a dot in floats, so `1e-05` would otherwise be a
  string; CARLA/OpenCDA dumps contain such values.
  """


_YamlLoader.add_implicit_resolver(
  "tag:yaml.org,2002:float",
  re.compile(
    r"""^[-+]?(?:[0-9][0-9_]*\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                   |[0-9][0-9_]*[eE][-+]?[0-9]+
                   |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                   |\.(?:inf|Inf|INF)|[-+]\.(?:inf|Inf|INF)
                   |\.(?:nan|NaN|NAN))$""",
    re.X,
  ),
  list("-+0123456789."),
)


@dataclasses.dataclass(frozen=True)
class FrameRef:
  """One frame on disk: a scenario folder at one timestamp.

  Attributes:
    scenario_dir: `RAW/<split>/<scenario>`.
    timestamp: the file stem, e.g. `"000068"`.
    agent_dirs: names of the agent folders that have `<timestamp>.yaml`,
      sorted by integer id.
  """

  scenario_dir: pathlib.Path
  timestamp: str
  agent_dirs: tuple[str, ...]

  @property
  def scenario(self) -> str:
    return self.scenario_dir.name

  @property
  def split(self) -> str:
    return self.scenario_dir.parent.name

  def agent_file(self, agent_dir: str, suffix: str, root=None) -> pathlib.Path:
    """`RAW/<split>/<scenario>/<agent>/<timestamp><suffix>`, or the same path under the tree `root`."""
    scenario_dir = self.scenario_dir if root is None else pathlib.Path(root) / self.split / self.scenario
    return scenario_dir / agent_dir / f"{self.timestamp}{suffix}"


@dataclasses.dataclass(frozen=True)
class Roots:
  """Parallel trees with RAW's `<split>/<scenario>/<agent>/` layout; None = the agent folder itself.

  Attributes:
    depth: where `<timestamp>_depth{i}.png` lie (HEAL's `OPV2V_Hetero/`).
    visibility: where `<timestamp>_bev_visibility.png` lie (HEAL's `additional/`).
  """

  depth: pathlib.Path | str | None = None
  visibility: pathlib.Path | str | None = None


def list_splits(raw_dir) -> list[str]:
  """The splits of `SPLITS` that exist as folders under `raw_dir`."""
  raw_dir = pathlib.Path(raw_dir)
  if not raw_dir.is_dir():
    raise DataError(raw_dir, "raw_dir", "folder does not exist")
  return [s for s in SPLITS if (raw_dir / s).is_dir()]


def unknown_split_folders(raw_dir) -> list[str]:
  """Folders directly under `raw_dir` that are not a split of `SPLITS` (nor hidden), sorted: never read."""
  return sorted(
    p.name
    for p in pathlib.Path(raw_dir).iterdir()
    if p.is_dir() and p.name not in SPLITS and not p.name.startswith(".")
  )


def list_frames(raw_dir, split: str) -> list[FrameRef]:
  """All frames of a split, sorted by (scenario, timestamp).

  A frame exists for every timestamp for which at least one agent folder has
  a `<timestamp>.yaml`; it holds exactly those agents. Scenario folders named
  `*.partial` (left by an interrupted `data_prep.synth` run) or hidden are skipped.
  """
  split_dir = pathlib.Path(raw_dir) / split
  if not split_dir.is_dir():
    raise DataError(split_dir, "split", "folder does not exist")
  frames = []
  for scenario_dir in sorted(p for p in split_dir.iterdir() if p.is_dir() and not _unfinished(p.name)):
    agents_by_ts: dict[str, list[str]] = {}
    agent_dirs = [p for p in scenario_dir.iterdir() if p.is_dir() and _AGENT_DIR.fullmatch(p.name)]
    for agent_dir in sorted(agent_dirs, key=lambda p: int(p.name)):
      for f in agent_dir.iterdir():
        match = _TIMESTAMP_YAML.fullmatch(f.name)
        if match:
          agents_by_ts.setdefault(match.group(1), []).append(agent_dir.name)
    for ts in sorted(agents_by_ts):
      frames.append(FrameRef(scenario_dir, ts, tuple(agents_by_ts[ts])))
  return frames


def _unfinished(scenario_name: str) -> bool:
  """Hidden folders and `*.partial` (a scenario the generator has not finished)."""
  return scenario_name.startswith(".") or scenario_name.endswith(".partial")


def load_yaml(path) -> dict:
  """Parses an agent yaml into a dict (fast C loader where available)."""
  path = pathlib.Path(path)
  try:
    raw = path.read_bytes()
  except OSError as e:
    raise DataError(path, "<file>", f"cannot read yaml: {e}") from e
  try:
    text = raw.decode("utf-8")
  except UnicodeDecodeError as e:
    raise DataError(
      path, "<file>", f"not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start}); a binary or damaged file?"
    ) from e
  try:
    data = yaml.load(text, Loader=_YamlLoader)
  except _YAML_ERRORS as e:
    raise DataError(path, "<yaml>", f"malformed yaml: {e}") from e
  if not isinstance(data, dict):
    raise DataError(path, "<yaml>", f"expected a mapping at top level, got {type(data).__name__}")
  return data


def _numbers(value: Any, shape: tuple[int, ...], path, field: str) -> np.ndarray:
  """`value` as a finite float64 array of `shape`, else DataError."""
  try:
    arr = np.asarray(value, dtype=np.float64)
  except _NUMBER_ERRORS as e:
    raise DataError(path, field, f"expected numbers of shape {shape}, got {value!r}") from e
  if arr.shape != shape:
    raise DataError(path, field, f"expected shape {shape}, got {arr.shape}: {value!r}")
  if not np.all(np.isfinite(arr)):
    raise DataError(path, field, f"contains NaN or inf: {value!r}")
  return arr


def _field(data: dict, key: str, path, parent: str = "") -> Any:
  name = f"{parent}.{key}" if parent else key
  if not isinstance(data, dict) or key not in data:
    raise DataError(path, name, "missing")
  return data[key]


def _open_png(path, field: str) -> PIL.Image.Image:
  """Opens and fully decodes a PNG; missing or corrupt files raise DataError."""
  path = pathlib.Path(path)
  if not path.is_file():
    raise DataError(path, field, "file is missing")
  try:
    with PIL.Image.open(path) as im:
      im.load()
      return im.copy() if im.mode != "P" else im.convert("RGB")
  except _PNG_ERRORS as e:
    raise DataError(path, field, f"corrupt or truncated image: {e}") from e


def read_rgb(path, field: str = "camera") -> np.ndarray:
  """Camera image as `(H, W, 3)` uint8."""
  im = _open_png(path, field)
  if im.mode != "RGB":
    if im.mode not in ("RGBA", "L", "LA"):
      raise DataError(path, field, f"unsupported camera image mode {im.mode!r}")
    im = im.convert("RGB")
  return np.asarray(im, dtype=np.uint8)


def read_depth(path, field: str = "depth") -> np.ndarray:
  """Depth image in metres, `(H, W)` float32, decoded by PNG mode.

  8-bit grey = metres (OPV2V-H), 16-bit grey = centimetres, RGB(A) = CARLA's
  24-bit encoding `1000 (R + 256 G + 65536 B) / (256^3 - 1)` m.
  """
  im = _open_png(path, field)
  if im.mode == "L":
    return np.asarray(im, dtype=np.float32)
  if im.mode in ("I;16", "I;16B", "I;16L", "I"):  # PNG has no 32-bit grey: 'I' is 16-bit.
    return (np.asarray(im).astype(np.float64) / 100.0).astype(np.float32)
  if im.mode in ("RGB", "RGBA"):
    rgb = np.asarray(im, dtype=np.float64)[..., :3]
    units = rgb[..., 0] + 256.0 * rgb[..., 1] + 65536.0 * rgb[..., 2]
    return (units * _CARLA_DEPTH_SCALE).astype(np.float32)
  raise DataError(path, field, f"unsupported depth image mode {im.mode!r} (expected L, I;16 or RGB)")


def read_visibility(path) -> np.ndarray | None:
  """`_bev_visibility.png` as a `(256, 256)` bool map, or None if absent.

  A map of any other size `(H, W)` is taken to cover the same square and
  resampled to 256 x 256 by nearest pixel (output pixel i reads source pixel
  `floor((i + 0.5) H / 256)`).
  """
  path = pathlib.Path(path)
  if not path.exists():
    return None
  im = _open_png(path, "bev_visibility")
  arr = np.asarray(im)
  if arr.ndim not in (2, 3) or min(arr.shape[:2]) < 1:
    raise DataError(path, "bev_visibility", f"expected a 2-D map, got shape {arr.shape}")
  vis = arr.reshape(arr.shape[0], arr.shape[1], -1).any(axis=-1)
  rows = ((np.arange(VISIBILITY_SIZE) + 0.5) * vis.shape[0] / VISIBILITY_SIZE).astype(np.int64)
  cols = ((np.arange(VISIBILITY_SIZE) + 0.5) * vis.shape[1] / VISIBILITY_SIZE).astype(np.int64)
  return vis[rows[:, None], cols[None, :]]


def _agent_kind(data: dict, agent_id: int, path) -> int:
  """`agent_type`'s kind; without one an RSU for a negative id (OpenCOOD), else a vehicle."""
  if "agent_type" not in data:
    return agents.RSU if agent_id < 0 else agents.VEHICLE
  kind = data["agent_type"]
  if not isinstance(kind, str) or kind not in agents.KINDS:
    raise DataError(path, "agent_type", f"expected one of {sorted(agents.KINDS)}, got {kind!r}")
  return agents.KINDS[kind]


def _cameras(data: dict, path) -> list[tuple[int, np.ndarray, np.ndarray]]:
  """`(slot, cords (6,), intrinsic (3, 3))` of each `camera{i}` key, by slot."""
  cams = []
  for key in data:
    match = _CAMERA_KEY.fullmatch(str(key))
    if not match:
      continue
    cam = data[key]
    cords = _numbers(_field(cam, "cords", path, key), (6,), path, f"{key}.cords")
    intrinsic = _numbers(_field(cam, "intrinsic", path, key), (3, 3), path, f"{key}.intrinsic")
    cams.append((int(match.group(1)), cords, intrinsic))
  return sorted(cams, key=lambda c: c[0])


def _objects(data: dict, path) -> dict[int, np.ndarray]:
  """World boxes `(7,)` of an agent yaml's `vehicles`, by object id."""
  vehicles = data.get("vehicles") or {}
  if not isinstance(vehicles, dict):
    raise DataError(path, "vehicles", f"expected a mapping of id -> object, got {type(vehicles).__name__}")
  boxes = {}
  for obj_id, obj in vehicles.items():
    name = f"vehicles.{obj_id}"
    try:
      obj_id_int = int(obj_id)
    except (TypeError, ValueError, OverflowError) as e:
      raise DataError(path, name, "object id is not an integer") from e
    parts = {
      k: _numbers(_field(obj, k, path, name), (3,), path, f"{name}.{k}")
      for k in ("location", "center", "extent", "angle")
    }
    boxes[obj_id_int] = geometry.object_box_world(**parts)
  return boxes


def read_frame(
  ref: FrameRef,
  *,
  allow_missing_depth: bool = False,
  load_images: bool = True,
  roots: Roots = Roots(),
  skip_rsus: bool = False,
) -> dict[str, Any]:
  """Reads one frame.

  Args:
    ref: the frame, from `list_frames`.
    allow_missing_depth: a missing `_depth{i}.png` gives zeros and sets
      `depth_missing` instead of raising.
    load_images: False skips camera and depth PNGs (`camera_images` and
      `camera_depths` are then empty lists), e.g. for inspection.
    roots: parallel trees holding the depth PNGs and visibility maps.
    skip_rsus: leave RSU agents out (listed in `rsus_left_out`).

  Returns:
    A dict with, for A agents, K cameras and M objects:
      `scenario`, `timestamp` (str); `agent_ids` int64 `(A,)`; `agent_kinds`
      int32 `(A,)` (0 vehicle, 1 UAV); `lidar_poses` float64 `(A, 6)` (world
      pose of each agent frame); `ego_speeds` float32 `(A,)` km/h;
      `camera_agent`, `camera_slot` int32 `(K,)`; `camera_intrinsics` float32
      `(K, 3, 3)`; `camera_to_agent` float32 `(K, 4, 4)` (OpenCV camera ->
      agent frame); `camera_images` K x uint8 `(H, W, 3)`; `camera_depths`
      K x float32 `(H, W)` metres, 0 = unknown; `box_ids` int64 `(M,)`;
      `boxes_world` float32 `(M, 7)` (world frame); `box_visible` bool
      `(M, A)`; and diagnostics `depth_missing` bool `(K,)`,
      `visibility_missing` (agent ids without `_bev_visibility.png`),
      `speed_missing` (agent ids without `ego_speed`), `rsus_left_out` (ids),
      `agent_yamls` (the yaml path of each kept agent, for messages).
      `agent_kinds` holds `gair_jax.agents` kinds (0 vehicle, 1 UAV, 2 RSU).

  Raises:
    DataError: on any bad or missing input, naming the file and field.
  """
  agent_ids, kinds, poses, speeds = [], [], [], []
  cam_agent, cam_slot, intrinsics, cam_to_agent = [], [], [], []
  images, depths, depth_missing = [], [], []
  objects: dict[int, np.ndarray] = {}
  visibility_maps, visibility_missing, speed_missing, rsus_left_out, yamls = [], [], [], [], []
  for agent_dir in ref.agent_dirs:
    yaml_path = ref.agent_file(agent_dir, ".yaml")
    data = load_yaml(yaml_path)
    kind = _agent_kind(data, int(agent_dir), yaml_path)
    if skip_rsus and kind == agents.RSU:
      rsus_left_out.append(int(agent_dir))
      continue
    a = len(agent_ids)
    agent_ids.append(int(agent_dir))
    kinds.append(kind)
    yamls.append(str(yaml_path))
    pose = _numbers(_field(data, "lidar_pose", yaml_path), (6,), yaml_path, "lidar_pose")
    poses.append(pose)
    if "ego_speed" in data:
      speeds.append(_numbers(data["ego_speed"], (), yaml_path, "ego_speed"))
    else:
      speeds.append(np.nan)
      speed_missing.append(int(agent_dir))
    for slot, cords, intrinsic in _cameras(data, yaml_path):
      cam_agent.append(a)
      cam_slot.append(slot)
      intrinsics.append(intrinsic)
      cam_to_agent.append(geometry.camera_to_agent(cords, pose))
      if load_images:
        image = read_rgb(ref.agent_file(agent_dir, f"_camera{slot}.png"), f"camera{slot}")
        depth_path = ref.agent_file(agent_dir, f"_depth{slot}.png", roots.depth)
        missing = allow_missing_depth and not depth_path.exists()
        depth = np.zeros(image.shape[:2], np.float32) if missing else read_depth(depth_path, f"depth{slot}")
        if depth.shape != image.shape[:2]:
          raise DataError(
            depth_path, f"depth{slot}", f"size {depth.shape} differs from camera{slot}'s {image.shape[:2]}"
          )
        images.append(image)
        depths.append(depth)
        depth_missing.append(missing)
    for obj_id, box in _objects(data, yaml_path).items():
      objects.setdefault(obj_id, box)
    vis = read_visibility(ref.agent_file(agent_dir, "_bev_visibility.png", roots.visibility))
    if vis is None:
      visibility_missing.append(int(agent_dir))
    visibility_maps.append(vis)

  box_ids = np.array(sorted(objects), dtype=np.int64)
  boxes_world = np.array([objects[i] for i in box_ids], dtype=np.float64).reshape(-1, 7)
  poses_arr = np.array(poses, dtype=np.float64).reshape(-1, 6)
  return {
    "scenario": ref.scenario,
    "timestamp": ref.timestamp,
    "agent_ids": np.array(agent_ids, dtype=np.int64),
    "agent_kinds": np.array(kinds, dtype=np.int32),
    "lidar_poses": poses_arr,
    "ego_speeds": np.array(speeds, dtype=np.float32),
    "camera_agent": np.array(cam_agent, dtype=np.int32),
    "camera_slot": np.array(cam_slot, dtype=np.int32),
    "camera_intrinsics": np.array(intrinsics, dtype=np.float32).reshape(-1, 3, 3),
    "camera_to_agent": np.array(cam_to_agent, dtype=np.float32).reshape(-1, 4, 4),
    "camera_images": images,
    "camera_depths": depths,
    "box_ids": box_ids,
    "boxes_world": boxes_world.astype(np.float32),
    "box_visible": box_visibility(boxes_world, poses_arr, visibility_maps),
    "depth_missing": np.array(depth_missing, dtype=bool),
    "visibility_missing": visibility_missing,
    "speed_missing": speed_missing,
    "rsus_left_out": rsus_left_out,
    "agent_yamls": yamls,
  }


def cameras_per_agent(frame: dict[str, Any]) -> np.ndarray:
  """`(A,)` int64: the number of cameras of each agent of a `read_frame` dict."""
  return np.bincount(frame["camera_agent"], minlength=len(frame["agent_ids"])).astype(np.int64)


def check_camera_counts(frame: dict[str, Any], counts: dict[str, int]) -> None:
  """Checks every agent's camera count against `counts` (kind name -> cameras), adding kinds not yet in it.

  The first agent of a kind seen fixes that kind's count; `counts` is updated
  in place only when the whole frame agrees.

  Raises:
    DataError: naming the agent yaml, for an agent whose count differs from its kind's.
  """
  seen = dict(counts)
  for kind, count, yaml_path in zip(frame["agent_kinds"], cameras_per_agent(frame), frame["agent_yamls"]):
    name = agents.NAMES[int(kind)]
    expected = seen.setdefault(name, int(count))
    if count != expected:
      raise DataError(
        yaml_path, "camera{i}", f"a {name} with {count} cameras; this dataset's {name}s have {expected} (first seen)"
      )
  counts.update(seen)


def box_visibility(
  boxes_world: np.ndarray, lidar_poses: np.ndarray, visibility_maps: list[np.ndarray | None]
) -> np.ndarray:
  """`(M, A)` bool: box centre m falls on a nonzero pixel of agent a's map.

  Args:
    boxes_world: `(M, 7)` boxes in the world frame.
    lidar_poses: `(A, 6)` agent poses.
    visibility_maps: per agent a `(256, 256)` bool map in that agent's frame,
      or None (then every object counts as visible to it).
  """
  visible = np.ones((len(boxes_world), len(visibility_maps)), dtype=bool)
  for a, vis in enumerate(visibility_maps):
    if vis is None or not len(boxes_world):
      continue
    world_to_agent = np.linalg.inv(geometry.pose_to_matrix(lidar_poses[a]))
    centres = geometry.transform_points(world_to_agent, boxes_world[:, :3])
    row, col = geometry.bev_visibility_pixel(centres[:, 0], centres[:, 1], VISIBILITY_RESOLUTION, VISIBILITY_SIZE)
    inside = (row >= 0) & (row < VISIBILITY_SIZE) & (col >= 0) & (col < VISIBILITY_SIZE)
    visible[:, a] = inside & vis[np.clip(row, 0, VISIBILITY_SIZE - 1), np.clip(col, 0, VISIBILITY_SIZE - 1)]
  return visible
