r"""Stage 2: UAV encoder + CDSC + SOPT on UAV-as-ego samples, fusion backbone and head frozen.

  python -m gair_jax.train --config configs/stage2.py[:tiny|:small] --workdir runs/stage2 \
      --config.stage1_workdir=runs/stage1 [--config.data.data_dir=...] [--config.train.steps=N]

Needs a finished stage-1 run (`configs/stage1.py`) in `stage1_workdir`:
`fusion`, `shrink` and `head` are copied from it and frozen (zero updates,
BatchNorm on running averages), `uav_encoder` starts as a copy of its
`veh_encoder` (every leaf whose shape matches), `cdsc` and `sopt` start fresh.
Samples have a UAV as ego and no vehicles (`max_vehicles = 0`, `max_uavs = 1`);
losses add the paper's L_offset and L_z_align with the calibrated t_z.
The paper's recipe (docs/recipe.md): Adam 1e-3, x0.1 at 40 % and 80 %,
`train.epochs` passes over the training frames as stage 1.
Table V's switches (`python -m gair_jax.experiments ablation`): `model.use_sopt =
False` drops SOPT and with it L_offset, L_z_align and the t_z calibration (the
labels stay in the UAV's frame); `model.use_cdsc = False` drops CDSC (the UAV
encoder's map goes to the fusion resampled to the vehicle grid).
"""

from __future__ import annotations

import ml_collections

from configs import common


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
  """`arg` is the variant: `full` (default), `small` or `tiny`."""
  variant = arg or "full"
  c = common.base_config(variant)
  c.stage = 2
  c.stage1_workdir = "runs/stage1"
  c.data.ego_kind = "uav"
  c.data.max_vehicles = 0
  c.data.max_uavs = 1
  c.model.use_sopt = True
  # Zero updates for these groups, and their BatchNorms on running averages (the model is
  # built with them as `frozen_modules`).
  c.train.frozen_modules = ("fusion", "shrink", "head")
  # SOPT's predicted Δz, logged every step while it learns the ~48 m offset (TensorBoard + metrics.jsonl).
  c.train.log_every_step_until = 300
  if variant == "tiny":
    c.stage1_workdir = "runs/tiny_stage1"
    c.train.steps = 40
    c.train.checkpoint_every = 20
  elif variant == "small":
    c.stage1_workdir = "runs/small_stage1"
    # `common.SMALL_EPOCHS` epochs like every training of Table II: 1,620 steps, the length the validate
    # split chose (the mean of BEV and 3D AP@0.5/0.7 with 3 V + 2 U: 22.5 / 26.5 / 27.7 % at 800 / 1,200 /
    # 1,600 steps, `python -m gair_jax.experiments selection`).
    c.train.checkpoint_every = 200
    # The x, y part of L_offset (the UAV's offset from the ego vehicle, up to ~25 m here) cannot be read
    # from a nadir view and stays ~7 m, the largest term of the total at weight 1; at 0.1 it no longer
    # swamps the detection gradients (Δz is learned either way). Chosen on the validate split of `small`
    # (`python -m gair_jax.experiments selection`: `steps_1200_offset_weight_1` 24.3 against `steps_1200`
    # 26.5); `full` keeps the paper's 1.0 until its own validate split says otherwise.
    c.loss.offset_weight = 0.1
  return c
