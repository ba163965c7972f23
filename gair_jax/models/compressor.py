"""What a collaborator sends: HEAL's / OpenCOOD's naive feature compressor (Table IV of the paper).

HEAL's ``NaiveCompressor`` (``opencood/models/sub_modules/naive_compress.py``)
compresses on the channel axis only: a 3x3 conv down to ``C / ratio``
channels (+ BN + ReLU) is the message; at the receiver a 3x3 conv back to
``C`` and one more 3x3 conv at ``C`` (each + BN + ReLU) restore the map that
enters the fusion. HEAL trains it alone, every other module frozen in eval
mode; it applies it to every agent's map, ego included. Here only what the
non-ego agents send is compressed: the ego's own map never leaves it.

A ratio larger than ``C`` cannot be reached on channels alone (``C = 32`` in
the `small` config: 64x would be half a channel). ``stride > 1`` then also
sends the map at ``1 / stride`` of its resolution: the encoder conv is
strided and the decoder's first layer is a ``stride x stride`` transposed
conv, so ``ratio = (C / channels sent) x stride^2`` and the bytes sent are
``H W C / ratio`` values either way (`message_shape`).

The BatchNorms (HEAL's eps 1e-3, momentum 0.01 = flax 0.99) take their batch
statistics over the messages actually sent (valid, non-ego slots) only.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from gair_jax import agents
from gair_jax.models import blocks
from gair_jax.models import conv


def message_shape(height: int, width: int, channels: int, ratio: int, stride: int = 1) -> tuple[int, int, int]:
  """``(H, W, C)`` of the message one agent sends for a ``(height, width, channels)`` BEV map.

  Raises:
    ValueError: naming ``model.compression_ratio`` / ``model.compression_stride``,
      when the ratio is not a whole number of channels at that stride or the
      map does not divide by the stride.
  """
  if int(ratio) != ratio or ratio < 1:
    raise ValueError(f"model config: compression_ratio must be a positive integer, got {ratio!r}")
  if int(stride) != stride or stride < 1:
    raise ValueError(f"model config: compression_stride must be a positive integer, got {stride!r}")
  ratio, stride = int(ratio), int(stride)
  values = channels * stride * stride
  if values % ratio or values < ratio:
    hint = (
      f" (the smallest stride that reaches it is {smallest_stride(channels, ratio)})"
      if smallest_stride(channels, ratio)
      else ""
    )
    raise ValueError(
      f"model config: compression_ratio={ratio} with compression_stride={stride} does not give a whole number "
      f"of channels for C={channels} BEV channels: C x stride^2 must be a multiple of the ratio{hint}"
    )
  if height % stride or width % stride:
    raise ValueError(
      f"model config: compression_stride={stride} does not divide the {height}x{width} BEV map the agents send"
    )
  return height // stride, width // stride, values // ratio


def smallest_stride(channels: int, ratio: int, max_stride: int = 8) -> int:
  """The smallest ``stride`` (1, 2, ... ``max_stride``) at which ``ratio`` is whole channels; 0 if none."""
  for stride in range(1, max_stride + 1):
    values = channels * stride * stride
    if values >= ratio and values % ratio == 0:
      return stride
  return 0


def enabled(model_config) -> bool:
  """Whether a model config has the ``compressor`` group: a ratio above 1, or ``compressor_at_ratio_1``."""
  return int(model_config.compression_ratio) != 1 or bool(model_config.compressor_at_ratio_1)


def ego_slots(ego_kind: jax.Array, num_veh: int, num_uav: int) -> jax.Array:
  """``(B, V + U)`` bool: the ego's slot (slot 0 of the ego's group, vehicles first) of each sample."""
  parts = []
  for kind, count in ((agents.VEHICLE, num_veh), (agents.UAV, num_uav)):
    if count:
      first = jnp.arange(count)[None, :] == 0
      parts.append(first & (ego_kind[:, None] == kind))
  return jnp.concatenate(parts, axis=1)


class _ConvBNReLU(nn.Module):
  """3x3 conv (stride ``stride``; no bias, BN follows) -> masked BatchNorm (HEAL's settings) -> ReLU."""

  features: int
  stride: int
  use_running_average: bool

  @nn.compact
  def __call__(self, x, valid):
    s = (self.stride, self.stride)
    x = conv.Conv(self.features, (3, 3), strides=s, padding=1, use_bias=False, name="conv")(x)
    x = blocks.MaskedBatchNorm(self.use_running_average, momentum=0.99, epsilon=1e-3, name="bn")(x, valid)
    return nn.relu(x)


class NaiveCompressor(nn.Module):
  """``(features (B, N, H, W, C), send (B, N) bool) -> (B, N, H, W, C)``.

  Slots where ``send`` go through encoder -> message -> decoder; every other
  slot (the ego, padded agents) comes back exactly as it went in.
  """

  ratio: int
  stride: int = 1
  use_running_average: bool = True

  @nn.compact
  def __call__(self, features: jax.Array, send: jax.Array) -> jax.Array:
    b, n, h, w, c = features.shape
    _, _, message_channels = message_shape(h, w, c, self.ratio, self.stride)
    valid = send.reshape(b * n)
    x = features.reshape((b * n, h, w, c))
    ura = self.use_running_average
    x = _ConvBNReLU(message_channels, self.stride, ura, name="encoder")(x, valid)
    self.sow("intermediates", "message", x)
    if self.stride > 1:
      s = (self.stride, self.stride)
      x = conv.ConvTranspose(c, s, strides=s, use_bias=False, name="decoder_up")(x)
      x = nn.relu(blocks.MaskedBatchNorm(ura, momentum=0.99, epsilon=1e-3, name="decoder_up_bn")(x, valid))
    else:
      x = _ConvBNReLU(c, 1, ura, name="decoder0")(x, valid)
    x = _ConvBNReLU(c, 1, ura, name="decoder1")(x, valid)
    restored = x.reshape(features.shape).astype(features.dtype)
    return jnp.where(send[:, :, None, None, None], restored, features)
