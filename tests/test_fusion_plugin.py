"""The fusion plug-in: today's Pyramid Fusion gives the outputs of the code before the plug-in."""

from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import traverse_util

from configs import stage1
from gair_jax import models
from gair_jax.data import synthetic
from gair_jax.models import fusion

# Made by the model of commit 4da7aca (fusion hard-wired as the `pyramid` group): the tiny
# stage-1 model's weights and batch statistics (init key 7) and its outputs (train=False) on
# `synthetic_batch(config, 1, seed=3)` with 2 vehicles.
REFERENCE = pathlib.Path(__file__).parent / "data" / "pyramid_reference_tiny.npz"


def _reference_variables(reference) -> dict:
  """The saved variables with the old group name `pyramid` renamed `fusion`."""
  variables = {}
  for key in reference.files:
    collection, _, path = key.partition("/")
    if collection in ("params", "batch_stats"):
      parts = tuple("fusion" if p == "pyramid" else p for p in path.split("/"))
      variables.setdefault(collection, {})[parts] = jnp.asarray(reference[key])
  return {c: traverse_util.unflatten_dict(v) for c, v in variables.items()}


def test_pyramid_plugin_reproduces_the_pre_plugin_outputs():
  reference = np.load(REFERENCE)
  config = stage1.get_config("tiny")
  config.data.max_vehicles = 2
  batch = jax.tree.map(jnp.asarray, synthetic.synthetic_batch(config, 1, seed=3))
  model = models.build_model(config.model)
  variables = _reference_variables(reference)
  shapes = jax.eval_shape(lambda: model.init({"params": jax.random.key(7)}, batch, train=False))
  assert jax.tree.map(jnp.shape, variables) == jax.tree.map(lambda s: s.shape, shapes)
  out = jax.jit(lambda v, b: model.apply(v, b, train=False))(variables, batch)
  for key in ("cls_logits", "reg", "dir_logits"):
    np.testing.assert_allclose(out[key], reference[f"out/{key}"], rtol=1e-4, atol=1e-5, err_msg=key)
  for level, occupancy in enumerate(out["occupancy"]):
    np.testing.assert_allclose(occupancy, reference[f"out/occupancy{level}"], rtol=1e-4, atol=1e-5)


def test_registry_names_every_method_and_refuses_others():
  assert fusion.NAMES == ("pyramid", "v2vnet", "v2xvit", "cobevt", "where2comm")
  assert fusion.get("pyramid").output_stride(stage1.get_config("tiny").model.fusion) == 1
  with pytest.raises(ValueError, match="fusion.name must be one of"):
    fusion.get("late_fusion")
