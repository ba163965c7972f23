"""Warping per-agent BEV features into the ego frame (HEAL's normalised affine warp).

Feature maps are ``(H, W, C)`` with rows = y and cols = x of the frame they
live in, covering ``[-extent_x/2, extent_x/2) x [-extent_y/2, extent_y/2)``
metres centred at the frame origin; normalised coordinates are
``x_n = 2 x / extent_x``, ``y_n = 2 y / extent_y`` and a cell centre of column
``c`` sits at ``x_n = (2c + 1) / W - 1`` (``align_corners=False``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def rigid_inverse(matrix: jax.Array) -> jax.Array:
  """Inverse of ``(..., 4, 4)`` rigid transforms (all-zero padding stays finite)."""
  rot_t = jnp.swapaxes(matrix[..., :3, :3], -1, -2)
  trans = -jnp.einsum("...ij,...j->...i", rot_t, matrix[..., :3, 3])
  top = jnp.concatenate([rot_t, trans[..., None]], axis=-1)
  bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], matrix.dtype), matrix.shape[:-2] + (1, 4))
  return jnp.concatenate([top, bottom], axis=-2)


def normalized_affine(agent_to_ego: jax.Array, extent_xy) -> jax.Array:
  """HEAL's ``normalize_pairwise_tfm``: the ``(..., 2, 3)`` sampling matrix of each agent.

  Maps normalised ego-frame output coordinates ``(x_n, y_n, 1)`` to normalised
  coordinates in the agent's feature map, i.e. it is ``T_agent<-ego`` restricted
  to rows 0-1 and columns [0, 1, 3] and rescaled to the extent (metres).
  """
  extent_x, extent_y = float(extent_xy[0]), float(extent_xy[1])
  m = rigid_inverse(agent_to_ego)[..., :2, :][..., [0, 1, 3]]
  scale = jnp.array([[1.0, extent_y / extent_x, 2.0 / extent_x], [extent_x / extent_y, 1.0, 2.0 / extent_y]], m.dtype)
  return m * scale


def warp_affine(features: jax.Array, theta: jax.Array) -> jax.Array:
  """Bilinear ``grid_sample(affine_grid(theta))`` with zero padding, align_corners=False.

  Args:
    features: ``(H, W, C)`` in the source (agent) frame.
    theta: ``(2, 3)`` from `normalized_affine`.

  Returns:
    ``(H, W, C)`` features resampled on the same grid in the target (ego) frame.
  """
  h, w, _ = features.shape
  xs = (2.0 * jnp.arange(w) + 1.0) / w - 1.0
  ys = (2.0 * jnp.arange(h) + 1.0) / h - 1.0
  gx, gy = jnp.meshgrid(xs, ys)
  sx = theta[0, 0] * gx + theta[0, 1] * gy + theta[0, 2]
  sy = theta[1, 0] * gx + theta[1, 1] * gy + theta[1, 2]
  px = ((sx + 1.0) * w - 1.0) / 2.0
  py = ((sy + 1.0) * h - 1.0) / 2.0
  x0, y0 = jnp.floor(px), jnp.floor(py)
  fx, fy = px - x0, py - y0
  x0, y0 = x0.astype(jnp.int32), y0.astype(jnp.int32)

  def corner(xi, yi, weight):
    inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
    value = features[jnp.clip(yi, 0, h - 1), jnp.clip(xi, 0, w - 1)]
    # Weights in the features' dtype, so bfloat16 features (model.dtype) stay bfloat16.
    return value * jnp.where(inside, weight, 0.0).astype(features.dtype)[..., None]

  return (
    corner(x0, y0, (1 - fx) * (1 - fy))
    + corner(x0 + 1, y0, fx * (1 - fy))
    + corner(x0, y0 + 1, (1 - fx) * fy)
    + corner(x0 + 1, y0 + 1, fx * fy)
  )


def warp_agents(features: jax.Array, theta: jax.Array) -> jax.Array:
  """`warp_affine` over batch and agents.

  ``features (B, N, H, W, C)``, ``theta (B, N, 2, 3)`` -> ``(B, N, H, W, C)``.
  """
  return jax.vmap(jax.vmap(warp_affine))(features, theta)


def pairwise_affine(agent_to_ego: jax.Array, extent_xy) -> jax.Array:
  """Sampling matrices between every pair of agents (HEAL's pairwise ``normalize_pairwise_tfm``).

  Args:
    agent_to_ego: ``(B, N, 4, 4)`` agent -> ego rigid transforms, agent 0 the ego
      (all-zero padding for absent agents stays finite).
    extent_xy: physical ``(extent_x, extent_y)`` metres of every agent's grid.

  Returns:
    ``(B, N, N, 2, 3)``: entry ``[b, i, j]`` samples agent ``j``'s map onto agent
    ``i``'s grid (`warp_affine` of agent ``j``'s features with it gives them in
    frame ``i``). It is `normalized_affine` of ``T_{i<-j} = inv(T_{i->ego}) T_{j->ego}``,
    so ``[:, 0]`` equals ``normalized_affine(agent_to_ego)`` when the ego's own
    transform is the identity.
  """
  j_to_i = jnp.einsum("bikl,bjlm->bijkm", rigid_inverse(agent_to_ego), agent_to_ego)
  return normalized_affine(j_to_i, extent_xy)


def warp_pairwise(features: jax.Array, theta: jax.Array) -> jax.Array:
  """Every agent's features in every agent's frame.

  Args:
    features: ``(B, N, H, W, C)``, agent ``j`` in its own frame.
    theta: ``(B, N, N, 2, 3)`` from `pairwise_affine`.

  Returns:
    ``(B, N, N, H, W, C)``: ``[b, i, j]`` is agent ``j``'s map in agent ``i``'s frame.
  """
  over_sources = jax.vmap(warp_affine, in_axes=(0, 0))
  over_targets = jax.vmap(over_sources, in_axes=(None, 0))
  return jax.vmap(over_targets)(features, theta)
