"""The fusion plug-in: today's Pyramid Fusion gives the outputs of the code before the plug-in."""

from __future__ import annotations

import dataclasses
import pathlib

from flax import traverse_util
import jax
import jax.numpy as jnp
import numpy as np
import pytest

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


@pytest.mark.slow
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


# Output names of the model itself, which a fusion's auxiliary outputs must not shadow.
MODEL_OUTPUTS = {"cls_logits", "reg", "dir_logits", "depth_logits", "offset"}
B, N, GRID, CHANNELS = 2, 3, 32, 16


def _inputs():
  """Shapes of the fusion interface's inputs: 3 agent slots with the tiny encoder's 32x32x16 maps."""
  return (
    jax.ShapeDtypeStruct((B, N, GRID, GRID, CHANNELS), jnp.float32),
    jax.ShapeDtypeStruct((B, N), jnp.bool_),
    jax.ShapeDtypeStruct((B, N, N, 2, 3), jnp.float32),
    jax.ShapeDtypeStruct((B, N), jnp.int32),
  )


@pytest.mark.parametrize("name", fusion.names())
def test_every_registered_fusion_keeps_the_plugin_contract(name):
  spec = fusion.get(name)
  assert spec.name == name
  for variant in fusion.VARIANTS:
    assert spec.default_config(variant, 2, 2).name == name
  with pytest.raises(ValueError, match=name):
    spec.default_config("huge", 2, 2)

  config = spec.default_config("tiny", 2, 2)
  stride = spec.output_stride(config)
  module = spec.module(config, False)

  def forward(features, mask, theta, kind):
    variables = module.init(
      {"params": jax.random.key(0), "dropout": jax.random.key(1)}, features, mask, theta, kind, False
    )
    return module.apply(variables, features, mask, theta, kind, False)

  fused, aux = jax.eval_shape(forward, *_inputs())
  assert fused.shape[:3] == (B, GRID // stride, GRID // stride)
  assert not MODEL_OUTPUTS & set(aux)

  # Each auxiliary loss gives named scalars from the outputs and per-agent targets on the fused grid.
  grid = (B, N, GRID // stride, GRID // stride, 2)
  targets = fusion.AgentTargets(
    targets={
      "labels": jax.ShapeDtypeStruct(grid, jnp.int32),
      "reg_targets": jax.ShapeDtypeStruct(grid + (7,), jnp.float32),
      "dir_targets": jax.ShapeDtypeStruct(grid, jnp.int32),
    },
    mask=jax.ShapeDtypeStruct((B, N), jnp.bool_),
  )
  loss_config = stage1.get_config("tiny").loss
  for aux_loss in spec.aux_losses:
    terms = jax.eval_shape(lambda a, t, loss=aux_loss: loss(a, t, config, loss_config), aux, targets)
    assert terms and all(term.shape == () for term in terms.values()), terms
    assert not {"cls", "reg", "dir", "total"} & set(terms)


def test_registry_refuses_unknown_names_and_second_fusions_of_a_name():
  assert fusion.get("pyramid").output_stride(stage1.get_config("tiny").model.fusion) == 1
  with pytest.raises(ValueError, match="fusion.name must be one of"):
    fusion.get("late_fusion")
  with pytest.raises(ValueError, match="already registered"):
    fusion.register(dataclasses.replace(fusion.get("pyramid")))
