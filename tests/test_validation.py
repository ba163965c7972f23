"""Validation while training without training: config checks, the best-model rule, checkpoint choice, logs."""

from __future__ import annotations

import json

import jax.numpy as jnp
import numpy as np
import pytest

from configs import stage1 as stage1_config_lib
from configs import stage2 as stage2_config_lib
from gair_jax import checkpoint
from gair_jax.train import training_logs
from gair_jax.train import validation


def _validated(config_lib, **fields):
  config = config_lib.get_config("tiny")
  config.train.eval_every = 2
  for name, value in fields.items():
    config.train[name] = value
  return config


def test_check_config_accepts_stage1_and_names_the_field_otherwise():
  validation.check_config(_validated(stage1_config_lib))
  validation.check_config(stage2_config_lib.get_config("tiny"))  # off: nothing to check
  with pytest.raises(ValueError, match=r"train\.best_metric is 'bev_ap_0\.3'"):
    validation.check_config(_validated(stage1_config_lib, best_metric="bev_ap_0.3"))
  with pytest.raises(ValueError, match=r"train\.eval_frames is 0"):
    validation.check_config(_validated(stage1_config_lib, eval_frames=0))
  with pytest.raises(ValueError, match=r"data\.ego_kind is 'uav'.*after the merge"):
    validation.check_config(_validated(stage2_config_lib))
  synthetic = _validated(stage1_config_lib)
  synthetic.data.source = "synthetic"
  with pytest.raises(ValueError, match=r"data\.source is 'synthetic'"):
    validation.check_config(synthetic)


def test_a_new_best_must_beat_the_record_of_the_same_criterion():
  wanted = validation.criterion(_validated(stage1_config_lib))
  assert wanted == {"metric": "bev_ap_0.7", "split": "validate", "frames": 8}
  scores = {name: 0.25 for name in validation.METRICS}
  assert validation.is_better(scores, None, wanted)
  record = {**validation.best_record(scores, wanted), "step": 2}
  assert record["value"] == 0.25
  assert not validation.is_better(scores, record, wanted)  # a tie keeps the earlier step
  assert validation.is_better({**scores, "bev_ap_0.7": 0.3}, record, wanted)
  assert validation.is_better(scores, record, {**wanted, "frames": 16})  # another subset: the record says nothing


def test_model_dir_takes_best_only_where_it_holds_a_checkpoint(tmp_path):
  config = stage1_config_lib.get_config("tiny")
  assert checkpoint.model_dir(tmp_path) == tmp_path
  assert checkpoint.best_record(tmp_path) is None
  state = {"params": {"w": jnp.ones(3)}, "batch_stats": {}, "step": jnp.int32(6)}
  checkpoint.save_best(tmp_path, state, config, {"value": 0.5})
  checkpoint.save_best(tmp_path, state, config, {"value": 0.5, "again": True})  # a resumed run, same step
  assert checkpoint.model_dir(tmp_path) == tmp_path / checkpoint.BEST_SUBDIR
  assert checkpoint.model_dir(tmp_path, "latest") == tmp_path
  assert checkpoint.best_record(tmp_path) == {"value": 0.5, "again": True, "step": 6}
  variables, _, step = checkpoint.load_variables(checkpoint.model_dir(tmp_path))
  assert step == 6
  np.testing.assert_array_equal(variables["params"]["w"], np.ones(3))
  with pytest.raises(ValueError, match="'newest'"):
    checkpoint.model_dir(tmp_path, "newest")


def test_validation_lines_join_the_steps_training_line(tmp_path):
  log = training_logs.TrainingLog(tmp_path)
  log.write(2, {"total": 1.0})
  log.write(2, {"bev_ap_0.7": 0.5}, prefix=validation.PREFIX)
  log.write(2, {"total": 0.9})  # a resumed run logs the step again
  log.close()
  lines = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
  assert lines[1] == {"step": 2, "validate/bev_ap_0.7": 0.5}
  assert training_logs.read_metrics(tmp_path / "metrics.jsonl") == {2: {"total": 0.9, "validate/bev_ap_0.7": 0.5}}
