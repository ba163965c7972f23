"""Shrink header and the anchor head (cls / reg / dir 1x1 convs)."""

from __future__ import annotations

from collections.abc import Sequence

import chex
import flax.linen as nn
import jax

from gair_jax.models import conv


class Shrink(nn.Module):
  """HEAL's ``DownsampleConv``: 3x3 convs with ReLU, ``(B, H, W, C) -> (B, H, W, channels[-1])``."""

  channels: Sequence[int]

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    for i, width in enumerate(self.channels):
      x = nn.relu(conv.Conv(width, (3, 3), padding=1, name=f"conv{i}")(x))
    return x


class AnchorHead(nn.Module):
  """``(B, H, W, C)`` -> cls ``(B, H, W, A)``, reg ``(B, H, W, A, 7)``, dir ``(B, H, W, A, 2)``."""

  num_anchors: int
  num_dir_bins: int = 2

  @nn.compact
  def __call__(self, x: jax.Array) -> dict:
    chex.assert_rank(x, 4)
    b, h, w, _ = x.shape
    a = self.num_anchors
    return {
      "cls_logits": conv.Conv(a, (1, 1), name="cls")(x),
      "reg": conv.Conv(7 * a, (1, 1), name="reg")(x).reshape(b, h, w, a, 7),
      "dir_logits": conv.Conv(self.num_dir_bins * a, (1, 1), name="dir")(x).reshape(b, h, w, a, self.num_dir_bins),
    }
