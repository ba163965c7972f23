"""Settings of the baseline fusion methods: `fusion_config(name, variant)`.

Each method's settings live in its own module (`gair_jax.models.fusion.<name>.default_config`,
where every value is explained); this file only asks for them. See docs/baselines.md
for every adaptation of HEAL's settings.
"""

from __future__ import annotations

import ml_collections

from gair_jax.models import fusion

# Every fusion module of gair_jax/models/fusion/ but ours (Pyramid Fusion, set in configs/model.py).
NAMES = tuple(name for name in fusion.NAMES if name != "pyramid")
VARIANTS = fusion.VARIANTS


def fusion_config(
  name: str, variant: str = "full", num_anchors: int = 2, num_dir_bins: int = 2
) -> ml_collections.ConfigDict:
  """Returns the ``model.fusion`` section of baseline ``name`` (one of NAMES) for ``variant`` (one of VARIANTS).

  Fields: ``name``; ``backbone`` (layer_nums, strides, filters, upsample_strides,
  upsample_filters); ``shrink`` (kernels, strides, dims; ``dims[-1]`` is the fused
  width); then the method's own fields (see each module's docstring). A fusion with
  per-agent detection heads (V2VNet's single heads, Where2comm's confidence maps)
  lays them out as the model's head: ``num_anchors`` per cell (the model's anchor
  yaws) and ``num_dir_bins`` (its ``targets.num_dir_bins``).
  """
  if name not in NAMES:
    raise ValueError(f"configs/fusion.py: unknown fusion {name!r}; expected one of {NAMES}")
  if variant not in VARIANTS:
    raise ValueError(f"configs/fusion.py: unknown variant {variant!r}; expected one of {VARIANTS}")
  return fusion.get(name).default_config(variant, num_anchors, num_dir_bins)
