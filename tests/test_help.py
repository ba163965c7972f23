"""Every program's `--help` lists its own flags (absl shows only the main module's key flags)."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import pytest

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]

PROGRAMS = {
  "gair_jax.train": ("--config", "--workdir", "tiny"),
  "gair_jax.evaluate": ("--config", "--workdir", "tiny"),
  "gair_jax.merge": ("--stage1", "--stage2", "--out", "--checkpoint"),
  "gair_jax.demo": ("--config", "--workdir"),
  "gair_jax.experiments": ("--config", "--workdir"),
  "gair_jax.evaluate.split_size": ("--mode", "--iou", "--target", "--sizes"),
}


@pytest.mark.slow
@pytest.mark.parametrize("module", sorted(PROGRAMS))
def test_help_lists_the_programs_flags(module):
  env = {**os.environ, "PYTHONPATH": str(REPO_ROOT), "JAX_PLATFORMS": "cpu"}
  result = subprocess.run(
    [sys.executable, "-m", module, "--help"], cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=120
  )
  assert "Traceback" not in result.stderr, result.stderr  # absl's --help exits with status 1 after printing
  missing = [flag for flag in PROGRAMS[module] if flag not in result.stdout]
  assert not missing, f"python -m {module} --help does not list {missing}:\n{result.stdout}"
