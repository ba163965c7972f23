"""HEAL's Pyramid Fusion: multi-scale backbone, per-level occupancy-weighted fusion, deconvs.

All agents' features come in their own frames on the same grid (rows = y,
cols = x, same extent); each level is fused into the ego frame with weights
``softmax_agents(warp(sigmoid(occupancy) + 1e-4))``, warped zeros (outside an
agent's map) and masked agents excluded.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from gair_jax.models import batch_norm
from gair_jax.models import blocks
from gair_jax.models import conv
from gair_jax.models import warp


def occupancy_weights(warped_score: jax.Array) -> jax.Array:
  """Softmax over agents of the warped scores, zero-score entries excluded.

  ``(B, N, H, W, 1) -> (B, N, H, W, 1)``; all-excluded cells get weight 0
  (HEAL's NaN -> 0), with gradients free of NaN.
  """
  valid = warped_score > 0
  top = jnp.max(jnp.where(valid, warped_score, -jnp.inf), axis=1, keepdims=True)
  top = jnp.where(jnp.isfinite(top), top, 0.0)
  e = jnp.where(valid, jnp.exp(jnp.where(valid, warped_score, top) - top), 0.0)
  total = jnp.sum(e, axis=1, keepdims=True)
  return e / jnp.where(total > 0, total, 1.0)


class PyramidFusion(nn.Module):
  """The fusion interface of `gair_jax.models.fusion`; only ``pairwise_theta[:, 0]`` (to the ego) is used.

  Args of ``__call__``: features ``(B, N, H, W, C)``, agent_mask ``(B, N)``,
  pairwise_theta ``(B, N, N, 2, 3)`` (`warp.pairwise_affine`), agent_kind
  ``(B, N)`` (unused: every agent is fused alike), train.

  Returns ``(fused (B, H / s0, W / s0, sum(upsample_filters)), {"occupancy": ...})``,
  occupancy a tuple of ``(B, N, H_l, W_l)`` logits per level in agent frames.
  """

  config: ml_collections.ConfigDict
  frozen_bn: bool = False

  @staticmethod
  def output_stride(config: ml_collections.ConfigDict) -> int:
    """Input cells per fused cell: the first level's stride."""
    return int(config.strides[0])

  @nn.compact
  def __call__(self, features, agent_mask, pairwise_theta, agent_kind, train: bool):
    del agent_kind
    cfg = self.config
    theta = pairwise_theta[:, 0]
    ura = (not train) or self.frozen_bn
    b, n = features.shape[:2]
    x = features.reshape((b * n,) + features.shape[2:])
    valid = agent_mask.reshape(-1)
    total_strides = np.cumprod(cfg.strides)
    fused_levels, occupancy = [], []
    for level, (num, stride, width) in enumerate(zip(cfg.layer_nums, cfg.strides, cfg.filters)):
      for i in range(num):
        x = blocks.ResNeXtBottleneck(
          width, stride if i == 0 else 1, cfg.groups, cfg.width_per_group, ura, name=f"level{level}_block{i}"
        )(x, valid)
      occ = conv.Conv(1, (1, 1), name=f"occ_head{level}")(x)
      hl, wl = occ.shape[1:3]
      occupancy.append(occ.reshape(b, n, hl, wl))
      score = (jax.nn.sigmoid(occ) + 1e-4) * valid[:, None, None, None]
      stacked = jnp.concatenate([x, score], axis=-1).reshape(b, n, hl, wl, -1)
      warped = warp.warp_agents(stacked, theta)
      weights = occupancy_weights(warped[..., -1:])
      fused = jnp.sum(warped[..., :-1] * weights, axis=1)
      up = int(total_strides[level] // total_strides[0])
      fused = conv.ConvTranspose(
        cfg.upsample_filters[level], (up, up), strides=(up, up), use_bias=False, name=f"deconv{level}"
      )(fused)
      fused = batch_norm.BatchNorm(ura, momentum=0.99, epsilon=1e-3, name=f"deconv_bn{level}")(fused)
      fused_levels.append(nn.relu(fused))
    return jnp.concatenate(fused_levels, axis=-1), {"occupancy": tuple(occupancy)}
