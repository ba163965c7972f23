"""A training's cost (`training_logs.TrainingCost`): summed over the processes that ran it, reset by a fresh start."""

from __future__ import annotations

import json

import pytest

from gair_jax.train import training_logs


@pytest.fixture
def clock(monkeypatch):
  """Wall and CPU clocks that move only when the test says: `clock["wall"] += s`."""
  now = {"wall": 1000.0, "cpu": 50.0}
  monkeypatch.setattr(training_logs.time, "time", lambda: now["wall"])
  monkeypatch.setattr(training_logs.time, "process_time", lambda: now["cpu"])
  return now


def test_a_resumed_process_adds_its_seconds_to_the_earlier_ones(tmp_path, clock):
  first = training_logs.TrainingCost(tmp_path, resuming=False)
  clock["wall"] += 100.0
  clock["cpu"] += 150.0
  assert first.save() == {"wall_seconds": 100.0, "cpu_seconds": 150.0, "processes": 1}
  clock["wall"] += 900.0  # stopped after its last save: not counted
  second = training_logs.TrainingCost(tmp_path, resuming=True)
  clock["wall"] += 10.0
  clock["cpu"] += 20.0
  second.save()
  assert json.loads((tmp_path / training_logs.COST_FILE).read_text()) == {
    "wall_seconds": 110.0,
    "cpu_seconds": 170.0,
    "processes": 2,
  }
  restarted = training_logs.TrainingCost(tmp_path, resuming=False)  # from step 0: the earlier run is gone
  clock["cpu"] += 1.0
  assert restarted.totals() == {"wall_seconds": 0.0, "cpu_seconds": 1.0, "processes": 1}
  silent = training_logs.TrainingCost(tmp_path / "other", resuming=False, enabled=False)  # not process 0
  assert silent.save()["processes"] == 1 and not (tmp_path / "other").exists()


def test_a_bad_cost_file_names_the_file_and_the_field(tmp_path, clock):
  path = tmp_path / training_logs.COST_FILE
  path.write_text(json.dumps({"wall_seconds": 1.0, "cpu_seconds": "many", "processes": 1}))
  with pytest.raises(ValueError, match=r"cost\.json: field 'cpu_seconds' is 'many'"):
    training_logs.TrainingCost(tmp_path, resuming=True)
  path.write_text("{")
  with pytest.raises(ValueError, match=r"cost\.json: not JSON"):
    training_logs.read_cost(tmp_path)
  assert training_logs.read_cost(tmp_path / "none") == {"wall_seconds": 0, "cpu_seconds": 0, "processes": 0}
