r"""Table III: the merged OpenCOOD-Air model with 1-3 vehicles x 0-2 UAVs, on the same frames and boxes.

  python -m gair_jax.experiments agents --workdir runs/experiments [--config configs/experiments/agents.py[:tiny]]

No training of its own: the model is the main job's merged one (`ours`, the
Table II config's block, so a workdir where `table2` or `gair_jax.demo` ran is
reused as it is). Every cell evaluates the same samples, 3 V + 2 U slots on
the frames whose default ego has 3 vehicles and 2 UAVs within
`data.comm_range` (`eval.require_agents`); a cell's team is its first V
vehicle slots (the ego first) and U UAV slots (nearest first), the others
masked out (`eval.senders`), so the labels, frames and compiled shapes are
those of the full team in every cell.
"""

from __future__ import annotations

import ml_collections

from configs.experiments import table2 as table2_config


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
  """`arg` is the variant: `small` (default) or `tiny` (CI: the Table II tiny model, 2 frames)."""
  variant = arg or "small"
  c = ml_collections.ConfigDict()
  c.variant = variant
  # The main job (configs/demo.py via Table II's block): data, stages, merge and the eval config of every cell.
  c.ours = table2_config.get_config(variant).ours
  # Rows (vehicles, the ego counted) and columns (UAVs) of the table.
  c.vehicles = (1, 2, 3)
  c.uavs = (0, 1, 2)
  # Also the rows of no vehicle: 1..max(uavs) UAVs fused in the ego vehicle's frame, without its features.
  c.uav_only = True
  # Frames evaluated: the ego has at least these (vehicles, uavs) within data.comm_range; also every cell's
  # slots and label team. Must cover max(vehicles), max(uavs).
  c.require_agents = (3, 2)
  return c
