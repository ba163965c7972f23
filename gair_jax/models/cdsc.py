"""Cross-Domain Spatial Converter (paper §III-B; STAMP's ``AdapterConvNext``)."""

from __future__ import annotations

import flax.linen as nn
import jax

from gair_jax.models import conv
from gair_jax.models import convnext

STARTS = ("random", "identity")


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

  ``start = "random"`` is the paper's converter, every layer at flax's default
  initialisation. ``start = "identity"`` adds the rescaled input back (a
  residual) and starts ``proj_out`` at zero, so the untrained converter passes
  the UAV encoder's map through unchanged (needs ``C_in == out_channels``).
  """

  dim: int
  num_blocks: int
  out_channels: int
  scale: float
  start: str = "random"

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    if self.start not in STARTS:
      raise ValueError(f"model config: cdsc.start is {self.start!r}; expected one of {STARTS}")
    identity = self.start == "identity"
    if identity and x.shape[-1] != self.out_channels:
      raise ValueError(
        f"model config: cdsc.start='identity' adds CDSC's {x.shape[-1]}-channel input to its output, which has "
        f"{self.out_channels} channels; make uav_encoder.bev.filters[-1] equal veh_encoder.bev.filters[-1]"
      )
    skip = rescale(x, self.scale)
    x = conv.Conv(self.dim, (1, 1), name="proj_in")(skip)
    for i in range(self.num_blocks):
      x = convnext.ConvNeXtBlock(name=f"block{i}")(x)
    zeros = nn.initializers.zeros
    proj_out = (
      conv.Conv(self.out_channels, (1, 1), kernel_init=zeros, bias_init=zeros, name="proj_out")
      if identity
      else conv.Conv(self.out_channels, (1, 1), name="proj_out")
    )
    x = proj_out(x)
    return skip + x if identity else x
