"""V2VNet (HEAL's ``V2VNetFusion``): rounds of neighbour messages and a ConvGRU update per agent.

After the per-agent backbone, every round updates every agent ``i`` at once:
all agents' maps are warped into frame ``i``, message ``m_ij = Conv3x3([h_j->i, h_i])``
is kept where agent ``j``'s warped map has support (the bilinear warp of ones,
HEAL's ROI mask) and ``j`` is present, the messages are averaged over the
present agents (``j = i`` included), and ``h_i <- ConvGRU([h_i, mean_j m_ij])``.
The output is the ego node after the last round, through a Dense layer.

Config fields (configs/fusion.py): ``backbone``, ``shrink``, ``num_iterations``,
``gru_kernel``.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from gair_jax.models import conv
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

  Returns ``(fused (B, H / s, W / s, shrink.dims[-1]) in the ego frame, {})``.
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
    return nn.Dense(dim, name="output")(nodes[:, 0]), {}
