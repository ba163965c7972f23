"""Converts other datasets' layouts into the OPV2V layout `data_prep.reader` reads (docs/data_format.md §1, §4).

    python -m data_prep.convert airv2x --src SRC --out RAW [--split train] [--classes 1,2,3,4,5,6] [--copy]

AirV2X-Perception (github.com/taco-group/AirV2X-Perception, its
`opencood/utils/airv2x_utils.py` and `data_utils/datasets/airv2x/basedataset.py`
fix the facts used here) keeps one folder per sequence, then per timestamp, then
per agent:

    SRC/<sequence>/timestamp_<t>/objects.pkl
    SRC/<sequence>/timestamp_<t>/agent_<id>/metadata.pkl
                                           <name>_camera.png, <name>_depth.png

`metadata.pkl` holds `agent_type` (`vehicle`, `rsu`, `drone`),
`odometry.ego_pos` (the agent's world pose `[x, y, z, roll, yaw, pitch]`),
`lidar.lidar_pose` and, per camera `<name>_camera`, `cords` (both relative to
`ego_pos`, composed by adding component-wise, AirV2X's `get_abs_world_pose`) and
`intrinsic`. Camera order (AirV2X's `get_ex_intrinsic`): vehicle front,
front_left, front_right, rear, rear_left, rear_right; RSU back, front, left,
right; drone bev. `objects.pkl` maps object id to `class`, `location` `[x, y, z,
roll, yaw, pitch]`, `center` and `extent` (half sizes); AirV2X keeps classes 1-6
(`filter_objects`), the default of `--classes`; the summary counts every class.

Output: `RAW/<split>/<sequence>/<id>/<t>.yaml` (`agent_type`, `lidar_pose`,
`camera{i}` with world `cords` and `intrinsic`, `vehicles`) with the images hard
linked (or copied with `--copy`) as `<t>_camera{i}.png` and `<t>_depth{i}.png`.
Bad input raises `reader.DataError` naming the file and field.
"""

from __future__ import annotations

import collections
from collections.abc import Sequence
import os
import pathlib
import pickle
import re
import shutil
import sys
from typing import Any

from absl import app
from absl import flags
import numpy as np
import yaml

from data_prep import reader

AIRV2X_CAMERAS = {
  "vehicle": ("front", "front_left", "front_right", "rear", "rear_left", "rear_right"),
  "rsu": ("back", "front", "left", "right"),
  "drone": ("bev",),
}
AIRV2X_CLASSES = (1, 2, 3, 4, 5, 6)
_TIMESTAMP_DIR = re.compile(r"timestamp_(\d+)")
_AGENT_DIR = re.compile(r"agent_(\d+)")
# What unpickling damaged bytes can raise.
_PICKLE_ERRORS = (pickle.UnpicklingError, EOFError, AttributeError, ImportError, IndexError, TypeError, ValueError)
# Globals a metadata / objects pickle may name: containers and NumPy arrays, nothing that runs code.
_SAFE_GLOBALS = {
  ("collections", "OrderedDict"),
  ("numpy", "ndarray"),
  ("numpy", "dtype"),
  ("numpy.core.multiarray", "_reconstruct"),
  ("numpy.core.multiarray", "scalar"),
  ("numpy._core.multiarray", "_reconstruct"),
  ("numpy._core.multiarray", "scalar"),
}


class _SafeUnpickler(pickle.Unpickler):
  def find_class(self, module, name):
    if (module, name) not in _SAFE_GLOBALS:
      raise pickle.UnpicklingError(f"refusing to load {module}.{name}")
    return super().find_class(module, name)


def load_pickle(path) -> dict:
  """A dataset pickle as a dict (only containers and NumPy arrays are loaded)."""
  path = pathlib.Path(path)
  try:
    with path.open("rb") as f:
      data = _SafeUnpickler(f).load()
  except OSError as e:
    raise reader.DataError(path, "<file>", f"cannot read pickle: {e}") from e
  except _PICKLE_ERRORS as e:
    raise reader.DataError(path, "<pickle>", f"corrupt pickle: {type(e).__name__}: {e}") from e
  if not isinstance(data, dict):
    raise reader.DataError(path, "<pickle>", f"expected a mapping at top level, got {type(data).__name__}")
  return data


def _numbers(value, shape: tuple[int, ...], path, field: str) -> np.ndarray:
  return reader._numbers(value, shape, path, field)


def _pose(value, path, field: str) -> list[float]:
  return _numbers(value, (6,), path, field).tolist()


def _get(data: dict, key: str, path, parent: str = "") -> Any:
  return reader._field(data, key, path, parent)


def _add_poses(relative: list[float], base: list[float]) -> list[float]:
  """AirV2X's `get_abs_world_pose`: a sensor pose relative to its agent, added component-wise."""
  return [r + b for r, b in zip(relative, base)]


def _objects(path, classes: Sequence[int], class_counts: collections.Counter) -> dict[int, dict]:
  """`objects.pkl` as OPV2V `vehicles` entries, only objects of `classes`; counts every class."""
  vehicles = {}
  for obj_id, obj in load_pickle(path).items():
    name = f"{obj_id}"
    try:
      obj_id_int = int(obj_id)
    except (TypeError, ValueError, OverflowError) as e:
      raise reader.DataError(path, name, "object id is not an integer") from e
    try:
      cls = int(_get(obj, "class", path, name))
    except (TypeError, ValueError, OverflowError) as e:
      raise reader.DataError(path, f"{name}.class", f"not an integer: {obj.get('class')!r}") from e
    class_counts[cls] += 1
    if cls not in classes:
      continue
    location = _pose(_get(obj, "location", path, name), path, f"{name}.location")
    vehicles[obj_id_int] = {
      "location": location[:3],
      "center": _numbers(_get(obj, "center", path, name), (3,), path, f"{name}.center").tolist(),
      "extent": _numbers(_get(obj, "extent", path, name), (3,), path, f"{name}.extent").tolist(),
      "angle": location[3:],
    }
  return vehicles


def _agent_yaml(metadata: dict, path, vehicles: dict) -> tuple[dict, tuple[str, ...]]:
  """The OPV2V yaml of one AirV2X agent and its camera names in slot order."""
  agent_type = _get(metadata, "agent_type", path)
  if agent_type not in AIRV2X_CAMERAS:
    raise reader.DataError(path, "agent_type", f"expected one of {sorted(AIRV2X_CAMERAS)}, got {agent_type!r}")
  body = _pose(_get(_get(metadata, "odometry", path), "ego_pos", path, "odometry"), path, "odometry.ego_pos")
  lidar = _pose(_get(_get(metadata, "lidar", path), "lidar_pose", path, "lidar"), path, "lidar.lidar_pose")
  data = {"agent_type": agent_type, "lidar_pose": _add_poses(lidar, body), "vehicles": vehicles}
  names = AIRV2X_CAMERAS[agent_type]
  for slot, name in enumerate(names):
    key = f"{name}_camera"
    camera = _get(metadata, key, path)
    cords = _pose(_get(camera, "cords", path, key), path, f"{key}.cords")
    intrinsic = _numbers(_get(camera, "intrinsic", path, key), (3, 3), path, f"{key}.intrinsic")
    data[f"camera{slot}"] = {"cords": _add_poses(cords, body), "intrinsic": intrinsic.tolist()}
  return data, names


def _place(src: pathlib.Path, dst: pathlib.Path, field: str, copy: bool) -> None:
  if not src.is_file():
    raise reader.DataError(src, field, "file is missing")
  if dst.exists():
    dst.unlink()
  if copy:
    shutil.copyfile(src, dst)
  else:
    os.link(src, dst)


class _NoAliasDumper(yaml.SafeDumper):
  def ignore_aliases(self, data):
    return True


def convert_airv2x(
  src, out, split: str = "train", *, classes: Sequence[int] = AIRV2X_CLASSES, copy: bool = False
) -> dict[str, Any]:
  """Converts every sequence folder of `src` into `out/<split>/`.

  Returns:
    `{"sequences", "frames", "agent_frames": {agent_type: count}, "classes": {class: objects seen},
    "classes_kept": sorted classes}`.

  Raises:
    reader.DataError: naming the file and field of the first bad input.
  """
  src, out = pathlib.Path(src), pathlib.Path(out)
  if not src.is_dir():
    raise reader.DataError(src, "src", "folder does not exist")
  if split not in reader.SPLITS:
    raise reader.DataError(out / split, "split", f"not a split of {reader.SPLITS}")
  class_counts: collections.Counter = collections.Counter()
  agent_counts: collections.Counter = collections.Counter()
  sequences = sorted(p for p in src.iterdir() if p.is_dir() and not p.name.startswith("."))
  frames = 0
  for sequence in sequences:
    for ts_dir in sorted(p for p in sequence.iterdir() if p.is_dir() and _TIMESTAMP_DIR.fullmatch(p.name)):
      ts = f"{int(_TIMESTAMP_DIR.fullmatch(ts_dir.name).group(1)):06d}"
      vehicles = _objects(ts_dir / "objects.pkl", classes, class_counts)
      frames += 1
      for agent_dir in sorted(p for p in ts_dir.iterdir() if p.is_dir() and _AGENT_DIR.fullmatch(p.name)):
        agent_id = int(_AGENT_DIR.fullmatch(agent_dir.name).group(1))
        metadata_path = agent_dir / "metadata.pkl"
        own = {k: v for k, v in vehicles.items() if k != agent_id}
        data, names = _agent_yaml(load_pickle(metadata_path), metadata_path, own)
        agent_counts[data["agent_type"]] += 1
        target = out / split / sequence.name / str(agent_id)
        target.mkdir(parents=True, exist_ok=True)
        for slot, name in enumerate(names):
          _place(agent_dir / f"{name}_camera.png", target / f"{ts}_camera{slot}.png", f"camera{slot}", copy)
          _place(agent_dir / f"{name}_depth.png", target / f"{ts}_depth{slot}.png", f"depth{slot}", copy)
        (target / f"{ts}.yaml").write_text(yaml.dump(data, Dumper=_NoAliasDumper))
  return {
    "sequences": len(sequences),
    "frames": frames,
    "agent_frames": dict(sorted(agent_counts.items())),
    "classes": dict(sorted(class_counts.items())),
    "classes_kept": sorted(int(c) for c in classes),
  }


def main(argv: Sequence[str]) -> int:
  """`airv2x`: converts with the command's flags; returns the exit status (1: bad input)."""
  if len(argv) != 2 or argv[1] != "airv2x":
    raise app.UsageError("usage: python -m data_prep.convert airv2x --src SRC --out RAW")
  f = flags.FLAGS
  try:
    summary = convert_airv2x(f.src, f.out, f.split, classes=[int(c) for c in f.classes], copy=f.copy)
  except reader.DataError as e:
    print(f"error: {e}", file=sys.stderr)
    return 1
  print(
    f"{summary['frames']} frames of {summary['sequences']} sequences -> {f.out}/{f.split}; agent-frames "
    f"{summary['agent_frames']}; objects per class {summary['classes']} (kept: {summary['classes_kept']})"
  )
  return 0


def define_flags() -> None:
  """The command's flags, defined only when this module is the program."""
  flags.DEFINE_string("src", None, "AirV2X-Perception folder of sequence folders (one split).")
  flags.DEFINE_string("out", None, "OPV2V-layout folder to write (RAW of data_prep.build).")
  flags.DEFINE_string("split", "train", f"Split folder of RAW to write, one of {reader.SPLITS}.")
  flags.DEFINE_list("classes", [str(c) for c in AIRV2X_CLASSES], "Object classes kept as labels (AirV2X's).")
  flags.DEFINE_boolean("copy", False, "Copy the images instead of hard-linking them.")
  flags.mark_flags_as_required(["src", "out"])


if __name__ == "__main__":
  define_flags()
  app.run(main)
