"""One process of `test_multihost.py`: `python tests/multihost_worker.py SIDE PROCESS_ID PORT DATA_DIR OUT`.

SIDE `single` is one process with 2 CPU devices; SIDE `pair` is one of two
processes with 1 CPU device each, joined through 127.0.0.1:PORT. Both train
the tiny stage 1 (global batch 2) and swap checkpoints:

  single  1. without coordinates, `initialize_distributed` refuses with a message
          2. 5 steps in OUT/single (checkpoints 3 and 5)
          3. steps 4-5 from pair's step-3 checkpoint, in OUT/single_from_pair
  pair    1. 3 steps in OUT/pair (checkpoint 3)
          2. steps 4-5 from single's step-3 checkpoint in OUT/pair_from_single;
             process 1 sends itself SIGTERM during step 4, both processes save
             step 4 and stop, then resume to 5
          3. evaluation refuses to run on two processes
          4. `gair_jax.train.main` on a fresh workdir; process 1 dies in step 2

Each process writes what it saw to OUT/result_<SIDE>_<PROCESS_ID>.json;
`OUT/<SIDE>.done` marks a finished step 1 (single: 2) for the other side.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import signal
import sys
import time

from absl import flags
from absl import logging
import jax
from jax.experimental import multihost_utils

from configs import eval as eval_config_lib
from configs import stage1
from gair_jax.evaluate import evaluate
from gair_jax.train import preemption
from gair_jax.train import train

SIDE, PROCESS_ID, PORT, DATA_DIR, OUT = (
  sys.argv[1],
  int(sys.argv[2]),
  sys.argv[3],
  sys.argv[4],
  pathlib.Path(sys.argv[5]),
)
REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
HEARTBEAT_SECONDS = 10
result: dict = {}


def save_result() -> None:
  (OUT / f"result_{SIDE}_{PROCESS_ID}.json").write_text(json.dumps(result, indent=1))


def wait_for(path: pathlib.Path, timeout: float = 600.0) -> None:
  deadline = time.monotonic() + timeout
  while not path.exists():
    if time.monotonic() > deadline:
      raise TimeoutError(f"{path} did not appear within {timeout} s")
    time.sleep(0.2)


def copy_workdir(source: pathlib.Path, target: pathlib.Path, drop_steps=()) -> None:
  """The other side's run folder at its step-3 checkpoint, without its logs."""
  shutil.copytree(source, target)
  (target / "metrics.jsonl").unlink()
  for step in drop_steps:
    shutil.rmtree(target / "checkpoints" / str(step))


logging.set_verbosity(logging.WARNING)
_real_global_batch = train.global_batch
# Set per phase: called with the number of the `global_batch` call (1 = train()'s shape probe, n + 1 = step n).
batch_hook = None
_calls = [0]


def _hooked_global_batch(local_batch, sharding):
  _calls[0] += 1
  if batch_hook is not None:
    batch_hook(_calls[0])
  return _real_global_batch(local_batch, sharding)


train.global_batch = _hooked_global_batch


def run(steps: int, workdir: pathlib.Path, hook=None) -> dict | None:
  """`train.train` of the tiny stage 1 for `steps` (checkpoints every 3) in `workdir`.

  Its decays sit at epochs (none so soon), not at fractions of the run (the configs' default), so a 3-step
  and a 5-step run share one schedule and either side can resume the other's checkpoint.
  """
  global batch_hook
  batch_hook, _calls[0] = hook, 0
  config = stage1.get_config("tiny")
  config.data.data_dir = DATA_DIR
  config.train.steps = steps
  config.train.lr_decay_fractions = ()
  config.train.checkpoint_every = 3
  config.train.checkpoint_minutes = 0.0
  config.train.heartbeat_timeout_seconds = HEARTBEAT_SECONDS
  if SIDE == "pair":
    config.train.coordinator_address = f"127.0.0.1:{PORT}"
    config.train.num_processes = 2
    config.train.process_id = PROCESS_ID
  return train.train(config, workdir)


def main_single() -> None:
  config = stage1.get_config("tiny")
  config.train.multihost = True
  try:
    train.initialize_distributed(config.train)
  except ValueError as e:
    result["missing_coordinator_error"] = str(e)
  run(5, OUT / "single")
  (OUT / "single.done").write_text("")
  wait_for(OUT / "pair.done")
  copy_workdir(OUT / "pair", OUT / "single_from_pair")
  run(5, OUT / "single_from_pair")
  result["devices"], result["processes"] = jax.device_count(), jax.process_count()


def main_pair() -> None:
  run(3, OUT / "pair")
  result["devices"], result["processes"] = jax.device_count(), jax.process_count()
  if PROCESS_ID == 0:
    (OUT / "pair.done").write_text("")
  wait_for(OUT / "single.done")
  if PROCESS_ID == 0:
    copy_workdir(OUT / "single", OUT / "pair_from_single", drop_steps=(5,))
  multihost_utils.sync_global_devices("copied")

  def sigterm_in_step_4(call):
    if PROCESS_ID == 1 and call == 2:  # a run resumed at step 3 calls it for the probe, then steps 4, 5
      os.kill(os.getpid(), signal.SIGTERM)

  try:
    run(5, OUT / "pair_from_single", hook=sigterm_in_step_4)
  except preemption.TrainingInterrupted as stopped:
    result["interrupted"] = {
      "step": stopped.step,
      "signal": stopped.signal_number,
      "exit_code": stopped.exit_code,
      "message": str(stopped),
    }
  run(5, OUT / "pair_from_single")

  eval_config = eval_config_lib.get_config("tiny")
  eval_config.data.data_dir = DATA_DIR
  try:
    evaluate.evaluate(eval_config, OUT / "pair")
  except RuntimeError as e:
    result["evaluate_error"] = str(e)
  save_result()

  def die_in_step_2(call):
    if PROCESS_ID == 1 and call == 3:
      result["died_at"] = time.time()
      save_result()
      os._exit(1)

  global batch_hook
  batch_hook, _calls[0] = die_in_step_2, 0
  # The command line of docs/multihost.md (config_flags reads the overrides from sys.argv).
  sys.argv = [
    "gair_jax/train",
    f"--config={REPO_ROOT / 'configs' / 'stage1.py'}:tiny",
    f"--workdir={OUT / 'pair_dies'}",
    f"--config.data.data_dir={DATA_DIR}",
    "--config.train.steps=50",
    f"--config.train.coordinator_address=127.0.0.1:{PORT}",
    "--config.train.num_processes=2",
    f"--config.train.process_id={PROCESS_ID}",
  ]
  train.define_flags()
  train.main(flags.FLAGS(sys.argv))
  result["main_returned"] = True


if __name__ == "__main__":
  if SIDE == "single":
    main_single()
  else:
    main_pair()
  save_result()
