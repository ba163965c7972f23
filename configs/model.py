"""The ``model`` section of every config: `model_config(variant)` for full / small / tiny.

`full` is HEAL's camera setup (384x512 images, +-51.2 m, 0.4 m splat grid ->
128x128x64 BEV, D=48 LID bins in [2, 50] m, C=128, Pyramid Fusion [3,5,8] /
[64,128,256]); `small` is the CPU demo (192x256 images, +-25.6 m); `tiny`
trains in seconds per step on a 2-core CPU (96x128 images, +-25.6 m).

Both encoders use the same image trunk and the same number of depth bins so
that stage 2 can initialise ``uav_encoder`` from ``veh_encoder`` parameter by
parameter; they differ in grid, z range and depth range. The UAV grid is 2x
coarser than the vehicle grid over the same extent, so CDSC's lambda = 2
(`small`: the same grid, lambda = 1). `uav_encoder.geometry` names the UAV
z and depth range: unset or `opv2v_air` (the values here), or `airv2x`
(`gair_jax.models.uav_geometry`).
"""

from __future__ import annotations

import ml_collections

from gair_jax.models import fusion

VARIANTS = fusion.VARIANTS


def _encoder(half: float, step: float, zbound, ddiscr, image: dict, bev_filters: int, bev_blocks: int, bev_stride: int):
  enc = ml_collections.ConfigDict()
  enc.xbound = [-half, half, step]
  enc.ybound = [-half, half, step]
  enc.zbound = list(zbound)
  enc.ddiscr = list(ddiscr)  # [d_min, d_max, D], LID spacing
  enc.image = ml_collections.ConfigDict(image)
  enc.bev = ml_collections.ConfigDict(dict(layer_nums=[bev_blocks], strides=[bev_stride], filters=[bev_filters]))
  return enc


def model_config(variant: str = "full") -> ml_collections.ConfigDict:
  """Returns the ``model`` ConfigDict of ``variant`` (one of VARIANTS)."""
  if variant not in VARIANTS:
    raise ValueError(f"configs/model.py: unknown variant {variant!r}; expected one of {VARIANTS}")
  m = ml_collections.ConfigDict()
  m.name = "opencood_air"
  # The grid (half extent, vehicle splat step in m, depth bins), the UAV depth range
  # [d_min, d_max] (m) and UAV splat cell over the vehicle one (CDSC's lambda), the image
  # trunk, the per-agent BEV backbone, and the shrink, CDSC and SOPT sizes: `full` first,
  # then what each variant changes.
  half, veh_step, num_bins = 51.2, 0.4, 48
  uav_depths, uav_grid_factor = (5.0, 80.0), 2
  image = dict(
    stem_channels=32,
    stage_channels=[32, 64, 128, 256],
    stage_blocks=[1, 2, 2, 2],
    up_channels=512,
    downsample=8,
    feature_channels=128,
  )
  bev_filters, bev_blocks, bev_stride = 64, 3, 2
  shrink_channels = [256, 256]
  # start: "random" (the paper's) or "identity" (a residual whose output projection starts at zero:
  # the untrained CDSC passes the UAV map through; a selection candidate, configs/experiments/selection.py).
  cdsc_config = dict(dim=64, num_blocks=3, start="random")
  sopt_config = dict(dim=128, num_layers=2, num_heads=4, mlp_ratio=4, patch=8, clip=70.0, output_scale=10.0)
  matching = None  # `targets.matching` below: unset = OpenCOOD's / HEAL's standup IoU (the paper's)
  if variant == "small":
    # The validate split chose OpenPCDet's nearest-BEV assignment over the standup IoU on world v3 (selection
    # candidate `anchor_matching_nearest`: score 15.0 vs 13.6, paired +1.4 [+0.0, +2.7]; docs/experiments/selection.md).
    matching = "nearest_bev"
    # 0.8 m splat grid and a stride-1 BEV backbone: the head still sees 0.8 m cells (as HEAL)
    # at a quarter of the splat cost of a 0.4 m grid.
    half, veh_step, num_bins = 25.6, 0.8, 24
    # 24 LID bins concentrated on the nadir camera's ground / roof depths (~48.5-50 m at 50 m
    # altitude), and the UAV path on the vehicle grid (lambda = 1): with 1.6 m UAV cells V2V2U
    # stayed below vehicles-only at AP@0.7 (BEV 8.6 vs 9.2); with 0.8 m it is 12.7 (test split, demo run).
    uav_depths, uav_grid_factor = (40.0, 56.0), 1
    image.update(
      stem_channels=8, stage_channels=[8, 16, 32, 64], stage_blocks=[1, 1, 1, 1], up_channels=64, feature_channels=24
    )
    bev_filters, bev_blocks, bev_stride = 32, 2, 1
    shrink_channels = [48, 48]
    cdsc_config.update(dim=32)
    sopt_config.update(dim=32, num_layers=1, patch=4)
  elif variant == "tiny":
    matching = "nearest_bev"  # as `small`, whose code path CI runs
    half, veh_step, num_bins = 25.6, 0.8, 16
    image.update(
      stem_channels=8, stage_channels=[8, 16, 24, 32], stage_blocks=[1, 1, 1, 1], up_channels=32, feature_channels=16
    )
    bev_filters = 16
    shrink_channels = [32, 32]
    cdsc_config.update(dim=16)
    sopt_config.update(dim=16, num_layers=1, num_heads=2, mlp_ratio=2, patch=4)
  # Pyramid Fusion's levels per variant: `gair_jax.models.fusion.pyramid.default_config`.
  m.fusion = fusion.get("pyramid").default_config(variant)
  m.shrink = dict(channels=shrink_channels)
  m.cdsc = cdsc_config
  m.sopt = sopt_config
  # Vehicles: HEAL's single z bin [-10, 10]; UAVs: z in [-60, 10] of the UAV frame
  # (the ground is ~50 m below), depths around 50 m, a `uav_grid_factor` x coarser grid.
  bev = (bev_filters, bev_blocks, bev_stride)
  m.veh_encoder = _encoder(half, veh_step, [-10.0, 10.0, 20.0], [2.0, 50.0, num_bins], image, *bev)
  m.uav_encoder = _encoder(half, uav_grid_factor * veh_step, [-60.0, 10.0, 70.0], [*uav_depths, num_bins], image, *bev)
  # The UAV geometry preset (gair_jax/models/uav_geometry.py): unset or "opv2v_air" = the zbound and ddiscr above
  # (drones ~50 m up); "airv2x" = AirV2X-Perception's drones (z in [-150, -6] m, depths 6-150 m, the same D bins).
  # Unset by default, so records made before the field keep matching (gair_jax/experiments/records.py).
  m.uav_encoder.geometry = ml_collections.config_dict.placeholder(str)
  m.anchor = dict(l=3.9, w=1.6, h=1.56, z=-1.0, yaws_deg=[0.0, 90.0])
  m.targets = dict(pos_threshold=0.6, neg_threshold=0.45, dir_offset=0.7853, num_dir_bins=2)
  # How anchors meet labels (gair_jax/models/anchors.py, MATCHING_BOUNDS): unset = OpenCOOD's / HEAL's standup
  # IoU (`full`); "nearest_bev" = OpenPCDet's, each box turned to its nearest axis first (`small`, `tiny`).
  # A placeholder, so records and checkpoints made before the field keep matching where it is unset.
  m.targets.matching = ml_collections.config_dict.placeholder(str)
  m.targets.matching = matching
  m.use_sopt = True
  # CDSC on the UAV path (Table V's ablation switch): False sends the UAV encoder's BEV map to the
  # fusion directly, bilinearly resampled onto the vehicle grid where the cell sizes differ (lambda);
  # it needs uav_encoder.bev.filters[-1] == veh_encoder.bev.filters[-1] (true in every variant).
  m.use_cdsc = True
  # How UAV agents enter the fusion: "cdsc" (OpenCOOD-Air: their own `uav_encoder`, then CDSC;
  # trained in stage 2) or "pseudo_vehicle" (the baselines: the vehicle encoder's weights on the
  # UAV's images, with the UAV grid, depth and z range of `uav_encoder`; no CDSC, no SOPT).
  m.uav_path = "cdsc"
  # Table IV (gair_jax/models/compressor.py): every non-ego agent's BEV map is compressed this many
  # times before it is sent (HEAL's naive compressor: 3x3 convs down to C / ratio channels, back up at
  # the receiver; parameter group `compressor`); 1 = nothing compressed, no `compressor` group.
  # C x compression_stride^2 must be a multiple of the ratio.
  m.compression_ratio = 1
  # Also send the map at 1 / stride of its resolution (for ratios beyond C); used only when compression_ratio > 1.
  m.compression_stride = 1
  # Build the compressor even at compression_ratio = 1 (all C channels sent, full resolution): Table IV's
  # control row, the same trained adapter in front of the frozen fusion with nothing compressed.
  m.compressor_at_ratio_1 = False
  # Convolutions (gair_jax.models.conv): "gemm" = GEMM-gradient forms for XLA:CPU, "xla" =
  # plain lax convolutions (cuDNN / TPU), "auto" = "gemm" on the CPU backend, else "xla".
  m.conv_impl = "auto"
  m.dtype = "float32"  # compute dtype: 'float32' | 'bfloat16' (params stay float32;
  # gair_jax/train/mixed_precision.py)
  return m
