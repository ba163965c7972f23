"""Per-agent BEV ResNet after the splat (HEAL's ``ResNetBEVBackbone``)."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax

from gair_jax.models import blocks


class BEVBackbone(nn.Module):
  """Stages of BasicBlocks; the first block of each stage carries the stride.

  Input ``(N, Y, X, C_in)`` BEV features of ``N`` agents (rows = y, cols = x);
  output ``(N, Y / s, X / s, filters[-1])`` with ``s`` the product of strides.
  """

  layer_nums: Sequence[int]
  strides: Sequence[int]
  filters: Sequence[int]

  @nn.compact
  def __call__(self, x: jax.Array, valid: jax.Array, train: bool) -> jax.Array:
    for stage, (num, stride, width) in enumerate(zip(self.layer_nums, self.strides, self.filters)):
      for i in range(num):
        x = blocks.BasicBlock(width, stride if i == 0 else 1, not train, name=f"stage{stage}_block{i}")(x, valid)
    return x
