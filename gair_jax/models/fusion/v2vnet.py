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
(`gair_jax.train.losses.single_terms`). It is the backbone's only gradient that
does not pass the ConvGRU's saturating gates: without it the `small` model never
left the all-background output (classification loss flat at 0.95 for 3,300
steps, AP 0).

Config fields (configs/fusion.py): ``backbone``, ``shrink``, ``num_iterations``,
``gru_kernel``, ``supervise_single``, ``num_anchors`` and ``num_dir_bins`` (of
the single head; the model's anchors per cell and direction bins).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from gair_jax.models import conv
from gair_jax.models import head
from gair_jax.models import warp
from gair_jax.models.fusion import backbone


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
