"""SIGTERM / SIGINT during training save the current step and stop; checkpoints by wall time.

The signals are real: `os.kill` on this process from inside the training loop
(`train.global_batch`, called once as train()'s shape probe, then once per
step). Every run uses the tiny stage-1 config, so the jitted step compiles once.
"""

from __future__ import annotations

import json
import os
import signal

from flax import traverse_util
import jax
import numpy as np
import pytest

from configs import stage1 as stage1_config_lib
from gair_jax import checkpoint
from gair_jax.train import preemption
from gair_jax.train import train

STEPS = 4


def _tiny(data_dir, **train_fields):
  config = stage1_config_lib.get_config("tiny")
  config.data.data_dir = str(data_dir)
  config.train.steps = STEPS
  config.train.checkpoint_every = 1000
  for name, value in train_fields.items():
    config.train[name] = value
  return config


def _losses(workdir) -> list[dict]:
  return [json.loads(line) for line in (workdir / "metrics.jsonl").read_text().splitlines()]


def _checkpoint_steps(workdir) -> list[int]:
  return checkpoint.make_manager(workdir).all_steps()


def _signal_at_call(monkeypatch, signal_number: int, call: int) -> None:
  """Sends `signal_number` to this process during the `call`-th `train.global_batch`."""
  real, calls = train.global_batch, []

  def global_batch(local_batch, sharding):
    calls.append(None)
    if len(calls) == call:
      os.kill(os.getpid(), signal_number)
    return real(local_batch, sharding)

  monkeypatch.setattr(train, "global_batch", global_batch)


@pytest.fixture(scope="module")
def uninterrupted(tiny_tfds, tmp_path_factory):
  """STEPS steps with a wall-time checkpoint after every step (checkpoint_minutes ~ 0, max_to_keep 2)."""
  workdir = tmp_path_factory.mktemp("uninterrupted")
  train.train(_tiny(tiny_tfds, checkpoint_minutes=1e-9), workdir)
  return workdir


@pytest.mark.slow
def test_checkpoints_by_wall_time(uninterrupted):
  # checkpoint_every=1000 saves only the last step; the clock saved step 3 as well.
  assert _checkpoint_steps(uninterrupted) == [STEPS - 1, STEPS]
  with pytest.raises(ValueError, match="checkpoint_minutes"):
    preemption.CheckpointClock(-1.0)


@pytest.mark.slow
def test_sigterm_saves_the_current_step_and_resume_matches(uninterrupted, tiny_tfds, tmp_path, monkeypatch):
  config = _tiny(tiny_tfds)
  before = signal.getsignal(signal.SIGTERM)  # what the session had (other tests' libraries may set one)
  _signal_at_call(monkeypatch, signal.SIGTERM, call=3)  # during step 2
  with pytest.raises(preemption.TrainingInterrupted, match=r"SIGTERM after step 2; saved checkpoint 2") as info:
    train.train(config, tmp_path)
  assert info.value.step == 2 and info.value.exit_code == 128 + signal.SIGTERM
  assert _checkpoint_steps(tmp_path) == [2]
  assert signal.getsignal(signal.SIGTERM) == before  # the run's handler is gone with the run
  assert not (tmp_path / "summary.json").exists()

  monkeypatch.undo()
  summary = train.train(config, tmp_path)
  assert summary["steps"] == STEPS and _checkpoint_steps(tmp_path) == [2, STEPS]
  assert summary["processes"] == 2  # the cost of both processes (wall_seconds, cpu_seconds) is the summary's
  want, got = _losses(uninterrupted), _losses(tmp_path)
  assert [r["step"] for r in got] == list(range(1, STEPS + 1))
  for want_row, got_row in zip(want, got):
    for name, value in want_row.items():
      np.testing.assert_allclose(got_row[name], value, rtol=1e-5, atol=1e-7, err_msg=f"step {want_row['step']} {name}")
  want_vars = traverse_util.flatten_dict(checkpoint.load_variables(uninterrupted)[0], sep="/")
  got_vars = traverse_util.flatten_dict(checkpoint.load_variables(tmp_path)[0], sep="/")
  for path, value in want_vars.items():
    np.testing.assert_allclose(got_vars[path], value, rtol=1e-5, atol=1e-7, err_msg=path)


@pytest.mark.slow
def test_sigint_saves_the_current_step(tiny_tfds, tmp_path, monkeypatch):
  before = signal.getsignal(signal.SIGINT)  # what the session had (other tests' libraries may set one)
  _signal_at_call(monkeypatch, signal.SIGINT, call=2)  # during step 1
  with pytest.raises(preemption.TrainingInterrupted, match=r"SIGINT after step 1") as info:
    train.train(_tiny(tiny_tfds), tmp_path)
  assert info.value.exit_code == 128 + signal.SIGINT
  assert _checkpoint_steps(tmp_path) == [1]
  assert signal.getsignal(signal.SIGINT) == before  # the run's handler is gone with the run
  assert [r["step"] for r in _losses(tmp_path)] == [1]


def test_a_second_signal_stops_at_once():
  with preemption.StopRequests() as stop:
    os.kill(os.getpid(), signal.SIGTERM)
    assert stop.requested and stop.signal_number == signal.SIGTERM
    with pytest.raises(KeyboardInterrupt, match="second SIGTERM"):
      os.kill(os.getpid(), signal.SIGTERM)
  assert jax.process_count() == 1 and preemption.agree((True, False)) == (True, False)
