r"""The main job: synthetic scenes -> TFDS -> stage 1 -> stage 2 -> merge -> evaluate -> report.

  python -m gair_jax.demo --workdir runs/demo [--config configs/demo.py[:tiny]] \
      [--config.stage1_steps=N] [--config.stage2_steps=N]

Both stages follow the paper's recipe (docs/recipe.md): `small` (default)
trains each stage `common.SMALL_EPOCHS` epochs (one epoch = one pass over the
216 training frames at batch 4 = 54 steps: 1,620 steps a stage) on the `small`
synthetic preset; stage 1 on all 3 vehicles, 4,716 s on the 2-core CPU (about
2.9 s a step, 7,962 CPU s; stage 2 1,540 s, 2,634 CPU s; world v3, quiet, 2026-12-25). `tiny` is the
few-minute version CI runs. Scale up with `preset` (`full` is the paper's
sensor setup and needs an accelerator) or the step counts.
"""

from __future__ import annotations

import ml_collections

from configs import common
from configs import eval as eval_config
from configs import stage1
from configs import stage2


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
  # The evaluation's own fields (configs/eval.py's `eval` block: split, frames, intervals, post-processing);
  # its data and model settings are configs/eval.py's for this variant, each combination's agents set by the job.
  c.eval = eval_config.get_config(variant).eval
  # Each stage's length: its `train.epochs` passes over the training frames (`common.total_steps`).
  c.stage1_steps = common.total_steps(c.stage1.train)
  c.stage2_steps = common.total_steps(c.stage2.train)
  if variant == "tiny":
    # CI's plumbing: 2 steps a stage, as Table II's tiny runs ours (whose trained workdir the tests reuse).
    c.stage1_steps = c.stage2_steps = 2
  # Agent combinations of the report: the paper's "Ours (Vehicles)" row and V2V2U.
  c.vehicles_only = (3, 0)
  c.vehicles_and_uavs = (3, 2)
  return c
