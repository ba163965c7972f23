"""Lift-Splat-Shoot camera encoder (HEAL's ``LiftSplatShoot``), one module for vehicles and UAVs.

`CameraEncoder` maps the images of ``N`` agents (``K`` cameras each) to
per-agent BEV features in each agent's own frame; its config (a
``model.veh_encoder`` / ``model.uav_encoder`` section) fixes the grid, depth
bins and widths. The image trunk is trained from scratch; it is the
self-contained submodule ``image_trunk``, so weights converted from a
pretrained network into its layout can replace that params subtree.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections

from gair_jax.models import bev_backbone
from gair_jax.models import blocks
from gair_jax.models import conv
from gair_jax.models import lift_splat


class UpMerge(nn.Module):
  """Bilinear upsample to the skip's size, concat, [Conv3x3-BN-ReLU] x 2 (HEAL's ``Up``)."""

  features: int
  use_running_average: bool

  @nn.compact
  def __call__(self, x, skip, valid):
    x = jax.image.resize(x, skip.shape[:-1] + (x.shape[-1],), method="bilinear")
    x = jnp.concatenate([skip, x], axis=-1)
    x = blocks.ConvBNReLU(self.features, 3, 1, self.use_running_average, name="conv1")(x, valid)
    return blocks.ConvBNReLU(self.features, 3, 1, self.use_running_average, name="conv2")(x, valid)


class ImageTrunk(nn.Module):
  """ResNet-style trunk with multi-scale up-merge and depth / feature heads (HEAL's ``CamEncode``).

  Stem (3x3, stride 2) then four BasicBlock stages at strides 4, 8, 16, 32;
  the /32 map is up-merged with /16 (and then /8 when ``downsample == 8``).

  Input ``(M, H, W, 3)`` normalised images; returns depth logits
  ``(M, H/s, W/s, D)`` and features ``(M, H/s, W/s, C)``, ``s = downsample``.
  """

  config: ml_collections.ConfigDict

  @nn.compact
  def __call__(self, images, valid, train: bool):
    cfg = self.config
    ura = not train
    x = blocks.ConvBNReLU(cfg.stem_channels, 3, 2, ura, name="stem")(images, valid)
    endpoints = []
    for stage, (width, num) in enumerate(zip(cfg.stage_channels, cfg.stage_blocks)):
      for i in range(num):
        x = blocks.BasicBlock(width, 2 if i == 0 else 1, ura, name=f"stage{stage}_block{i}")(x, valid)
      endpoints.append(x)
    x = UpMerge(cfg.up_channels, ura, name="up1")(endpoints[3], endpoints[2], valid)
    if cfg.downsample == 8:
      x = UpMerge(cfg.up_channels, ura, name="up2")(x, endpoints[1], valid)
    elif cfg.downsample != 16:
      raise ValueError(f"model config: image.downsample must be 8 or 16, got {cfg.downsample}")
    depth_logits = conv.Conv(cfg.num_depth_bins, (1, 1), name="depth_head")(x)
    features = conv.Conv(cfg.feature_channels, (1, 1), name="image_head")(x)
    return depth_logits, features


class CameraEncoder(nn.Module):
  """Images of ``N`` agents -> BEV features in each agent's frame, plus depth logits.

  Args of ``__call__`` (leading ``B``, ``N`` agents, ``K`` cameras):
    images ``(B, N, K, H, W, 3)``; intrinsics ``(B, N, K, 3, 3)``;
    cam_to_agent ``(B, N, K, 4, 4)``; post_rot ``(B, N, K, 3, 3)``;
    post_trans ``(B, N, K, 3)``; agent_mask ``(B, N)`` bool; train.

  Returns:
    bev ``(B, N, Yb, Xb, Cb)`` (rows = agent y, cols = agent x; zero for
    masked agents) and depth logits ``(B, N, K, Hd, Wd, D)``.
  """

  config: ml_collections.ConfigDict

  @nn.compact
  def __call__(
    self,
    images,
    intrinsics,
    cam_to_agent,
    post_rot,
    post_trans,
    agent_mask,
    train: bool,
    geometry: ml_collections.ConfigDict | None = None,
  ):
    cfg = self.config
    # The grid, depth range and z range may come from another encoder section (a UAV seen
    # through the vehicle encoder's weights); the widths, and so the parameters, stay cfg's.
    geometry = geometry or cfg
    if int(geometry.ddiscr[2]) != int(cfg.ddiscr[2]):
      raise ValueError(
        f"model config: {int(geometry.ddiscr[2])} depth bins cannot share an encoder with {int(cfg.ddiscr[2])}"
      )
    b, n, k, h, w, _ = images.shape
    cam_valid = jnp.broadcast_to(agent_mask[:, :, None], (b, n, k))
    trunk_cfg = ml_collections.ConfigDict(dict(cfg.image, num_depth_bins=int(cfg.ddiscr[2])))
    depth_logits, features = ImageTrunk(trunk_cfg, name="image_trunk")(
      images.reshape(b * n * k, h, w, 3), cam_valid.reshape(-1), train
    )
    hd, wd = depth_logits.shape[1:3]
    depth_logits = depth_logits.reshape(b, n, k, hd, wd, -1)
    features = features.reshape(b, n, k, hd, wd, -1)
    lifted = jax.nn.softmax(depth_logits, axis=-1)[..., None] * features[..., None, :]
    depths = lift_splat.lid_depth_bins(geometry.ddiscr)
    points = lift_splat.frustum_to_agent(
      jnp.asarray(lift_splat.frustum((h, w), cfg.image.downsample, depths)),
      intrinsics,
      cam_to_agent,
      post_rot,
      post_trans,
      cam_valid,
    )
    bev = lift_splat.splat(lifted, points, cam_valid, geometry.xbound, geometry.ybound, geometry.zbound)
    _, _, ny, nx, cz = bev.shape
    backbone = bev_backbone.BEVBackbone(cfg.bev.layer_nums, cfg.bev.strides, cfg.bev.filters, name="bev_backbone")
    bev = backbone(bev.reshape(b * n, ny, nx, cz), agent_mask.reshape(-1), train)
    bev = bev.reshape((b, n) + bev.shape[1:]) * agent_mask[:, :, None, None, None]
    return bev, depth_logits
