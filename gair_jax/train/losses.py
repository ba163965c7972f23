"""Training losses of the detector, its depth and occupancy heads, and SOPT.

Every term follows HEAL / OpenCOOD (`point_pillar_pyramid_loss`,
`point_pillar_depth_loss`) or the OpenCOOD-Air paper (§III-D); every weight is
a `config.loss` field. `compute_losses` is pure jnp: target assignment runs
inside the jitted step from the padded ground truth and its masks (vmapped
over the batch), so one compiled program serves every frame.

Shapes: `B` batch, `Hf x Wf x A` the anchor grid of the fused ego-frame output,
`N = V + U` agents (vehicles first), `D` depth bins. Boxes are
`(x, y, z, l, w, h, yaw)`; regression residuals are OpenCOOD's coding
(`models.anchors.encode_boxes`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections

from gair_jax import agents
from gair_jax.models import anchors as anchor_lib

Array = jax.Array

# Residual index of t_z = (z - z_anchor) / h_anchor and of the yaw residual.
_Z = 2
_YAW = 6


# ------------------------------------------------------------------ primitives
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


# ------------------------------------------------------------- detection terms
def calibrate_tz(reg: Array, delta_z: Array, anchors: Array) -> Array:
  """The paper's height calibration `t_z = t_z_raw - dz / h_anchor` (§III-D).

  Args:
    reg: `(B, Hf, Wf, A, 7)` regression residuals of the frozen head.
    delta_z: `(B,)` predicted vertical offset (m) of the ego UAV above its
      reference vehicle (SOPT's `Δp_z`); 0 leaves a sample unchanged.
    anchors: `(Hf, Wf, A, 7)` anchor boxes.

  Returns:
    `reg` with channel 2 calibrated.
  """
  t_z = reg[..., _Z] - delta_z[:, None, None, None] / anchors[..., 5]
  return reg.at[..., _Z].set(t_z)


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


def z_align_loss(reg: Array, reg_targets: Array, labels: Array, anchors: Array) -> Array:
  """`L_z_align = mean_{positives} |z_pred - z_gt|` in metres (§III-D).

  `z = t_z * h_anchor + z_anchor` for both prediction (already calibrated) and
  target, so the error is `h_anchor * |t_z_pred - t_z_gt|`. Zero without
  positives.
  """
  positives = (labels == 1).astype(reg.dtype)
  abs_err = anchors[..., 5] * jnp.abs(reg[..., _Z] - reg_targets[..., _Z])
  return jnp.sum(abs_err * positives) / jnp.maximum(jnp.sum(positives), 1.0)


def offset_loss(offset: Array, offset_gt: Array, uav_mask: Array, beta: float) -> Array:
  """`L_offset = SmoothL1(Δp, Δp_gt)`, mean over valid UAVs and the 3 axes.

  Args:
    offset: `(B, U, 3)` SOPT's Δp (m).
    offset_gt: `(B, U, 3)` `uav_offset_gt`.
    uav_mask: `(B, U)` bool.
    beta: smooth-L1 transition (m).
  """
  mask = uav_mask.astype(offset.dtype)[..., None]
  per_elem = smooth_l1(offset - offset_gt, beta) * mask
  return jnp.sum(per_elem) / jnp.maximum(3.0 * jnp.sum(mask[..., 0]), 1.0)


# -------------------------------------------------------- depth and occupancy
def depth_loss(
  depth_logits: Array, depth_targets: Array, agent_mask: Array, loss_config: ml_collections.ConfigDict
) -> Array:
  """Softmax focal loss over the depth bins, mean over pixels with depth.

  Args:
    depth_logits: `(B, N, C, Hd, Wd, D)`.
    depth_targets: `(B, N, C, Hd, Wd)` int bin, -1 = no depth.
    agent_mask: `(B, N)` bool; padded agents never count.
    loss_config: `depth_alpha`, `depth_gamma`.
  """
  valid = (depth_targets >= 0) & agent_mask[:, :, None, None, None]
  targets = jnp.where(valid, depth_targets, -1)
  loss = softmax_focal_loss(depth_logits, targets, loss_config.depth_alpha, loss_config.depth_gamma)
  return jnp.sum(loss) / jnp.maximum(jnp.sum(valid), 1.0)


def _pool(mask: Array, window: int, reduce_fn) -> Array:
  """Non-overlapping `window x window` pooling of `(..., H, W)` by `reduce_fn`."""
  if window == 1:
    return mask
  *lead, h, w = mask.shape
  blocks = mask.reshape(*lead, h // window, window, w // window, window)
  return reduce_fn(blocks, axis=(-3, -1))


def occupancy_labels(anchor_labels: Array, level_shape: tuple[int, int]) -> Array:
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
  occupancy: tuple, agent_labels: Array, agent_mask: Array, loss_config: ml_collections.ConfigDict
) -> tuple[Array, ...]:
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
    terms.append(level_weight * weighted_focal_cls(flat_logits, flat_labels, loss_config) / num_agents)
  return tuple(terms)


def _flatten_agents(x: Array) -> Array:
  """``(B, N, ...)`` -> ``(B * N, ...)``: every agent's map as a sample of its own."""
  return x.reshape((-1,) + x.shape[2:])


def _absent_agents_ignored(labels: Array, agent_mask: Array) -> Array:
  """``(B, N, ...)`` anchor labels with an absent agent's (``agent_mask`` False) set to -1, ignored."""
  return jnp.where(agent_mask.reshape(agent_mask.shape + (1,) * (labels.ndim - 2)), labels, -1)


def confidence_loss(
  confidence_logits: Array, agent_labels: Array, agent_mask: Array, loss_config: ml_collections.ConfigDict
) -> Array:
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
  labels = _flatten_agents(_absent_agents_ignored(agent_labels, agent_mask))
  num_agents = jnp.maximum(jnp.sum(agent_mask), 1.0)
  return weighted_focal_cls(_flatten_agents(confidence_logits), labels, loss_config) / num_agents


def single_terms(out: dict, agent_targets: dict, agent_mask: Array, loss_config: ml_collections.ConfigDict) -> dict:
  """HEAL's ``supervise_single``: each agent's own head on its own boxes, in its own frame.

  Args:
    out: ``single_cls_logits (B, N, Hf, Wf, A)``, ``single_reg (B, N, Hf, Wf, A, 7)``,
      ``single_dir_logits (B, N, Hf, Wf, A, bins)``.
    agent_targets: `anchors.assign_targets` of every agent's own boxes, ``(B, N, ...)``.
    agent_mask: ``(B, N)`` bool; absent agents add nothing.
    loss_config: as for `detection_terms`.

  Returns:
    Unweighted ``cls``, ``reg``, ``dir``: per-agent sums / max(#present agents, 1)
    (HEAL's single loss divides by the number of agents of the batch).
  """
  if out["single_cls_logits"].shape != agent_targets["labels"].shape:
    raise ValueError(
      f"single heads {out['single_cls_logits'].shape} are not on the anchor grid {agent_targets['labels'].shape}"
    )
  targets = dict(agent_targets, labels=_absent_agents_ignored(agent_targets["labels"], agent_mask))
  terms = detection_terms(
    {k: _flatten_agents(out[f"single_{k}"]) for k in ("cls_logits", "reg", "dir_logits")},
    {k: _flatten_agents(targets[k]) for k in ("labels", "reg_targets", "dir_targets")},
    loss_config,
  )
  scale = agent_mask.size / jnp.maximum(jnp.sum(agent_mask), 1.0)  # detection_terms divided by B * N
  return {k: v * scale for k, v in terms.items()}


# ------------------------------------------------------------------ the total
def _assign(anchors: Array, boxes: Array, mask: Array, model_config) -> dict[str, Array]:
  """Target assignment of `(..., M, 7)` boxes, vmapped over every leading axis."""
  fn = lambda b, m: anchor_lib.assign_targets(anchors, b, m, model_config)
  for _ in range(boxes.ndim - 2):
    fn = jax.vmap(fn)
  return fn(boxes, mask)


def own_frame_boxes(batch: dict, group: str) -> Array:
  """`(B, n, M, 7)` each agent's boxes in its own frame, a UAV's with z from the ego's height.

  A UAV's frame sits ~48 m above the ground (its boxes at z ~ -49 m), while the
  anchors sit at a vehicle's height; for the per-agent heads (a pseudo-vehicle's
  single supervision) its boxes are lifted by its height above the ego
  (`agent_to_ego`'s z; the UAV frame is level), which puts them at the vehicles' z.
  x, y and yaw stay in the agent's frame; the anchor labels (BEV IoU) are unchanged.
  """
  boxes = batch[f"{group}_gt_boxes"]
  if group != agents.GROUPS[agents.UAV]:
    return boxes
  height = batch[f"{group}_agent_to_ego"][..., 2, 3]
  return boxes.at[..., _Z].add(height[..., None].astype(boxes.dtype))


def _agent_groups(batch: dict) -> list[str]:
  """The agent groups present in `batch` (a group of size 0 is absent), vehicles first."""
  return [g for g in agents.GROUPS.values() if batch[f"{g}_mask"].shape[1] > 0]


def compute_losses(
  out: dict, batch: dict, model_config: ml_collections.ConfigDict, loss_config: ml_collections.ConfigDict
) -> dict[str, Array]:
  """All loss terms of one batch, each weighted by its `config.loss` field.

  Args:
    out: the model's output dict (`docs/model_interface.md`).
    batch: the model batch (`docs/data_format.md` §3).
    model_config: `config.model` (anchors, depth bins).
    loss_config: `config.loss`.

  Returns:
    `cls`, `reg`, `dir`, `occ_{l}` per level (fusions with occupancy heads),
    `confidence` (Where2comm), `cls_single` / `reg_single` / `dir_single` (fusions with
    per-agent heads: V2VNet), `depth_{g}` per present group,
    and, when SOPT ran, `offset` and `z_align`; plus `total`, their sum. All
    scalars already multiplied by their weights.
  """
  anchors = anchor_lib.make_anchors(model_config)
  targets = _assign(anchors, batch["gt_boxes"], batch["gt_mask"], model_config)

  with_sopt = "offset" in out
  reg = out["reg"]
  if with_sopt:
    ego_is_uav = batch["ego_kind"] == agents.UAV
    delta_z = jnp.where(ego_is_uav, out["offset"][:, 0, 2], 0.0)
    reg = calibrate_tz(reg, delta_z, anchors)
  det = detection_terms({**out, "reg": reg}, targets, loss_config)
  terms = {
    "cls": loss_config.cls_weight * det["cls"],
    "reg": loss_config.reg_weight * det["reg"],
    "dir": loss_config.dir_weight * det["dir"],
  }

  groups = _agent_groups(batch)
  if "occupancy" in out or "confidence_logits" in out or "single_cls_logits" in out:
    # Each agent's anchor targets of its own boxes, in its own frame.
    per_group = [_assign(anchors, own_frame_boxes(batch, g), batch[f"{g}_gt_mask"], model_config) for g in groups]
    agent_targets = {k: jnp.concatenate([t[k] for t in per_group], axis=1) for k in per_group[0]}
    agent_labels = agent_targets["labels"]
    agent_mask = jnp.concatenate([batch[f"{g}_mask"] for g in groups], axis=1)
  if "occupancy" in out:  # fusions with per-level occupancy heads (Pyramid Fusion)
    occ = occupancy_loss(out["occupancy"], agent_labels, agent_mask, loss_config)
    for level, term in enumerate(occ):
      terms[f"occ_{level}"] = loss_config.occ_weight * term
  if "confidence_logits" in out:  # Where2comm's per-agent detection heads
    terms["confidence"] = loss_config.confidence_weight * confidence_loss(
      out["confidence_logits"], agent_labels, agent_mask, loss_config
    )
  if "single_cls_logits" in out:  # per-agent heads before the fusion (V2VNet)
    single = single_terms(out, agent_targets, agent_mask.astype(bool), loss_config)
    for name in ("cls", "reg", "dir"):
      terms[f"{name}_single"] = loss_config[f"{name}_weight"] * single[name]

  for g in groups:
    depth_targets = anchor_lib.depth_bin_targets(batch[f"{g}_depth"], model_config, g)
    terms[f"depth_{g}"] = loss_config.depth_weight * depth_loss(
      out["depth_logits"][g], depth_targets, batch[f"{g}_mask"], loss_config
    )

  if with_sopt:
    terms["offset"] = loss_config.offset_weight * offset_loss(
      out["offset"], batch["uav_offset_gt"], batch["uav_mask"], loss_config.offset_beta
    )
    terms["z_align"] = loss_config.z_align_weight * z_align_loss(
      reg, targets["reg_targets"], targets["labels"], anchors
    )
  terms["total"] = sum(terms.values())
  return terms
