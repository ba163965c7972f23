"""Training losses of the detector, its depth heads, its fusion's auxiliary heads, and SOPT.

Every term follows HEAL / OpenCOOD (`point_pillar_pyramid_loss`,
`point_pillar_depth_loss`) or the OpenCOOD-Air paper (§III-D); every weight is
a `config.loss` field. The head's terms are `gair_jax.models.head_losses`;
the fusion's own terms (Pyramid Fusion's occupancy, Where2comm's confidence,
V2VNet's single heads) are the auxiliary losses its plug-in declares
(`gair_jax.models.fusion.Fusion.aux_losses`), which `compute_losses` adds
without knowing them. `compute_losses` is pure jnp: target assignment runs
inside the jitted step from the padded ground truth and its masks (vmapped
over the batch), so one compiled program serves every frame.

Shapes: `B` batch, `Hf x Wf x A` the anchor grid of the fused ego-frame output,
`N = V + U` agents (vehicles first), `D` depth bins. Boxes are
`(x, y, z, l, w, h, yaw)`; regression residuals are OpenCOOD's coding
(`models.anchors.encode_boxes`).
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import ml_collections

from gair_jax import agents
from gair_jax.models import anchors as anchor_lib
from gair_jax.models import fusion
from gair_jax.models import head_losses

Array = jax.Array

# Residual index of t_z = (z - z_anchor) / h_anchor.
_Z = 2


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


def z_align_loss(reg: Array, reg_targets: Array, labels: Array, anchors: Array) -> Array:
  """`L_z_align = mean_{positives} |z_pred - z_gt|` in metres (§III-D).

  `z = t_z * h_anchor + z_anchor` for both prediction (already calibrated) and
  target, so the error is `h_anchor * |t_z_pred - t_z_gt|`. Zero without
  positives.
  """
  positives = (labels == 1).astype(reg.dtype)
  abs_err = anchors[..., 5] * jnp.abs(reg[..., _Z] - reg_targets[..., _Z])
  return jnp.sum(abs_err * positives) / jnp.maximum(jnp.sum(positives), 1.0)


TZ_DELTA_Z = ("predicted", "true")


def calibration_delta_z(out: dict, batch: dict, loss_config: ml_collections.ConfigDict) -> Array:
  """`(B,)` the Δz (m) that `calibrate_tz` subtracts: the ego UAV's height above its reference vehicle, 0 for a
  vehicle ego (its labels are in its own frame). `loss.tz_delta_z` picks SOPT's prediction (`out['offset']`,
  the paper's) or the true `uav_offset_gt`.
  """
  source = loss_config.get("tz_delta_z", "predicted")
  if source not in TZ_DELTA_Z:
    raise ValueError(f"config.loss.tz_delta_z is {source!r}; expected one of {TZ_DELTA_Z}")
  delta_z = (out["offset"] if source == "predicted" else batch["uav_offset_gt"])[:, 0, 2]
  return jnp.where(batch["ego_kind"] == agents.UAV, delta_z, 0.0)


def sopt_delta_z(out: dict, batch: dict) -> dict[str, Array]:
  """SOPT's mean predicted Δz (m) over the batch's UAVs, and the true one, for the training log; {} without SOPT."""
  if "offset" not in out:
    return {}
  mask = batch["uav_mask"].astype(out["offset"].dtype)
  count = jnp.maximum(mask.sum(), 1.0)
  return {
    "sopt_dz": (out["offset"][..., 2] * mask).sum() / count,
    "sopt_dz_true": (batch["uav_offset_gt"][..., 2] * mask).sum() / count,
  }


def offset_loss(offset: Array, offset_gt: Array, uav_mask: Array, beta: float) -> Array:
  """`L_offset = SmoothL1(Δp, Δp_gt)`, mean over valid UAVs and the 3 axes.

  Args:
    offset: `(B, U, 3)` SOPT's Δp (m).
    offset_gt: `(B, U, 3)` `uav_offset_gt`.
    uav_mask: `(B, U)` bool.
    beta: smooth-L1 transition (m).
  """
  mask = uav_mask.astype(offset.dtype)[..., None]
  per_elem = head_losses.smooth_l1(offset - offset_gt, beta) * mask
  return jnp.sum(per_elem) / jnp.maximum(3.0 * jnp.sum(mask[..., 0]), 1.0)


# ------------------------------------------------------------------ depth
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
  loss = head_losses.softmax_focal_loss(depth_logits, targets, loss_config.depth_alpha, loss_config.depth_gamma)
  return jnp.sum(loss) / jnp.maximum(jnp.sum(valid), 1.0)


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


def _agent_targets(anchors: Array, batch: dict, groups: list[str], model_config) -> fusion.AgentTargets:
  """Each agent's anchor targets of its own boxes, in its own frame, every group concatenated (vehicles first)."""
  per_group = [_assign(anchors, own_frame_boxes(batch, g), batch[f"{g}_gt_mask"], model_config) for g in groups]
  return fusion.AgentTargets(
    targets={k: jnp.concatenate([t[k] for t in per_group], axis=1) for k in per_group[0]},
    mask=jnp.concatenate([batch[f"{g}_mask"] for g in groups], axis=1),
  )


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
    `cls`, `reg`, `dir`; the terms of the fusion's auxiliary losses
    (`occ_{l}` per level for Pyramid Fusion, `confidence` for Where2comm,
    `cls_single` / `reg_single` / `dir_single` for V2VNet); `depth_{g}` per present group,
    and, when SOPT ran, `offset` and `z_align`; plus `total`, their sum. All
    scalars already multiplied by their weights.
  """
  anchors = anchor_lib.make_anchors(model_config)
  # The head's outputs against the anchors, the labels against each other (trace-time checks only).
  chex.assert_shape(out["cls_logits"], (None,) + anchors.shape[:3])
  chex.assert_shape(out["reg"], out["cls_logits"].shape + (7,))
  chex.assert_shape(out["dir_logits"], out["cls_logits"].shape + (model_config.targets.num_dir_bins,))
  chex.assert_shape(batch["gt_boxes"], (out["cls_logits"].shape[0], None, 7))
  chex.assert_shape(batch["gt_mask"], batch["gt_boxes"].shape[:2])
  targets = _assign(anchors, batch["gt_boxes"], batch["gt_mask"], model_config)

  with_sopt = "offset" in out
  reg = out["reg"]
  if with_sopt:
    reg = calibrate_tz(reg, calibration_delta_z(out, batch, loss_config), anchors)
  det = head_losses.detection_terms({**out, "reg": reg}, targets, loss_config)
  terms = {
    "cls": loss_config.cls_weight * det["cls"],
    "reg": loss_config.reg_weight * det["reg"],
    "dir": loss_config.dir_weight * det["dir"],
  }

  groups = _agent_groups(batch)
  aux_losses = fusion.get(model_config.fusion.name).aux_losses
  if aux_losses:
    agent_targets = _agent_targets(anchors, batch, groups, model_config)
    for aux_loss in aux_losses:
      terms.update(aux_loss(out, agent_targets, model_config.fusion, loss_config))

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
