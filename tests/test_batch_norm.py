"""`batch_norm.BatchNorm` is flax's BatchNorm: parameters, statistics, outputs and gradients, masked or not."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gair_jax.models import batch_norm


def _flax_reference(x, valid, train, momentum, epsilon, variables=None):
  """Flax's BatchNorm with the mask our `valid` stands for (all samples when none is valid)."""
  layer = nn.BatchNorm(use_running_average=not train, momentum=momentum, epsilon=epsilon)
  mask = None
  if valid is not None and train:
    valid = valid | ~jnp.any(valid)
    mask = jnp.broadcast_to(valid.reshape((-1,) + (1,) * (x.ndim - 1)), x.shape)
  variables = variables or layer.init(jax.random.key(0), x, mask=mask)
  return layer, variables, mask


@pytest.mark.parametrize("valid", [None, [True, False, True, True], [False] * 4])
@pytest.mark.parametrize("train", [True, False])
def test_batch_norm_equals_flax_outputs_statistics_and_gradients(valid, train):
  rng = np.random.default_rng(len(str(valid)) + train)
  x = jnp.asarray(rng.normal(2.0, 3.0, size=(4, 5, 6, 3)), jnp.float32)
  valid = None if valid is None else jnp.asarray(valid)
  ours = batch_norm.BatchNorm(use_running_average=not train, momentum=0.9, epsilon=1e-3)
  variables = ours.init(jax.random.key(0), x, valid)
  flax_layer, flax_variables, mask = _flax_reference(x, valid, train, 0.9, 1e-3)
  assert jax.tree.map(jnp.shape, variables) == jax.tree.map(jnp.shape, flax_variables)
  # Trained-looking parameters and statistics, the same in both.
  variables = {
    "params": {"scale": jnp.asarray([0.5, 1.0, 2.0]), "bias": jnp.asarray([-1.0, 0.0, 1.0])},
    "batch_stats": {"mean": jnp.asarray([0.1, 2.0, -1.0]), "var": jnp.asarray([4.0, 9.0, 0.5])},
  }

  def apply_ours(params, x):
    return ours.apply({**variables, "params": params}, x, valid, mutable=["batch_stats"])

  def apply_flax(params, x):
    return flax_layer.apply({**variables, "params": params}, x, mask=mask, mutable=["batch_stats"])

  (y, stats), (y_ref, stats_ref) = apply_ours(variables["params"], x), apply_flax(variables["params"], x)
  np.testing.assert_allclose(y, y_ref, rtol=1e-5, atol=1e-5)
  for name in ("mean", "var"):
    np.testing.assert_allclose(stats["batch_stats"][name], stats_ref["batch_stats"][name], rtol=1e-5, atol=1e-6)
  if train:
    assert not np.allclose(stats["batch_stats"]["mean"], variables["batch_stats"]["mean"])
  dy = jnp.asarray(rng.normal(size=x.shape), jnp.float32)
  grads = jax.vjp(lambda p, x: apply_ours(p, x)[0], variables["params"], x)[1](dy)
  grads_ref = jax.vjp(lambda p, x: apply_flax(p, x)[0], variables["params"], x)[1](dy)
  for got, want in zip(jax.tree.leaves(grads), jax.tree.leaves(grads_ref)):
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4 * float(jnp.max(jnp.abs(want))))


def test_masked_samples_do_not_enter_the_statistics_and_bfloat16_gives_float32():
  x = jnp.concatenate([jnp.ones((2, 3, 3, 2)), jnp.full((1, 3, 3, 2), 1e6)])
  mean, var = batch_norm.batch_moments(x, jnp.asarray([True, True, False]))
  np.testing.assert_allclose(mean, [1.0, 1.0])
  np.testing.assert_allclose(var, [0.0, 0.0])
  layer = batch_norm.BatchNorm(use_running_average=False)
  variables = layer.init(jax.random.key(0), x.astype(jnp.bfloat16))
  y, _ = layer.apply(variables, x.astype(jnp.bfloat16), mutable=["batch_stats"])
  assert (
    y.dtype
    == jnp.float32
    == nn.BatchNorm(use_running_average=False)
    .apply(variables, x.astype(jnp.bfloat16), mutable=["batch_stats"])[0]
    .dtype
  )
