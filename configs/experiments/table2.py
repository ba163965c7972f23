r"""Table II: OpenCOOD-Air against five V2V methods with UAVs as pseudo-vehicles.

  python -m gair_jax.experiments table2 --workdir runs/table2 [--config configs/experiments/table2.py[:tiny]]

One synthetic dataset (`ours.preset`) for every method. OpenCOOD-Air runs the
main job's two stages and merge (`configs/demo.py`); each baseline trains in
one stage on V + 2 U samples (the paper: "each UAV is treated as a
collaborative pseudo-vehicle"; V is ours' stage-1 vehicle count: 3, but 1 in
`small`, docs/baselines.md), its UAV images through the vehicle encoder's
weights (`model.uav_path = 'pseudo_vehicle'`). Every method gets the same
training budget: `baseline_steps` = ours' stage-1 + stage-2 steps, the same
batch and the same schedule (Adam, x0.1 decays at the same fractions); the base
learning rate is ours' times HEAL's ratio for the method (`LEARNING_RATE_SCALE`).
Every method is evaluated on the same test frames with 3 V + 2 U and with 3 V.
A finished method's row is recorded in `records_dir` and not run again.
"""

from __future__ import annotations

import ml_collections

from configs import demo
from configs import fusion as fusion_configs
from configs import stage1
from gair_jax.experiments import paper

# The paper's Table II, for `gair_jax/models/param_count.py` (its numbers live in gair_jax/experiments/paper.py).
PAPER = paper.TABLE2
BASELINES = ("heal", "v2vnet", "v2xvit", "cobevt", "where2comm")
# HEAL's camera yamls (hypes_yaml/opv2v/CameraOnly/) train V2VNet, V2X-ViT and CoBEVT at lr 1e-3, half
# the 2e-3 of its Pyramid Fusion (camera_pyramid.yaml), whose rate is ours'. Where2comm has no camera
# yaml there and keeps ours'. At ours' `small` rate (2e-3) V2VNet's ConvGRU gates saturated within 250
# steps and its fused output never learned; at 1e-3 it learned (docs/experiments/table2.md).
LEARNING_RATE_SCALE = {"v2vnet": 0.5, "v2xvit": 0.5, "cobevt": 0.5}
METHODS = ("opencood_air",) + BASELINES


def baseline_config(variant: str, name: str, steps: int) -> ml_collections.ConfigDict:
  """The one-stage training config of baseline ``name`` (one of BASELINES)."""
  if name not in BASELINES:
    raise ValueError(f"configs/experiments/table2.py: unknown baseline {name!r}; expected one of {BASELINES}")
  c = stage1.get_config(variant)
  # Vehicles as in ours' stage 1 of this variant (`small`: 1, ego-only; `full`, `tiny`: 3), plus 2 UAVs.
  c.data.max_uavs = 2
  c.model.uav_path = "pseudo_vehicle"
  c.model.use_sopt = False
  # Pseudo-vehicles share the vehicle encoder, so the UAV path uses the vehicle BEV grid
  # (its own depth range and z range, which reach the ground from 50 m, stay).
  c.model.uav_encoder.xbound = list(c.model.veh_encoder.xbound)
  c.model.uav_encoder.ybound = list(c.model.veh_encoder.ybound)
  if name != "heal":  # HEAL is Pyramid Fusion, ours, trained in one stage
    c.model.fusion = fusion_configs.fusion_config(
      name, variant, len(c.model.anchor.yaws_deg), c.model.targets.num_dir_bins
    )
  c.train.steps = steps
  c.train.learning_rate = c.train.learning_rate * LEARNING_RATE_SCALE.get(name, 1.0)
  return c


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
  """`arg` is the variant: `small` (default) or `tiny` (CI: a few steps per method)."""
  variant = arg or "small"
  c = ml_collections.ConfigDict()
  c.variant = variant
  c.ours = demo.get_config(variant)
  # The methods one command trains and evaluates (a subset, e.g. `--config.methods="('heal',)"`, runs
  # only those; the table lists every method that has a record).
  c.methods = METHODS
  # Where finished methods' rows are recorded (`gair_jax.experiments.records`; a relative path is
  # resolved from the repository root, wherever the command runs): committed with the code, so a
  # table whose trainings take several sessions is finished from the records. Empty: WORKDIR/records.
  c.records_dir = "results"
  # Agent combinations every method is evaluated with ('v2v2u': 3 V + 2 U, 'vehicles': 3 V).
  c.combinations = ("v2v2u", "vehicles")
  if variant == "tiny":  # CI: the plumbing of every method, a few steps each, 3 V + 2 U only
    c.ours.stage1_steps = 2
    c.ours.stage2_steps = 2
    c.ours.eval.eval.max_frames = 2
    c.ours.eval.eval.num_plot_frames = 0
    c.combinations = ("v2v2u",)
    c.records_dir = ""
  c.baseline_steps = c.ours.stage1_steps + c.ours.stage2_steps
  return c
