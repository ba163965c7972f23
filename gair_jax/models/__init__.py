"""Models of gair_jax: `build_model(model_config)` and the anchor utilities (`anchors`).

The contract (inputs, outputs, parameter names) is docs/model_interface.md.
"""

from __future__ import annotations

from collections.abc import Sequence

import ml_collections

from gair_jax.models import anchors
from gair_jax.models.opencood_air import OpenCOODAir


def build_model(model_config: ml_collections.ConfigDict, frozen_modules: Sequence[str] = ()) -> OpenCOODAir:
  """The flax.linen module of ``model_config`` (the ``model`` section of a config).

  Args:
    model_config: the config's ``model`` section.
    frozen_modules: top-level parameter groups that training keeps fixed
      (``config.train.frozen_modules``); their BatchNorms use running averages
      even with ``train=True``.
  """
  if model_config.name != "opencood_air":
    raise ValueError(f"model config: name must be 'opencood_air', got {model_config.name!r}")
  return OpenCOODAir(model_config, tuple(frozen_modules))


__all__ = ["OpenCOODAir", "anchors", "build_model"]
