"""HEAL's Pyramid Fusion: multi-scale backbone, per-level occupancy-weighted fusion, deconvs.

All agents' features come in their own frames on the same grid (rows = y,
cols = x, same extent); each level is fused into the ego frame with weights
``softmax_agents(warp(sigmoid(occupancy) + 1e-4))``, warped zeros (outside an
agent's map) and masked agents excluded. The occupancy heads are trained on
each agent's own boxes (`occupancy_terms`, HEAL's ``single`` loss).

Config fields: ``layer_nums``, ``strides``, ``filters`` (per level),
``groups`` / ``width_per_group`` (the ResNeXt bottlenecks), ``upsample_filters``
(per level's deconvolution).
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
from gair_jax.models import head_losses
from gair_jax.models import warp
from gair_jax.models.fusion import interface


def default_config(variant: str = "full", num_anchors: int = 2, num_dir_bins: int = 2) -> ml_collections.ConfigDict:
  """HEAL's ``camera_pyramid.yaml`` levels in `full`; CPU-sized widths in `small` / `tiny` (no per-agent head).

  `small` keeps HEAL's grouped ResNeXt bottlenecks (32 groups x 4): with the GEMM
  convolutions (gair_jax/models/conv.py) the step takes 0.71 s against 1.10 s for
  dense groups=1 bottlenecks and 5.8 s for XLA's grouped convolutions (B=4, 1 vehicle, same run).
  """
  del num_anchors, num_dir_bins
  interface.check_variant("pyramid", variant)
  c = ml_collections.ConfigDict()
  c.name = "pyramid"
  c.layer_nums = [3, 5, 8]
  c.strides = [1, 2, 2]
  c.filters = [64, 128, 256]
  c.groups = 32
  c.width_per_group = 4
  c.upsample_filters = [128, 128, 128]
  if variant == "small":
    c.layer_nums = [1, 1, 1]
    c.filters = [32, 48, 64]
    c.upsample_filters = [32, 32, 32]
  elif variant == "tiny":
    c.layer_nums = [1, 1, 1]
    c.filters = [16, 24, 32]
    c.groups = 4
    c.width_per_group = 16
    c.upsample_filters = [16, 16, 16]
  return c


def output_stride(config: ml_collections.ConfigDict) -> int:
  """Input cells per fused cell: the first level's stride."""
  return int(config.strides[0])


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


def _pool(mask: jax.Array, window: int, reduce_fn) -> jax.Array:
  """Non-overlapping `window x window` pooling of `(..., H, W)` by `reduce_fn`."""
  if window == 1:
    return mask
  *lead, h, w = mask.shape
  cells = mask.reshape(*lead, h // window, window, w // window, window)
  return reduce_fn(cells, axis=(-3, -1))


def occupancy_labels(anchor_labels: jax.Array, level_shape: tuple[int, int]) -> jax.Array:
  """Per-cell occupancy labels of one pyramid level from anchor labels.

  Occupied = any anchor of the cell positive, free = all its anchors negative
  (HEAL); at coarser levels occupied is max-pooled and free min-pooled.

  Args:
    anchor_labels: `(..., Hf, Wf, A)` int in {1, 0, -1}.
    level_shape: `(H_l, W_l)`, dividing `(Hf, Wf)`.

  Returns:
    `(..., H_l, W_l)` int labels in {1, 0, -1}.
  """
  hf, wf = anchor_labels.shape[-3:-1]
  h_l, w_l = level_shape
  if hf % h_l or wf % w_l or hf // h_l != wf // w_l:
    raise ValueError(f"occupancy level {level_shape} does not evenly pool the anchor grid {(hf, wf)}")
  window = hf // h_l
  occupied = _pool(jnp.any(anchor_labels == 1, axis=-1), window, jnp.any)
  free = _pool(jnp.all(anchor_labels == 0, axis=-1), window, jnp.all)
  return jnp.where(occupied, 1, jnp.where(free, 0, -1)).astype(jnp.int32)


def occupancy_loss(
  occupancy: tuple, agent_labels: jax.Array, agent_mask: jax.Array, loss_config: ml_collections.ConfigDict
) -> tuple[jax.Array, ...]:
  """HEAL's per-level occupancy loss on single-agent labels.

  Args:
    occupancy: per level `(B, N, H_l, W_l)` logits, each agent in its frame.
    agent_labels: `(B, N, Hf, Wf, A)` anchor labels of each agent's own boxes.
    agent_mask: `(B, N)` bool.
    loss_config: `occ_level_weights` (one per level) and the focal fields.

  Returns:
    One unweighted-by-`occ_weight` term per level: level weight x focal loss
    (HEAL weighting) summed over agents / max(#valid agents, 1).
  """
  if len(occupancy) != len(loss_config.occ_level_weights):
    raise ValueError(
      f"config.loss.occ_level_weights has {len(loss_config.occ_level_weights)} entries "
      f"but the model returns {len(occupancy)} occupancy levels"
    )
  num_agents = jnp.maximum(jnp.sum(agent_mask), 1.0)
  terms = []
  for level_weight, logits in zip(loss_config.occ_level_weights, occupancy):
    labels = occupancy_labels(agent_labels, logits.shape[-2:])
    labels = jnp.where(agent_mask[:, :, None, None], labels, -1)
    flat_logits = logits.reshape((-1,) + logits.shape[2:])
    flat_labels = labels.reshape((-1,) + labels.shape[2:])
    terms.append(level_weight * head_losses.weighted_focal_cls(flat_logits, flat_labels, loss_config) / num_agents)
  return tuple(terms)


def occupancy_terms(
  out: dict,
  agent_targets: interface.AgentTargets,
  fusion_config: ml_collections.ConfigDict,
  loss_config: ml_collections.ConfigDict,
) -> dict[str, jax.Array]:
  """The auxiliary loss: ``occ_{l}`` = ``loss.occ_weight`` x `occupancy_loss` of level ``l``."""
  del fusion_config
  levels = occupancy_loss(out["occupancy"], agent_targets.targets["labels"], agent_targets.mask, loss_config)
  return {f"occ_{level}": loss_config.occ_weight * term for level, term in enumerate(levels)}


FUSION = interface.Fusion(
  name="pyramid",
  module=PyramidFusion,
  default_config=default_config,
  output_stride=output_stride,
  aux_losses=(occupancy_terms,),
)
