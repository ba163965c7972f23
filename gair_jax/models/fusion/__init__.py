"""Fusion stages, picked by name (``model.fusion.name``) as big_vision picks ``model_name``.

A fusion method is one module of this package that defines ``FUSION``, a
`Fusion` (its flax module, its default config per variant, its output stride
and its auxiliary losses; the interface is `gair_jax.models.fusion.interface`);
the registry finds every such module by itself. A fusion defined elsewhere (a
test's, a user's) joins with `register`. docs/extending.md walks through adding one.
"""

from __future__ import annotations

import importlib
import pkgutil

from gair_jax.models.fusion.interface import AgentTargets
from gair_jax.models.fusion.interface import Fusion
from gair_jax.models.fusion.interface import VARIANTS

_REGISTRY: dict[str, Fusion] = {}


def _discover() -> None:
  """Registers the ``FUSION`` of every module of this package that defines one."""
  for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
    spec = getattr(importlib.import_module(f"{__name__}.{info.name}"), "FUSION", None)
    if spec is not None:
      register(spec)


def register(spec: Fusion) -> Fusion:
  """Adds ``spec`` under ``spec.name``; raises ValueError if another fusion has that name."""
  if not isinstance(spec, Fusion):
    raise TypeError(f"fusion.register takes a gair_jax.models.fusion.Fusion, got {type(spec).__name__}")
  if _REGISTRY.get(spec.name, spec) is not spec:
    raise ValueError(f"a fusion named {spec.name!r} is already registered")
  _REGISTRY[spec.name] = spec
  return spec


def names() -> tuple[str, ...]:
  """Every registered fusion's name: this package's (NAMES), then those added by `register`."""
  return tuple(_REGISTRY)


def get(name: str) -> Fusion:
  """The fusion registered as ``name`` (one of `names()`)."""
  if name not in _REGISTRY:
    raise ValueError(f"model config: fusion.name must be one of {names()}, got {name!r}")
  return _REGISTRY[name]


_discover()
# The fusion methods of this package.
NAMES = names()

__all__ = ["NAMES", "VARIANTS", "AgentTargets", "Fusion", "get", "names", "register"]
