r"""Table V: the ablation of CDSC and SOPT, and the paper's figure of UAV BEV features before / after CDSC.

  python -m gair_jax.experiments ablation --workdir runs/experiments [--config configs/experiments/ablation.py[:tiny]]

Stage 2 from OpenCOOD-Air's stage-1 checkpoint (`WORKDIR/stage1`) with CDSC
on / off x SOPT on / off, each with ours' stage-2 config (batch, Adam rate and
decays, loss weights) and `stage2_steps` steps, then merged and evaluated with
3 V + 2 U on ours' test frames. When `stage2_steps` is ours' stage-2 length,
CDSC on + SOPT on is ours' stage 2 itself (`WORKDIR/stage2`, never
retrained); the other cells live in `WORKDIR/ablation/CELL/`. Built on
`configs/experiments/table2.py`'s `ours` block, so one workdir serves Table II
and this study and the main job runs once.
"""

from __future__ import annotations

import ml_collections

from configs.experiments import table2 as table2_config

# The cells of Table V, named by their switches (`model.use_cdsc`, `model.use_sopt`), in the paper's row order.
CELLS = ("cdsc0_sopt0", "cdsc0_sopt1", "cdsc1_sopt0", "cdsc1_sopt1")
OURS = "cdsc1_sopt1"  # OpenCOOD-Air's own stage 2 (WORKDIR/stage2)


def cell_name(use_cdsc: bool, use_sopt: bool) -> str:
  """`cdsc{0,1}_sopt{0,1}` of a pair of switches."""
  return f"cdsc{int(bool(use_cdsc))}_sopt{int(bool(use_sopt))}"


def parse_cell(name: str) -> tuple[bool, bool]:
  """`(use_cdsc, use_sopt)` of a cell name; ValueError naming `config.cells` for anything else."""
  if name not in CELLS:
    raise ValueError(f"configs/experiments/ablation.py: cell {name!r} (config.cells) is not one of {CELLS}")
  return name[4] == "1", name[-1] == "1"


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
  """`arg` is the variant: `small` (default) or `tiny` (CI: ours' tiny run and one more cell, 2 stage-2 steps, 2 frames)."""
  variant = arg or "small"
  c = ml_collections.ConfigDict()
  c.variant = variant
  # OpenCOOD-Air's main job (`configs/demo.py` through Table II's config): its stage 1 is every
  # cell's start, its stage-2 config (with `stage2_steps`) every cell's schedule, its `eval`
  # config with 3 V + 2 U (`vehicles_and_uavs`) every cell's test frames.
  c.ours = table2_config.get_config(variant).ours
  # The cells to run, of CELLS.
  c.cells = CELLS
  # Stage-2 steps of every cell; 0 = ours' (`ours.stage2_steps`), and then OURS is ours' own stage 2,
  # never trained here. Any other length trains OURS too, in WORKDIR/ablation/cdsc1_sopt1.
  # Every variant: ours' stage-2 length (the recipe's epochs, docs/recipe.md), so the CDSC + SOPT cell is ours'
  # own stage 2 and every cell has its budget (the records of the 1,200-step Table V are the old recipe's).
  c.stage2_steps = 0
  # The figure (WORKDIR/ablation_features.png): for the first `num_frames` test frames with UAV
  # slot `uav_slot` in range, the ego vehicle's BEV map, that UAV's encoder map (before CDSC) and
  # CDSC's output (ours' merged model), and the UAV map the fusion gets in cell `cdsc_off_cell`
  # ('' = leave that column out), all warped into the ego frame. `mode`: 'norm' (per-cell L2
  # norm over channels, each panel scaled to its 99th percentile) or 'pca' (the first 3
  # principal components of a frame's panels, one basis shared by them, as RGB).
  c.figure = ml_collections.ConfigDict()
  c.figure.num_frames = 3
  c.figure.uav_slot = 0
  c.figure.cdsc_off_cell = "cdsc0_sopt0"
  c.figure.mode = "norm"
  if variant == "tiny":
    # CI, within its time budget: one new cell, CDSC off + SOPT on (the new UAV path, and SOPT on
    # its map), and ours'. Training without SOPT is what stage 1 and the baselines do already; the
    # other two cells' models, losses and merges are checked in tests/test_ablation_switches.py.
    c.cells = ("cdsc0_sopt1", OURS)
    c.figure.num_frames = 1
    c.figure.cdsc_off_cell = "cdsc0_sopt1"
  return c
