"""Parameter counts of the model per top-level group, stage-1 / stage-2 / merged (a tool: it reads `configs/`).

Usage: ``python -m gair_jax.param_count --config full`` (or small / tiny);
``--fusion NAME`` (or ``all``) counts Table II's methods instead: OpenCOOD-Air's
merged model and each baseline with UAVs as pseudo-vehicles
(`configs/experiments/table2.py`), beside the paper's numbers. Shapes come from
``jax.eval_shape`` of ``init`` (nothing is computed), on a
``gair_jax.data.synthetic`` batch of one sample with one vehicle and one UAV at
the variant's image sizes.
"""

from __future__ import annotations

from absl import app
from absl import flags
from absl import logging
import jax
import numpy as np

from configs import common
from configs.experiments import table2
from gair_jax import models
from gair_jax.data import synthetic

_GROUPS = {
  "stage 1 (V2V / HEAL-style: veh_encoder + fusion + shrink + head)": ("veh_encoder", "fusion", "shrink", "head"),
  "stage 2 trainables (uav_encoder + cdsc + sopt)": ("uav_encoder", "cdsc", "sopt"),
  "merged deployable (stage 1 + uav_encoder + cdsc, SOPT dropped)": (
    "veh_encoder",
    "uav_encoder",
    "cdsc",
    "fusion",
    "shrink",
    "head",
  ),
  "all trained across both stages (stage 1 + stage 2)": (
    "veh_encoder",
    "uav_encoder",
    "cdsc",
    "sopt",
    "fusion",
    "shrink",
    "head",
  ),
}


def count_by_group(params) -> dict:
  """Number of parameters under each top-level name."""
  return {name: int(sum(np.prod(x.shape) for x in jax.tree.leaves(sub))) for name, sub in params.items()}


def param_counts(config) -> dict:
  """Parameters per top-level group of ``config``'s model (shapes only)."""
  model = models.build_model(config.model)
  init = lambda b: model.init({"params": jax.random.key(0)}, b, train=False)
  shapes = jax.eval_shape(init, synthetic.synthetic_batch(config, 1, num_vehicles=1, num_uavs=1))
  return count_by_group(shapes["params"])


def print_methods(variant: str, names) -> None:
  """Table II's methods: deployed parameters (SOPT, training-only, left out) beside the paper's."""
  print(f"Table II methods, '{variant}' variant (M parameters; ours / paper):")
  for name in names:
    if name == "opencood_air":
      counts = param_counts(common.base_config(variant))
      counts.pop("sopt", None)
    else:
      counts = param_counts(table2.baseline_config(variant, name, steps=1))
    paper = table2.PAPER[name]
    print(
      f"  {paper['label']:22s} total {sum(counts.values()) / 1e6:7.2f} / {paper['params_m']:6.2f}   "
      f"fusion {counts.get('fusion', 0) / 1e6:6.2f}   encoders "
      f"{(counts.get('veh_encoder', 0) + counts.get('uav_encoder', 0)) / 1e6:6.2f}"
    )


def main(argv) -> None:
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  logging.set_verbosity(logging.WARNING)  # JAX logs its backend search at INFO
  variant = flags.FLAGS.config
  if flags.FLAGS.fusion:
    names = ("opencood_air",) + table2.BASELINES if flags.FLAGS.fusion == "all" else (flags.FLAGS.fusion,)
    print_methods(variant, names)
    return
  counts = param_counts(common.base_config(variant))
  print(f"parameters of the '{variant}' model, by top-level group:")
  for name, value in counts.items():
    print(f"  {name:12s} {value:>12,d}  ({value / 1e6:.2f} M)")
  for title, names in _GROUPS.items():
    total = sum(counts.get(n, 0) for n in names)
    print(f"{title}: {total:,d} ({total / 1e6:.2f} M)")
  print("paper: OpenCOOD-Air 20.33 M trainable, HEAL 15.02 M")


def define_flags() -> None:
  """The command's flags, defined only when this module is the program."""
  flags.DEFINE_enum("config", "full", common.VARIANTS, "Config variant whose model is counted.")
  flags.DEFINE_enum(
    "fusion",
    "",
    ("", "all", "opencood_air") + table2.BASELINES,
    "Count Table II's methods (one name, or all) instead of the stage groups.",
  )


if __name__ == "__main__":
  define_flags()
  app.run(main)
