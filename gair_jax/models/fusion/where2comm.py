"""Where2comm (HEAL's multi-scale ``Where2comm`` + ``Communication``): send only confident cells.

Each agent runs the baseline backbone on its own map; the deblocked, shrunk
map goes through the agent's own 1x1 classification head (``confidence_logits``,
supervised like the detection head on each agent's own targets). Its spatial
confidence is ``max over anchors of sigmoid(logits)``, smoothed by a fixed
``k x k`` Gaussian; a non-ego agent sends the cells whose smoothed confidence
exceeds ``threshold`` (with ``random_topk_in_training``, OpenCOOD's training
proxy instead: per sample a random fraction ``U(0, 1)`` of each agent's most
confident cells); the ego always uses its whole map. At every backbone level
the mask is brought to the level's grid (repeated onto finer grids, max-pooled
onto coarser ones), the masked maps are warped into the ego frame and fused
per pixel by scaled dot-product attention of the ego's feature over the
present agents; the fused levels go through the same deblocks and shrink.

Config fields (`default_config`): ``backbone``, ``shrink``, ``num_anchors``,
``threshold``, ``smooth_kernel``, ``smooth_sigma``, ``random_topk_in_training``,
``confidence_prior`` (initial sigmoid of the confidence head, HEAL's 0.01).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from gair_jax.models import conv
from gair_jax.models import head_losses
from gair_jax.models import warp
from gair_jax.models.fusion import attention
from gair_jax.models.fusion import backbone
from gair_jax.models.fusion import interface


def default_config(variant: str = "full", num_anchors: int = 2, num_dir_bins: int = 2) -> ml_collections.ConfigDict:
  """The baseline backbone of ``variant``, HEAL's Where2comm communication (threshold 0.01, 5x5 Gaussian, sigma 1).

  The confidence head has the model's ``num_anchors`` per cell (``num_dir_bins``: unused, no direction head).
  """
  del num_dir_bins
  return backbone.baseline_config(
    "where2comm",
    variant,
    num_anchors=num_anchors,
    threshold=0.01,
    smooth_kernel=5,
    smooth_sigma=1.0,
    random_topk_in_training=False,
    confidence_prior=0.01,
  )


def gaussian_kernel(size: int, sigma: float) -> np.ndarray:
  """HEAL's smoothing kernel ``exp(-(x^2 + y^2) / (2 sigma^2)) / (2 pi sigma)`` (not renormalised)."""
  offsets = np.arange(size) - size // 2
  x, y = np.meshgrid(offsets, offsets, indexing="ij")
  return np.exp(-(x**2 + y**2) / (2.0 * sigma**2)) / (2.0 * np.pi * sigma)


def smoothed_confidence(confidence_logits: jax.Array, size: int, sigma: float) -> jax.Array:
  """``(B, N, H, W, A)`` logits -> ``(B, N, H, W)`` Gaussian-smoothed ``max_a sigmoid``, zero padded."""
  b, n, h, w, _ = confidence_logits.shape
  confidence = jnp.max(jax.nn.sigmoid(confidence_logits), axis=-1).reshape(b * n, h, w, 1)
  kernel = jnp.asarray(gaussian_kernel(size, sigma), confidence.dtype)[:, :, None, None]
  pad = (size - 1) // 2
  smoothed = jax.lax.conv_general_dilated(
    confidence, kernel, (1, 1), ((pad, pad), (pad, pad)), dimension_numbers=("NHWC", "HWIO", "NHWC")
  )
  return smoothed.reshape(b, n, h, w)


def select_cells(
  confidence: jax.Array, agent_mask: jax.Array, threshold: float, keep_fraction: jax.Array | None = None
) -> jax.Array:
  """Which cells each agent sends: ``(B, N, H, W)`` float 0 / 1.

  Args:
    confidence: ``(B, N, H, W)`` smoothed confidence, each agent in its own frame.
    agent_mask: ``(B, N)`` bool; absent agents send nothing.
    threshold: cells strictly above it are sent.
    keep_fraction: ``(B,)`` in ``[0, 1)``; when given, each agent sends instead its
      ``floor(fraction * H * W)`` most confident cells (OpenCOOD's training proxy).

  Returns:
    The mask, with the ego's (agent 0's) map always fully used.
  """
  b, n, h, w = confidence.shape
  if keep_fraction is None:
    send = confidence > threshold
  else:
    flat = confidence.reshape(b, n, h * w)
    ranks = jnp.argsort(jnp.argsort(-flat, axis=-1), axis=-1)
    count = jnp.floor(keep_fraction * (h * w)).astype(jnp.int32)
    send = (ranks < count[:, None, None]).reshape(b, n, h, w)
  send = send.at[:, 0].set(True) & agent_mask[:, :, None, None]
  return jax.lax.stop_gradient(send.astype(confidence.dtype))


def mask_on_grid(mask: jax.Array, height: int, width: int) -> jax.Array:
  """``(B, N, H, W)`` 0 / 1 mask onto a ``height x width`` grid: repeated if finer, max-pooled if coarser."""
  b, n, h, w = mask.shape
  if height >= h and height % h == 0 and width % w == 0 and width // w == height // h:
    r = height // h
    return jnp.repeat(jnp.repeat(mask, r, axis=2), r, axis=3)
  if h % height == 0 and w % width == 0 and h // height == w // width:
    r = h // height
    return jnp.max(mask.reshape(b, n, height, r, width, r), axis=(3, 5))
  raise ValueError(
    f"model.fusion (where2comm): backbone level grid {height}x{width} is not "
    f"an integer scaling of the confidence grid {h}x{w}"
  )


def map_values(config, height: int, width: int) -> int:
  """Values (cells x channels, every backbone level) of one agent's whole map on an ``height x width`` input
  grid: what it sends when it sends every cell."""
  total, stride = 0, 1
  for filters, level_stride in zip(config.backbone.filters, config.backbone.strides):
    stride *= int(level_stride)
    total += (height // stride) * (width // stride) * int(filters)
  return total


def ego_attention(warped: jax.Array, agent_mask: jax.Array) -> jax.Array:
  """Per-pixel scaled dot-product attention of the ego over the present agents.

  ``warped (B, N, H, W, C)`` in the ego frame -> ``(B, H, W, C)``.
  """
  logits = jnp.einsum("bhwc,bnhwc->bhwn", warped[:, 0], warped) / np.sqrt(warped.shape[-1])
  weights = attention.masked_softmax(logits, agent_mask[:, None, None, :])
  return jnp.einsum("bhwn,bnhwc->bhwc", weights, warped)


class Where2commFusion(backbone.BaselineFusion):
  """See the module docstring; the call interface is that of every fusion module.

  Args of ``__call__``: features ``(B, N, H, W, C)`` per agent in its own frame
  (agent 0 the ego), agent_mask ``(B, N)`` bool, pairwise_theta ``(B, N, N, 2, 3)``
  (`warp.pairwise_affine`), agent_kind ``(B, N)`` (unused), train (with
  ``random_topk_in_training`` the fraction draws from the ``'dropout'`` RNG stream).

  Returns ``(fused (B, H', W', shrink.dims[-1]), aux)`` in the ego frame,
  ``H' = H / s``, with aux:
    ``confidence_logits`` ``(B, N, H', W', num_anchors)``: each agent's own
      classification logits in its own frame (to supervise with its own targets);
    ``communication_mask`` ``(B, N, H', W')``: 1 where a cell is sent (ego all 1,
      absent agents 0);
    ``sent_cells`` ``(B,)``: cells the non-ego agents send, on the ``H' x W'`` grid;
    ``sent_cells_per_level`` ``(B, L)``: the same on each backbone level's grid
      (level ``l`` carries ``backbone.filters[l]`` channels per cell);
    ``sent_values`` ``(B,)``: the values (cells x channels, every level) one
      present non-ego agent sends, averaged over those agents (0 without any).
  """

  @nn.compact
  def __call__(self, features, agent_mask, pairwise_theta, agent_kind, train: bool):
    cfg = self.config
    b, n, height, width, _ = features.shape
    backbone.check_grid(cfg, height, width)
    features = backbone.mask_absent(features, agent_mask)
    valid = agent_mask.reshape(-1)
    net = self.agent_backbone(train)
    levels = net.encode(features.reshape((b * n,) + features.shape[2:]), valid)
    single = net.decode(levels, valid)
    prior = float(cfg.confidence_prior)
    logits = conv.Conv(
      cfg.num_anchors,
      (1, 1),
      name="confidence_head",
      bias_init=nn.initializers.constant(-np.log((1.0 - prior) / prior)),
    )(single)
    logits = logits.reshape((b, n) + logits.shape[1:])
    confidence = smoothed_confidence(logits, cfg.smooth_kernel, cfg.smooth_sigma)
    keep_fraction = None
    if train and cfg.random_topk_in_training:
      keep_fraction = jax.random.uniform(self.make_rng("dropout"), (b,))
    mask = select_cells(confidence, agent_mask, cfg.threshold, keep_fraction)
    fused_levels, sent_per_level, values_per_agent = [], [], 0.0
    for level in levels:
      hl, wl, cl = level.shape[1:]
      level_mask = mask_on_grid(mask, hl, wl)
      sent_per_level.append(jnp.sum(level_mask[:, 1:], axis=(1, 2, 3)))
      values_per_agent = values_per_agent + cl * jnp.sum(level_mask[:, 1:], axis=(2, 3))
      masked = level.reshape(b, n, hl, wl, cl) * level_mask[..., None]
      fused_levels.append(ego_attention(warp.warp_agents(masked, pairwise_theta[:, 0]), agent_mask))
    fused = net.decode(fused_levels, None)
    aux = {
      "confidence_logits": logits,
      "communication_mask": mask,
      "sent_cells": jnp.sum(mask[:, 1:], axis=(1, 2, 3)),
      "sent_cells_per_level": jnp.stack(sent_per_level, axis=1),
      "sent_values": jnp.sum(values_per_agent, axis=1) / jnp.maximum(jnp.sum(agent_mask[:, 1:], axis=1), 1),
    }
    return fused, aux


def confidence_loss(
  confidence_logits: jax.Array, agent_labels: jax.Array, agent_mask: jax.Array, loss_config: ml_collections.ConfigDict
) -> jax.Array:
  """Where2comm's confidence maps as detection heads: focal loss on each agent's own anchor labels.

  Args:
    confidence_logits: `(B, N, Hf, Wf, A)` logits, each agent in its own frame.
    agent_labels: `(B, N, Hf, Wf, A)` anchor labels of each agent's own boxes.
    agent_mask: `(B, N)` bool.
    loss_config: the focal fields.

  Returns:
    Scalar: summed over agents / max(#valid agents, 1), like the occupancy terms.
  """
  if confidence_logits.shape != agent_labels.shape:
    raise ValueError(f"confidence maps {confidence_logits.shape} are not on the anchor grid {agent_labels.shape}")
  labels = head_losses.flatten_agents(head_losses.absent_agents_ignored(agent_labels, agent_mask))
  num_agents = jnp.maximum(jnp.sum(agent_mask), 1.0)
  return head_losses.weighted_focal_cls(head_losses.flatten_agents(confidence_logits), labels, loss_config) / num_agents


def confidence_terms(
  out: dict,
  agent_targets: interface.AgentTargets,
  fusion_config: ml_collections.ConfigDict,
  loss_config: ml_collections.ConfigDict,
) -> dict[str, jax.Array]:
  """The auxiliary loss: ``confidence`` = ``loss.confidence_weight`` x `confidence_loss`."""
  del fusion_config
  loss = confidence_loss(out["confidence_logits"], agent_targets.targets["labels"], agent_targets.mask, loss_config)
  return {"confidence": loss_config.confidence_weight * loss}


FUSION = interface.Fusion(
  name="where2comm",
  module=Where2commFusion,
  default_config=default_config,
  output_stride=backbone.output_stride,
  aux_losses=(confidence_terms,),
)
