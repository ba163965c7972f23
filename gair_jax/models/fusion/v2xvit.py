"""V2X-ViT (HEAL's ``V2XViTFusion`` / ``V2XTransformer``): heterogeneous agent attention + pyramid windows.

After the per-agent backbone, every agent's map is warped into the ego frame;
then ``depth`` layers of

  x <- x + HGT(LN(x))    heterogeneous per-pixel attention across agents
  x <- x + PWA(LN(x))    pyramid window self-attention within each agent's map
  x <- x + FFN(LN(x))

and the output is the ego's slice. HGT (HEAL's ``HGTCavAttention``) gives each
agent kind (0 vehicle, 1 UAV) its own q / k / v / output projections and each
edge type ``(kind_i, kind_j)`` its own attention and message matrices per head;
keys are masked to present agents and, with ``use_roi_mask``, to the cells
their warped maps cover. PWA (``PyramidWindowAttention``) runs window attention
at three window sizes with learned relative-position biases and merges them
with split attention (``SplitAttn``).

Config fields (`default_config`): ``backbone``, ``shrink``, ``depth``,
``num_blocks``, ``num_agent_types``, ``use_roi_mask``, ``agent_attention``
(heads, dim_head, dropout), ``window_attention`` (heads, dim_heads, windows,
relative_pos_embedding, dropout), ``feed_forward`` (mlp_dim, dropout).
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from gair_jax.models import warp
from gair_jax.models.fusion import attention
from gair_jax.models.fusion import backbone
from gair_jax.models.fusion import interface

# Xavier-uniform per (edge type, head) d x d relation matrix; HEAL's torch xavier over the whole 4-D tensor
# draws them about 8x (small) to 14x (full) smaller (docs/baselines.md).
_RELATION_INIT = nn.initializers.xavier_uniform(in_axis=-2, out_axis=-1, batch_axis=(0, 1))
_TYPED_KERNEL_INIT = nn.initializers.lecun_normal(in_axis=-2, out_axis=-1, batch_axis=(0,))


def default_config(variant: str = "full", num_anchors: int = 2, num_dir_bins: int = 2) -> ml_collections.ConfigDict:
  """The baseline backbone of ``variant`` and HEAL's camera V2X-ViT: 3 layers, agent and pyramid-window attention.

  No per-agent head (``num_anchors``, ``num_dir_bins`` unused); heads and head widths shrink with the variant.
  """
  del num_anchors, num_dir_bins
  interface.check_variant("v2xvit", variant)
  agent_heads, agent_dim_head = {"full": (8, 32), "small": (4, 16), "tiny": (2, 16)}[variant]
  window_heads, window_dim_heads = {
    "full": ([16, 8, 4], [16, 32, 64]),
    "small": ([4, 2, 1], [16, 32, 64]),
    "tiny": ([2, 1, 1], [16, 32, 32]),
  }[variant]
  return backbone.baseline_config(
    "v2xvit",
    variant,
    depth=3,
    num_blocks=1,
    num_agent_types=2,
    use_roi_mask=True,
    agent_attention=dict(heads=agent_heads, dim_head=agent_dim_head, dropout=0.3),
    window_attention=dict(
      heads=window_heads, dim_heads=window_dim_heads, windows=[4, 8, 16], relative_pos_embedding=True, dropout=0.3
    ),
    feed_forward=dict(mlp_dim=backbone.fused_width(variant), dropout=0.3),
  )


class TypedDense(nn.Module):
  """A Dense layer with one kernel / bias per agent kind: ``(B, N, H, W, C) -> (B, N, H, W, features)``."""

  features: int
  num_types: int

  @nn.compact
  def __call__(self, x: jax.Array, kinds: jax.Array) -> jax.Array:
    kernel = self.param("kernel", _TYPED_KERNEL_INIT, (self.num_types, x.shape[-1], self.features))
    bias = self.param("bias", nn.initializers.zeros, (self.num_types, self.features))
    return jnp.einsum("bnhwc,bncd->bnhwd", x, kernel[kinds]) + bias[kinds][:, :, None, None]


class HeteroAgentAttention(nn.Module):
  """Per-pixel attention across agents with type-specific weights (HGT).

  ``x (B, N, H, W, C)`` in the ego frame, ``key_mask (B, N, H, W)`` bool,
  ``kinds (B, N)`` int in ``[0, num_types)`` -> ``(B, N, H, W, C)``.
  """

  heads: int
  dim_head: int
  num_types: int
  dropout: float

  @nn.compact
  def __call__(self, x, key_mask, kinds, train: bool):
    b, n, h, w, c = x.shape
    m, d, t = self.heads, self.dim_head, self.num_types
    split = lambda y: y.reshape(b, n, h, w, m, d)
    q = split(TypedDense(m * d, t, name="q")(x, kinds))
    k = split(TypedDense(m * d, t, name="k")(x, kinds))
    v = split(TypedDense(m * d, t, name="v")(x, kinds))
    relation_att = self.param("relation_att", _RELATION_INIT, (t * t, m, d, d))
    relation_msg = self.param("relation_msg", _RELATION_INIT, (t * t, m, d, d))
    edge = kinds[:, :, None] * t + kinds[:, None, :]  # (B, N_i, N_j)
    logits = jnp.einsum("bihwmp,bijmpq,bjhwmq->bhwmij", q, relation_att[edge], k) * d**-0.5
    mask = jnp.transpose(key_mask, (0, 2, 3, 1))[:, :, :, None, None, :]
    weights = attention.masked_softmax(logits, mask)
    out = jnp.einsum("bhwmij,bijmpc,bjhwmp->bihwmc", weights, relation_msg[edge], v)
    out = TypedDense(c, t, name="out")(out.reshape(b, n, h, w, m * d), kinds)
    return nn.Dropout(self.dropout)(out, deterministic=not train)


def relative_index(window: int) -> np.ndarray:
  """``(window^2, window^2, 2)`` row / column offsets ``token_j - token_i``, shifted to be >= 0."""
  rows, cols = np.meshgrid(np.arange(window), np.arange(window), indexing="ij")
  coords = np.stack([rows.ravel(), cols.ravel()], axis=-1)
  return coords[None, :, :] - coords[:, None, :] + window - 1


class WindowAttention(nn.Module):
  """Self-attention within non-overlapping ``window x window`` windows of each agent's map."""

  heads: int
  dim_head: int
  window: int
  relative_pos_embedding: bool
  dropout: float

  @nn.compact
  def __call__(self, x: jax.Array, train: bool) -> jax.Array:
    b, n, h, w, c = x.shape
    s, m, d = self.window, self.heads, self.dim_head
    qkv = nn.Dense(3 * m * d, use_bias=False, name="qkv")(x)
    # (B, N, H/s, s, W/s, s, 3, M, d) -> (3, B, N, M, H/s, W/s, s*s, d)
    qkv = qkv.reshape(b, n, h // s, s, w // s, s, 3, m, d)
    qkv = jnp.transpose(qkv, (6, 0, 1, 7, 2, 4, 3, 5, 8)).reshape(3, b, n, m, h // s, w // s, s * s, d)
    q, k, v = qkv[0], qkv[1], qkv[2]
    logits = jnp.einsum("bnmxyic,bnmxyjc->bnmxyij", q, k) * d**-0.5
    if self.relative_pos_embedding:
      table = self.param("pos_embedding", nn.initializers.normal(1.0), (2 * s - 1, 2 * s - 1))
      idx = relative_index(s)
      logits = logits + table[idx[..., 0], idx[..., 1]]
    else:
      logits = logits + self.param("pos_embedding", nn.initializers.normal(1.0), (s * s, s * s))
    out = jnp.einsum("bnmxyij,bnmxyjc->bnmxyic", jax.nn.softmax(logits, axis=-1), v)
    out = out.reshape(b, n, m, h // s, w // s, s, s, d)
    out = jnp.transpose(out, (0, 1, 3, 5, 4, 6, 2, 7)).reshape(b, n, h, w, m * d)
    out = nn.Dense(c, name="out")(out)
    return nn.Dropout(self.dropout)(out, deterministic=not train)


class SplitAttention(nn.Module):
  """HEAL's ``SplitAttn``: per-agent, per-channel softmax weights over the three window branches."""

  @nn.compact
  def __call__(self, branches: Sequence[jax.Array]) -> jax.Array:
    c = branches[0].shape[-1]
    pooled = jnp.mean(sum(branches), axis=(2, 3))  # (B, N, C)
    g = nn.relu(attention.layer_norm("norm")(nn.Dense(c, use_bias=False, name="fc1")(pooled)))
    logits = nn.Dense(len(branches) * c, use_bias=False, name="fc2")(g)
    weights = jax.nn.softmax(logits.reshape(g.shape[:2] + (len(branches), c)), axis=2)
    return sum(x * weights[:, :, r, None, None, :] for r, x in enumerate(branches))


class PyramidWindowAttention(nn.Module):
  """Window attention at every window size, merged by `SplitAttention`."""

  config: ml_collections.ConfigDict

  @nn.compact
  def __call__(self, x: jax.Array, train: bool) -> jax.Array:
    cfg = self.config
    branches = [
      WindowAttention(heads, dim_head, window, cfg.relative_pos_embedding, cfg.dropout, name=f"window{window}")(
        x, train
      )
      for heads, dim_head, window in zip(cfg.heads, cfg.dim_heads, cfg.windows)
    ]
    return SplitAttention(name="split_attention")(branches)


class V2XViTFusion(backbone.BaselineFusion):
  """See the module docstring; the call interface is that of every fusion module.

  Args of ``__call__``: features ``(B, N, H, W, C)`` per agent in its own frame
  (agent 0 the ego), agent_mask ``(B, N)`` bool, pairwise_theta ``(B, N, N, 2, 3)``
  (`warp.pairwise_affine`), agent_kind ``(B, N)`` int (0 vehicle, 1 UAV), train.

  Returns ``(fused (B, H / s, W / s, shrink.dims[-1]) in the ego frame, {})``.
  """

  @nn.compact
  def __call__(self, features, agent_mask, pairwise_theta, agent_kind, train: bool):
    cfg = self.config
    wcfg = cfg.window_attention
    if not len(wcfg.heads) == len(wcfg.dim_heads) == len(wcfg.windows) == 3:
      raise ValueError(
        "model.fusion (v2xvit): window_attention.heads / dim_heads / windows "
        "need three entries (split attention merges three window sizes)"
      )
    b, n, height, width, _ = features.shape
    backbone.check_grid(cfg, height, width, int(np.lcm.reduce(wcfg.windows)))
    features = backbone.mask_absent(features, agent_mask)
    x = self.agent_backbone(train)(features.reshape((b * n,) + features.shape[2:]), agent_mask.reshape(-1))
    x = warp.warp_agents(x.reshape((b, n) + x.shape[1:]), pairwise_theta[:, 0])
    key_mask = jnp.broadcast_to(agent_mask[:, :, None, None], x.shape[:4])
    if cfg.use_roi_mask:
      covered = warp.warp_agents(jnp.ones(x.shape[:4] + (1,), x.dtype), pairwise_theta[:, 0])
      key_mask = key_mask & (covered[..., 0] > 0.5)
    kinds = jnp.clip(agent_kind.astype(jnp.int32), 0, cfg.num_agent_types - 1)
    acfg, fcfg = cfg.agent_attention, cfg.feed_forward
    for layer in range(cfg.depth):
      for block in range(cfg.num_blocks):
        name = f"layer{layer}_block{block}"
        x = x + HeteroAgentAttention(
          acfg.heads, acfg.dim_head, cfg.num_agent_types, acfg.dropout, name=f"{name}_agent_attention"
        )(attention.layer_norm(f"{name}_agent_norm")(x), key_mask, kinds, train)
        x = x + PyramidWindowAttention(wcfg, name=f"{name}_window_attention")(
          attention.layer_norm(f"{name}_window_norm")(x), train
        )
      x = x + attention.FeedForward(fcfg.mlp_dim, fcfg.dropout, name=f"layer{layer}_ffn")(
        attention.layer_norm(f"layer{layer}_ffn_norm")(x), train
      )
    return x[:, 0], {}


FUSION = interface.Fusion(
  name="v2xvit", module=V2XViTFusion, default_config=default_config, output_stride=backbone.output_stride
)
