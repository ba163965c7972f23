r"""Table IV: AP of OpenCOOD-Air when what every collaborator sends is compressed 4x to 64x.

  python -m gair_jax.experiments compression --workdir runs/experiments \
      [--config configs/experiments/compression.py[:tiny]]

OpenCOOD-Air's main job (`ours`, the Table II one, so the same workdir serves
both and nothing trains twice) gives the merged model; that model as it is is
the 1x row (no compressor). For every other ratio, and for ratio 1 itself as
the control row (`trained_ratio_1`), HEAL's naive compressor
(`gair_jax/models/compressor.py`) is trained on the merged model's data (vehicle
ego, 3 V + 2 U) with every other parameter group frozen, for `steps` steps of
the same schedule, starting from `WORKDIR/merged`; then each is evaluated
exactly as the 1x row (3 V + 2 U, the same test frames).
"""

from __future__ import annotations

import ml_collections

from configs.experiments import table2 as table2_config


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
  """`arg` is the variant: `small` (default) or `tiny` (CI: two steps per ratio, two test frames)."""
  variant = arg or "small"
  if variant not in ("small", "tiny"):
    raise ValueError(f"configs/experiments/compression.py has variants 'small' and 'tiny', not {variant!r}")
  c = ml_collections.ConfigDict()
  c.variant = variant
  # OpenCOOD-Air's main job, exactly Table II's (its finished steps are skipped).
  c.ours = table2_config.get_config(variant).ours
  # Compression ratios of the table; 1 = the merged model as it is. A ratio beyond the C BEV
  # channels (C = 32 in `small`, 16 in `tiny`) is also sent at half (or less) resolution: the
  # smallest `model.compression_stride` that makes C x stride^2 / ratio whole channels.
  c.ratios = (1, 4, 8, 16, 64)
  # The control row `1x (trained, not compressed)`: the compressor at ratio 1 (all C channels sent, full
  # resolution; `model.compressor_at_ratio_1`) trained exactly as every ratio. It tells what compression
  # costs from what the compressors' extra collaborative training (an adapter before the frozen fusion) buys.
  c.trained_ratio_1 = True
  # Training of each compressor (ratio > 1): the same steps, batch and schedule for every ratio.
  # `small`: 500 steps (about 11 min per ratio on this 2-core CPU; docs/experiments/compression.md).
  c.steps = 500
  # Adam and its decays as ours' stage 2 (the paper's recipe: 1e-3, x0.1 at 40 % and 80 % of the steps).
  c.learning_rate = c.ours.stage2.train.learning_rate
  c.lr_decay_fractions = tuple(c.ours.stage2.train.lr_decay_fractions)
  c.batch_size = c.ours.stage1.data.batch_size
  # Agents of the training samples (vehicles, UAVs; the ego is the first vehicle), as in evaluation.
  c.train_agents = tuple(c.ours.vehicles_and_uavs)
  c.checkpoint_every = 250
  # XLA's optimisation passes for the compressors' train step (`train.xla_optimizations`).
  c.xla_optimizations = True
  if variant == "tiny":
    c.steps = 2
    c.xla_optimizations = False
    c.checkpoint_every = 2
    # The trained 1x control (channel-only form) and 64x (channel + stride 2): both compressor forms, two compiles.
    c.ratios = (1, 64)
  return c
