"""File encoders for the OPV2V layout and the scenario-level atomic write.

PNGs are written with Pillow (no timestamps or other run-dependent chunks),
YAML with the safe dumper in a fixed key order, so a generation is
byte-for-byte reproducible. A scenario is written into
``<split>/<scenario>.partial/`` and renamed to ``<split>/<scenario>/`` only
when complete.
"""

from __future__ import annotations

import pathlib
import shutil

import numpy as np
from PIL import Image
import yaml

PARTIAL_SUFFIX = ".partial"
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)  # libyaml is ~20x faster


def write_rgb(path: pathlib.Path, rgb: np.ndarray) -> None:
  """``(H, W, 3)`` uint8 -> RGB PNG."""
  Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8), mode="RGB").save(path, compress_level=3)


def write_depth_8bit(path: pathlib.Path, depth_m: np.ndarray) -> None:
  """``(H, W)`` metres (inf = no return) -> 8-bit grey PNG in whole metres, saturating at 255."""
  grey = np.clip(np.round(np.nan_to_num(depth_m, posinf=255.0)), 0, 255).astype(np.uint8)
  Image.fromarray(grey, mode="L").save(path, compress_level=3)


def write_grey(path: pathlib.Path, image: np.ndarray) -> None:
  """``(H, W)`` uint8 -> grey PNG."""
  Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8), mode="L").save(path, compress_level=3)


def write_instance(path: pathlib.Path, instance: np.ndarray) -> None:
  """``(H, W)`` uint16 (vehicle id + 1, 0 = none) -> 16-bit grey PNG."""
  Image.fromarray(np.ascontiguousarray(instance, dtype=np.uint16)).save(path, compress_level=3)


def write_yaml(path: pathlib.Path, data: dict) -> None:
  with open(path, "w") as f:
    yaml.dump(data, f, Dumper=_DUMPER, sort_keys=False, default_flow_style=None, width=1000)


def write_pcd(path: pathlib.Path, points: np.ndarray) -> None:
  """``(P, 4)`` x y z intensity -> ASCII PCD v0.7."""
  points = np.asarray(points, dtype=np.float32).reshape(-1, 4)
  header = (
    "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z intensity\n"
    "SIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
    f"WIDTH {len(points)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(points)}\nDATA ascii\n"
  )
  with open(path, "w") as f:
    f.write(header)
    np.savetxt(f, points, fmt="%.3f %.3f %.3f %.2f")


def begin_scenario(split_dir: pathlib.Path, name: str) -> pathlib.Path | None:
  """A fresh ``<name>.partial`` folder to write into, or None if ``<name>`` is already complete."""
  final = split_dir / name
  if final.is_dir():
    return None
  partial = split_dir / (name + PARTIAL_SUFFIX)
  if partial.exists():
    shutil.rmtree(partial)
  partial.mkdir(parents=True)
  return partial


def finish_scenario(partial: pathlib.Path) -> pathlib.Path:
  """Renames a fully written ``<name>.partial`` folder to ``<name>``."""
  final = partial.with_name(partial.name[: -len(PARTIAL_SUFFIX)])
  partial.rename(final)
  return final


def folder_bytes(path: pathlib.Path) -> int:
  return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
