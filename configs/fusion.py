"""Settings of the baseline fusion methods: `fusion_config(name, variant)`.

Every baseline starts with HEAL's per-agent backbone of ``heter_model_baseline``
(``backbone``: BaseBEVBackbone levels + deblocks; ``shrink``: DownsampleConv),
fed with the encoder's BEV map (``model.veh_encoder``: 64 ch at 128x128 in
`full`, 32 ch at 64x64 in `small`, 16 ch at 32x32 in `tiny`), then fuses.

`full` is HEAL's ``hypes_yaml/opv2v/CameraOnly/camera_{v2vnet,v2xvit,cobevt}.yaml``
(and Where2comm's OpenCOOD/HEAL settings) except for one change forced by our
encoder: it already ends with a stride-2 BEV ResNet (HEAL's camera baselines
start from the 256x256 splat), so the backbone's first stride is 1 and the
levels, the fused map (64x64, 256 ch) and the head grid sit at HEAL's
resolutions. `small` / `tiny` keep the structure (3 levels, shrink stride 2,
3 transformer layers, 2 message rounds) with CPU-sized widths.
See docs/baselines.md for every adaptation.
"""

from __future__ import annotations

import ml_collections

NAMES = ("v2vnet", "v2xvit", "cobevt", "where2comm")
VARIANTS = ("full", "small", "tiny")

# Per variant: backbone levels (layer_nums, filters), deblock widths, fused width.
_WIDTHS = {
  "full": dict(layer_nums=[3, 5, 8], filters=[64, 128, 256], upsample_filters=[128, 128, 128], dim=256),
  "small": dict(layer_nums=[1, 1, 1], filters=[32, 48, 64], upsample_filters=[32, 32, 32], dim=64),
  "tiny": dict(layer_nums=[1, 1, 1], filters=[16, 24, 32], upsample_filters=[16, 16, 16], dim=32),
}


def _backbone(variant: str) -> tuple[dict, dict]:
  w = _WIDTHS[variant]
  backbone = dict(
    layer_nums=w["layer_nums"],
    strides=[1, 2, 2],
    filters=w["filters"],
    upsample_strides=[1, 2, 4],
    upsample_filters=w["upsample_filters"],
  )
  shrink = dict(kernels=[3], strides=[2], dims=[w["dim"]])
  return backbone, shrink


def _v2vnet(variant: str, head: dict) -> dict:
  # supervise_single: HEAL's camera_v2vnet.yaml trains per-agent heads before the fusion, laid out as the model's.
  return dict(num_iterations=2, gru_kernel=3, supervise_single=True, **head)


def _v2xvit(variant: str, head: dict) -> dict:
  agent = {"full": (8, 32), "small": (4, 16), "tiny": (2, 16)}[variant]
  window = {"full": ([16, 8, 4], [16, 32, 64]), "small": ([4, 2, 1], [16, 32, 64]), "tiny": ([2, 1, 1], [16, 32, 32])}[
    variant
  ]
  return dict(
    depth=3,
    num_blocks=1,
    num_agent_types=2,
    use_roi_mask=True,
    agent_attention=dict(heads=agent[0], dim_head=agent[1], dropout=0.3),
    window_attention=dict(
      heads=window[0], dim_heads=window[1], windows=[4, 8, 16], relative_pos_embedding=True, dropout=0.3
    ),
    feed_forward=dict(mlp_dim=_WIDTHS[variant]["dim"], dropout=0.3),
  )


def _cobevt(variant: str, head: dict) -> dict:
  dim_head = 32 if variant == "full" else 16
  return dict(depth=3, dim_head=dim_head, mlp_dim=_WIDTHS[variant]["dim"], window=4, agent_size=5, dropout=0.1)


def _where2comm(variant: str, head: dict) -> dict:
  return dict(
    num_anchors=head["num_anchors"],
    threshold=0.01,
    smooth_kernel=5,
    smooth_sigma=1.0,
    random_topk_in_training=False,
    confidence_prior=0.01,
  )


_METHODS = {"v2vnet": _v2vnet, "v2xvit": _v2xvit, "cobevt": _cobevt, "where2comm": _where2comm}


def fusion_config(
  name: str, variant: str = "full", num_anchors: int = 2, num_dir_bins: int = 2
) -> ml_collections.ConfigDict:
  """Returns the section of baseline ``name`` (one of NAMES) for ``variant`` (one of VARIANTS).

  Fields: ``name``; ``backbone`` (layer_nums, strides, filters, upsample_strides,
  upsample_filters); ``shrink`` (kernels, strides, dims; ``dims[-1]`` is the fused
  width); then the method's own fields (see each module's docstring). A fusion with
  per-agent detection heads (V2VNet's single heads, Where2comm's confidence maps)
  lays them out as the model's head: ``num_anchors`` per cell (the model's anchor
  yaws) and ``num_dir_bins`` (its ``targets.num_dir_bins``).
  """
  if name not in _METHODS:
    raise ValueError(f"configs/fusion.py: unknown fusion {name!r}; expected one of {NAMES}")
  if variant not in VARIANTS:
    raise ValueError(f"configs/fusion.py: unknown variant {variant!r}; expected one of {VARIANTS}")
  backbone, shrink = _backbone(variant)
  head = dict(num_anchors=num_anchors, num_dir_bins=num_dir_bins)
  return ml_collections.ConfigDict(dict(name=name, backbone=backbone, shrink=shrink, **_METHODS[name](variant, head)))
