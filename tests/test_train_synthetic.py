"""Smoke run: two steps of each training stage on synthetic batches, with no dataset on disk.

`data.source = 'synthetic'` trains on one `gair_jax.data.synthetic` batch of
the config's shapes (maxtext's `dataset_type=synthetic`), so the model, the
losses, the optimizer, checkpoints and the stage-2 warm start run without the
generated TFDS fixture.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from configs import stage1 as stage1_config_lib
from configs import stage2 as stage2_config_lib
from gair_jax import checkpoint
from gair_jax.train import train

FROZEN = ("fusion", "head", "shrink")


def _synthetic(config_lib, missing_data_dir):
  config = config_lib.get_config("tiny")
  config.data.source = "synthetic"
  config.data.data_dir = str(missing_data_dir)
  config.train.steps = 2
  config.train.checkpoint_every = 2
  return config


@pytest.mark.slow
def test_two_steps_of_each_stage_without_a_dataset(tmp_path):
  missing = tmp_path / "no_dataset"
  stage1 = train.train(_synthetic(stage1_config_lib, missing), tmp_path / "stage1")
  assert stage1["steps"] == stage1["checkpoint_step"] == 2
  assert {"cls", "reg", "dir", "occ_0", "depth_veh"} <= set(stage1["final_metrics"])
  assert all(np.isfinite(v) for v in stage1["final_metrics"].values())

  config = _synthetic(stage2_config_lib, missing)
  config.stage1_workdir = str(tmp_path / "stage1")
  stage2 = train.train(config, tmp_path / "stage2")
  assert stage2["steps"] == 2
  assert {"offset", "z_align", "depth_uav"} <= set(stage2["final_metrics"])
  assert all(np.isfinite(v) for v in stage2["final_metrics"].values())
  assert stage2["warm_start"]["copied_from_stage1"] == list(FROZEN)
  v1, _, _ = checkpoint.load_variables(tmp_path / "stage1")
  v2, _, _ = checkpoint.load_variables(tmp_path / "stage2")
  for group in FROZEN:  # stage 2 left the frozen groups as stage 1 wrote them
    for a, b in zip(jax.tree.leaves(v1["params"][group]), jax.tree.leaves(v2["params"][group])):
      np.testing.assert_array_equal(a, b)
  assert not missing.exists()


@pytest.fixture
def xla_default_passes():
  """XLA's default optimisation passes for this test (the session compiles with most of them off: conftest)."""
  before = jax.config.read("jax_disable_most_optimizations")
  jax.config.update("jax_disable_most_optimizations", False)
  yield
  jax.config.update("jax_disable_most_optimizations", before)


@pytest.mark.slow
@pytest.mark.usefixtures("xla_default_passes")
def test_train_step_without_xla_optimizations_gives_the_same_loss_and_gradient_norm(tmp_path):
  runs = {}
  for optimized in (True, False):  # False: what CI's tiny studies use
    config = _synthetic(stage1_config_lib, tmp_path / "no_dataset")
    config.train.steps = config.train.checkpoint_every = 1  # one step's metrics: the initial variables'
    config.train.xla_optimizations = optimized
    runs[optimized] = train.train(config, tmp_path / str(optimized))["final_metrics"]
  # float32 rounding differs with the passes: on an AMD EPYC (2026-12-25) the gradient norm by 9e-5 of itself.
  for name, value in runs[True].items():
    np.testing.assert_allclose(runs[False][name], value, rtol=5e-4, atol=1e-6, err_msg=name)
