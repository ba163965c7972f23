"""Table V's switches `model.use_cdsc` / `model.use_sopt`: parameters, outputs, losses and the merge, all four ways.

Shapes come from `jax.eval_shape` (nothing compiles) except in the one test
that checks what the fusion receives without CDSC.
"""

from __future__ import annotations

import itertools

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from configs import stage1 as stage1_config_lib
from configs import stage2 as stage2_config_lib
from configs.common import base_config
from gair_jax import checkpoint
from gair_jax import models
from gair_jax import xla_options
from gair_jax.data import synthetic
from gair_jax.models import cdsc
from gair_jax.models import opencood_air
from gair_jax.train import losses
from gair_jax.train import merge
from gair_jax.train import train

SWITCHES = list(itertools.product((False, True), repeat=2))  # (use_cdsc, use_sopt)
SWITCH_IDS = [f"cdsc{int(c)}_sopt{int(s)}" for c, s in SWITCHES]
FAST_COMPILE = xla_options.RUN_ONCE_COMPILER_OPTIONS


def _stage2_config(use_cdsc: bool, use_sopt: bool):
  config = stage2_config_lib.get_config("tiny")
  config.model.use_cdsc = use_cdsc
  config.model.use_sopt = use_sopt
  return config


def _batch(num_veh: int, num_uav: int) -> dict:
  config = base_config("tiny")
  config.data.ego_kind = "vehicle" if num_veh else "uav"
  return synthetic.synthetic_batch(config, 1, num_vehicles=num_veh, num_uavs=num_uav)


def _init_shapes(model, batch):
  return jax.eval_shape(lambda b: model.init({"params": jax.random.key(0)}, b, train=False), batch)


def _present(name: str, on: bool) -> set:
  return {name} if on else set()


def _shapes(tree):
  return jax.tree.map(lambda x: tuple(x.shape), tree)


def test_defaults_keep_todays_model():
  config = base_config("tiny")
  assert config.model.use_cdsc and config.model.use_sopt
  # A checkpoint written before the switch existed rebuilds with CDSC on.
  data = checkpoint.config_to_json(config)
  del data["model"]["use_cdsc"]
  assert checkpoint.with_model_defaults(checkpoint.config_from_json(data)).model.use_cdsc is True


@pytest.mark.parametrize("use_cdsc,use_sopt", SWITCHES, ids=SWITCH_IDS)
def test_stage2_model_parameters_outputs_and_losses(use_cdsc, use_sopt):
  config = _stage2_config(use_cdsc, use_sopt)
  model = models.build_model(config.model, config.train.frozen_modules)
  batch = _batch(0, 1)  # stage 2: a UAV ego, no vehicles
  variables = _init_shapes(model, batch)
  groups = set(variables["params"])
  assert groups == {"uav_encoder", "fusion", "shrink", "head"} | _present("cdsc", use_cdsc) | _present("sopt", use_sopt)
  if use_sopt:
    # SOPT reads a map of the same shape with or without CDSC: its parameters do not change.
    with_cdsc = _init_shapes(models.build_model(_stage2_config(True, True).model), batch)
    assert _shapes(variables["params"]["sopt"]) == _shapes(with_cdsc["params"]["sopt"])

  out = jax.eval_shape(lambda v, b: model.apply(v, b, train=False), variables, batch)
  assert out["cls_logits"].shape == (1, 32, 32, 2) and out["reg"].shape == (1, 32, 32, 2, 7)
  assert [o.shape for o in out["occupancy"]] == [(1, 1, 32, 32), (1, 1, 16, 16), (1, 1, 8, 8)]
  assert ("offset" in out) == use_sopt
  if use_sopt:
    assert out["offset"].shape == (1, 1, 3)

  terms = jax.eval_shape(lambda o, b: losses.compute_losses(o, b, config.model, config.loss), out, batch)
  assert {"cls", "reg", "dir", "depth_uav", "occ_0", "total"} <= set(terms)
  # SOPT off: no L_offset and no L_z_align (and no t_z calibration, which needs SOPT's Δz).
  assert {"offset", "z_align"} & set(terms) == _present("offset", use_sopt) | _present("z_align", use_sopt)


# The SOPT-off cells, which the tiny study (tests/test_experiment_ablation.py) does not train.
@pytest.mark.parametrize("use_cdsc", [False, True], ids=["cdsc0_sopt0", "cdsc1_sopt0"])
def test_stage2_training_step_without_sopt(use_cdsc):
  """Stage 2's whole step (gradients, frozen groups, Adam) traces, and logs no SOPT term."""
  config = _stage2_config(use_cdsc, False)
  config.data.source = "synthetic"
  compiled = train.Compiled(config, train.make_mesh())
  batch = synthetic.synthetic_batch(config)
  state, metrics = jax.eval_shape(compiled.step, train.abstract_state(compiled, config, batch), batch, np.float32(1e-3))
  assert set(state["params"]) == {"uav_encoder", "fusion", "shrink", "head"} | _present("cdsc", use_cdsc)
  assert {"cls", "reg", "dir", "depth_uav", "occ_0", "total", "grad_norm"} <= set(metrics)
  assert not {"offset", "z_align"} & set(metrics)


def test_z_calibration_only_with_sopt_offset():
  """`compute_losses` calibrates t_z from SOPT's Δz: with no `offset` output the regression is the raw head's."""
  config = _stage2_config(True, True)
  batch = _batch(0, 1)
  model = models.build_model(config.model)
  out = jax.tree.map(
    lambda s: jnp.zeros(s.shape, s.dtype),
    jax.eval_shape(lambda v, b: model.apply(v, b, train=False), _init_shapes(model, batch), batch),
  )

  def compute(out, batch):  # one compiled program for the three cases
    terms = lambda o: losses.compute_losses(o, batch, config.model, config.loss)
    without = terms({k: v for k, v in out.items() if k != "offset"})
    return without, terms(out), terms({**out, "offset": out["offset"].at[..., 2].set(30.0)})

  without, zero_dz, shifted = jax.jit(compute)(out, batch)
  assert float(without["reg"]) == pytest.approx(float(zero_dz["reg"]))
  assert float(shifted["reg"]) != pytest.approx(float(zero_dz["reg"]))


def test_cdsc_off_needs_matching_channels():
  config = _stage2_config(False, False)
  config.model.uav_encoder.bev.filters = [config.model.veh_encoder.bev.filters[-1] + 8]
  model = models.build_model(config.model)
  with pytest.raises(ValueError, match=r"use_cdsc=False.*veh_encoder\.bev\.filters"):
    _init_shapes(model, _batch(0, 1))


def test_rescale_keeps_the_extent():
  x = np.broadcast_to(np.arange(4, dtype=np.float32)[None, None, :, None], (1, 4, 4, 2))  # value = column index
  assert cdsc.rescale(x, 1.0) is x
  up = np.asarray(cdsc.rescale(jnp.asarray(x), 2.0))
  assert up.shape == (1, 8, 8, 2)
  # Cell centres keep their metric position: column c of the fine grid sits at coarse column (c + 0.5) / 2 - 0.5.
  np.testing.assert_allclose(up[0, 0, 1:-1, 0], (np.arange(1, 7) + 0.5) / 2 - 0.5, atol=1e-6)
  np.testing.assert_allclose(np.asarray(cdsc.rescale(jnp.ones((2, 4, 4, 3)), 2.0)), 1.0, atol=1e-6)


@pytest.mark.slow
def test_without_cdsc_the_fusion_gets_the_resampled_encoder_map():
  """The tiny UAV grid is 2x coarser (lambda = 2): the fusion's UAV input is the encoder map, bilinearly upsampled."""
  config = _stage2_config(False, False)
  assert opencood_air.uav_scale(config.model) == 2.0
  model = models.build_model(config.model)
  batch = _batch(1, 1)
  seen = {}

  def grab(next_fun, args, kwargs, context):
    result = next_fun(*args, **kwargs)
    path = tuple(context.module.path)
    if context.method_name == "__call__" and path in (("uav_encoder",), ("fusion",)):
      seen[path[0]] = result[0] if path == ("uav_encoder",) else args[0]
    return result

  def forward(variables, batch):
    with nn.intercept_methods(grab):
      model.apply(variables, batch, train=False)
    return seen["uav_encoder"], seen["fusion"]

  init = jax.jit(lambda b: model.init({"params": jax.random.key(0)}, b, train=False)).lower(batch).compile(FAST_COMPILE)
  variables = init(batch)
  assert "cdsc" not in variables["params"]
  encoder_map, fusion_input = jax.jit(forward).lower(variables, batch).compile(FAST_COMPILE)(variables, batch)
  assert encoder_map.shape == (1, 1, 16, 16, 16) and fusion_input.shape == (1, 2, 32, 32, 16)
  want = cdsc.rescale(encoder_map[:, 0], 2.0) * batch["uav_mask"][:, 0, None, None, None]
  np.testing.assert_allclose(np.asarray(fusion_input[:, 1]), np.asarray(want), rtol=1e-5, atol=1e-6)


def _zeros(shapes, value: float = 0.0):
  return jax.tree.map(lambda s: np.full(s.shape, value, s.dtype), shapes)


@pytest.fixture(scope="module")
def stage1_dir(tmp_path_factory):
  """A stage-1 checkpoint (all zeros) of the tiny model, for merges."""
  config = stage1_config_lib.get_config("tiny")
  shapes = _init_shapes(models.build_model(config.model), _batch(1, 0))
  folder = tmp_path_factory.mktemp("stage1")
  checkpoint.save_variables(folder, 4, _zeros(shapes), config)
  return folder


# Both values of each switch (the study's tiny run merges the CDSC-off cells from real checkpoints).
@pytest.mark.parametrize("use_cdsc,use_sopt", [(False, True), (True, False)], ids=["cdsc0_sopt1", "cdsc1_sopt0"])
def test_merge_takes_the_uav_path_each_cell_trained(stage1_dir, tmp_path, use_cdsc, use_sopt):
  config2 = _stage2_config(use_cdsc, use_sopt)
  shapes = _init_shapes(models.build_model(config2.model), _batch(0, 1))
  stage1_vars, _, _ = checkpoint.load_variables(stage1_dir)
  stage2_vars = _zeros(shapes, 1.0)
  for group in ("fusion", "shrink", "head"):  # stage 2's frozen copies of stage 1
    for collection in ("params", "batch_stats"):
      if group in stage2_vars[collection]:
        stage2_vars[collection][group] = stage1_vars[collection][group]
  checkpoint.save_variables(tmp_path / "stage2", 2, stage2_vars, config2)

  result = merge.merge(stage1_dir, tmp_path / "stage2", tmp_path / "merged")
  expected2 = {"uav_encoder"} | _present("cdsc", use_cdsc)
  assert set(result["groups"]) == set(merge.FROM_STAGE1) | expected2
  assert merge.stage2_groups(config2.model) == tuple(g for g in merge.FROM_STAGE2 if g in expected2)
  model, variables, config = checkpoint.load_model(tmp_path / "merged")
  assert config.model.use_cdsc == use_cdsc and not config.model.use_sopt
  assert set(variables["params"]) == set(merge.FROM_STAGE1) | expected2
  assert all(np.all(x == 1.0) for x in jax.tree.leaves(variables["params"]["uav_encoder"]))
  assert all(np.all(x == 0.0) for x in jax.tree.leaves(variables["params"]["veh_encoder"]))
  # The merged model, with vehicles and UAVs, needs exactly the merged variables and runs no SOPT.
  batch = _batch(2, 2)
  assert _shapes(_init_shapes(model, batch)["params"]) == jax.tree.map(np.shape, variables["params"])
  out = jax.eval_shape(lambda v, b: model.apply(v, b, train=False), variables, batch)
  assert "offset" not in out and out["occupancy"][0].shape[1] == 4
