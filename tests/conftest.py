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
