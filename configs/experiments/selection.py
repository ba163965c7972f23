r"""Model selection on the validate split: which stage-2 settings the main job keeps.

  python -m gair_jax.experiments selection --workdir runs/experiments [--config configs/experiments/selection.py[:tiny]]

Every candidate is ours' stage 2 (`configs/demo.py` through Table II's `ours`
block) with a few fields changed, trained from ours' stage-1 checkpoint,
merged and evaluated with 3 V + 2 U on the `validate` split; `default` is ours'
own stage 2 unchanged (never retrained). The candidate with the highest
`CRITERION` is the one the main job's defaults should be; the test split is
never read here.
"""

from __future__ import annotations

import ml_collections

from configs.experiments import table2 as table2_config

# What a candidate is judged by, fixed before any run: the mean of BEV and 3D AP at IoU 0.5 and 0.7
# (the four numbers every table of the README reports), 3 V + 2 U on the validate split.
CRITERION = (("bev", "0.5"), ("bev", "0.7"), ("3d", "0.5"), ("3d", "0.7"))
DEFAULT = "default"  # ours' own stage 2 (WORKDIR/stage2), as configs/stage2.py has it


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
  """`arg` is the variant: `small` (default) or `tiny` (CI: one 3-step candidate beside ours' 2 steps, 2 frames)."""
  variant = arg or "small"
  c = ml_collections.ConfigDict()
  c.variant = variant
  c.ours = table2_config.get_config(variant).ours
  c.split = "validate"
  # Candidate name -> the fields of ours' stage-2 config it changes (nested like the config);
  # DEFAULT changes nothing. The stage-2 length and the weight of L_offset are the two settings
  # earlier sessions had picked by looking at test AP. The first selection ran with 1,200 steps as
  # the default and chose `steps_1600` (now the default; the 1,200-step run is `steps_1200`).
  c.candidates = {
    DEFAULT: {},
    "steps_800": {"train": {"steps": 800}},
    "steps_1200": {"train": {"steps": 1200}},
    # Measured beside the 1,200-step default, so compared with `steps_1200`.
    "steps_1200_offset_weight_1": {"train": {"steps": 1200}, "loss": {"offset_weight": 1.0}},
  }
  if variant == "tiny":
    c.candidates = {DEFAULT: {}, "steps_3": {"train": {"steps": 3}}}
  return c
