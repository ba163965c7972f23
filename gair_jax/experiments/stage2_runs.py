"""A stage-2 variant of OpenCOOD-Air from ours' stage 1: train, merge, evaluate, each skipped when its output exists.

Table V (`ablation`: CDSC / SOPT switched off) and the validate-split model
selection (`selection`: other stage-2 lengths and loss weights) are both sets
of such variants beside ours' own stage 2.
"""

from __future__ import annotations

from collections.abc import Callable
import json
import pathlib
import time

import ml_collections

from gair_jax import demo as demo_lib
from gair_jax.evaluate import evaluate as evaluate_lib
from gair_jax.train import merge as merge_lib
from gair_jax.train import train as train_lib
from gair_jax.train import training_logs


def ours_stage2_config(ours: demo_lib.Demo) -> ml_collections.ConfigDict:
  """A copy of ours' stage-2 config (its steps, schedule, losses, data) that starts from ours' stage 1."""
  c = ml_collections.ConfigDict(ours.config.stage2.to_dict())
  c.data.data_dir = str(ours.tfds)
  c.train.steps = ours.config.stage2_steps
  c.stage1_workdir = str(ours.stage1_dir)
  return c


def run_dirs(base: pathlib.Path, combination: str) -> dict[str, pathlib.Path]:
  """The ``stage2``, ``merged`` and ``eval`` folders of a variant living in ``base``."""
  return {"stage2": base / "stage2", "merged": base / "merged", "eval": base / f"eval_{combination}"}


def train_merge_evaluate(
  label: str,
  stage2_config: ml_collections.ConfigDict,
  dirs: dict[str, pathlib.Path],
  eval_config: ml_collections.ConfigDict,
  record: dict,
  save_record: Callable[[], None],
) -> None:
  """Stage 2 (`stage2_config`, from its `stage1_workdir`), merge and evaluation of one variant.

  Each step is skipped when its output exists (a finished `train.steps` run,
  `merged/merge_done.json`, `eval/results.json`), so a rerun resumes. The
  seconds of the steps run are put in `record` (`stage2_seconds`,
  `eval_seconds`) and `save_record()` is called after each.
  """
  steps = int(stage2_config.train.steps)
  stage1_dir = pathlib.Path(stage2_config.stage1_workdir)
  if training_logs.trained_steps(dirs["stage2"]) != steps:
    print(f"[{label}] stage 2, {steps} steps from {stage1_dir}", flush=True)
    begin = time.perf_counter()
    train_lib.train(stage2_config, dirs["stage2"])
    record["stage2_seconds"] = round(time.perf_counter() - begin, 1)
    save_record()
  else:
    print(f"[{label}] stage 2 already done, skipped")
  if not (dirs["merged"] / "merge_done.json").exists():
    print(f"[{label}] merging", flush=True)
    merge_lib.merge(stage1_dir, dirs["stage2"], dirs["merged"])
    demo_lib.write_json(dirs["merged"] / "merge_done.json", {"stage1": str(stage1_dir), "stage2": str(dirs["stage2"])})
  if not (dirs["eval"] / "eval" / "results.json").exists():
    print(f"[{label}] evaluating on {eval_config.eval.split!r}", flush=True)
    begin = time.perf_counter()
    evaluate_lib.evaluate(eval_config, dirs["eval"])
    record["eval_seconds"] = round(time.perf_counter() - begin, 1)
    save_record()


def check_same_frames(rows: list[dict], what: str) -> None:
  """Raises unless every row was scored on the same frames (counts, and example lists / label digests where known).

  Each row has ``num_frames``, ``num_gt``, ``examples``, ``gt_sha256`` (None where
  the evaluation did not record it) and ``dirs['eval']``; `what` names the rows.
  """
  for key in ("num_frames", "num_gt", "examples", "gt_sha256"):
    seen = {json.dumps(r[key]): r["dirs"]["eval"] for r in rows if r[key] is not None}
    if len(seen) > 1:
      raise ValueError(
        f"{what} were evaluated on different frames ({key} differs between {sorted(seen.values())}); "
        "delete the stale eval folders (config.ours.eval changed since?) and run again to re-evaluate them"
      )
