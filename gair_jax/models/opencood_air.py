"""The OpenCOOD-Air model: vehicle and UAV camera paths, Pyramid Fusion, anchor head.

Which paths run is fixed by the batch shapes (see docs/model_interface.md):
vehicles when ``veh_images`` has ``V > 0`` agents, UAVs (encoder -> CDSC, or
without CDSC when ``use_cdsc`` is off) when ``U > 0``, SOPT when ``use_sopt``
and ``U > 0``. Agents are concatenated
vehicles first, warped into the ego frame with ``{g}_agent_to_ego`` and fused.
"""

from __future__ import annotations

import chex
import flax.linen as nn
import jax.numpy as jnp
import ml_collections

from gair_jax import agents
from gair_jax.models import camera_encoder
from gair_jax.models import cdsc
from gair_jax.models import compressor
from gair_jax.models import conv
from gair_jax.models import fusion
from gair_jax.models import head
from gair_jax.models import lift_splat
from gair_jax.models import sopt
from gair_jax.models import uav_geometry
from gair_jax.models import warp

_CAMERA_FIELDS = ("images", "intrinsics", "cam_to_agent", "post_rot", "post_trans", "mask")


def bev_cell_size(encoder_config: ml_collections.ConfigDict) -> float:
  """Metres per cell of an encoder's output BEV map (splat step x BEV backbone strides)."""
  stride = 1
  for s in encoder_config.bev.strides:
    stride *= int(s)
  return float(encoder_config.xbound[2]) * stride


def uav_scale(model_config: ml_collections.ConfigDict) -> float:
  """CDSC's lambda: UAV BEV cell size over the vehicle (fusion) BEV cell size."""
  return bev_cell_size(model_config.uav_encoder) / bev_cell_size(model_config.veh_encoder)


def grid_extent(encoder_config: ml_collections.ConfigDict):
  """Physical ``(extent_x, extent_y)`` metres of an encoder's BEV grid."""
  xb, yb = encoder_config.xbound, encoder_config.ybound
  return (float(xb[1] - xb[0]), float(yb[1] - yb[0]))


def group_size(batch: dict, group: str) -> int:
  """Number of agent slots of ``group`` in the batch (0 when absent)."""
  images = batch.get(f"{group}_images")
  if images is None:
    return 0
  if images.ndim != 6:
    raise ValueError(f"batch field {group}_images: expected (B, N, C, H, W, 3), got shape {images.shape}")
  return images.shape[1]


def check_grids(model_config: ml_collections.ConfigDict):
  """Raises unless the UAV grid covers the vehicle grid's extent (one warp for all agents)."""
  veh, uav = grid_extent(model_config.veh_encoder), grid_extent(model_config.uav_encoder)
  if veh != uav:
    raise ValueError(f"model config: uav_encoder grid extent {uav} m differs from veh_encoder's {veh} m")
  for name in ("veh_encoder", "uav_encoder"):
    enc = model_config[name]
    if lift_splat.grid_shape(enc.xbound) != lift_splat.grid_shape(enc.ybound):
      raise ValueError(f"model config: {name} xbound/ybound give a non-square grid")


class OpenCOODAir(nn.Module):
  """``apply(variables, batch, train)`` -> the output dict of docs/model_interface.md.

  ``frozen_modules`` names the top-level groups that training keeps fixed; the
  BatchNorms among them (those of ``fusion``, of a frozen ``veh_encoder`` or
  ``uav_encoder``; ``shrink`` and ``head`` have none) run on running averages
  even with ``train=True`` (HEAL's ``fix_bn``).

  ``model.compression_ratio > 1`` (or ``model.compressor_at_ratio_1``) adds
  the ``compressor`` group (`gair_jax.models.compressor`): what every non-ego
  agent sends to the fusion is compressed and restored; the ego's own map is
  untouched.
  """

  config: ml_collections.ConfigDict
  frozen_modules: tuple[str, ...] = ()

  def _encode(self, batch, group, train):
    """BEV features and depth logits of ``group``'s agents, by the group's own encoder."""
    encoder = camera_encoder.CameraEncoder(
      uav_geometry.encoder_config(self.config, group),
      self.config.get("image_trunk", "default"),
      name=f"{group}_encoder",
    )
    return encoder(*[batch[f"{group}_{f}"] for f in _CAMERA_FIELDS], train=train)

  def _pseudo_vehicle_features(self, batch, train, out, groups):
    """Every agent through the vehicle encoder's weights (the baselines), all groups in one pass.

    Each group keeps its own grid, depth range and z range (`model.uav_encoder`
    for UAVs); one pass means one set of BatchNorm statistics over vehicles and
    UAVs alike, the same in training and at test (`CameraEncoder`'s groups).
    Returns the BEV features ``(B, N_g, H, W, C)`` of each group, in order.
    """
    encoder = camera_encoder.CameraEncoder(
      self.config.veh_encoder, self.config.get("image_trunk", "default"), name="veh_encoder"
    )
    bevs, depths = encoder(
      *[tuple(batch[f"{g}_{f}"] for g in groups) for f in _CAMERA_FIELDS],
      train=train,
      geometry=tuple(uav_geometry.encoder_config(self.config, g) for g in groups),
    )
    out["depth_logits"].update(zip(groups, depths))
    return list(bevs)

  @nn.compact
  def __call__(self, batch: dict, train: bool) -> dict:
    with conv.implementation(self.config.conv_impl):
      return self._forward(batch, train)

  def _uav_features(self, batch, train, out):
    """UAV BEV features on the fusion's grid through their own encoder and CDSC (ours).

    With ``use_cdsc = False`` (Table V's ablation) the UAV encoder's BEV map goes
    to the fusion as it is, only bilinearly resampled by lambda (`uav_scale`) onto
    the vehicle grid (CDSC's first step without its convolutions); SOPT, when on,
    reads that map instead of CDSC's output.
    """
    cfg = self.config
    bev, depth = self._encode(batch, "uav", train)
    out["depth_logits"]["uav"] = depth
    b, u = bev.shape[:2]
    flat = bev.reshape((b * u,) + bev.shape[2:])
    fusion_channels = cfg.veh_encoder.bev.filters[-1]
    if cfg.use_cdsc:
      converted = cdsc.CDSC(
        cfg.cdsc.dim, cfg.cdsc.num_blocks, fusion_channels, uav_scale(cfg), cfg.cdsc.get("start", "random"), name="cdsc"
      )(flat)
    else:  # the ablation without CDSC: the encoder's map itself, on the vehicle grid
      if flat.shape[-1] != fusion_channels:
        raise ValueError(
          f"model config: use_cdsc=False feeds the UAV encoder's {flat.shape[-1]}-channel BEV map "
          f"(uav_encoder.bev.filters[-1]) to the fusion, which takes {fusion_channels} channels "
          "(veh_encoder.bev.filters[-1]); make them equal or set use_cdsc=True"
        )
      converted = cdsc.rescale(flat, uav_scale(cfg))
    if cfg.use_sopt:
      s = cfg.sopt
      offset = sopt.SOPT(s.dim, s.num_layers, s.num_heads, s.mlp_ratio, s.patch, s.clip, s.output_scale, name="sopt")(
        converted
      )
      out["offset"] = offset.reshape(b, u, 3)
    converted = converted.reshape((b, u) + converted.shape[1:])
    return converted * batch["uav_mask"][:, :, None, None, None]

  def _forward(self, batch: dict, train: bool) -> dict:
    cfg = self.config
    check_grids(cfg)
    num_veh, num_uav = group_size(batch, "veh"), group_size(batch, "uav")
    if num_veh + num_uav == 0:
      raise ValueError("batch: neither veh_images nor uav_images has any agent slot")
    if cfg.uav_path not in ("cdsc", "pseudo_vehicle"):
      raise ValueError(f"model config: uav_path must be 'cdsc' or 'pseudo_vehicle', got {cfg.uav_path!r}")
    out = {"depth_logits": {}}
    present = [(g, kind) for g, kind, n in (("veh", agents.VEHICLE, num_veh), ("uav", agents.UAV, num_uav)) if n]
    groups, kinds = [g for g, _ in present], [kind for _, kind in present]
    # A frozen encoder runs its BatchNorms on running averages (it trains nothing, so it sees what it sees at test).
    veh_train = train and "veh_encoder" not in self.frozen_modules
    if cfg.uav_path == "pseudo_vehicle":
      features = self._pseudo_vehicle_features(batch, veh_train, out, groups)
    else:
      features = []
      if num_veh:
        bev, out["depth_logits"]["veh"] = self._encode(batch, "veh", veh_train)
        features.append(bev)
      if num_uav:
        features.append(self._uav_features(batch, train and "uav_encoder" not in self.frozen_modules, out))
    if len({f.shape[2:] for f in features}) > 1:
      raise ValueError(
        f"model config: vehicle BEV features {features[0].shape[2:]} and UAV "
        f"features {features[-1].shape[2:]} differ; check the encoders' xbound "
        "and bev.strides"
      )
    b = features[0].shape[0]
    agent_kind = jnp.concatenate([jnp.full((b, f.shape[1]), k, jnp.int32) for f, k in zip(features, kinds)], axis=1)
    features = jnp.concatenate(features, axis=1)
    mask = jnp.concatenate([batch[f"{g}_mask"] for g in groups], axis=1).astype(bool)
    if compressor.enabled(cfg):
      # What each collaborator sends: compressed before it leaves the agent, restored at the receiver.
      send = mask & ~compressor.ego_slots(batch["ego_kind"], num_veh, num_uav)
      features = compressor.NaiveCompressor(
        cfg.compression_ratio,
        cfg.compression_stride,
        not train or "compressor" in self.frozen_modules,
        name="compressor",
      )(features, send)
    agent_to_ego = jnp.concatenate([batch[f"{g}_agent_to_ego"] for g in groups], axis=1)
    pairwise_theta = warp.pairwise_affine(agent_to_ego.astype(jnp.float32), grid_extent(cfg.veh_encoder))
    # The fusion interface (docs/model_interface.md); chex checks shapes at trace time, nothing under jit.
    n = features.shape[1]
    chex.assert_rank(features, 5)
    chex.assert_shape([mask, agent_kind], (b, n))
    chex.assert_shape(pairwise_theta, (b, n, n, 2, 3))
    fusion_module = fusion.get(cfg.fusion.name).module
    fused, aux = fusion_module(cfg.fusion, "fusion" in self.frozen_modules, name="fusion")(
      features, mask, pairwise_theta, agent_kind, train
    )
    chex.assert_rank(fused, 4)
    chex.assert_axis_dimension(fused, 0, b)
    x = head.Shrink(cfg.shrink.channels, name="shrink")(fused)
    out.update(head.AnchorHead(len(cfg.anchor.yaws_deg), cfg.targets.num_dir_bins, name="head")(x))
    out.update(aux)
    return out
