"""Shared fixtures: one generated `tiny` dataset per test session.

`tiny_raw` is an OPV2V-layout folder written by the synthetic generator;
`tiny_tfds` is the `opv2v_air` TFDS build of it. Both are made once per
pytest session and shared read-only by every test that asks for them.
"""

from __future__ import annotations

import pathlib

import pytest


@pytest.fixture(scope="session")
def tiny_raw(tmp_path_factory) -> pathlib.Path:
  from data_prep import synth

  out = tmp_path_factory.mktemp("tiny_raw")
  synth.generate(preset="tiny", out_dir=out, seed=0)
  return out


@pytest.fixture(scope="session")
def tiny_tfds(tiny_raw, tmp_path_factory) -> pathlib.Path:
  from data_prep import build

  data_dir = tmp_path_factory.mktemp("tiny_tfds")
  build.build_dataset(raw_dir=tiny_raw, data_dir=data_dir)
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
  workdir = tmp_path_factory.mktemp("table2_tiny")
  jax.config.update("jax_disable_most_optimizations", True)
  try:
    table2.run(config, workdir)
  finally:
    jax.config.update("jax_disable_most_optimizations", False)
  return workdir


@pytest.fixture
def copy_tiny_table2(tiny_table2, tmp_path) -> pathlib.Path:
  """A private, writable copy of the `tiny_table2` workdir (checkpoints, evaluations, table)."""
  import shutil

  return pathlib.Path(shutil.copytree(tiny_table2, tmp_path / "experiments"))
