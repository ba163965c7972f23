r"""The pose-noise figure: AP of every Table II method against Gaussian pose noise of std sigma.

  python -m gair_jax.experiments pose_noise --workdir runs/experiments [--config configs/experiments/pose_noise.py[:tiny]]

The Table II config (`configs/experiments/table2.py`) plus the sweep: the
methods are Table II's (trained through `Table2` where missing, so a workdir
where `table2` ran trains nothing), each evaluated with 3 V + 2 U on the same
test frames, with noise N(0, sigma^2) on the x, y (m) and yaw (degrees) of
every collaborator's pose the model sees (`data.pose_noise_pos_std` =
`data.pose_noise_yaw_std` = sigma, as the paper sets both; labels stay
clean), for each noise seed (the eval config's `seed`). A given (sigma, seed)
draws the same noise for every method.
"""

from __future__ import annotations

import ml_collections

from configs.experiments import table2 as table2_config


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
  """`arg` is the variant: `small` (default) or `tiny` (CI: sigma 0 and 0.6, 2 seeds, 2 frames)."""
  variant = arg or "small"
  # variant, ours, methods, combinations, baseline_steps: Table II's (its runs are this study's models).
  c = table2_config.get_config(variant)
  # Noise levels: metres on x, y and degrees on yaw alike. 0 is evaluated once (no draws, seeds agree).
  c.sigmas = tuple(round(0.1 * i, 1) for i in range(7))
  # Noise seeds (the eval config's `seed`, which in evaluation seeds nothing but the pose noise).
  c.seeds = (0, 1, 2)
  # Frames evaluated: the ego has at least these (vehicles, uavs) within data.comm_range, so every
  # sample holds the full 3 V + 2 U team (`eval.require_agents`).
  c.require_agents = (3, 2)
  if variant == "tiny":
    c.sigmas = (0.0, 0.6)
    c.seeds = (0, 1)
  return c
