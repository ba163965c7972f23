"""The feature compressor of Table IV, training from a finished run and gradients of the trainable groups only.

The compressor module runs on small random maps; the whole model (tiny
config) is traced with `jax.eval_shape` / lowered without compiling, except
one forward that compiles once with XLA's backend optimisations off.
"""

from __future__ import annotations

from flax import traverse_util
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from configs import common
from configs import stage1 as stage1_config_lib
from gair_jax import agents
from gair_jax import checkpoint
from gair_jax import models
from gair_jax import xla_options
from gair_jax.data import synthetic
from gair_jax.models import compressor
from gair_jax.train import losses
from gair_jax.train import train
from gair_jax.train import train_state
from gair_jax.train import warm_start

FAST_COMPILE = xla_options.RUN_ONCE_COMPILER_OPTIONS
MERGED_GROUPS = ("veh_encoder", "uav_encoder", "cdsc", "fusion", "shrink", "head")


def _features(b=2, n=3, h=8, w=8, c=16, seed=0):
  return jax.random.normal(jax.random.key(seed), (b, n, h, w, c))


# ------------------------------------------------------------------ message shapes


def test_message_shape_divides_channels_then_resolution():
  assert compressor.message_shape(32, 32, 16, 4) == (32, 32, 4)
  assert compressor.message_shape(32, 32, 16, 16) == (32, 32, 1)
  assert compressor.message_shape(64, 64, 32, 64, stride=2) == (32, 32, 2)
  assert compressor.smallest_stride(64, 64) == 1  # the paper's HEAL-sized C: one channel
  assert compressor.smallest_stride(32, 64) == 2 and compressor.smallest_stride(16, 64) == 2
  with pytest.raises(ValueError, match=r"compression_ratio=64 .*C=32.*smallest stride that reaches it is 2"):
    compressor.message_shape(64, 64, 32, 64)
  with pytest.raises(ValueError, match="compression_ratio must be a positive integer"):
    compressor.message_shape(64, 64, 32, 0)
  with pytest.raises(ValueError, match="compression_stride=3 does not divide"):
    compressor.message_shape(64, 64, 32, 8, stride=3)


def test_ego_slots_follow_the_ego_kind():
  ego_kind = jnp.array([agents.VEHICLE, agents.UAV])
  np.testing.assert_array_equal(
    compressor.ego_slots(ego_kind, 2, 2), [[True, False, False, False], [False, False, True, False]]
  )
  np.testing.assert_array_equal(compressor.ego_slots(jnp.array([agents.UAV]), 0, 1), [[True]])


# ------------------------------------------------------------------ the module


@pytest.mark.parametrize("ratio,stride,message", [(4, 1, (8, 8, 4)), (64, 2, (4, 4, 1))])
def test_compressor_restores_sent_maps_and_passes_the_rest_through(ratio, stride, message):
  features = _features()
  send = jnp.array([[False, True, False], [False, True, True]])  # slot 0: ego; (0, 2): padded
  module = compressor.NaiveCompressor(ratio, stride, use_running_average=False)
  variables = jax.jit(module.init)(jax.random.key(1), features, send)
  assert variables["params"]["encoder"]["conv"]["kernel"].shape == (3, 3, 16, message[2])
  apply = jax.jit(lambda v, x: module.apply(v, x, send, mutable=["batch_stats", "intermediates"]))
  out, state = apply(variables, features)
  assert out.shape == features.shape
  (sent,) = state["intermediates"]["message"]
  assert sent.shape == (2 * 3,) + message
  keep = ~np.asarray(send)
  np.testing.assert_array_equal(np.asarray(out)[keep], np.asarray(features)[keep])
  assert not np.allclose(np.asarray(out)[np.asarray(send)], np.asarray(features)[np.asarray(send)])
  assert np.all(np.asarray(out)[np.asarray(send)] >= 0)  # the decoder ends in a ReLU

  # Batch statistics come from the sent maps only: what the ego or a padded slot holds changes nothing.
  other = features.at[:, 0].set(100.0).at[0, 2].set(-50.0)
  out_other, state_other = apply(variables, other)
  np.testing.assert_allclose(np.asarray(out_other)[np.asarray(send)], np.asarray(out)[np.asarray(send)], atol=1e-5)
  jax.tree.map(
    lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6),
    state_other["batch_stats"],
    state["batch_stats"],
  )


# ------------------------------------------------------------------ in the model


def _model_config(ratio=1, stride=1):
  cfg = common.base_config("tiny").model
  cfg.compression_ratio, cfg.compression_stride = ratio, stride
  cfg.use_sopt = False
  return cfg


def _batch(veh_mask=(True, True), uav_mask=(True,)):
  config = common.base_config("tiny")
  batch = synthetic.synthetic_batch(config, 1, num_vehicles=len(veh_mask), num_uavs=len(uav_mask))
  batch["veh_mask"] = np.asarray([veh_mask], bool)
  batch["uav_mask"] = np.asarray([uav_mask], bool)
  return batch


def _param_shapes(model_config, batch):
  model = models.build_model(model_config)
  shapes = jax.eval_shape(lambda b: model.init({"params": jax.random.key(0)}, b, train=False), batch)
  return jax.tree.map(lambda s: s.shape, shapes)


def test_ratio_1_is_todays_model_and_older_checkpoints_read_as_ratio_1():
  cfg = _model_config()
  assert common.base_config("tiny").model.compression_ratio == 1
  batch = _batch()
  shapes = _param_shapes(cfg, batch)
  assert set(shapes["params"]) == set(MERGED_GROUPS)
  # A run written before the field existed rebuilds with ratio 1: the same tree.
  old = common.base_config("tiny")
  del old.model["compression_ratio"]
  del old.model["compression_stride"]
  filled = checkpoint.with_model_defaults(old)
  assert filled.model.compression_ratio == 1 and filled.model.compression_stride == 1
  filled.model.use_sopt = False
  assert _param_shapes(filled.model, batch) == shapes


def test_compressor_group_and_errors_name_the_field():
  batch = _batch()
  shapes = _param_shapes(_model_config(4), batch)
  assert set(shapes["params"]) == set(MERGED_GROUPS) | {"compressor"}
  assert shapes["params"]["compressor"]["encoder"]["conv"]["kernel"] == (3, 3, 16, 4)
  assert set(shapes["batch_stats"]["compressor"]) == {"encoder", "decoder0", "decoder1"}
  assert _param_shapes(_model_config(64, 2), batch)["params"]["compressor"]["decoder_up"]["kernel"] == (2, 2, 1, 16)
  with pytest.raises(ValueError, match=r"compression_ratio=64 with compression_stride=1"):
    _param_shapes(_model_config(64), batch)
  # Table IV's control: the compressor at ratio 1 sends all C channels at full resolution.
  control = _model_config()
  control.compressor_at_ratio_1 = True
  assert _param_shapes(control, batch)["params"]["compressor"]["encoder"]["conv"]["kernel"] == (3, 3, 16, 16)


@pytest.mark.slow
def test_model_compresses_collaborators_only():
  """Same variables with and without the compressor: equal outputs when only the ego is valid, else not."""
  ego_only, team = _batch((True, False), (False,)), _batch((True, True), (True,))
  plain = models.build_model(_model_config())
  compressed = models.build_model(_model_config(4))
  init = jax.jit(lambda b: compressed.init({"params": jax.random.key(0)}, b, train=False))
  variables = init.lower(team).compile(FAST_COMPILE)(team)
  without = {c: {k: v for k, v in tree.items() if k != "compressor"} for c, tree in variables.items()}

  def both(v, w, b):
    return plain.apply(w, b, train=False)["cls_logits"], compressed.apply(v, b, train=False)["cls_logits"]

  run = jax.jit(both).lower(variables, without, team).compile(FAST_COMPILE)
  a, b = run(variables, without, ego_only)
  np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-5, atol=1e-6)
  a, b = run(variables, without, team)
  assert not np.allclose(np.asarray(b), np.asarray(a), atol=1e-4)


# ------------------------------------------------------------------ training


def test_from_run_copies_shared_groups_and_keeps_new_ones_fresh():
  fresh = {
    "params": {"enc": {"w": np.zeros(3)}, "new": {"w": np.ones(2)}},
    "batch_stats": {"enc": {"mean": np.zeros(3)}},
  }
  run = {
    "params": {"enc": {"w": np.arange(3.0)}, "sopt": {"w": np.ones(1)}},
    "batch_stats": {"enc": {"mean": np.full(3, 5.0)}},
  }
  out, report = warm_start.from_run(fresh, run, "RUN")
  np.testing.assert_array_equal(out["params"]["enc"]["w"], [0.0, 1.0, 2.0])
  np.testing.assert_array_equal(out["batch_stats"]["enc"]["mean"], [5.0] * 3)
  np.testing.assert_array_equal(out["params"]["new"]["w"], [1.0, 1.0])
  assert "sopt" not in out["params"]
  assert report == {"copied_from_init_workdir": ["enc"], "fresh": ["new"]}
  run["params"]["enc"]["w"] = np.zeros(4)
  with pytest.raises(ValueError, match=r"RUN: group 'enc' does not fit the model: params/enc/w: \(3,\) vs \(4,\)"):
    warm_start.from_run(fresh, run, "RUN")


def test_init_workdir_errors_name_the_fields(tmp_path):
  config = stage1_config_lib.get_config("tiny")
  assert config.train.init_workdir == "" and train.load_init(config) is None
  config.train.init_workdir = str(tmp_path / "missing")
  with pytest.raises(FileNotFoundError, match=r"config\.train\.init_workdir=.*missing.*holds no finished run"):
    train.load_init(config)
  config.stage1_workdir = "runs/stage1"
  with pytest.raises(ValueError, match=r"init_workdir=.* and config\.stage1_workdir=.* are both set"):
    train.load_init(config)


def test_grad_of_trainable_gives_frozen_groups_zeros():
  params = {"a": {"w": jnp.arange(3.0)}, "b": {"w": jnp.ones(3)}}
  loss = lambda p, x: (jnp.sum(p["a"]["w"] * p["b"]["w"] * x), None)
  grads, _ = train_state.grad_of_trainable(loss, ("b",))(params, 2.0)
  np.testing.assert_array_equal(grads["a"]["w"], [2.0, 2.0, 2.0])
  np.testing.assert_array_equal(grads["b"]["w"], [0.0, 0.0, 0.0])
  full, _ = train_state.grad_of_trainable(loss, ())(params, 2.0)
  np.testing.assert_array_equal(full["b"]["w"], [0.0, 2.0, 4.0])


def _flops(lowered) -> float:
  analysis = lowered.cost_analysis()
  return float((analysis[0] if isinstance(analysis, (list, tuple)) else analysis)["flops"])


@pytest.mark.slow
def test_frozen_encoders_cost_no_backward():
  """The loss gradient of the compressor alone has far fewer FLOPs than the gradient of every group (lowered HLO)."""
  model_config = _model_config(4)
  frozen = MERGED_GROUPS
  loss_config = common.base_config("tiny").loss
  batch = _batch()
  model_frozen, model_all = models.build_model(model_config, frozen), models.build_model(model_config)
  variables = jax.eval_shape(lambda b: model_all.init({"params": jax.random.key(0)}, b, train=False), batch)

  def loss_fn(model):
    def fn(params, batch_stats, batch):
      out, _ = model.apply({"params": params, "batch_stats": batch_stats}, batch, train=True, mutable=["batch_stats"])
      return losses.compute_losses(out, batch, model_config, loss_config)["total"], None

    return fn

  def flops(model, frozen_groups):
    grad_fn = train_state.grad_of_trainable(loss_fn(model), frozen_groups)
    lowered = jax.jit(grad_fn).lower(variables["params"], variables["batch_stats"], batch)
    return _flops(lowered)

  forward = jax.jit(loss_fn(model_frozen)).lower(variables["params"], variables["batch_stats"], batch)
  forward_flops = _flops(forward)
  compressor_only, everything = flops(model_frozen, frozen), flops(model_all, ())
  # Every group's gradient costs about 3 forwards; the compressor's alone adds only the backward of the
  # fusion, shrink and head (input gradients) and of the compressor itself.
  assert everything > 2.5 * forward_flops
  assert compressor_only < 0.6 * everything, (compressor_only, everything, forward_flops)
  flat = traverse_util.flatten_dict(variables["params"])
  assert any(k[0] == "compressor" for k in flat)
