r"""Stage 1: the collaborative V2V detector (camera encoder, Pyramid Fusion, head), all trainable.

  python -m gair_jax.train --config configs/stage1.py[:tiny|:small] --workdir runs/stage1 \
      [--config.data.data_dir=data/full/tfds] [--config.train.epochs=E]

The paper's recipe in every variant (docs/recipe.md): every vehicle of the team
(`data.max_vehicles = 3`, each one an ego in turn), Adam 1e-3, x0.1 at 40 % and
80 % of the training, `train.epochs` passes over the training frames (`full`:
50; `small`: `common.SMALL_EPOCHS`, the same for every training of Table II;
`tiny`: 40 steps, CI's budget). Only vehicles are loaded (`data.max_uavs = 0`);
stage 2 (`configs/stage2.py`) starts from this run's checkpoint.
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
  c.data.max_vehicles = 3  # the paper's V2V stage: the whole team of vehicles
  c.data.max_uavs = 0
  c.model.use_sopt = False
  c.train.frozen_modules = ()  # everything trains
  if variant == "tiny":
    c.train.steps = 40
    c.train.checkpoint_every = 20
  elif variant == "small":
    c.train.checkpoint_every = 250
  return c
