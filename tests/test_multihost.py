"""Two processes on 127.0.0.1 (1 CPU device each) train as one process with 2 devices.

The three processes of `multihost_worker.py` run once per session (module
fixture): `single` (1 process, 2 forced CPU devices) and the `pair` (2
processes joined by jax.distributed with gloo collectives). They train the
tiny stage 1 and resume from each other's checkpoints; the pair also stops on
a SIGTERM to one process, refuses to evaluate, and loses a process. Each test
reads one part of what they left.
"""

from __future__ import annotations

import json
import os
import pathlib
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from gair_jax.train import training_logs

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
WORKER = pathlib.Path(__file__).with_name("multihost_worker.py")
TIMEOUT_SECONDS = 900
# Variables through which JAX would detect a cluster; none may leak into the workers.
_CLUSTER_VARIABLES = ("SLURM_", "OMPI_", "PMI_", "KUBERNETES_", "JAX_COORDINATOR", "TPU_")


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


@pytest.fixture(scope="module")
def workers(tiny_tfds, tmp_path_factory):
  """Runs the 3 worker processes to the end; returns `(out_dir, {name: (returncode, log, exit time)})`."""
  out = tmp_path_factory.mktemp("multihost")
  port = str(_free_port())
  base_env = {k: v for k, v in os.environ.items() if not k.startswith(_CLUSTER_VARIABLES)}
  # Both sides compile with the same reduced XLA optimisation (a third of the compile time here).
  base_env.update(
    JAX_PLATFORMS="cpu", PYTHONPATH=str(REPO_ROOT), PYTHONUNBUFFERED="1", JAX_DISABLE_MOST_OPTIMIZATIONS="1"
  )
  procs = {}
  for name, side, process_id, devices in (
    ("single", "single", 0, 2),
    ("pair_0", "pair", 0, 1),
    ("pair_1", "pair", 1, 1),
  ):
    env = dict(base_env, XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}")
    log = open(out / f"{name}.log", "w")
    procs[name] = (
      subprocess.Popen(
        [sys.executable, str(WORKER), side, str(process_id), port, str(tiny_tfds), str(out)],
        env=env,
        cwd=REPO_ROOT,
        stdout=log,
        stderr=subprocess.STDOUT,
      ),
      log,
    )
  ended = {}
  deadline = time.monotonic() + TIMEOUT_SECONDS
  try:
    while len(ended) < len(procs) and time.monotonic() < deadline:
      for name, (proc, log) in procs.items():
        if name not in ended and proc.poll() is not None:
          ended[name] = time.time()
          log.close()
      time.sleep(0.2)
  finally:
    for proc, _ in procs.values():
      if proc.poll() is None:
        proc.kill()
  outcome = {
    name: (proc.returncode, (out / f"{name}.log").read_text(), ended.get(name)) for name, (proc, _) in procs.items()
  }
  assert len(ended) == len(procs), f"workers still running after {TIMEOUT_SECONDS} s: " + "\n".join(
    f"--- {name}\n{log[-3000:]}" for name, (_, log, _) in outcome.items()
  )
  return out, outcome


def _result(out, name) -> dict:
  path = out / f"result_{name}.json"
  assert path.exists(), f"{path.name} missing"
  return json.loads(path.read_text())


def _losses(workdir) -> dict[int, dict[str, float]]:
  return training_logs.read_metrics(workdir / "metrics.jsonl")


def _assert_same_losses(got: dict, want: dict, steps) -> None:
  for step in steps:
    assert step in got and step in want, (step, sorted(got), sorted(want))
    for name in ("total", "cls", "reg", "dir", "depth_veh", "occ_0", "grad_norm"):
      np.testing.assert_allclose(got[step][name], want[step][name], rtol=1e-5, atol=1e-7, err_msg=f"step {step} {name}")


@pytest.mark.slow
def test_workers_ran(workers):
  out, outcome = workers
  assert outcome["single"][0] == 0, outcome["single"][1][-3000:]
  for process_id in (0, 1):
    result = _result(out, f"pair_{process_id}")
    assert result["devices"] == 2 and result["processes"] == 2
  single = _result(out, "single_0")
  assert single["devices"] == 2 and single["processes"] == 1


@pytest.mark.slow
def test_two_processes_train_as_one_process_with_two_devices(workers):
  out, _ = workers
  single, pair = _losses(out / "single"), _losses(out / "pair")
  assert sorted(single) == [1, 2, 3, 4, 5] and sorted(pair) == [1, 2, 3]
  _assert_same_losses(pair, single, steps=[1, 2, 3])
  assert single[1]["total"] != single[3]["total"]


@pytest.mark.slow
def test_each_side_resumes_from_the_others_checkpoint(workers):
  out, _ = workers
  single = _losses(out / "single")  # uninterrupted 1 .. 5
  single_from_pair, pair_from_single = _losses(out / "single_from_pair"), _losses(out / "pair_from_single")
  assert sorted(single_from_pair) == [4, 5] and sorted(pair_from_single) == [4, 5]
  _assert_same_losses(single_from_pair, single, steps=[4, 5])
  _assert_same_losses(pair_from_single, single, steps=[4, 5])


@pytest.mark.slow
def test_sigterm_to_one_process_stops_both_at_the_same_saved_step(workers):
  out, _ = workers
  for process_id, signal_number in ((0, None), (1, 15)):
    stopped = _result(out, f"pair_{process_id}")["interrupted"]
    assert stopped["step"] == 4 and stopped["signal"] == signal_number and stopped["exit_code"] == 143
    assert "saved checkpoint 4" in stopped["message"]
  assert "SIGTERM" in _result(out, "pair_1")["interrupted"]["message"]
  steps = sorted(int(p.name) for p in (out / "pair_from_single" / "checkpoints").iterdir() if p.name.isdigit())
  assert steps == [4, 5]


@pytest.mark.slow
def test_evaluation_refuses_several_processes(workers):
  out, _ = workers
  for process_id in (0, 1):
    message = _result(out, f"pair_{process_id}")["evaluate_error"]
    assert f"process {process_id} of 2" in message and "python -m gair_jax.evaluate" in message


@pytest.mark.slow
def test_missing_coordinator_names_the_config_fields(workers):
  out, _ = workers
  message = _result(out, "single_0")["missing_coordinator_error"]
  assert "coordinator_address should be defined" in message
  for field in ("train.coordinator_address", "train.num_processes", "train.process_id", "JAX_COORDINATOR_ADDRESS"):
    assert field in message


@pytest.mark.slow
def test_a_dead_peer_ends_the_other_process_with_a_message(workers):
  out, outcome = workers
  died_at = _result(out, "pair_1")["died_at"]
  assert outcome["pair_1"][0] == 1
  returncode, log, ended = outcome["pair_0"]
  assert returncode == 3, log[-3000:]
  assert "process 0 of 2: step 2 failed" in log and "start the same command on every host again" in log
  assert "main_returned" not in _result(out, "pair_0")
  # Not a speed check: a hang would last until the fixture's timeout (JAX's own shutdown barrier waits 5 min).
  assert ended - died_at < 120.0, f"process 0 ended {ended - died_at:.1f} s after its peer died"
