"""CoBEVT (HEAL's ``CoBEVT`` / ``SwapFusionBlockMask``): local-window and grid attention across agents.

After the per-agent backbone, every agent's map is warped into the ego frame;
then ``depth`` SwapFusion blocks, each

  window attention: tokens = agents x one ``w x w`` window of neighbouring cells
  FFN
  grid attention:   tokens = agents x a ``w x w`` grid of cells ``H / w`` apart
  FFN

all pre-norm residual, with a learned relative-position bias over (agent, row,
column) offsets and keys masked to present agents. Head: the mean over the
present agents, LayerNorm, Dense.

Config fields (`default_config`): ``backbone``, ``shrink``, ``depth``,
``dim_head``, ``mlp_dim``, ``window``, ``agent_size`` (the largest agent count
the position bias covers), ``dropout``.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from gair_jax.models import warp
from gair_jax.models.fusion import attention
from gair_jax.models.fusion import backbone
from gair_jax.models.fusion import interface


def default_config(variant: str = "full", num_anchors: int = 2, num_dir_bins: int = 2) -> ml_collections.ConfigDict:
  """The baseline backbone of ``variant`` and HEAL's camera CoBEVT: 3 SwapFusion blocks, 4x4 windows, 5 agents.

  No per-agent head (``num_anchors``, ``num_dir_bins`` unused).
  """
  del num_anchors, num_dir_bins
  interface.check_variant("cobevt", variant)
  return backbone.baseline_config(
    "cobevt",
    variant,
    depth=3,
    dim_head=32 if variant == "full" else 16,
    mlp_dim=backbone.fused_width(variant),
    window=4,
    agent_size=5,
    dropout=0.1,
  )


def relative_position_index(num_agents: int, agent_size: int, window: int) -> np.ndarray:
  """``(L, L)`` rows of the bias table for tokens ``(agent, row, col)``, ``L = num_agents * window^2``.

  The table has ``(2 agent_size - 1)(2 window - 1)^2`` rows (HEAL's layout).
  """
  a, r, c = np.meshgrid(np.arange(num_agents), np.arange(window), np.arange(window), indexing="ij")
  coords = np.stack([a.ravel(), r.ravel(), c.ravel()], axis=-1)
  rel = coords[:, None, :] - coords[None, :, :] + np.array([agent_size - 1, window - 1, window - 1])
  return rel[..., 0] * (2 * window - 1) ** 2 + rel[..., 1] * (2 * window - 1) + rel[..., 2]


class AgentWindowAttention(nn.Module):
  """Attention over the agents x ``w x w`` tokens of each group.

  ``tokens (G, N, w, w, C)``, ``key_mask (G, N)`` bool -> ``(G, N, w, w, C)``.
  """

  dim_head: int
  agent_size: int
  dropout: float

  @nn.compact
  def __call__(self, tokens, key_mask, train: bool):
    g, n, s, _, c = tokens.shape
    heads = c // self.dim_head
    x = tokens.reshape(g, n * s * s, c)
    q, k, v = jnp.split(nn.Dense(3 * c, use_bias=False, name="qkv")(x), 3, axis=-1)
    split = lambda y: y.reshape(g, n * s * s, heads, self.dim_head)
    q, k, v = split(q) * self.dim_head**-0.5, split(k), split(v)
    table = self.param(
      "relative_position_bias", nn.initializers.normal(1.0), ((2 * self.agent_size - 1) * (2 * s - 1) ** 2, heads)
    )
    bias = table[relative_position_index(n, self.agent_size, s)]  # (L, L, heads)
    logits = jnp.einsum("gimd,gjmd->gmij", q, k) + jnp.transpose(bias, (2, 0, 1))
    mask = jnp.repeat(key_mask, s * s, axis=1)[:, None, None, :]
    out = jnp.einsum("gmij,gjmd->gimd", attention.masked_softmax(logits, mask), v)
    out = nn.Dense(c, use_bias=False, name="out")(out.reshape(g, n * s * s, c))
    out = nn.Dropout(self.dropout)(out, deterministic=not train)
    return out.reshape(tokens.shape)


def to_windows(x: jax.Array, s: int) -> jax.Array:
  """``(B, N, H, W, C) -> (B * H/s * W/s, N, s, s, C)``: blocks of ``s x s`` neighbouring cells."""
  b, n, h, w, c = x.shape
  x = x.reshape(b, n, h // s, s, w // s, s, c).transpose(0, 2, 4, 1, 3, 5, 6)
  return x.reshape(-1, n, s, s, c)


def from_windows(t: jax.Array, shape) -> jax.Array:
  b, n, h, w, c = shape
  s = t.shape[2]
  t = t.reshape(b, h // s, w // s, n, s, s, c).transpose(0, 3, 1, 4, 2, 5, 6)
  return t.reshape(shape)


def to_grid(x: jax.Array, s: int) -> jax.Array:
  """``(B, N, H, W, C) -> (B * H/s * W/s, N, s, s, C)``: ``s x s`` cells ``H/s`` (``W/s``) apart."""
  b, n, h, w, c = x.shape
  x = x.reshape(b, n, s, h // s, s, w // s, c).transpose(0, 3, 5, 1, 2, 4, 6)
  return x.reshape(-1, n, s, s, c)


def from_grid(t: jax.Array, shape) -> jax.Array:
  b, n, h, w, c = shape
  s = t.shape[2]
  t = t.reshape(b, h // s, w // s, n, s, s, c).transpose(0, 3, 4, 1, 5, 2, 6)
  return t.reshape(shape)


class SwapFusionBlock(nn.Module):
  """Window attention + FFN, then grid attention + FFN (pre-norm residual), masked keys."""

  config: ml_collections.ConfigDict

  @nn.compact
  def __call__(self, x, agent_mask, train: bool):
    cfg = self.config
    b, n, h, w, _ = x.shape
    s = cfg.window
    # Groups are batch-major: sample b's groups are rows [b G, (b + 1) G), G = H/s * W/s.
    groups_mask = jnp.repeat(agent_mask, (h // s) * (w // s), axis=0)
    for stage, (split, merge) in (("window", (to_windows, from_windows)), ("grid", (to_grid, from_grid))):
      y = split(attention.layer_norm(f"{stage}_attention_norm")(x), s)
      y = AgentWindowAttention(cfg.dim_head, cfg.agent_size, cfg.dropout, name=f"{stage}_attention")(
        y, groups_mask, train
      )
      x = x + merge(y, x.shape)
      x = x + attention.FeedForward(cfg.mlp_dim, cfg.dropout, name=f"{stage}_ffn")(
        attention.layer_norm(f"{stage}_ffn_norm")(x), train
      )
    return x


class CoBEVTFusion(backbone.BaselineFusion):
  """See the module docstring; the call interface is that of every fusion module.

  Args of ``__call__``: features ``(B, N, H, W, C)`` per agent in its own frame
  (agent 0 the ego), agent_mask ``(B, N)`` bool, pairwise_theta ``(B, N, N, 2, 3)``
  (`warp.pairwise_affine`), agent_kind ``(B, N)`` (unused: CoBEVT has no agent
  types), train.

  Returns ``(fused (B, H / s, W / s, shrink.dims[-1]) in the ego frame, {})``.
  """

  @nn.compact
  def __call__(self, features, agent_mask, pairwise_theta, agent_kind, train: bool):
    cfg = self.config
    b, n, height, width, _ = features.shape
    if n > cfg.agent_size:
      raise ValueError(f"model.fusion (cobevt): {n} agent slots exceed agent_size {cfg.agent_size}")
    dim = cfg.shrink.dims[-1]
    if dim % cfg.dim_head:
      raise ValueError(f"model.fusion (cobevt): shrink.dims[-1] {dim} is not a multiple of dim_head {cfg.dim_head}")
    backbone.check_grid(cfg, height, width, cfg.window)
    features = backbone.mask_absent(features, agent_mask)
    x = self.agent_backbone(train)(features.reshape((b * n,) + features.shape[2:]), agent_mask.reshape(-1))
    x = warp.warp_agents(x.reshape((b, n) + x.shape[1:]), pairwise_theta[:, 0])
    for block in range(cfg.depth):
      x = SwapFusionBlock(cfg, name=f"block{block}")(x, agent_mask, train)
    weights = agent_mask.astype(x.dtype)[:, :, None, None, None]
    mean = jnp.sum(x * weights, axis=1) / jnp.maximum(jnp.sum(weights, axis=1), 1.0)
    return nn.Dense(dim, name="head")(attention.layer_norm("head_norm")(mean)), {}


FUSION = interface.Fusion(
  name="cobevt", module=CoBEVTFusion, default_config=default_config, output_stride=backbone.output_stride
)
