"""HEAL's per-agent BEV backbone of the baselines (``BaseBEVBackbone`` + ``DownsampleConv``).

``heter_model_baseline.py`` runs it on every agent before the fusion: levels of
plain Conv-BN-ReLU (the first conv of a level carries the stride), one
transposed-conv deblock per level back to a common grid, the concatenation,
then the shrink header (HEAL's ``DoubleConv``: conv k/stride + ReLU, conv 3x3 +
ReLU). Where2comm reuses the levels and the deblocks around its per-level
fusion. BatchNorms are HEAL's ``eps=1e-3, momentum=0.01`` (Flax 0.99) and mask
absent agents out of the batch statistics.

`baseline_config` is the part of every baseline's config that this backbone
reads. `full` is HEAL's ``hypes_yaml/opv2v/CameraOnly/camera_{v2vnet,v2xvit,cobevt}.yaml``
(and Where2comm's OpenCOOD/HEAL settings) except for one change forced by our
encoder: it already ends with a stride-2 BEV ResNet (HEAL's camera baselines
start from the 256x256 splat), so the backbone's first stride is 1 and the
levels, the fused map (64x64, 256 ch) and the head grid sit at HEAL's
resolutions. `small` / `tiny` keep the structure (3 levels, shrink stride 2)
with CPU-sized widths, fed with the encoder's BEV map (``model.veh_encoder``:
64 ch at 128x128 in `full`, 32 ch at 64x64 in `small`, 16 ch at 32x32 in
`tiny`). See docs/baselines.md for every adaptation.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from gair_jax.models import blocks
from gair_jax.models import conv
from gair_jax.models.fusion import interface

_BN = dict(momentum=0.99, epsilon=1e-3)

# Per variant: backbone levels (layer_nums, filters), deblock widths, fused width.
_WIDTHS = {
  "full": dict(layer_nums=[3, 5, 8], filters=[64, 128, 256], upsample_filters=[128, 128, 128], dim=256),
  "small": dict(layer_nums=[1, 1, 1], filters=[32, 48, 64], upsample_filters=[32, 32, 32], dim=64),
  "tiny": dict(layer_nums=[1, 1, 1], filters=[16, 24, 32], upsample_filters=[16, 16, 16], dim=32),
}


def fused_width(variant: str) -> int:
  """Channels of a baseline's fused map in ``variant`` (``shrink.dims[-1]``)."""
  return _WIDTHS[variant]["dim"]


def baseline_config(name: str, variant: str, **method_fields) -> ml_collections.ConfigDict:
  """The ``model.fusion`` section of baseline ``name``: ``name``, ``backbone``, ``shrink``, then ``method_fields``.

  ``backbone``: layer_nums, strides, filters, upsample_strides, upsample_filters;
  ``shrink``: kernels, strides, dims (``dims[-1]`` is the fused width).
  """
  interface.check_variant(name, variant)
  w = _WIDTHS[variant]
  backbone = dict(
    layer_nums=list(w["layer_nums"]),
    strides=[1, 2, 2],
    filters=list(w["filters"]),
    upsample_strides=[1, 2, 4],
    upsample_filters=list(w["upsample_filters"]),
  )
  shrink = dict(kernels=[3], strides=[2], dims=[w["dim"]])
  return ml_collections.ConfigDict(dict(name=name, backbone=backbone, shrink=shrink, **method_fields))


def deblocked_stride(config: ml_collections.ConfigDict) -> int:
  """Input cells per cell of the deblocked (concatenated) map, checked equal for every level."""
  bb = config.backbone
  if (
    not len(bb.layer_nums) == len(bb.strides) == len(bb.filters) == len(bb.upsample_strides) == len(bb.upsample_filters)
  ):
    raise ValueError(
      "model.fusion: backbone.layer_nums / strides / filters / "
      "upsample_strides / upsample_filters must have one entry per level"
    )
  strides = set()
  for level_stride, up in zip(np.cumprod(bb.strides), bb.upsample_strides):
    if int(up) < 1 or level_stride % int(up):
      raise ValueError(
        f"model.fusion: backbone.upsample_strides {list(bb.upsample_strides)} "
        f"do not bring the levels (strides {list(bb.strides)}) to one grid"
      )
    strides.add(int(level_stride) // int(up))
  if len(strides) != 1:
    raise ValueError(
      f"model.fusion: backbone.upsample_strides {list(bb.upsample_strides)} "
      f"give levels on different grids ({sorted(strides)})"
    )
  return strides.pop()


def output_stride(config: ml_collections.ConfigDict) -> int:
  """Input cells per cell of the shrunk per-agent map (and of every baseline's fused output)."""
  return deblocked_stride(config) * int(np.prod(config.shrink.strides))


def check_grid(config: ml_collections.ConfigDict, height: int, width: int, fused_multiple: int = 1):
  """Raises unless an ``height x width`` input grid fits the strides and, on the fused grid,
  ``fused_multiple`` (the method's window sizes)."""
  need = int(np.lcm(int(np.prod(config.backbone.strides)), output_stride(config) * fused_multiple))
  if height % need or width % need:
    raise ValueError(
      f"model.fusion ({config.name}): input BEV grid {height}x{width} must be a "
      f"multiple of {need} (backbone.strides, shrink.strides and the method's "
      "window sizes)"
    )


def mask_absent(features: jax.Array, agent_mask: jax.Array) -> jax.Array:
  """Zeroes the ``(B, N, ...)`` slots of absent agents (NaN or garbage included)."""
  keep = agent_mask.reshape(agent_mask.shape + (1,) * (features.ndim - agent_mask.ndim))
  return jnp.where(keep, features, 0.0)


class ConvBNReLU(nn.Module):
  """Conv (no bias) -> masked BatchNorm (HEAL's eps / momentum) -> ReLU."""

  features: int
  stride: int
  use_running_average: bool

  @nn.compact
  def __call__(self, x, valid=None):
    x = conv.Conv(self.features, (3, 3), strides=(self.stride, self.stride), padding=1, use_bias=False, name="conv")(x)
    x = blocks.MaskedBatchNorm(self.use_running_average, **_BN, name="bn")(x, valid)
    return nn.relu(x)


class Deblock(nn.Module):
  """Transposed conv (kernel = stride, no bias) -> masked BatchNorm -> ReLU."""

  features: int
  stride: int
  use_running_average: bool

  @nn.compact
  def __call__(self, x, valid=None):
    s = (self.stride, self.stride)
    x = conv.ConvTranspose(self.features, s, strides=s, padding="VALID", use_bias=False, name="deconv")(x)
    x = blocks.MaskedBatchNorm(self.use_running_average, **_BN, name="bn")(x, valid)
    return nn.relu(x)


class Shrink(nn.Module):
  """HEAL's ``DownsampleConv``: per entry, conv (kernel, stride) + ReLU, conv 3x3 + ReLU (biases)."""

  kernels: Sequence[int]
  strides: Sequence[int]
  dims: Sequence[int]

  @nn.compact
  def __call__(self, x):
    for i, (k, s, d) in enumerate(zip(self.kernels, self.strides, self.dims)):
      x = nn.relu(conv.Conv(d, (k, k), strides=(s, s), padding=k // 2, name=f"conv{i}_down")(x))
      x = nn.relu(conv.Conv(d, (3, 3), padding=1, name=f"conv{i}")(x))
    return x


class BaselineBackbone(nn.Module):
  """Per-agent backbone; ``config`` holds the ``backbone`` and ``shrink`` sections.

  ``encode(x (M, H, W, C), valid (M,))`` -> the level maps ``[(M, H / s_l, W / s_l, filters[l])]``;
  ``decode(levels, valid)`` -> ``(M, H / s, W / s, shrink.dims[-1])`` (deblocks, concatenation,
  shrink), ``s`` = `output_stride`; ``__call__`` is both. ``valid`` masks BatchNorm statistics
  (``None``: every sample counts).
  """

  config: ml_collections.ConfigDict
  use_running_average: bool

  def setup(self):
    bb, sh = self.config.backbone, self.config.shrink
    ura = self.use_running_average
    self.levels = [
      [ConvBNReLU(width, stride if i == 0 else 1, ura, name=f"level{lvl}_conv{i}") for i in range(num + 1)]
      for lvl, (num, stride, width) in enumerate(zip(bb.layer_nums, bb.strides, bb.filters))
    ]
    self.deblocks = [
      Deblock(width, up, ura, name=f"deblock{lvl}")
      for lvl, (up, width) in enumerate(zip(bb.upsample_strides, bb.upsample_filters))
    ]
    self.shrink = Shrink(sh.kernels, sh.strides, sh.dims, name="shrink")

  def encode(self, x: jax.Array, valid: jax.Array | None) -> list:
    out = []
    for convs in self.levels:
      for layer in convs:
        x = layer(x, valid)
      out.append(x)
    return out

  def decode(self, levels: Sequence[jax.Array], valid: jax.Array | None) -> jax.Array:
    ups = [deblock(x, valid) for deblock, x in zip(self.deblocks, levels)]
    return self.shrink(jnp.concatenate(ups, axis=-1))

  def __call__(self, x: jax.Array, valid: jax.Array | None) -> jax.Array:
    return self.decode(self.encode(x, valid), valid)


class BaselineFusion(nn.Module):
  """What the four baseline fusion modules share: their fields and per-agent backbone (stride: `output_stride`).

  Subclasses implement ``__call__(features, agent_mask, pairwise_theta,
  agent_kind, train)`` of the `gair_jax.models.fusion` interface.
  """

  config: ml_collections.ConfigDict
  frozen_bn: bool = False

  def agent_backbone(self, train: bool) -> BaselineBackbone:
    """HEAL's per-agent backbone (parameter scope ``backbone``); BatchNorms on running averages when frozen."""
    return BaselineBackbone(self.config, (not train) or self.frozen_bn, name="backbone")
