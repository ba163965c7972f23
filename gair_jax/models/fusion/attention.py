"""Pieces shared by the attention baselines: masked softmax, pre-norm, feed-forward."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

# PyTorch's LayerNorm epsilon (HEAL's transformers).
LN_EPSILON = 1e-5


def masked_softmax(logits: jax.Array, mask: jax.Array, axis: int = -1) -> jax.Array:
  """Softmax over ``axis`` where ``mask`` (broadcast to ``logits``); all-masked rows give zeros.

  Masked entries get weight exactly 0 and no gradient, whatever their logits.
  """
  mask = jnp.broadcast_to(mask, logits.shape)
  top = jnp.max(jnp.where(mask, logits, -jnp.inf), axis=axis, keepdims=True)
  top = jax.lax.stop_gradient(jnp.where(jnp.isfinite(top), top, 0.0))
  e = jnp.where(mask, jnp.exp(jnp.where(mask, logits, top) - top), 0.0)
  total = jnp.sum(e, axis=axis, keepdims=True)
  return e / jnp.where(total > 0, total, 1.0)


def layer_norm(name: str) -> nn.LayerNorm:
  return nn.LayerNorm(epsilon=LN_EPSILON, name=name)


class FeedForward(nn.Module):
  """Dense -> GELU (exact) -> dropout -> Dense -> dropout, back to the input width."""

  hidden: int
  dropout: float

  @nn.compact
  def __call__(self, x: jax.Array, train: bool) -> jax.Array:
    width = x.shape[-1]
    x = nn.gelu(nn.Dense(self.hidden, name="fc1")(x), approximate=False)
    x = nn.Dropout(self.dropout)(x, deterministic=not train)
    x = nn.Dense(width, name="fc2")(x)
    return nn.Dropout(self.dropout)(x, deterministic=not train)
