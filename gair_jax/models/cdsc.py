"""Cross-Domain Spatial Converter (paper §III-B; STAMP's ``AdapterConvNext``)."""

from __future__ import annotations

import flax.linen as nn
import jax

from gair_jax.models import conv
from gair_jax.models import convnext


def rescale(x: jax.Array, scale: float) -> jax.Array:
  """CDSC's first step alone: ``(N, H, W, C)`` bilinearly resampled to ``(N, round(H * scale), round(W * scale), C)``.

  The extent stays the same (half-pixel centres, as ``jax.image.resize``), so
  cell centres keep their metric positions; ``scale = 1`` returns ``x``.
  """
  n, h, w, c = x.shape
  size = (n, int(round(h * scale)), int(round(w * scale)), c)
  return x if size == x.shape else jax.image.resize(x, size, method="bilinear")


class CDSC(nn.Module):
  """Bilinear rescale by ``scale`` (lambda) -> 1x1 conv -> ConvNeXt blocks -> 1x1 conv.

  Input ``(N, H, W, C_in)`` UAV BEV features; output
  ``(N, round(H * scale), round(W * scale), out_channels)``, the fusion's
  input space (rows = y, cols = x, same physical extent).
  """

  dim: int
  num_blocks: int
  out_channels: int
  scale: float

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    x = rescale(x, self.scale)
    x = conv.Conv(self.dim, (1, 1), name="proj_in")(x)
    for i in range(self.num_blocks):
      x = convnext.ConvNeXtBlock(name=f"block{i}")(x)
    return conv.Conv(self.out_channels, (1, 1), name="proj_out")(x)
