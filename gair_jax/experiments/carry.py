"""An interrupted training carried to the next machine: its latest checkpoint kept beside the records.

A method whose training does not finish on one machine (a session ends, the
machine is lent for a few hours) would start again from step 0 on the next one,
whose workdir is new. When a study's training is stopped by a signal
(`gair_jax.train.preemption`: SIGTERM or Ctrl-C saves a checkpoint at the
current step), the study copies what resuming needs into
``RECORDS_DIR/unfinished/STUDY/METHOD/``:

  checkpoints/STEP/   the latest checkpoint (parameters, optimizer state, config)
  metrics.jsonl       the logged metrics so far (the loss curves continue)
  cost.json           the seconds spent so far (`training_logs.TrainingCost`)
  carry.json          step, training seconds spent so far, the experiment
                      config's sha256 it was made under

A study that is about to train the method in a workdir without a checkpoint
copies it back and the training resumes where it stopped; once the method is
recorded the carried copy is deleted. A carried run made under another
experiment config raises, naming the file.
"""

from __future__ import annotations

import json
import pathlib
import shutil

from gair_jax.train import training_logs

CARRY_FILE = "carry.json"
# What a training's workdir holds besides its checkpoints that its resumed run goes on from.
_RUN_FILES = ("metrics.jsonl", training_logs.COST_FILE)


def latest_checkpoint(train_dir) -> pathlib.Path | None:
  """The newest finished checkpoint under ``train_dir/checkpoints``; None when it has none."""
  train_dir = pathlib.Path(train_dir)
  steps = [p for p in (train_dir / "checkpoints").glob("*") if p.name.isdigit() and (p / "commit_success.txt").exists()]
  return max(steps, key=lambda p: int(p.name)) if steps else None


def save(train_dir, dest, seconds: float, config_sha256: str) -> pathlib.Path:
  """Copies ``train_dir``'s latest checkpoint, metrics and cost to ``dest`` (replacing it whole); returns ``dest``."""
  train_dir, dest = pathlib.Path(train_dir), pathlib.Path(dest)
  latest = latest_checkpoint(train_dir)
  if latest is None:
    raise FileNotFoundError(f"{train_dir / 'checkpoints'}: no finished checkpoint to carry")
  tmp = dest.with_name(dest.name + ".tmp")
  shutil.rmtree(tmp, ignore_errors=True)
  shutil.copytree(latest, tmp / "checkpoints" / latest.name)
  for name in _RUN_FILES:
    if (train_dir / name).exists():
      shutil.copy2(train_dir / name, tmp / name)
  carried = {"step": int(latest.name), "seconds": round(float(seconds), 1), "config_sha256": config_sha256}
  (tmp / CARRY_FILE).write_text(json.dumps(carried, indent=1) + "\n")
  shutil.rmtree(dest, ignore_errors=True)
  tmp.replace(dest)
  return dest


def restore(dest, train_dir, config_sha256: str) -> dict | None:
  """Copies a carried run from ``dest`` into ``train_dir`` when that has no checkpoint; returns its carry.json.

  None when nothing was carried or ``train_dir`` already holds a checkpoint
  (the workdir's own run goes on). ValueError naming the file when the run was
  carried under another experiment config.
  """
  dest, train_dir = pathlib.Path(dest), pathlib.Path(train_dir)
  if not (dest / CARRY_FILE).exists() or latest_checkpoint(train_dir) is not None:
    return None
  carried = json.loads((dest / CARRY_FILE).read_text())
  if carried.get("config_sha256") != config_sha256:
    raise ValueError(
      f"{dest / CARRY_FILE}: field config_sha256 is {carried.get('config_sha256')!r}, made under another "
      f"experiment config than today's ({config_sha256!r}); delete {dest} to train from the start"
    )
  shutil.copytree(dest / "checkpoints", train_dir / "checkpoints", dirs_exist_ok=True)
  for name in _RUN_FILES:
    if (dest / name).exists():
      shutil.copy2(dest / name, train_dir / name)
  return carried


def discard(dest) -> None:
  """Deletes a carried run (its method is recorded)."""
  shutil.rmtree(dest, ignore_errors=True)
