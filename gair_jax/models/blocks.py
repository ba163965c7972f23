"""Convolutional building blocks shared by the encoders and the fusion backbone.

Feature maps are NHWC. Every BatchNorm here takes an optional ``valid`` so that
padded (absent) agents or cameras never enter the batch statistics (when none
is valid, all are used, so the statistics stay finite); the PyTorch defaults
(eps 1e-5, momentum 0.1) become Flax ``momentum=0.9``.
"""

from __future__ import annotations

import flax.linen as nn
import jax

from gair_jax.models import batch_norm
from gair_jax.models import conv


class MaskedBatchNorm(nn.Module):
  """BatchNorm whose batch statistics use only the samples where ``valid`` (`batch_norm.BatchNorm`, named ``bn``)."""

  use_running_average: bool
  momentum: float = 0.9
  epsilon: float = 1e-5

  @nn.compact
  def __call__(self, x: jax.Array, valid: jax.Array | None = None) -> jax.Array:
    return batch_norm.BatchNorm(self.use_running_average, self.momentum, self.epsilon, name="bn")(x, valid)


class ConvBNReLU(nn.Module):
  """Conv (no bias) -> BatchNorm -> ReLU."""

  features: int
  kernel: int = 3
  stride: int = 1
  use_running_average: bool = True

  @nn.compact
  def __call__(self, x, valid=None):
    x = conv.Conv(
      self.features,
      (self.kernel, self.kernel),
      strides=(self.stride, self.stride),
      padding=self.kernel // 2,
      use_bias=False,
      name="conv",
    )(x)
    x = MaskedBatchNorm(self.use_running_average, name="norm")(x, valid)
    return nn.relu(x)


class BasicBlock(nn.Module):
  """ResNet BasicBlock: two 3x3 convs with BN, identity or 1x1 projection shortcut."""

  features: int
  stride: int = 1
  use_running_average: bool = True

  @nn.compact
  def __call__(self, x, valid=None):
    s = (self.stride, self.stride)
    y = conv.Conv(self.features, (3, 3), strides=s, padding=1, use_bias=False, name="conv1")(x)
    y = nn.relu(MaskedBatchNorm(self.use_running_average, name="bn1")(y, valid))
    y = conv.Conv(self.features, (3, 3), padding=1, use_bias=False, name="conv2")(y)
    y = MaskedBatchNorm(self.use_running_average, name="bn2")(y, valid)
    if self.stride != 1 or x.shape[-1] != self.features:
      x = conv.Conv(self.features, (1, 1), strides=s, use_bias=False, name="down_conv")(x)
      x = MaskedBatchNorm(self.use_running_average, name="down_bn")(x, valid)
    return nn.relu(x + y)


class ResNeXtBottleneck(nn.Module):
  """ResNeXt bottleneck with expansion 1 (HEAL's ``ResNetModified`` block).

  Inner width is ``int(features * width_per_group / 64) * groups``; the 3x3
  conv is grouped and carries the stride.
  """

  features: int
  stride: int = 1
  groups: int = 32
  width_per_group: int = 4
  use_running_average: bool = True

  @nn.compact
  def __call__(self, x, valid=None):
    width = int(self.features * self.width_per_group / 64) * self.groups
    s = (self.stride, self.stride)
    y = conv.Conv(width, (1, 1), use_bias=False, name="conv1")(x)
    y = nn.relu(MaskedBatchNorm(self.use_running_average, name="bn1")(y, valid))
    y = conv.Conv(width, (3, 3), strides=s, padding=1, feature_group_count=self.groups, use_bias=False, name="conv2")(y)
    y = nn.relu(MaskedBatchNorm(self.use_running_average, name="bn2")(y, valid))
    y = conv.Conv(self.features, (1, 1), use_bias=False, name="conv3")(y)
    y = MaskedBatchNorm(self.use_running_average, name="bn3")(y, valid)
    if self.stride != 1 or x.shape[-1] != self.features:
      x = conv.Conv(self.features, (1, 1), strides=s, use_bias=False, name="down_conv")(x)
      x = MaskedBatchNorm(self.use_running_average, name="down_bn")(x, valid)
    return nn.relu(x + y)
