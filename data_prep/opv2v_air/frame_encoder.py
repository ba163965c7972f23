"""Reads frames and encodes their PNGs, in worker processes or in this one: the costly part of a build.

`encode_frames(frames, options, workers)` yields `(ref, encoded or DataError)`
in the order of `frames` whatever `workers` is, and the bytes of an encoded
frame do not depend on it (each PNG is written by the same PIL call TFDS's
`Image` feature makes), so a build with N workers writes the same shards as
one with 1. Workers are `spawn`ed processes (no state forked from TFDS's
threads); at most `2 N` frames are in flight, so memory stays bounded when the
writer is slower than the workers.
"""

from __future__ import annotations

import collections
from collections.abc import Iterator, Sequence
import dataclasses
import io
import multiprocessing
from typing import Any

import numpy as np
import PIL.Image

from data_prep import reader

_MAX_DEPTH_CM = np.iinfo(np.uint16).max
_IN_FLIGHT_PER_WORKER = 2


@dataclasses.dataclass(frozen=True)
class ReadOptions:
  """How frames are read (`reader.read_frame`'s keyword arguments)."""

  allow_missing_depth: bool = False
  roots: reader.Roots = reader.Roots()
  skip_rsus: bool = False


def depth_to_centimetres(depth_m: np.ndarray) -> np.ndarray:
  """`(H, W)` metres -> `(H, W)` uint16 centimetres; 0 = no return.

  Depths of 655.36 m or more (e.g. CARLA's 1000 m sky) and non-finite or
  negative values become 0.
  """
  cm = np.round(np.asarray(depth_m, dtype=np.float64) * 100.0)
  cm[~np.isfinite(cm) | (cm < 0) | (cm > _MAX_DEPTH_CM)] = 0
  return cm.astype(np.uint16)


def png_bytes(array: np.ndarray) -> bytes:
  """`(H, W, 3)` uint8 or `(H, W)` uint16 as PNG bytes, as TFDS's `Image` feature encodes a PIL image."""
  buffer = io.BytesIO()
  PIL.Image.fromarray(array).save(buffer, format="png")
  return buffer.getvalue()


def encode(frame: dict[str, Any]) -> dict[str, Any]:
  """A `reader.read_frame` dict with its images and depths (centimetres) as PNG bytes."""
  return {
    **frame,
    "camera_images": [png_bytes(image) for image in frame["camera_images"]],
    "camera_depths": [png_bytes(depth_to_centimetres(depth)) for depth in frame["camera_depths"]],
  }


def read_and_encode(ref: reader.FrameRef, options: ReadOptions) -> dict[str, Any] | reader.DataError:
  """`encode(reader.read_frame(ref, ...))`, or the frame's `DataError` (returned, so that it crosses processes)."""
  try:
    frame = reader.read_frame(
      ref, allow_missing_depth=options.allow_missing_depth, roots=options.roots, skip_rsus=options.skip_rsus
    )
  except reader.DataError as e:
    return e
  return encode(frame)


def encode_frames(
  frames: Sequence[reader.FrameRef], options: ReadOptions, workers: int
) -> Iterator[tuple[reader.FrameRef, dict[str, Any] | reader.DataError]]:
  """`(ref, read_and_encode(ref, options))` for each of `frames`, in order, on `workers` processes (1: this one)."""
  if workers < 1:
    raise ValueError(f"workers must be >= 1, got {workers}")
  if workers == 1 or len(frames) <= 1:
    for ref in frames:
      yield ref, read_and_encode(ref, options)
    return
  with multiprocessing.get_context("spawn").Pool(workers) as pool:
    remaining = iter(frames)
    pending = collections.deque()

    def submit() -> None:
      ref = next(remaining, None)
      if ref is not None:
        pending.append((ref, pool.apply_async(read_and_encode, (ref, options))))

    for _ in range(_IN_FLIGHT_PER_WORKER * workers):
      submit()
    while pending:
      ref, result = pending.popleft()
      submit()
      yield ref, result.get()
