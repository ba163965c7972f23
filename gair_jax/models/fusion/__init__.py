"""Fusion stages, picked by name (``model.fusion.name``) as big_vision picks ``model_name``.

Every fusion module has one interface: constructed as ``Cls(config, frozen_bn)``
with its ``model.fusion`` section, called as ``(features (B, N, H, W, C),
agent_mask (B, N), pairwise_theta (B, N, N, 2, 3), agent_kind (B, N), train)``
with every agent's BEV features in its own frame (agent 0 the ego), and
returning ``(fused (B, H / s, W / s, C_out), aux)`` in the ego frame with
``s = Cls.output_stride(config)`` and ``aux`` a dict of named auxiliary outputs
(``occupancy``: per-level agent-frame logits for the occupancy loss;
``confidence_logits`` / ``sent_cells``: Where2comm's).
"""

from __future__ import annotations

import importlib

# name -> (module under gair_jax.models.fusion, class)
_REGISTRY = {
  "pyramid": ("pyramid", "PyramidFusion"),
  "v2vnet": ("v2vnet", "V2VNetFusion"),
  "v2xvit": ("v2xvit", "V2XViTFusion"),
  "cobevt": ("cobevt", "CoBEVTFusion"),
  "where2comm": ("where2comm", "Where2commFusion"),
}
NAMES = tuple(_REGISTRY)


def get(name: str):
  """The fusion module class registered as ``name`` (one of NAMES)."""
  if name not in _REGISTRY:
    raise ValueError(f"model config: fusion.name must be one of {NAMES}, got {name!r}")
  module, cls = _REGISTRY[name]
  return getattr(importlib.import_module(f"gair_jax.models.fusion.{module}"), cls)
