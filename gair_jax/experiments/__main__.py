r"""`python -m gair_jax.experiments NAME --workdir DIR [--config configs/experiments/NAME.py[:tiny]]`."""

from __future__ import annotations

import importlib
import sys

from absl import app
from absl import flags
from absl import logging
from ml_collections import config_flags

from gair_jax import experiments
from gair_jax.train import preemption


def main(argv) -> None:
  if len(argv) != 2 or argv[1] not in experiments.EXPERIMENTS:
    raise app.UsageError(f"name one experiment of {experiments.EXPERIMENTS}, got {argv[1:]}")
  logging.set_verbosity(logging.WARNING)  # orbax logs every file it writes at INFO
  name = argv[1]
  config = flags.FLAGS.config
  if config is None:
    config = importlib.import_module(f"configs.experiments.{name}").get_config()
  try:
    path = importlib.import_module(f"gair_jax.experiments.{name}").run(config, flags.FLAGS.workdir)
  except preemption.TrainingInterrupted as stopped:  # the checkpoint is saved (and carried): say how to resume
    print(stopped, file=sys.stderr)
    sys.exit(stopped.exit_code)
  print(f"[{name}] {path}")


if __name__ == "__main__":
  config_flags.DEFINE_config_file(
    "config", None, "Experiment config (configs/experiments/NAME.py[:tiny]); default NAME's.", lock_config=True
  )
  flags.DEFINE_string("workdir", None, "Folder of every run and table of the experiment.", required=True)
  app.run(main)
