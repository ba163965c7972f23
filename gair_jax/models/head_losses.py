"""Losses of anchor-head outputs with HEAL's normalisation: focal classification, smooth-L1 residuals, direction.

Shared by the training loss (`gair_jax.train.losses`: the fused output's
head) and by the fusion plug-ins whose auxiliary losses supervise per-agent
heads (`gair_jax.models.fusion`: Pyramid Fusion's occupancy, Where2comm's
confidence maps, V2VNet's single heads). Pure jnp. Boxes' residuals are
OpenCOOD's coding (`gair_jax.models.anchors.encode_boxes`), ``(..., 7)`` with
the yaw residual last.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections

Array = jax.Array

# Residual index of the yaw residual.
_YAW = 6


def sigmoid_focal_loss(logits: Array, targets: Array, alpha: float, gamma: float) -> Array:
  """Element-wise sigmoid focal loss (Lin et al.), same shape as `logits`.

  `alpha_t * (1 - p_t) ** gamma * BCE(logits, targets)`, with the BCE computed
  from logits for stability. `targets` are 0/1 floats.
  """
  prob = jax.nn.sigmoid(logits)
  bce = jnp.maximum(logits, 0.0) - logits * targets + jnp.log1p(jnp.exp(-jnp.abs(logits)))
  one_minus_p_t = targets * (1.0 - prob) + (1.0 - targets) * prob
  alpha_t = targets * alpha + (1.0 - targets) * (1.0 - alpha)
  return alpha_t * one_minus_p_t**gamma * bce


def softmax_focal_loss(logits: Array, targets: Array, alpha: float, gamma: float) -> Array:
  """Softmax focal loss of integer `targets` over the last axis of `logits`.

  Args:
    logits: `(..., K)` class logits.
    targets: `(...)` int class index; negative values are ignored (loss 0).
    alpha, gamma: focal parameters (`-alpha (1 - p_t)^gamma log p_t`).

  Returns:
    `(...)` per-element loss.
  """
  log_prob = jax.nn.log_softmax(logits, axis=-1)
  log_p_t = _pick(log_prob, targets)
  loss = -alpha * (1.0 - jnp.exp(log_p_t)) ** gamma * log_p_t
  return jnp.where(targets >= 0, loss, 0.0)


def _pick(values: Array, index: Array) -> Array:
  """`values[..., index]` per element as a one-hot contraction (0 where `index < 0`).

  Elementwise math instead of a gather, so it partitions trivially under batch sharding.
  """
  return jnp.sum(values * jax.nn.one_hot(index, values.shape[-1], dtype=values.dtype), axis=-1)


def smooth_l1(diff: Array, beta: float) -> Array:
  """Element-wise smooth L1: `0.5 x^2 / beta` for `|x| < beta`, else `|x| - beta / 2`."""
  abs_diff = jnp.abs(diff)
  return jnp.where(abs_diff < beta, 0.5 * diff**2 / beta, abs_diff - 0.5 * beta)


def add_sin_difference(pred: Array, target: Array) -> tuple[Array, Array]:
  """OpenCOOD's yaw trick on `(..., 7)` residuals.

  Replaces the yaw residuals `a` (pred) and `b` (target) by `sin(a) cos(b)` and
  `cos(a) sin(b)`, whose difference is `sin(a - b)`: a box and its 180° flip
  cost nothing (the direction head resolves the flip).
  """
  a, b = pred[..., _YAW], target[..., _YAW]
  pred = pred.at[..., _YAW].set(jnp.sin(a) * jnp.cos(b))
  target = target.at[..., _YAW].set(jnp.cos(a) * jnp.sin(b))
  return pred, target


def _per_sample_normalizer(positives: Array) -> Array:
  """`max(#positives, 1)` over all but the leading axis, broadcastable to `positives`."""
  axes = tuple(range(1, positives.ndim))
  count = jnp.sum(positives, axis=axes, keepdims=True).astype(jnp.float32)
  return jnp.maximum(count, 1.0)


def weighted_focal_cls(logits: Array, labels: Array, loss_config: ml_collections.ConfigDict) -> Array:
  """HEAL's classification loss of anchors or occupancy cells, summed.

  Args:
    logits: `(S, ...)` logits; `S` independent samples (frames or agents).
    labels: `(S, ...)` int, 1 positive, 0 negative, -1 ignored.
    loss_config: `focal_alpha`, `focal_gamma`, `pos_cls_weight`.

  Returns:
    Scalar: sum over samples of focal loss weighted `pos_cls_weight` on
    positives and 1 on negatives, each sample divided by max(#pos, 1).
  """
  positives = labels == 1
  negatives = labels == 0
  weights = (loss_config.pos_cls_weight * positives + 1.0 * negatives) / _per_sample_normalizer(positives)
  loss = sigmoid_focal_loss(logits, positives.astype(logits.dtype), loss_config.focal_alpha, loss_config.focal_gamma)
  return jnp.sum(loss * weights)


def detection_terms(out: dict, targets: dict, loss_config: ml_collections.ConfigDict) -> dict[str, Array]:
  """Unweighted cls / reg / dir losses of the fused output (HEAL's normalisation).

  Args:
    out: `cls_logits (B, Hf, Wf, A)`, `reg (B, Hf, Wf, A, 7)`,
      `dir_logits (B, Hf, Wf, A, 2)`.
    targets: `labels (B, Hf, Wf, A)` int in {1, 0, -1}, `reg_targets
      (B, Hf, Wf, A, 7)`, `dir_targets (B, Hf, Wf, A)` int.
    loss_config: `focal_*`, `pos_cls_weight`, `reg_sigma`.

  Returns:
    `cls`, `reg`, `dir`: each the per-frame sum divided by B.
  """
  batch = out["cls_logits"].shape[0]
  labels = targets["labels"]
  positives = labels == 1
  reg_weights = positives / _per_sample_normalizer(positives)
  cls = weighted_focal_cls(out["cls_logits"], labels, loss_config) / batch

  pred, target = add_sin_difference(out["reg"], targets["reg_targets"])
  beta = 1.0 / loss_config.reg_sigma**2
  reg = jnp.sum(smooth_l1(pred - target, beta).sum(-1) * reg_weights) / batch

  log_prob = jax.nn.log_softmax(out["dir_logits"], axis=-1)
  dir_ce = -_pick(log_prob, targets["dir_targets"])
  direction = jnp.sum(dir_ce * reg_weights) / batch
  return {"cls": cls, "reg": reg, "dir": direction}


def flatten_agents(x: Array) -> Array:
  """``(B, N, ...)`` -> ``(B * N, ...)``: every agent's map as a sample of its own."""
  return x.reshape((-1,) + x.shape[2:])


def absent_agents_ignored(labels: Array, agent_mask: Array) -> Array:
  """``(B, N, ...)`` anchor labels with an absent agent's (``agent_mask`` False) set to -1, ignored."""
  return jnp.where(agent_mask.reshape(agent_mask.shape + (1,) * (labels.ndim - 2)), labels, -1)
