"""BatchNorm with flax's parameters and arithmetic, its batch moments computed as GEMVs.

`BatchNorm` is ``flax.linen.BatchNorm`` over every axis but the last (the
channels of an NHWC map): the same ``params {scale, bias}`` and
``batch_stats {mean, var}``, initialisers, float32 statistics, running-average
update (``momentum * old + (1 - momentum) * batch``, skipped while
initialising), biased "fast" variance ``E[x^2] - E[x]^2`` clipped at 0, and
``(x - mean) * rsqrt(var + eps) * scale + bias`` with flax's output dtype;
so checkpoints and HEAL-shaped weights load unchanged.

What differs is how the batch moments are summed. Flax reduces with
``jnp.mean(..., where=mask)``, which XLA:CPU runs as a column reduction over
the ``N * H * W`` rows; here each moment is one weighted sum over the rows,
``einsum('n,nmc->c', weights, x)``, a matrix-vector product, the per-sample
weights carrying the mask. ``benchmarks/bench_batch_norm.py`` times both on a
model's shapes. The dots run at ``Precision.HIGHEST`` so GPUs and TPUs sum in
float32 too.
"""

from __future__ import annotations

import flax.linen as nn
import jax
from jax import lax
import jax.numpy as jnp


def batch_moments(x: jax.Array, valid: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
  """Per-channel mean and biased variance of ``x`` over every axis but the last.

  Args:
    x: ``(N, ..., C)``.
    valid: ``(N,)`` bool, the samples the moments count (``None``: all). When
      no sample is valid every sample counts, so the moments stay finite.

  Returns:
    ``(mean, var)``, each ``(C,)`` float32 (float64 for float64 ``x``).
  """
  x = x.astype(jnp.promote_types(x.dtype, jnp.float32))
  n, c = x.shape[0], x.shape[-1]
  rows = x.reshape(n, -1, c)
  if valid is None:
    valid = jnp.ones((n,), bool)
  valid = valid | ~jnp.any(valid)
  weights = valid.astype(x.dtype) / (jnp.sum(valid).astype(x.dtype) * rows.shape[1])
  weighted_sum = lambda values: jnp.einsum("n,nmc->c", weights, values, precision=lax.Precision.HIGHEST)
  mean = weighted_sum(rows)
  mean_of_squares = weighted_sum(rows * rows)
  return mean, jnp.maximum(0.0, mean_of_squares - mean * mean)


class BatchNorm(nn.Module):
  """``nn.BatchNorm`` (feature axis -1, scale and bias) whose statistics count only ``valid`` samples.

  Args of ``__call__``: ``x (N, ..., C)``; ``valid (N,)`` bool or ``None``
  (every sample), used for the batch statistics only. Returns ``x``'s shape.
  """

  use_running_average: bool
  momentum: float = 0.99
  epsilon: float = 1e-5

  @nn.compact
  def __call__(self, x: jax.Array, valid: jax.Array | None = None) -> jax.Array:
    features = (x.shape[-1],)
    running_mean = self.variable("batch_stats", "mean", lambda s: jnp.zeros(s, jnp.float32), features)
    running_var = self.variable("batch_stats", "var", lambda s: jnp.ones(s, jnp.float32), features)
    if self.use_running_average:
      mean, var = running_mean.value, running_var.value
    else:
      mean, var = batch_moments(x, valid)
      if not self.is_initializing():
        running_mean.value = self.momentum * running_mean.value + (1 - self.momentum) * mean
        running_var.value = self.momentum * running_var.value + (1 - self.momentum) * var
    scale = self.param("scale", nn.initializers.ones, features, jnp.float32)
    bias = self.param("bias", nn.initializers.zeros, features, jnp.float32)
    y = (x - mean) * (lax.rsqrt(var + self.epsilon) * scale) + bias
    return y.astype(jnp.result_type(x, scale, bias))
