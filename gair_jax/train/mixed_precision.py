"""Mixed precision for the train step and forward: `model.dtype` of the config.

``float32`` (default) runs everything in float32. ``bfloat16`` keeps the
parameters, optimizer state and BatchNorm running statistics in float32 and
casts the parameters and the camera images to bfloat16 right before
``model.apply``; the model's outputs go back to float32 before the losses, so
gradients, losses and updates are float32. Geometry (intrinsics, poses, depth
targets) stays float32, and ops that meet a float32 operand promote to it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections

COMPUTE_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}
_IMAGE_FIELDS = ("veh_images", "uav_images")


def compute_dtype(model_config: ml_collections.ConfigDict):
  """The compute dtype named by ``model_config.dtype`` (float32 when the field is absent)."""
  name = model_config.get("dtype", "float32")
  if name not in COMPUTE_DTYPES:
    raise ValueError(f"configs/model.py: model.dtype={name!r}; expected one of {tuple(COMPUTE_DTYPES)}")
  return COMPUTE_DTYPES[name]


def _cast_floats(tree, dtype):
  return jax.tree.map(lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x, tree)


def cast_inputs(params, batch: dict, dtype) -> tuple:
  """``(params, batch)`` with every float parameter and the image fields in ``dtype``."""
  if dtype == jnp.float32:
    return params, batch
  batch = {k: (v.astype(dtype) if k in _IMAGE_FIELDS else v) for k, v in batch.items()}
  return _cast_floats(params, dtype), batch


def outputs_to_float32(tree):
  """Every float leaf of ``tree`` (model outputs, BatchNorm statistics) as float32."""
  return _cast_floats(tree, jnp.float32)
