"""Shared fixtures: one generated `tiny` dataset per test session.

`tiny_raw` is an OPV2V-layout folder written by the synthetic generator;
`tiny_tfds` is the `opv2v_air` TFDS build of it. Both are made once per
pytest session and shared read-only by every test that asks for them.

While developing, `GAIR_TEST_CACHE=DIR pytest ...` keeps `tiny_raw`, `tiny_tfds`
and `tiny_table2` in DIR and reuses them in later sessions (delete DIR after
changing the generator, the model or the training); CI never sets it.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import pathlib

import pytest


@contextlib.contextmanager
def _cached(name: str, tmp_path_factory):
  """Yields `(folder for fixture `name`, whether it already holds a finished build)`.

  With GAIR_TEST_CACHE the folder is locked while the fixture checks and builds
  it, so pytest runs started side by side wait for one build instead of racing.
  """
  cache = os.environ.get("GAIR_TEST_CACHE")
  if not cache:
    yield tmp_path_factory.mktemp(name), False
    return
  folder = pathlib.Path(cache) / name
  folder.parent.mkdir(parents=True, exist_ok=True)
  with open(folder.parent / f"{name}.lock", "w") as lock:
    fcntl.flock(lock, fcntl.LOCK_EX)
    yield folder, (folder / ".done").exists()


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
  """Drops every compiled XLA program when a test module ends (the next module compiles its own).

  Each XLA:CPU executable holds memory mappings (one small training + evaluation process holds about
  8,800), and the kernel allows 65,530 per process (vm.max_map_count): a whole-suite session that keeps
  every program it compiled got an abort inside an XLA compile after about 250 tests.
  """
  yield
  import gc

  import jax

  jax.clear_caches()
  gc.collect()


@pytest.fixture(scope="session")
def tiny_raw(tmp_path_factory) -> pathlib.Path:
  from data_prep import synth

  with _cached("tiny_raw", tmp_path_factory) as (out, done):
    if not done:
      synth.generate(preset="tiny", out_dir=out, seed=0)
      (out / ".done").touch()
  return out


@pytest.fixture(scope="session")
def tiny_tfds(tiny_raw, tmp_path_factory) -> pathlib.Path:
  from data_prep import build

  with _cached("tiny_tfds", tmp_path_factory) as (data_dir, done):
    if not done:
      build.build_dataset(raw_dir=tiny_raw, data_dir=data_dir)
      (data_dir / ".done").touch()
  return data_dir


@pytest.fixture(scope="session")
def tiny_table2(tiny_tfds, tmp_path_factory) -> pathlib.Path:
  """`python -m gair_jax.experiments table2` on `tiny`, run once: the workdir every experiment test starts from.

  It holds ours' main job (stage 1, stage 2, merged, its evaluations) and every
  baseline's one-stage run (`baselines/NAME/train`), all on `tiny_tfds`.
  Read-only: a test that runs an experiment copies it (`copy_tiny_table2`).
  Compiled with XLA's optimisations off: a few steps per method, where
  compiling costs far more than running.
  """
  import jax

  from configs.experiments import table2 as table2_config
  from gair_jax.experiments import table2

  config = table2_config.get_config("tiny")
  config.ours.data_dir = str(tiny_tfds)
  with _cached("table2_tiny", tmp_path_factory) as (workdir, done):
    if not done:
      jax.config.update("jax_disable_most_optimizations", True)
      try:
        table2.run(config, workdir)
      finally:
        jax.config.update("jax_disable_most_optimizations", False)
      (workdir / ".done").touch()
  return workdir


@pytest.fixture
def copy_tiny_table2(tiny_table2, tmp_path) -> pathlib.Path:
  """A private, writable copy of the `tiny_table2` workdir (checkpoints, evaluations, table)."""
  import shutil

  return pathlib.Path(shutil.copytree(tiny_table2, tmp_path / "experiments"))
