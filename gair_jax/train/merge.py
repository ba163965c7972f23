r"""Stage 3: the deployable ground-air model from a stage-1 and a stage-2 run.

  python -m gair_jax.merge --stage1 runs/stage1 --stage2 runs/stage2 --out runs/merged [--checkpoint latest]

The vehicle path (`veh_encoder`) and the fusion (`fusion`, `shrink`, `head`)
come from stage 1 (those that stage 2 trained rather than froze, from stage 2),
the UAV path (`uav_encoder`, and `cdsc` unless stage 2 ran with
`model.use_cdsc = False`) from stage 2; SOPT (training only) is dropped. DIR3 gets a model-only orbax checkpoint and its
config (`use_sopt = False`; data: vehicles as ego with `data.max_uavs` UAVs,
the paper's V = 3, U = 2 by default), loaded with
`gair_jax.checkpoint.load_model(DIR3)`; its forward fuses both agent kinds.
"""

from __future__ import annotations

from collections.abc import Sequence
import copy
import pathlib

from absl import app
from absl import flags
from absl import logging
import ml_collections

from gair_jax import checkpoint

FROM_STAGE1 = ("veh_encoder", "fusion", "shrink", "head")
FROM_STAGE2 = ("uav_encoder", "cdsc")  # `cdsc` only where stage 2 ran with it (`stage2_groups`)
# Model-config sections the stage-2 run must share with stage 1 (it trained against them).
SHARED_MODEL_SECTIONS = ("fusion", "shrink", "anchor", "targets", "veh_encoder")
# UAV slots of the merged model's data config: the paper's U = 2 (every config variant's `data.max_uavs`).
MERGED_MAX_UAVS = 2


def stage2_groups(model_config: ml_collections.ConfigDict) -> tuple[str, ...]:
  """The groups the merge takes from a stage-2 run of `model_config`: FROM_STAGE2, less `cdsc` when it ran without."""
  return tuple(g for g in FROM_STAGE2 if g != "cdsc" or model_config.use_cdsc)


def merged_config(
  config1: ml_collections.ConfigDict, config2: ml_collections.ConfigDict, stage1_dir: str, stage2_dir: str
) -> ml_collections.ConfigDict:
  """The merged model's config: stage 1's model and data, stage 2's UAV path, no SOPT."""
  for section in SHARED_MODEL_SECTIONS:
    section1, section2 = (
      checkpoint.without_unset(checkpoint.config_to_json(c.model[section])) for c in (config1, config2)
    )
    if section1 != section2:
      raise ValueError(
        f"{stage2_dir}: config.model.{section} differs from the stage-1 run's in {stage1_dir}; "
        f"stage 2 must be trained against the same fusion and head"
      )
  config = copy.deepcopy(config1)
  config.unlock()
  config.stage = 3
  config.merged_from = {"stage1": str(stage1_dir), "stage2": str(stage2_dir)}
  config.model.uav_encoder = copy.deepcopy(config2.model.uav_encoder)
  config.model.cdsc = copy.deepcopy(config2.model.cdsc)
  config.model.use_cdsc = config2.model.use_cdsc
  config.model.use_sopt = False
  config.data.ego_kind = "vehicle"
  config.data.max_uavs = MERGED_MAX_UAVS
  config.data.uav_final_dim = config2.data.uav_final_dim
  config.data.uav_label_z_range = config2.data.uav_label_z_range
  return config


def _take(variables: dict, groups: Sequence[str], where) -> dict:
  """The named groups of `variables` (every collection); raises naming `where` if one is missing."""
  missing = [g for g in groups if g not in variables["params"]]
  if missing:
    raise ValueError(
      f"{where}: the checkpoint has no parameter group(s) {missing} (it has {sorted(variables['params'])})"
    )
  return {c: {g: coll[g] for g in groups if g in coll} for c, coll in variables.items()}


def merge(stage1_dir, stage2_dir, out_dir, which: str = "best") -> dict:
  """Writes the merged checkpoint to `out_dir`; returns `{'groups': {name: source}, 'config': ...}`.

  `which` picks each run's model (`checkpoint.model_dir`): `'best'`, the run's best by its validation
  while training where it kept one (`DIR/best`), else its latest checkpoint; `'latest'`, the latest. The
  sources name the folders read.
  """
  stage1_dir = checkpoint.model_dir(stage1_dir, which)
  stage2_dir = checkpoint.model_dir(stage2_dir, which)
  variables1, config1, _ = checkpoint.load_variables(stage1_dir)
  variables2, config2, step2 = checkpoint.load_variables(stage2_dir)
  part1 = _take(variables1, FROM_STAGE1, stage1_dir)
  # Stage 1's groups that stage 2 trained too (a selection candidate trains `shrink` and `head`) come from stage 2.
  retrained = tuple(
    g for g in FROM_STAGE1 if g in variables2["params"] and g not in tuple(config2.train.get("frozen_modules", ()))
  )
  groups2 = stage2_groups(config2.model) + retrained
  part2 = _take(variables2, groups2, stage2_dir)
  variables = {c: {**part1.get(c, {}), **part2.get(c, {})} for c in ("params", "batch_stats")}
  config = merged_config(config1, config2, stage1_dir, stage2_dir)
  checkpoint.save_variables(out_dir, step2, variables, config)
  sources = {**{g: str(stage1_dir) for g in FROM_STAGE1}, **{g: str(stage2_dir) for g in groups2}}
  return {"groups": sources, "config": config}


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  logging.set_verbosity(logging.WARNING)  # orbax logs every file it writes at INFO
  result = merge(flags.FLAGS.stage1, flags.FLAGS.stage2, flags.FLAGS.out, flags.FLAGS.checkpoint)
  for group, source in result["groups"].items():
    print(f"{group:<12} from {source}")
  print(f"merged model written to {pathlib.Path(flags.FLAGS.out).absolute()}")


def define_flags() -> None:
  """The command's flags; only `python -m gair_jax.merge` defines them, so importing this module defines none."""
  flags.DEFINE_string("stage1", None, "Stage-1 workdir (vehicle path, fusion, head).")
  flags.DEFINE_string("stage2", None, "Stage-2 workdir (UAV encoder, CDSC).")
  flags.DEFINE_string("out", None, "Output dir of the merged model.")
  flags.DEFINE_enum(
    "checkpoint",
    "best",
    checkpoint.CHECKPOINT_CHOICES,
    "Which model of each run: best (by its validation while training, DIR/best, where it kept one; else the "
    "latest) or latest.",
  )
  flags.mark_flags_as_required(["stage1", "stage2", "out"])
