"""Splits of a study's main synthetic dataset regenerated with some preset fields changed, then built.

Each scenario draws from its own stream seeded from (seed, split, index), so a
split regenerated alone (`generator.generate(splits=...)`) keeps its scenes'
names and streams; a study changes only the fields it asks for (the UAVs'
altitude, the number of training scenarios).
"""

from __future__ import annotations

from collections.abc import Callable
import os
import pathlib
import time

from data_prep import build as build_lib
from data_prep import synth
from gair_jax import demo as demo_lib


def generate_and_build(
  label: str,
  preset: str,
  seed: int,
  folder: pathlib.Path,
  splits: tuple[str, ...],
  seconds: dict,
  save: Callable[[], None],
  visibility_root: Callable[[], pathlib.Path | None] = lambda: None,
  **overrides,
) -> None:
  """Generates ``splits`` of ``preset`` and ``seed`` with ``overrides`` into ``folder/raw`` and builds them into
  ``folder/tfds``, the labels from the maps of the tree ``visibility_root()`` returns (None: the agent folders');
  each step skipped when done (an interrupted generation keeps its finished scenarios).

  ``seconds`` gets ``generate_seconds`` and ``build_seconds``; ``save()`` records them after each step; ``label``
  prefixes the progress lines.
  """
  raw, tfds = folder / "raw", folder / "tfds"
  if not (raw / "generate_stats.json").exists():
    print(f"[{label}] generating {folder.name}: {', '.join(splits)} with {overrides}", flush=True)
    begin = time.perf_counter()
    stats = synth.generate(preset, raw, seed, workers=os.cpu_count() or 1, splits=splits, **overrides)
    demo_lib.write_json(raw / "generate_stats.json", stats)
    seconds["generate_seconds"] = round(time.perf_counter() - begin, 1)
    save()
  if not (tfds / "build_done.json").exists():
    print(f"[{label}] building {folder.name}", flush=True)
    begin = time.perf_counter()
    report = build_lib.build_dataset(raw, tfds, splits=splits, visibility_root=visibility_root())
    demo_lib.write_json(tfds / "build_done.json", {"splits": report["splits"]})
    seconds["build_seconds"] = round(time.perf_counter() - begin, 1)
    save()
