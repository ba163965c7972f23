r"""The altitude study (beyond the paper): Table II's models tested on UAVs flying lower and higher than trained.

  python -m gair_jax.experiments altitude --workdir runs/experiments [--config configs/experiments/altitude.py[:tiny]]

The Table II config (`configs/experiments/table2.py`) plus the sweep. Ours
(the merged model) and HEAL, trained on the main dataset (UAVs at the preset's
`uav_altitude`, 50 m), are tested on the same test scenes and frames
regenerated with every UAV at each of `altitudes` (`uav_altitude = A`,
`uav_altitude_spread = 0`, the main dataset's seed, the test split only:
`WORKDIR/altitude/test_A/`). A third model, ours' stage 2 retrained from ours'
stage 1 on the training split regenerated with UAVs at `range_altitude` ±
`range_spread` (`WORKDIR/altitude/train_range/`), merged, is tested at every
altitude too. Every regenerated test split is labelled with the main test
split's labels (the objects the team sees at the default altitude,
docs/experiments/altitude.md).

Cost on `small` (world v3, 2 cores: the whole preset, 192 scenarios, renders
in 3.6 minutes and builds in 83 s): each altitude's test split is 96 scenarios
x 3 frames (215 s of rendering summed over the 2 workers at 50 m), the range
training split 72 x 3 frames; then ours' stage 2 (Table II's length) and
3 x 5 evaluations (about 75 s each). The models are Table II's (trained
through `Table2` where missing).
"""

from __future__ import annotations

import ml_collections

from configs.experiments import table2 as table2_config


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
  """`arg` is the variant: `small` (default) or `tiny` (CI: two altitudes)."""
  variant = arg or "small"
  # variant, ours, methods, combinations, baseline_steps: Table II's (its runs are this study's models).
  c = table2_config.get_config(variant)
  # The UAVs' altitude (m above the ground) of each regenerated test split; it must hold the preset's
  # default altitude (50 m), which every paired difference is taken to.
  c.altitudes = (30.0, 40.0, 50.0, 60.0, 70.0)
  # The Table II methods tested at every altitude (ours: the merged model; a baseline: its one-stage run).
  c.methods = ("opencood_air", "heal")
  # Ours' stage 2 retrained on UAVs whose altitude is U(range_altitude - range_spread, + range_spread) per
  # UAV and scenario: 40-60 m.
  c.range_altitude = 50.0
  c.range_spread = 10.0
  if variant == "tiny":
    c.altitudes = (40.0, 50.0)
  return c
