"""Parameter counts of the model per top-level group, stage-1 / stage-2 / merged.

Usage: ``python -m gair_jax.models.param_count --config full`` (or small / tiny).
Shapes come from ``jax.eval_shape`` of ``init`` (nothing is computed), for a
batch of one sample with one vehicle and one UAV at the variant's image sizes.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from configs import common
from configs import model as model_configs
from gair_jax import models

_GROUPS = {
    "stage 1 (V2V / HEAL-style: veh_encoder + pyramid + shrink + head)":
        ("veh_encoder", "pyramid", "shrink", "head"),
    "stage 2 trainables (uav_encoder + cdsc + sopt)": ("uav_encoder", "cdsc", "sopt"),
    "merged deployable (stage 1 + uav_encoder + cdsc, SOPT dropped)":
        ("veh_encoder", "uav_encoder", "cdsc", "pyramid", "shrink", "head"),
    "all trained across both stages (stage 1 + stage 2)":
        ("veh_encoder", "uav_encoder", "cdsc", "sopt", "pyramid", "shrink", "head"),
}


def batch_spec(data_config, num_veh: int = 1, num_uav: int = 1) -> dict:
  """``jax.ShapeDtypeStruct`` batch (B = 1) with the docs/data_format.md §3 camera fields."""
  spec = {}
  for group, n, k, (h, w) in (("veh", num_veh, 4, data_config.veh_final_dim),
                              ("uav", num_uav, 1, data_config.uav_final_dim)):
    f32 = lambda *s: jax.ShapeDtypeStruct((1, n) + s, jnp.float32)
    spec.update({
        f"{group}_images": f32(k, h, w, 3), f"{group}_intrinsics": f32(k, 3, 3),
        f"{group}_cam_to_agent": f32(k, 4, 4), f"{group}_post_rot": f32(k, 3, 3),
        f"{group}_post_trans": f32(k, 3), f"{group}_agent_to_ego": f32(4, 4),
        f"{group}_mask": jax.ShapeDtypeStruct((1, n), jnp.bool_),
    })
  return spec


def count_by_group(params) -> dict:
  """Number of parameters under each top-level name."""
  return {name: int(sum(np.prod(x.shape) for x in jax.tree.leaves(sub)))
          for name, sub in params.items()}


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--config", default="full", choices=model_configs.VARIANTS)
  args = parser.parse_args(argv)
  model_cfg = model_configs.model_config(args.config)
  data_cfg = common.base_config(args.config).data
  model = models.build_model(model_cfg)
  init = lambda b: model.init({"params": jax.random.key(0)}, b, train=False)
  shapes = jax.eval_shape(init, batch_spec(data_cfg))
  counts = count_by_group(shapes["params"])
  print(f"parameters of the '{args.config}' model, by top-level group:")
  for name, value in counts.items():
    print(f"  {name:12s} {value:>12,d}  ({value / 1e6:.2f} M)")
  for title, names in _GROUPS.items():
    total = sum(counts.get(n, 0) for n in names)
    print(f"{title}: {total:,d} ({total / 1e6:.2f} M)")
  print("paper: OpenCOOD-Air 20.33 M trainable, HEAL 15.02 M")


if __name__ == "__main__":
  main()
