"""Cross-Domain Spatial Converter (paper §III-B; STAMP's ``AdapterConvNext``)."""

from __future__ import annotations

import flax.linen as nn
import jax

from gair_jax.models import conv
from gair_jax.models import convnext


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
    n, h, w, c = x.shape
    size = (n, int(round(h * self.scale)), int(round(w * self.scale)), c)
    if size != x.shape:
      x = jax.image.resize(x, size, method="bilinear")
    x = conv.Conv(self.dim, (1, 1), name="proj_in")(x)
    for i in range(self.num_blocks):
      x = convnext.ConvNeXtBlock(name=f"block{i}")(x)
    return conv.Conv(self.out_channels, (1, 1), name="proj_out")(x)
