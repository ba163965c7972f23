"""The UAV geometry presets (`model.uav_encoder.geometry`, `gair_jax/models/uav_geometry.py`): AirV2X's drones."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from configs.common import base_config
from configs.model import model_config
from gair_jax import models
from gair_jax import xla_options
from gair_jax.data import synthetic
from gair_jax.models import anchors
from gair_jax.models import uav_geometry


def test_the_default_is_the_sections_own_geometry():
  cfg = model_config("tiny")
  assert cfg.uav_encoder.geometry is None  # unset: records made before the field still match
  assert uav_geometry.encoder_config(cfg, "uav") is cfg.uav_encoder
  cfg.uav_encoder.geometry = "opv2v_air"
  assert uav_geometry.encoder_config(cfg, "uav") is cfg.uav_encoder
  assert uav_geometry.encoder_config(cfg, "veh") is cfg.veh_encoder


def test_airv2x_replaces_the_z_and_depth_range_and_keeps_the_bins():
  cfg = model_config("full")
  cfg.uav_encoder.geometry = "airv2x"
  resolved = uav_geometry.encoder_config(cfg, "uav")
  assert resolved.zbound == [-150.0, -6.0, 144.0]
  assert resolved.ddiscr == [6.0, 150.0, 48]  # the vehicle encoder's D, so stage 2 can copy its depth head
  assert resolved.xbound == cfg.uav_encoder.xbound and resolved.image == cfg.uav_encoder.image
  assert cfg.uav_encoder.zbound == [-60.0, 10.0, 70.0]  # the config itself is left as it is
  # The UAV depth targets follow: 100 m is in the last bin of [5, 80] m but not of [6, 150] m.
  depth = jnp.full((1, 16, 16), 100.0)
  assert int(anchors.depth_bin_targets(depth, model_config("full"), "uav").max()) == 47
  assert int(anchors.depth_bin_targets(depth, cfg, "uav").max()) < 47


def test_an_unknown_or_misplaced_geometry_is_refused():
  cfg = model_config("tiny")
  cfg.uav_encoder.geometry = "airv2"
  with pytest.raises(ValueError, match=r"uav_encoder.geometry must be one of \('opv2v_air', 'airv2x'\), got 'airv2'"):
    uav_geometry.encoder_config(cfg, "uav")
  cfg = model_config("tiny")
  cfg.veh_encoder.geometry = "airv2x"
  with pytest.raises(ValueError, match="veh_encoder.geometry='airv2x'"):
    uav_geometry.encoder_config(cfg, "veh")


@pytest.mark.slow
def test_tiny_model_runs_with_airv2x_geometry():
  config = base_config("tiny")
  batch = synthetic.synthetic_batch(config, 1, num_vehicles=2, num_uavs=1)
  default, airv2x = model_config("tiny"), model_config("tiny")
  airv2x.uav_encoder.geometry = "airv2x"

  def forward(cfg):
    model = models.build_model(cfg)
    init = jax.jit(lambda b: model.init({"params": jax.random.key(0)}, b, train=False))
    variables = init.lower(batch).compile(xla_options.RUN_ONCE_COMPILER_OPTIONS)(batch)
    apply = jax.jit(lambda v, b: model.apply(v, b, train=False))
    return variables, apply.lower(variables, batch).compile(xla_options.RUN_ONCE_COMPILER_OPTIONS)(variables, batch)

  variables, out = forward(airv2x)
  default_variables, default_out = forward(default)
  # The same parameters (the bins and grids are unchanged), the same output shapes, other UAV features.
  assert jax.tree.map(np.shape, variables) == jax.tree.map(np.shape, default_variables)
  assert jax.tree.map(np.shape, out) == jax.tree.map(np.shape, default_out)
  assert all(np.isfinite(np.asarray(leaf)).all() for leaf in jax.tree.leaves(out))
  assert not np.allclose(out["cls_logits"], default_out["cls_logits"])
