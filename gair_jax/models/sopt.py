"""Spatial Offset Prediction Transformer (paper §III-C): UAV BEV features -> 3D offset."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from gair_jax.models import conv


class EncoderLayer(nn.Module):
  """Pre-LN transformer layer: ``x + MSA(LN(x))`` then ``x + FFN(LN(x))``; ``(N, T, D)``."""

  num_heads: int
  mlp_ratio: int

  @nn.compact
  def __call__(self, x):
    dim = x.shape[-1]
    y = nn.LayerNorm(name="norm1")(x)
    x = x + nn.MultiHeadDotProductAttention(num_heads=self.num_heads, name="attn")(y, y)
    y = nn.LayerNorm(name="norm2")(x)
    y = nn.Dense(self.mlp_ratio * dim, name="ffn1")(y)
    y = nn.Dense(dim, name="ffn2")(nn.gelu(y, approximate=False))
    return x + y


class SOPT(nn.Module):
  """Projection + learned 2D positions -> L pre-LN layers -> GAP -> LN -> MLP -> clamp.

  The projection is linear over ``patch x patch`` cells (``patch = 1`` is the
  paper's one token per BEV cell; a larger patch keeps attention affordable
  on 128x128 maps). Input ``(N, H, W, C)`` CDSC output, ``H, W`` divisible by
  ``patch``; output ``(N, 3)`` offset ``(dx, dy, dz)`` in metres, clamped to
  ``[-clip, clip]``. The MLP regresses the offset in units of ``output_scale``
  metres, so that Adam's per-step parameter moves reach a ~50 m UAV altitude in
  tens of steps instead of thousands.
  """

  dim: int
  num_layers: int
  num_heads: int
  mlp_ratio: int
  patch: int
  clip: float
  output_scale: float

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    n, h, w, _ = x.shape
    p = self.patch
    if h % p or w % p:
      raise ValueError(f"model config: sopt.patch={p} does not divide the CDSC output {h}x{w}")
    x = conv.Conv(self.dim, (p, p), strides=(p, p), padding="VALID", name="proj")(x)
    pos = self.param("pos_embedding", nn.initializers.normal(0.02), (h // p, w // p, self.dim), jnp.float32)
    tokens = (x + pos).reshape(n, -1, self.dim)
    for i in range(self.num_layers):
      tokens = EncoderLayer(self.num_heads, self.mlp_ratio, name=f"layer{i}")(tokens)
    g = nn.LayerNorm(name="norm")(tokens.mean(axis=1))
    g = nn.gelu(nn.Dense(self.dim, name="mlp1")(g), approximate=False)
    return jnp.clip(self.output_scale * nn.Dense(3, name="mlp2")(g), -self.clip, self.clip)
