"""The selection candidates' switches (configs/experiments/selection.py): each changes what it names and nothing else.

CDSC's start (`model.cdsc.start`), the t_z calibration's Δz (`loss.tz_delta_z`),
SOPT's Δz in the training log, the merge of a stage 2 that trains `shrink` and
`head`, and the vehicle-ego stage-2 samples. Nothing here trains.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from configs import stage1 as stage1_config_lib
from configs import stage2 as stage2_config_lib
from configs.common import base_config
from configs.experiments import selection as selection_config
from gair_jax import checkpoint
from gair_jax import models
from gair_jax.data import pipeline as data_pipeline
from gair_jax.data import synthetic
from gair_jax.experiments import selection
from gair_jax.models import anchors as anchor_lib
from gair_jax.models import cdsc
from gair_jax.train import losses
from gair_jax.train import merge


def _cdsc_output(start: str, x):
  module = cdsc.CDSC(dim=8, num_blocks=1, out_channels=x.shape[-1], scale=2.0, start=start)
  variables = module.init(jax.random.key(0), x)
  return module.apply(variables, x)


def test_identity_cdsc_starts_as_the_rescale_and_random_does_not():
  x = jax.random.normal(jax.random.key(1), (2, 4, 4, 6))
  np.testing.assert_allclose(_cdsc_output("identity", x), cdsc.rescale(x, 2.0), atol=1e-6)
  assert not np.allclose(_cdsc_output("random", x), cdsc.rescale(x, 2.0), atol=1e-3)


def test_identity_cdsc_needs_equal_channels_and_a_known_start():
  x = jnp.zeros((1, 4, 4, 6))
  with pytest.raises(ValueError, match="cdsc.start='identity'"):
    cdsc.CDSC(dim=8, num_blocks=1, out_channels=5, scale=1.0, start="identity").init(jax.random.key(0), x)
  with pytest.raises(ValueError, match="cdsc.start"):
    cdsc.CDSC(dim=8, num_blocks=1, out_channels=6, scale=1.0, start="zero").init(jax.random.key(0), x)


def _offsets_batch():
  out = {"offset": jnp.array([[[1.0, 2.0, 40.0]], [[0.0, 0.0, 30.0]]])}
  batch = {
    "ego_kind": jnp.array([1, 0]),  # a UAV ego, then a vehicle ego
    "uav_offset_gt": jnp.array([[[3.0, 4.0, 48.15]], [[0.0, 0.0, 48.0]]]),
    "uav_mask": jnp.array([[True], [False]]),
  }
  return out, batch


def test_tz_delta_z_switch_picks_the_predicted_or_the_true_dz_for_uav_egos_only():
  out, batch = _offsets_batch()
  loss = base_config("tiny").loss
  np.testing.assert_allclose(losses.calibration_delta_z(out, batch, loss), [40.0, 0.0])
  loss.tz_delta_z = "true"
  np.testing.assert_allclose(losses.calibration_delta_z(out, batch, loss), [48.15, 0.0])
  loss.tz_delta_z = "oracle"
  with pytest.raises(ValueError, match="tz_delta_z"):
    losses.calibration_delta_z(out, batch, loss)


def test_sopt_dz_is_logged_over_the_present_uavs():
  out, batch = _offsets_batch()
  logged = losses.sopt_delta_z(out, batch)
  assert float(logged["sopt_dz"]) == pytest.approx(40.0) and float(logged["sopt_dz_true"]) == pytest.approx(48.15)
  assert losses.sopt_delta_z({}, batch) == {}
  assert stage2_config_lib.get_config("tiny").train.log_every_step_until == 300


def _init_shapes(model, batch):
  return jax.eval_shape(lambda b: model.init({"params": jax.random.key(0)}, b, train=False), batch)


def _filled(shapes, value: float):
  return jax.tree.map(lambda s: np.full(s.shape, value, s.dtype), shapes)


def test_merge_takes_shrink_and_head_from_a_stage_2_that_trained_them(tmp_path):
  config1 = stage1_config_lib.get_config("tiny")
  batch1 = synthetic.synthetic_batch(base_config("tiny"), 1, num_vehicles=1, num_uavs=0)
  checkpoint.save_variables(
    tmp_path / "s1", 4, _filled(_init_shapes(models.build_model(config1.model), batch1), 0.0), config1
  )
  config2 = stage2_config_lib.get_config("tiny")
  config2.train.frozen_modules = ("fusion",)  # the candidate `frozen_fusion_only`
  uav_config = base_config("tiny")
  uav_config.data.ego_kind = "uav"
  batch2 = synthetic.synthetic_batch(uav_config, 1, num_vehicles=0, num_uavs=1)
  checkpoint.save_variables(
    tmp_path / "s2", 2, _filled(_init_shapes(models.build_model(config2.model), batch2), 1.0), config2
  )
  result = merge.merge(tmp_path / "s1", tmp_path / "s2", tmp_path / "merged")
  assert {g: result["groups"][g] == str(tmp_path / "s2") for g in ("veh_encoder", "fusion", "shrink", "head")} == {
    "veh_encoder": False,
    "fusion": False,
    "shrink": True,
    "head": True,
  }
  _, variables, _ = checkpoint.load_model(tmp_path / "merged")
  assert all(np.all(x == 1.0) for x in jax.tree.leaves(variables["params"]["head"]))
  assert all(np.all(x == 0.0) for x in jax.tree.leaves(variables["params"]["fusion"]))


def _leaves(config) -> dict:
  return selection.flatten(config.to_dict())


def test_every_switch_changes_only_its_own_fields_of_ours_stage_2(tmp_path):
  study = selection.Selection(selection_config.get_config("small"), tmp_path)
  ours = _leaves(study.stage2_config(selection_config.DEFAULT))
  expected = {
    "vehicle_ego": {
      "data.ego_kind": ("uav", "vehicle"),
      "data.max_vehicles": (0, 3),
      "data.max_uavs": (1, 2),
      "data.train_require_agents": ((), (1, 1)),
      "train.frozen_modules": (("fusion", "shrink", "head"), ("veh_encoder", "fusion", "shrink", "head")),
    },
    "cdsc_identity": {"model.cdsc.start": ("random", "identity")},
    "tz_true_dz": {"loss.tz_delta_z": ("predicted", "true")},
    "frozen_fusion_only": {"train.frozen_modules": (("fusion", "shrink", "head"), ("fusion",))},
  }
  for name, changes in expected.items():
    theirs = _leaves(study.stage2_config(name))
    diff = {k: (ours[k], theirs[k]) for k in ours if ours[k] != theirs[k]}
    assert {k: tuple(map(_tuple, v)) for k, v in diff.items()} == changes, name
  # Every switch is checked here, and every one is a candidate of `small` (tiny runs only some of them).
  assert set(expected) == set(selection_config.SWITCHES) <= set(selection_config.get_config("small").candidates)


def _tuple(value):
  return tuple(value) if isinstance(value, (list, tuple)) else value


def test_a_candidate_with_its_own_stage_1_changes_the_grid_of_both_stages_and_its_evaluation(tmp_path):
  study = selection.Selection(selection_config.get_config("small"), tmp_path)
  study.check()  # every candidate's fields exist in each config it changes
  name = "bev_grid_04"
  grid = [-25.6, 25.6, 0.4]
  own = study.dirs(name)["stage1"]
  assert (
    own == tmp_path / "selection" / name / "stage1" and study.dirs("cdsc_identity")["stage1"] == study.ours.stage1_dir
  )
  assert study.has_stage1_row(name) and study.has_stage1_row("default") and not study.has_stage1_row("cdsc_identity")
  # Its stage 1 is ours' (data, length, schedule) with the grids changed, and nothing else.
  ours1 = _leaves(study.ours.stage_config(study.ours.config.stage1, study.ours.config.stage1_steps))
  theirs1 = _leaves(study.stage1_config(name))
  assert {k: theirs1[k] for k in ours1 if ours1[k] != theirs1[k]} == {
    f"model.{enc}.{axis}": grid for enc in ("veh_encoder", "uav_encoder") for axis in ("xbound", "ybound")
  }
  # Its stage 2 starts from that stage 1 on the same grid; both evaluations (merged and stage 1 alone) build it.
  stage2 = study.stage2_config(name)
  assert stage2.stage1_workdir == str(own) and list(stage2.model.veh_encoder.xbound) == grid
  assert list(study.eval_config(name).model.veh_encoder.xbound) == grid
  stage1_eval = study.stage1_eval_config(name)
  assert list(stage1_eval.model.uav_encoder.ybound) == grid and stage1_eval.eval.checkpoint_dir == str(own)
  assert (stage1_eval.data.max_vehicles, stage1_eval.data.max_uavs) == (3, 0) and stage1_eval.eval.split == "validate"
  assert study.stage2_config("tz_true_dz").stage1_workdir == str(study.ours.stage1_dir)
  assert list(study.eval_config("tz_true_dz").model.veh_encoder.xbound) == [-25.6, 25.6, 0.8]
  # The 0.4 m grid doubles the head's grid on each axis against ours' 0.8 m.
  anchors = {
    tuple(c.model.veh_encoder.xbound): anchor_lib.make_anchors(c.model)
    for c in (study.stage1_config("default"), study.stage1_config(name))
  }
  assert anchors[tuple(grid)].shape[:2] == (128, 128) and anchors[(-25.6, 25.6, 0.8)].shape[:2] == (64, 64)


def test_a_stage_1_only_change_reaches_the_candidates_stage_1_and_nothing_after_it(tmp_path):
  study = selection.Selection(selection_config.get_config("small"), tmp_path)
  name = "bev_rotation_45"
  ours1 = _leaves(study.stage1_config(selection_config.DEFAULT))
  theirs1 = _leaves(study.stage1_config(name))
  assert {k: (ours1.get(k), theirs1[k]) for k in theirs1 if ours1.get(k) != theirs1[k]} == {
    "data.bev_rotation_deg": (None, 45.0)
  }
  # Stage 2 starts from the candidate's own stage 1 and is otherwise ours'; the evaluation is ours'.
  ours2, theirs2 = _leaves(study.stage2_config(selection_config.DEFAULT)), _leaves(study.stage2_config(name))
  assert {k for k in ours2 if ours2[k] != theirs2[k]} == {"stage1_workdir"}
  assert theirs2["stage1_workdir"] == str(tmp_path / "selection" / name / "stage1")
  assert _leaves(study.eval_config(name)) == _leaves(study.eval_config(selection_config.DEFAULT)) | {
    "eval.checkpoint_dir": str(tmp_path / "selection" / name / "merged")
  }
  assert study.listed_changes(name) == {"stage1.data.bev_rotation_deg": 45.0} and not study.changes_nothing(name)


def test_a_stage_1_only_change_without_an_own_stage_1_is_refused(tmp_path):
  config = selection_config.get_config("small")
  config.candidates = {
    selection_config.DEFAULT: {},
    "lost": {selection_config.STAGE1_ONLY: {"data": {"bev_rotation_deg": 45.0}}},
  }
  with pytest.raises(ValueError, match="lost.stage1_only changes a stage 1"):
    selection.Selection(config, tmp_path)


def test_a_train_world_changes_only_the_data_both_trainings_read(tmp_path):
  study = selection.Selection(selection_config.get_config("small"), tmp_path)
  name = "train_scenarios_288"
  own_tfds = str(tmp_path / "selection" / name / "tfds")
  ours1, theirs1 = _leaves(study.stage1_config(selection_config.DEFAULT)), _leaves(study.stage1_config(name))
  assert {k: (ours1[k], theirs1[k]) for k in ours1 if ours1[k] != theirs1[k]} == {
    "data.data_dir": (str(tmp_path / "tfds"), own_tfds)
  }
  ours2, theirs2 = _leaves(study.stage2_config(selection_config.DEFAULT)), _leaves(study.stage2_config(name))
  assert {k for k in ours2 if ours2[k] != theirs2[k]} == {"stage1_workdir", "data.data_dir"}
  assert theirs2["data.data_dir"] == own_tfds and theirs2["stage1_workdir"] == str(study.dirs(name)["stage1"])
  # Scored on ours' validate split: both evaluations read ours' build.
  assert study.eval_config(name).data.data_dir == study.stage1_eval_config(name).data.data_dir == str(tmp_path / "tfds")
  assert study.listed_changes(name) == {"train_world.train_scenarios": 288} and not study.changes_nothing(name)


@pytest.mark.parametrize(
  ("world", "message"),
  [({"uav_altitude": 40.0}, r"\['uav_altitude'\] would change the scenes"), ({"train_scenarios": 2}, "fewer than")],
)
def test_a_train_world_that_would_not_hold_ours_is_refused(tmp_path, world, message):
  config = selection_config.get_config("tiny")
  config.candidates = {selection_config.DEFAULT: {}, "bad": {selection_config.TRAIN_WORLD: world}}
  with pytest.raises(ValueError, match=rf"config.candidates.bad.train_world.*{message}"):
    selection.Selection(config, tmp_path)


@pytest.mark.slow
def test_a_train_world_holds_ours_train_scenarios_byte_for_byte_and_more(tiny_raw, tmp_path):
  config = selection_config.get_config("tiny")
  config.candidates = {selection_config.DEFAULT: {}, "more": {selection_config.TRAIN_WORLD: {"train_scenarios": 4}}}
  study = selection.Selection(config, tmp_path)
  record, saved = {}, []
  study.prepare_train_world("more", record, lambda: saved.append(dict(record)))
  raw = tmp_path / "selection" / "more" / "raw"
  ours = sorted((tiny_raw / "train").iterdir())
  theirs = sorted((raw / "train").iterdir())
  assert len(ours) == 3 and [p.name for p in theirs[:3]] == [p.name for p in ours] and len(theirs) == 4
  assert sorted(p.name for p in raw.iterdir()) == ["generate_stats.json", "train"]  # no validate or test scenes
  for mine, their in zip(ours, theirs[:3]):
    files = sorted(f.relative_to(mine) for f in mine.rglob("*") if f.is_file())
    assert len(files) > 20 and all(
      (mine / f).read_bytes() == (their / f).read_bytes() for f in files if f.name != "data_protocol.yaml"
    ), mine.name
    # The scenario's record of the preset names the train split's size, and only that differs.
    protocol = (their / "data_protocol.yaml").read_text().replace("train_scenarios: 4", "train_scenarios: 3")
    assert protocol == (mine / "data_protocol.yaml").read_text()
  assert len(data_pipeline.open_split(study.train_data_dir("more"), "train")) == 4 * 5  # scenarios x timestamps
  assert record["generate_seconds"] > 0 and record["build_seconds"] > 0 and saved[-1] == record
  study.prepare_train_world("more", record, lambda: saved.append(None))  # finished: nothing is generated or built again
  assert sorted((raw / "train").iterdir()) == theirs
  assert None not in saved
