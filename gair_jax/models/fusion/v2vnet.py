"""V2VNet (HEAL's ``V2VNetFusion``): rounds of neighbour messages and a ConvGRU update per agent.

After the per-agent backbone, every round updates every agent ``i`` at once:
all agents' maps are warped into frame ``i``, message ``m_ij = Conv3x3([h_j->i, h_i])``
is kept where agent ``j``'s warped map has support (the bilinear warp of ones,
HEAL's ROI mask) and ``j`` is present, the messages are averaged over the
present agents (``j = i`` included), and ``h_i <- ConvGRU([h_i, mean_j m_ij])``.
The output is the ego node after the last round, through a Dense layer.

With ``supervise_single`` (HEAL's camera V2VNet yaml sets it), every agent's
map before the fusion also goes through its own anchor head (``single_head``:
cls / reg / dir 1x1 convs), trained on that agent's own boxes in its own frame
(`single_terms`, its auxiliary loss). It is the backbone's only gradient that
does not pass the ConvGRU's saturating gates: without it the `small` model never
left the all-background output (classification loss flat at 0.95 for 3,300
steps, AP 0).

Config fields (`default_config`): ``backbone``, ``shrink``, ``num_iterations``,
``gru_kernel``, ``supervise_single``, ``num_anchors`` and ``num_dir_bins`` (of
the single head; the model's anchors per cell and direction bins).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections

from gair_jax.models import conv
from gair_jax.models import head
from gair_jax.models import head_losses
from gair_jax.models import warp
from gair_jax.models.fusion import backbone
from gair_jax.models.fusion import interface


def default_config(variant: str = "full", num_anchors: int = 2, num_dir_bins: int = 2) -> ml_collections.ConfigDict:
  """The baseline backbone of ``variant`` and 2 message rounds with a 3x3 ConvGRU (HEAL's camera yaml).

  ``supervise_single``: HEAL's camera_v2vnet.yaml trains per-agent heads before the fusion, laid out
  as the model's (``num_anchors`` per cell, ``num_dir_bins``).
  """
  return backbone.baseline_config(
    "v2vnet",
    variant,
    num_iterations=2,
    gru_kernel=3,
    supervise_single=True,
    num_anchors=num_anchors,
    num_dir_bins=num_dir_bins,
  )


class ConvGRUCell(nn.Module):
  """HEAL's ``ConvGRUCell``: gates and candidate from 'same' convs of ``[input, hidden]``.

  ``(x (M, H, W, C_in), h (M, H, W, hidden)) -> h' (M, H, W, hidden)``.
  """

  hidden: int
  kernel: int

  @nn.compact
  def __call__(self, x: jax.Array, h: jax.Array) -> jax.Array:
    k = (self.kernel, self.kernel)
    gates = conv.Conv(2 * self.hidden, k, padding=self.kernel // 2, name="conv_gates")(jnp.concatenate([x, h], axis=-1))
    reset, update = jnp.split(jax.nn.sigmoid(gates), 2, axis=-1)
    candidate = jnp.tanh(
      conv.Conv(self.hidden, k, padding=self.kernel // 2, name="conv_candidate")(
        jnp.concatenate([x, reset * h], axis=-1)
      )
    )
    return (1.0 - update) * h + update * candidate


class V2VNetFusion(backbone.BaselineFusion):
  """See the module docstring; the call interface is that of every fusion module.

  Args of ``__call__``: features ``(B, N, H, W, C)`` per agent in its own frame
  (agent 0 the ego), agent_mask ``(B, N)`` bool, pairwise_theta ``(B, N, N, 2, 3)``
  (`warp.pairwise_affine`), agent_kind ``(B, N)`` (unused: V2VNet has no agent
  types), train.

  Returns ``(fused (B, H / s, W / s, shrink.dims[-1]) in the ego frame, aux)``;
  with ``supervise_single`` aux holds each agent's own head outputs in its own
  frame: ``single_cls_logits (B, N, H / s, W / s, A)``, ``single_reg (..., A, 7)``,
  ``single_dir_logits (..., A, num_dir_bins)``; else aux is ``{}``.
  """

  @nn.compact
  def __call__(self, features, agent_mask, pairwise_theta, agent_kind, train: bool):
    cfg = self.config
    b, n, height, width, _ = features.shape
    backbone.check_grid(cfg, height, width)
    features = backbone.mask_absent(features, agent_mask)
    valid = agent_mask.reshape(-1)
    x = self.agent_backbone(train)(features.reshape((b * n,) + features.shape[2:]), valid)
    h_, w_, dim = x.shape[1:]
    aux = {}
    if cfg.get("supervise_single", False):
      single = head.AnchorHead(cfg.num_anchors, cfg.num_dir_bins, name="single_head")(x)
      aux = {f"single_{k}": v.reshape((b, n) + v.shape[1:]) for k, v in single.items()}
    nodes = x.reshape(b, n, h_, w_, dim)
    # [b, i, j]: where agent j's warped map has support in frame i, j present.
    support = warp.warp_pairwise(jnp.ones((b, n, h_, w_, 1), nodes.dtype), pairwise_theta)
    support = support * agent_mask[:, None, :, None, None, None]
    present = jnp.maximum(jnp.sum(agent_mask, axis=1), 1).astype(nodes.dtype)
    message_conv = conv.Conv(dim, (3, 3), padding=1, name="message")
    gru = ConvGRUCell(dim, cfg.gru_kernel, name="gru")
    for _ in range(cfg.num_iterations):
      neighbours = warp.warp_pairwise(nodes, pairwise_theta)
      own = jnp.broadcast_to(nodes[:, :, None], neighbours.shape)
      pairs = jnp.concatenate([neighbours, own], axis=-1).reshape(b * n * n, h_, w_, 2 * dim)
      messages = message_conv(pairs).reshape(b, n, n, h_, w_, dim) * support
      aggregated = jnp.sum(messages, axis=2) / present[:, None, None, None, None]
      gru_input = jnp.concatenate([nodes, aggregated], axis=-1).reshape(b * n, h_, w_, 2 * dim)
      # HEAL runs its ConvGRU for one step from a zero hidden state on [h_i, aggregate].
      nodes = gru(gru_input, jnp.zeros((b * n, h_, w_, dim), nodes.dtype)).reshape(nodes.shape)
    return nn.Dense(dim, name="output")(nodes[:, 0]), aux


def single_terms(out: dict, agent_targets: dict, agent_mask: jax.Array, loss_config: ml_collections.ConfigDict) -> dict:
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
  targets = dict(agent_targets, labels=head_losses.absent_agents_ignored(agent_targets["labels"], agent_mask))
  terms = head_losses.detection_terms(
    {k: head_losses.flatten_agents(out[f"single_{k}"]) for k in ("cls_logits", "reg", "dir_logits")},
    {k: head_losses.flatten_agents(targets[k]) for k in ("labels", "reg_targets", "dir_targets")},
    loss_config,
  )
  scale = agent_mask.size / jnp.maximum(jnp.sum(agent_mask), 1.0)  # detection_terms divided by B * N
  return {k: v * scale for k, v in terms.items()}


def single_head_terms(
  out: dict,
  agent_targets: interface.AgentTargets,
  fusion_config: ml_collections.ConfigDict,
  loss_config: ml_collections.ConfigDict,
) -> dict[str, jax.Array]:
  """The auxiliary loss (with ``supervise_single``): ``{cls,reg,dir}_single`` at ``loss.{cls,reg,dir}_weight``."""
  if not fusion_config.supervise_single:
    return {}
  single = single_terms(out, agent_targets.targets, agent_targets.mask.astype(bool), loss_config)
  return {f"{name}_single": loss_config[f"{name}_weight"] * single[name] for name in ("cls", "reg", "dir")}


FUSION = interface.Fusion(
  name="v2vnet",
  module=V2VNetFusion,
  default_config=default_config,
  output_stride=backbone.output_stride,
  aux_losses=(single_head_terms,),
)
