"""Parameter counts of the baseline fusion modules, per variant.

Usage: ``python -m gair_jax.models.fusion.param_count --config full``. Shapes
come from ``jax.eval_shape`` of ``init`` on the encoder's BEV map of the variant
(``configs/model.py``: ``veh_encoder`` grid and ``bev.filters[-1]``), 5 agents.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from configs import fusion as fusion_configs
from configs import model as model_configs
from gair_jax.models import lift_splat
from gair_jax.models.fusion import cobevt
from gair_jax.models.fusion import v2vnet
from gair_jax.models.fusion import v2xvit
from gair_jax.models.fusion import where2comm

MODULES = {
    "v2vnet": v2vnet.V2VNetFusion,
    "v2xvit": v2xvit.V2XViTFusion,
    "cobevt": cobevt.CoBEVTFusion,
    "where2comm": where2comm.Where2commFusion,
}

# The paper's Table II: trainable parameters of the whole model (M).
PAPER_TOTAL_M = {"v2xvit": 36.53, "cobevt": 33.61, "where2comm": 31.53, "v2vnet": 37.69}


def encoder_output_shape(variant: str) -> tuple[int, int, int]:
  """``(H, W, C)`` of the vehicle encoder's BEV map in ``variant``."""
  enc = model_configs.model_config(variant).veh_encoder
  stride = int(np.prod(enc.bev.strides))
  ny, nx = lift_splat.grid_shape(enc.ybound), lift_splat.grid_shape(enc.xbound)
  return ny // stride, nx // stride, int(enc.bev.filters[-1])


def fusion_param_count(name: str, variant: str, num_agents: int = 5) -> dict:
  """``{'total', 'backbone', 'fusion_only'}`` parameter counts of fusion ``name`` in ``variant``.

  ``backbone`` is HEAL's per-agent BaseBEVBackbone + shrink; ``fusion_only`` the rest.
  """
  module = MODULES[name](fusion_configs.fusion_config(name, variant))
  h, w, c = encoder_output_shape(variant)
  spec = lambda shape, dtype=jnp.float32: jax.ShapeDtypeStruct(shape, dtype)
  init = lambda f, m, t, k: module.init({"params": jax.random.key(0)}, f, m, t, k, train=False)
  shapes = jax.eval_shape(init, spec((1, num_agents, h, w, c)), spec((1, num_agents), jnp.bool_),
                          spec((1, num_agents, num_agents, 2, 3)),
                          spec((1, num_agents), jnp.int32))["params"]
  count = lambda tree: int(sum(np.prod(x.shape) for x in jax.tree.leaves(tree)))
  total, bb = count(shapes), count(shapes["backbone"])
  return {"total": total, "backbone": bb, "fusion_only": total - bb}


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--config", default="full", choices=fusion_configs.VARIANTS)
  args = parser.parse_args(argv)
  h, w, c = encoder_output_shape(args.config)
  print(f"fusion parameters, '{args.config}' (input {h}x{w}x{c} per agent):")
  for name in fusion_configs.NAMES:
    n = fusion_param_count(name, args.config)
    print(f"  {name:11s} {n['total']:>11,d} ({n['total'] / 1e6:5.2f} M) = backbone+shrink "
          f"{n['backbone']:>10,d} + fusion {n['fusion_only']:>10,d}   (paper, whole model: "
          f"{PAPER_TOTAL_M[name]:.2f} M)")


if __name__ == "__main__":
  main()
