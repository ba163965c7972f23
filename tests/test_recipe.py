"""The paper's recipe is the default (docs/recipe.md): stage 1 on the team, Adam 1e-3, x0.1 at 40 % / 80 %, epochs."""

from __future__ import annotations

import pytest

from configs import common
from configs import demo
from configs import stage1
from configs import stage2
from configs.experiments import table2
from data_prep.synth import presets


@pytest.mark.parametrize("variant", common.VARIANTS)
def test_an_epoch_is_one_pass_over_the_presets_training_frames(variant):
  preset = presets.PRESETS[variant]
  assert common.TRAIN_FRAMES[variant] == preset.train_scenarios * preset.timestamps
  config = stage1.get_config(variant)
  assert config.train.steps_per_epoch == common.TRAIN_FRAMES[variant] // config.data.batch_size


@pytest.mark.parametrize("variant", ("full", "small"))
def test_stage_1_is_collaborative_v2v_on_the_papers_schedule(variant):
  for config in (stage1.get_config(variant), stage2.get_config(variant)):
    train = config.train
    assert (train.learning_rate, tuple(train.lr_decay_fractions), train.lr_decay_factor) == (1e-3, (0.4, 0.8), 0.1)
    assert train.steps == 0  # the length comes from the epochs
  assert stage1.get_config(variant).data.max_vehicles == 3
  assert stage1.get_config("full").train.epochs == 50


def test_small_trains_every_stage_the_same_epochs():
  config = demo.get_config("small")
  epochs = common.SMALL_EPOCHS
  assert config.stage1_steps == config.stage2_steps == epochs * (216 // 4)


def test_every_training_of_table_ii_has_the_same_epochs_and_optimizer():
  config = table2.get_config("small")
  ours = config.ours.stage1.train
  assert config.baseline_steps == config.ours.stage1_steps == config.ours.stage2_steps
  for name in table2.BASELINES:
    baseline = table2.baseline_config("small", name, config.baseline_steps)
    assert (baseline.data.max_vehicles, baseline.data.max_uavs) == (3, 2)
    assert baseline.train.steps == config.baseline_steps
    assert baseline.data.batch_size == config.ours.stage1.data.batch_size
    for field in ("learning_rate", "lr_decay_fractions", "lr_decay_factor", "steps_per_epoch"):
      assert baseline.train[field] == ours[field], (name, field)
  config.ours.stage2_steps += 1
  with pytest.raises(ValueError, match="same length"):
    table2.check_same_epochs(config)


def test_total_steps_needs_a_length():
  train = stage1.get_config("small").train
  assert common.total_steps(train) == train.epochs * train.steps_per_epoch
  train.steps_per_epoch = 0
  with pytest.raises(ValueError, match="steps_per_epoch"):
    common.total_steps(train)
