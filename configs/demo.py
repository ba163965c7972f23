r"""The main job: synthetic scenes -> TFDS -> stage 1 -> stage 2 -> merge -> evaluate -> report.

  python -m gair_jax.demo --workdir runs/demo [--config configs/demo.py[:tiny]] \
      [--config.stage1_steps=N] [--config.stage2_steps=N]

`small` (default) trains on the `small` synthetic preset and is sized for a
2-core CPU: about 45 minutes with the machine to itself (stage 1's 1,700 steps
took 1,402 s there; stage 2 took 668 s at 1,200 steps, so about 890 s at
today's 1,600, the length chosen on the validate split); `tiny` is the
few-minute version CI runs. Scale up by raising the step counts or `preset` (`full` is the paper's
sensor setup and needs an accelerator).
"""

from __future__ import annotations

import ml_collections

from configs import eval as eval_config
from configs import stage1, stage2


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
  """`arg` is the variant: `small` (default) or `tiny`."""
  variant = arg or "small"
  if variant not in ("small", "tiny"):
    raise ValueError(f"configs/demo.py has variants 'small' and 'tiny', not {variant!r}")
  c = ml_collections.ConfigDict()
  c.variant = variant
  c.preset = variant  # synthetic-scene preset (data_prep.synth)
  # An existing opv2v_air TFDS build to use instead of generating scenes ('' = generate).
  c.data_dir = ""
  c.seed = 0
  c.stage1 = stage1.get_config(variant)
  c.stage2 = stage2.get_config(variant)
  c.eval = eval_config.get_config(variant)
  c.stage1_steps = c.stage1.train.steps
  c.stage2_steps = c.stage2.train.steps
  # Agent combinations of the report: the paper's "Ours (Vehicles)" row and V2V2U.
  c.vehicles_only = (3, 0)
  c.vehicles_and_uavs = (3, 2)
  return c
