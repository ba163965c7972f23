r"""Table II: OpenCOOD-Air against five V2V methods with UAVs as pseudo-vehicles.

  python -m gair_jax.experiments table2 --workdir runs/table2 [--config configs/experiments/table2.py[:tiny]]

One synthetic dataset (`ours.preset`) for every method, one recipe
(docs/recipe.md): every training is `epochs` passes over the training frames
(ours' stage 1, ours' stage 2 and each baseline alike; `small`:
`common.SMALL_EPOCHS`), with the same batch, Adam at ours' 1e-3 and the x0.1
decays at 40 % and 80 %. OpenCOOD-Air runs the main job's two stages and merge
(`configs/demo.py`); each baseline trains in one stage on the team it is
tested on, 3 V + 2 U samples (the paper: "each UAV is treated as a
collaborative pseudo-vehicle"), its UAV images through the vehicle encoder's
weights (`model.uav_path = 'pseudo_vehicle'`). Every method is evaluated on the
same test frames with 3 V + 2 U and with 3 V. A finished method's row is
recorded in `records_dir` and not run again.
"""

from __future__ import annotations

import ml_collections

from configs import common
from configs import demo
from configs import fusion as fusion_configs
from configs import stage1
from gair_jax.experiments import paper

# The paper's Table II, for `gair_jax/models/param_count.py` (its numbers live in gair_jax/experiments/paper.py).
PAPER = paper.TABLE2
BASELINES = ("heal", "v2vnet", "v2xvit", "cobevt", "where2comm")
METHODS = ("opencood_air",) + BASELINES


def baseline_config(variant: str, name: str, steps: int) -> ml_collections.ConfigDict:
  """The one-stage training config of baseline ``name`` (one of BASELINES)."""
  if name not in BASELINES:
    raise ValueError(f"configs/experiments/table2.py: unknown baseline {name!r}; expected one of {BASELINES}")
  c = stage1.get_config(variant)
  # The team it is tested on: ours' stage-1 vehicles (3) plus 2 UAVs as pseudo-vehicles.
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
  # Ours' optimizer and schedule rule (Adam 1e-3, x0.1 at 40 % / 80 %; HEAL's camera yamls give V2VNet,
  # V2X-ViT and CoBEVT this 1e-3 too), for `steps` = the same epochs as each of ours' stages.
  c.train.steps = steps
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
  # Every training's length (ours' two stages and each baseline): the same epochs, one pass = the training
  # frames // batch (`common.total_steps`), so each baseline trains as many steps as each of ours' stages.
  c.epochs = int(c.ours.stage1.train.epochs)
  if variant == "tiny":  # CI: the plumbing of every method, the tiny demo's 2 steps each, 3 V + 2 U only
    c.ours.eval.max_frames = 2
    c.ours.eval.num_plot_frames = 0
    c.combinations = ("v2v2u",)
    c.records_dir = ""
  c.baseline_steps = c.ours.stage1_steps
  check_same_epochs(c)
  return c


def check_same_epochs(c: ml_collections.ConfigDict) -> None:
  """Raises unless ours' two stages and the baselines train the same number of steps (the same epochs)."""
  lengths = {"ours.stage1_steps": c.ours.stage1_steps, "ours.stage2_steps": c.ours.stage2_steps}
  lengths["baseline_steps"] = c.baseline_steps
  if len(set(lengths.values())) > 1:
    raise ValueError(f"configs/experiments/table2.py: every training of Table II has the same length, got {lengths}")
  if c.variant != "tiny" and c.ours.stage1_steps != common.total_steps(c.ours.stage1.train):
    raise ValueError(
      f"configs/experiments/table2.py: ours.stage1_steps={c.ours.stage1_steps} is not {c.epochs} epochs "
      f"({common.total_steps(c.ours.stage1.train)} steps)"
    )
