r"""The spread over seeds: Table II's headline pair trained and tested again with other seeds.

  python -m gair_jax.experiments seeds --workdir runs/experiments [--config configs/experiments/seeds.py[:tiny]]

The Table II config (`configs/experiments/table2.py`) plus `runs`, the
(world seed, training seed) pairs. The world seed is the synthetic dataset's
(`ours.seed`: other towns, traffic and scenarios, every split); the training
seed is every training's (`ours.stage1.seed`, `ours.stage2.seed` and the
baselines': parameter initialisation, dropout, sample order). Run (0, 0) is
Table II itself (the workdir's root and its records); every other run is a
Table II of `methods` in `WORKDIR/seeds/wW_tT/` with its own records
(`RECORDS_DIR/seeds/wW_tT/`), and a run of world 0 reads the root's dataset.

Cost on `small`: each run other than (0, 0) trains ours' two stages and HEAL
(Table II's budget: 1,620 steps each), and a run of another world generates
and builds its dataset first (about 5 minutes on 2 cores: `small`'s generation 3.6 min and build 83 s on world v3).
"""

from __future__ import annotations

import ml_collections

from configs.experiments import table2 as table2_config


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
  """`arg` is the variant: `small` (default) or `tiny` (CI: one extra run, of another world and training seed)."""
  variant = arg or "small"
  # variant, ours, records_dir, combinations, baseline_steps: Table II's (run (0, 0) is Table II).
  c = table2_config.get_config(variant)
  # The methods every run trains and evaluates: the paper's closest pair (71 vs 67 BEV AP@0.7).
  c.methods = ("opencood_air", "heal")
  # (world seed, training seed) of each run; (0, 0) is Table II's own. Two world seeds and two training
  # seeds, each varied alone from Table II's run.
  c.runs = ((0, 0), (0, 1), (1, 0))
  if variant == "tiny":
    c.runs = ((0, 0), (1, 1))
  return c
