r"""Stage 1: the vehicle-only detector (camera encoder, Pyramid Fusion, head), all trainable.

  python -m gair_jax.train --config configs/stage1.py[:tiny|:small] --workdir runs/stage1 \
      [--config.data.data_dir=data/full/tfds] [--config.train.steps=N]

`full` is the paper's schedule (Adam 1e-3, x0.1 at epochs 20 and 40 of 50,
one epoch = len(train split) // batch unless `train.steps_per_epoch` is set);
`tiny` trains on the `tiny` synthetic preset (data/tiny/tfds) on a CPU in
minutes. Only vehicles are loaded (`data.max_uavs = 0`); stage 2
(`configs/stage2.py`) starts from this run's checkpoint.
"""

from __future__ import annotations

import ml_collections

from configs import common


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
  """`arg` is the variant: `full` (default), `small` or `tiny`."""
  variant = arg or "full"
  c = common.base_config(variant)
  c.stage = 1
  c.data.ego_kind = "vehicle"
  c.data.max_uavs = 0
  c.model.use_sopt = False
  c.train.frozen_modules = ()  # everything trains
  if variant == "tiny":
    c.train.steps = 40
    c.train.checkpoint_every = 20
  elif variant == "small":
    # The 40-minute CPU demo: each collaborator multiplies the step time (B=4: 1 vehicle
    # 0.5 s, 3 vehicles 1.4 s on the 2-core CPU), so stage 1 trains ego-only samples
    # (every vehicle of a frame is an ego) and fusion of the 3 vehicles relies on the
    # occupancy weights, as stage 2 does for UAVs. Adam at 2e-3 (HEAL's rate) with
    # x0.1 at 70 % and 90 % of the run; 1,700 steps keep the whole demo within 40 minutes
    # on a slow day of this machine (2,000 took 42 min on one, with other jobs beside it).
    c.data.max_vehicles = 1
    c.train.learning_rate = 2e-3
    c.train.lr_decay_fractions = (0.7, 0.9)
    c.train.steps = 1700
    c.train.checkpoint_every = 250
  return c
