"""Lift-Splat-Shoot camera encoder (HEAL's ``LiftSplatShoot``), one module for vehicles and UAVs.

`CameraEncoder` maps the images of ``N`` agents (``K`` cameras each) to
per-agent BEV features in each agent's own frame; its config (a
``model.veh_encoder`` / ``model.uav_encoder`` section) fixes the grid, depth
bins and widths. The image trunk (`model.image_trunk`) is either the
``image`` section's own, trained from scratch, or torchvision's ResNet-18,
whose ImageNet weights `gair_jax.models.convert_weights` maps into the
self-contained submodule ``image_trunk`` (`model.image_trunk_init`).
"""

from __future__ import annotations

import itertools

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


# `model.image_trunk`: 'default', the trunk sized by the encoder's `image` section; 'resnet18', torchvision's
# ResNet-18 layout (`gair_jax.models.convert_weights` maps its ImageNet weights in).
IMAGE_TRUNKS = ("default", "resnet18")
RESNET18_STAGES = ((64, 2), (128, 2), (256, 2), (512, 2))


class ImageTrunk(nn.Module):
  """ResNet-style trunk with multi-scale up-merge and depth / feature heads (HEAL's ``CamEncode``).

  ``arch = 'default'``: stem (3x3, stride 2), then four BasicBlock stages at
  strides 4, 8, 16, 32 of the ``image`` section's widths. ``arch = 'resnet18'``:
  torchvision's ResNet-18 up to ``layer4`` (7x7 stride-2 ``conv1``, ``bn1``,
  3x3 stride-2 max pool, ``layer1..4`` of two BasicBlocks, 64 to 512 wide), the
  parameters named after torchvision's (``conv1``, ``layer2_block0/down_conv``,
  ...). Either way the /32 map is up-merged with /16 (and then /8 when
  ``downsample == 8``).

  Input ``(M, H, W, 3)`` ImageNet-normalised images; returns depth logits
  ``(M, H/s, W/s, D)`` and features ``(M, H/s, W/s, C)``, ``s = downsample``.
  """

  config: ml_collections.ConfigDict
  arch: str = "default"

  @nn.compact
  def __call__(self, images, valid, train: bool):
    cfg = self.config
    ura = not train
    endpoints = []
    if self.arch == "resnet18":
      x = conv.Conv(64, (7, 7), strides=(2, 2), padding=3, use_bias=False, name="conv1")(images)
      x = nn.relu(blocks.MaskedBatchNorm(ura, name="bn1")(x, valid))
      x = nn.max_pool(x, (3, 3), strides=(2, 2), padding=((1, 1), (1, 1)))
      for stage, (width, num) in enumerate(RESNET18_STAGES):
        for i in range(num):
          stride = 2 if i == 0 and stage > 0 else 1
          x = blocks.BasicBlock(width, stride, ura, name=f"layer{stage + 1}_block{i}")(x, valid)
        endpoints.append(x)
    elif self.arch == "default":
      x = blocks.ConvBNReLU(cfg.stem_channels, 3, 2, ura, name="stem")(images, valid)
      for stage, (width, num) in enumerate(zip(cfg.stage_channels, cfg.stage_blocks)):
        for i in range(num):
          x = blocks.BasicBlock(width, 2 if i == 0 else 1, ura, name=f"stage{stage}_block{i}")(x, valid)
        endpoints.append(x)
    else:
      raise ValueError(f"model config: image_trunk must be one of {IMAGE_TRUNKS}, got {self.arch!r}")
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
    post_trans ``(B, N, K, 3)``; agent_mask ``(B, N)`` bool; train;
    geometry: the encoder section whose grid, depth range and z range lift
    these agents (default the encoder's own config; a UAV seen through the
    vehicle encoder's weights brings `model.uav_encoder`).

  Returns:
    bev ``(B, N, Yb, Xb, Cb)`` (rows = agent y, cols = agent x; zero for
    masked agents) and depth logits ``(B, N, K, Hd, Wd, D)``.

  Several agent groups in one pass: every field a tuple with one array per
  group (their own ``N`` and ``K``; the same ``H, W``) and ``geometry`` a
  tuple with one section per group; the outputs are then tuples too. The image
  trunk and the BEV backbone run once over all groups' agents, so their
  BatchNorms normalise with (and keep running averages of) the statistics of
  every group together, in training as at test. This is how a V2V framework
  encodes UAVs as pseudo-vehicles (OpenCOOD stacks every agent's cameras into
  one batch); two separate calls would train each group on its own batch
  statistics but test both on running averages of the mix.

  ``image_trunk`` is `ImageTrunk`'s ``arch`` (`model.image_trunk`).
  """

  config: ml_collections.ConfigDict
  image_trunk: str = "default"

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
    geometry: ml_collections.ConfigDict | tuple[ml_collections.ConfigDict, ...] | None = None,
  ):
    cfg = self.config
    grouped = isinstance(images, (tuple, list))
    fields = (images, intrinsics, cam_to_agent, post_rot, post_trans, agent_mask)
    if grouped:
      geometries = tuple(geometry) if geometry is not None else (cfg,) * len(images)
      if any(len(f) != len(images) for f in fields) or len(geometries) != len(images):
        raise ValueError("CameraEncoder: with agent groups, every field and `geometry` need one entry per group")
    else:
      fields = tuple((f,) for f in fields)
      geometries = (geometry or cfg,)
    images, intrinsics, cam_to_agent, post_rot, post_trans, agent_mask = fields
    for section in geometries:
      if int(section.ddiscr[2]) != int(cfg.ddiscr[2]):
        raise ValueError(
          f"model config: {int(section.ddiscr[2])} depth bins cannot share an encoder with {int(cfg.ddiscr[2])}"
        )
    if len({im.shape[3:] for im in images}) > 1:
      raise ValueError(
        "model config: agent groups encoded in one pass need images of one size (data.veh_final_dim and "
        f"data.uav_final_dim), got {[tuple(im.shape[3:5]) for im in images]}"
      )
    h, w = images[0].shape[3:5]
    cam_valid = [jnp.broadcast_to(m[:, :, None], im.shape[:3]) for im, m in zip(images, agent_mask)]
    trunk_cfg = ml_collections.ConfigDict(dict(cfg.image, num_depth_bins=int(cfg.ddiscr[2])))
    depth_flat, features_flat = ImageTrunk(trunk_cfg, self.image_trunk, name="image_trunk")(
      jnp.concatenate([im.reshape((-1, h, w, 3)) for im in images]),
      jnp.concatenate([v.reshape(-1) for v in cam_valid]),
      train,
    )
    splits = list(itertools.accumulate(v.size for v in cam_valid))[:-1]
    hd, wd = depth_flat.shape[1:3]
    bevs, depth_logits = [], []
    groups = zip(geometries, jnp.split(depth_flat, splits), jnp.split(features_flat, splits))
    for i, (section, depth, features) in enumerate(groups):
      b, n, k = cam_valid[i].shape
      depth = depth.reshape(b, n, k, hd, wd, -1)
      features = features.reshape(b, n, k, hd, wd, -1)
      lifted = jax.nn.softmax(depth, axis=-1)[..., None] * features[..., None, :]
      depths = lift_splat.lid_depth_bins(section.ddiscr)
      points = lift_splat.frustum_to_agent(
        jnp.asarray(lift_splat.frustum((h, w), cfg.image.downsample, depths)),
        intrinsics[i],
        cam_to_agent[i],
        post_rot[i],
        post_trans[i],
        cam_valid[i],
      )
      bevs.append(lift_splat.splat(lifted, points, cam_valid[i], section.xbound, section.ybound, section.zbound))
      depth_logits.append(depth)
    if len({bev.shape[2:] for bev in bevs}) > 1:
      raise ValueError(
        "model config: agent groups encoded in one pass need one BEV grid (xbound, ybound, zbound cell counts), "
        f"got {[tuple(bev.shape[2:]) for bev in bevs]}"
      )
    counts = [bev.shape[1] for bev in bevs]
    bev = jnp.concatenate(bevs, axis=1)
    mask = jnp.concatenate(agent_mask, axis=1)
    b, n, ny, nx, cz = bev.shape
    backbone = bev_backbone.BEVBackbone(cfg.bev.layer_nums, cfg.bev.strides, cfg.bev.filters, name="bev_backbone")
    bev = backbone(bev.reshape(b * n, ny, nx, cz), mask.reshape(-1), train)
    bev = bev.reshape((b, n) + bev.shape[1:]) * mask[:, :, None, None, None]
    bevs = tuple(jnp.split(bev, list(itertools.accumulate(counts))[:-1], axis=1))
    if grouped:
      return bevs, tuple(depth_logits)
    return bevs[0], depth_logits[0]
