"""ConvNeXt block (HEAL's aligner / STAMP's adapter block)."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from gair_jax.models import conv


class ConvNeXtBlock(nn.Module):
  """Depthwise 7x7 -> LayerNorm(1e-6) -> Linear 4x -> GELU(erf) -> Linear -> layer scale -> add.

  ``(N, H, W, C) -> (N, H, W, C)``; layer-scale gamma starts at ``layer_scale_init``.
  """

  layer_scale_init: float = 1e-6

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    dim = x.shape[-1]
    y = conv.Conv(dim, (7, 7), padding=3, feature_group_count=dim, name="dwconv")(x)
    y = nn.LayerNorm(epsilon=1e-6, name="norm")(y)
    y = nn.Dense(4 * dim, name="pwconv1")(y)
    y = nn.gelu(y, approximate=False)
    y = nn.Dense(dim, name="pwconv2")(y)
    gamma = self.param("gamma", nn.initializers.constant(self.layer_scale_init), (dim,), jnp.float32)
    return x + gamma * y
