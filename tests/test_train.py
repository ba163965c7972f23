"""End-to-end tests of the two training stages, resume, data parallelism and the merge.

Every in-process test uses the one `tiny` config of each stage (batch 2), so
the jitted init / step of each stage compiles once per session
(`train.compiled_for` caches them). The multi-device check runs in two
subprocesses (1 and 4 forced CPU devices) started early and collected last.

Those two subprocesses swap ReLU for the smooth `softplus(4 x) / 4`: a
data-parallel program rounds differently (global BatchNorm statistics and
gradients are all-reduced from per-device partial sums), and a ReLU whose
input sits within that ~1e-6 noise of 0 flips its gradient mask, which moves
the gradients of the weights upstream of it by ~1 % of their largest entry
(measured: one flipped unit of 131k in `shrink/conv1` moves the gradient at
the shrink input by 4 %). With the kinks smoothed, any remaining difference
is a real data-parallel error, not this amplified float noise.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import subprocess
import sys

import chex
from flax import traverse_util
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
import pytest

from configs import stage1 as stage1_config_lib
from configs import stage2 as stage2_config_lib
from gair_jax import checkpoint
from gair_jax import data as data_lib
from gair_jax.train import losses
from gair_jax.train import merge
from gair_jax.train import train
from gair_jax.train import train_state
from gair_jax.train import training_logs
from gair_jax.train import validation

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
STAGE1_STEPS = 4
FROZEN = ("fusion", "shrink", "head")

# One step from the stage-1 checkpoint on one global batch of 4; writes loss and variables.
_DEVICE_SCRIPT = r"""
import sys
import jax, numpy as np, optax
import flax.linen as nn
from flax import traverse_util
nn.relu = lambda x: jax.nn.softplus(4.0 * x) / 4.0  # smooth kinks: see the module docstring
from configs import stage1
from gair_jax import checkpoint
from gair_jax.train import train, train_state
data_dir, stage1_dir, out_path = sys.argv[1:4]
config = stage1.get_config("tiny")
config.data.data_dir = data_dir
config.data.batch_size = 4
mesh = train.make_mesh()
dataset, num_samples = train.training_dataset(config)
steps_per_epoch, _ = train_state.resolve_schedule_steps(config.train, num_samples, 4)
compiled = train.compiled_for(config, mesh)
rate = train.learning_rate(train_state.learning_rate_schedule(config.train, steps_per_epoch), 0)
batch = train.global_batch(next(iter(dataset)), compiled.batch_sharding)
variables = jax.device_put(checkpoint.load_variables(stage1_dir)[0], compiled.replicated)
state = {**variables, "opt_state": compiled.opt_init(variables["params"]),
         "step": jax.device_put(np.int32(0), compiled.replicated)}
state, metrics = compiled.step(state, batch, rate)
adam, = [s for s in jax.tree.leaves(state["opt_state"], is_leaf=lambda s: isinstance(s, optax.ScaleByAdamState))
         if isinstance(s, optax.ScaleByAdamState)]
flat = traverse_util.flatten_dict({"params": state["params"], "batch_stats": state["batch_stats"],
                                   "grad": jax.tree.map(lambda m: m / 0.1, adam.mu)}, sep="/")
np.savez(out_path, devices=jax.device_count(), total=np.asarray(metrics["total"]),
         **{k: np.asarray(v) for k, v in flat.items()})
"""


def _tiny(config_lib, data_dir, **train_fields):
  config = config_lib.get_config("tiny")
  config.data.data_dir = str(data_dir)
  for name, value in train_fields.items():
    config.train[name] = value
  return config


def _first_batch(config, compiled):
  dataset, _ = train.training_dataset(config)
  return train.global_batch(next(data_lib.iterate(dataset)), compiled.batch_sharding)


def _flat(tree) -> dict:
  return traverse_util.flatten_dict(jax.device_get(tree), sep="/")


def _bits(x) -> bytes:
  return np.ascontiguousarray(np.asarray(x)).tobytes()


@pytest.fixture(scope="module")
def stage1_run(tiny_tfds, tmp_path_factory):
  """An uninterrupted stage-1 run of STAGE1_STEPS steps (checkpoints every 2), its decays by epoch (none so soon).

  Decays at fractions of the run (the configs' default) would sit elsewhere in a shorter run, which the
  resume test uses as a "killed" run of the same schedule.
  """
  workdir = tmp_path_factory.mktemp("stage1")
  config = _tiny(stage1_config_lib, tiny_tfds, steps=STAGE1_STEPS, checkpoint_every=2, lr_decay_fractions=())
  return config, workdir, train.train(config, workdir)


@pytest.fixture(scope="module")
def validated_stage1_run(tiny_tfds, stage1_run, tmp_path_factory):
  """The stage-1 run validated every 2 steps on 4 frames (the same train step as `stage1_run`)."""
  workdir = tmp_path_factory.mktemp("validated_stage1")
  config = _tiny(stage1_config_lib, tiny_tfds, steps=STAGE1_STEPS, checkpoint_every=2, eval_every=2, eval_frames=4)
  return config, workdir, train.train(config, workdir)


@pytest.fixture(scope="module")
def device_runs(tiny_tfds, stage1_run, tmp_path_factory):
  """Starts the 1- and 4-device subprocesses; yields a function that waits for their outputs."""
  out = tmp_path_factory.mktemp("devices")
  procs = {}
  for n in (1, 4):
    env = dict(
      os.environ,
      XLA_FLAGS=f"--xla_force_host_platform_device_count={n}",
      JAX_PLATFORMS="cpu",
      PYTHONPATH=str(REPO_ROOT),
    )
    procs[n] = subprocess.Popen(
      [sys.executable, "-c", _DEVICE_SCRIPT, str(tiny_tfds), str(stage1_run[1]), str(out / f"{n}.npz")],
      env=env,
      cwd=REPO_ROOT,
      stdout=subprocess.PIPE,
      stderr=subprocess.STDOUT,
      text=True,
    )

  def results():
    loaded = {}
    for n, proc in procs.items():
      log, _ = proc.communicate(timeout=900)
      assert proc.returncode == 0, f"{n}-device run failed:\n{log[-3000:]}"
      loaded[n] = dict(np.load(out / f"{n}.npz"))
    return loaded

  yield results
  for proc in procs.values():
    if proc.poll() is None:
      proc.kill()


@pytest.fixture(scope="module")
def stage2_run(tiny_tfds, stage1_run, device_runs, tmp_path_factory):
  """Two stage-2 steps from the stage-1 run (starts after the device subprocesses)."""
  workdir = tmp_path_factory.mktemp("stage2")
  config = _tiny(stage2_config_lib, tiny_tfds, steps=2, checkpoint_every=2)
  config.stage1_workdir = str(stage1_run[1])
  return config, workdir, train.train(config, workdir)


@pytest.mark.slow
def test_stage1_writes_logs_checkpoints_and_summary(stage1_run):
  _, workdir, summary = stage1_run
  saved = json.loads((workdir / "summary.json").read_text())
  assert saved["steps"] == STAGE1_STEPS and saved["checkpoint_step"] == STAGE1_STEPS
  assert {r["name"] for r in saved["parameter_groups"]} == {"veh_encoder", "fusion", "shrink", "head"}
  assert all(r["status"] == "trainable" and r["count"] > 0 for r in saved["parameter_groups"])
  final = saved["final_metrics"]
  assert {"cls", "reg", "dir", "occ_0", "depth_veh", "total", "lr", "grad_norm"} <= set(final)
  assert "offset" not in final
  assert np.isclose(
    final["total"], sum(v for k, v in final.items() if k not in ("total", "lr", "grad_norm")), rtol=1e-5
  )
  assert (workdir / "loss_curves.png").stat().st_size > 0
  assert list((workdir / "tb").iterdir())
  assert sorted(p.name for p in (workdir / "checkpoints").iterdir() if p.name.isdigit()) == ["2", "4"]
  assert summary == saved


@pytest.mark.slow
def test_resumed_run_matches_uninterrupted_run(stage1_run, tmp_path):
  config, full_dir, _ = stage1_run
  half = _tiny(
    stage1_config_lib, config.data.data_dir, steps=STAGE1_STEPS // 2, checkpoint_every=2, lr_decay_fractions=()
  )
  train.train(half, tmp_path)  # the "killed" run: its process state is gone after this
  resumed = train.train(config, tmp_path)
  assert resumed["steps"] == STAGE1_STEPS
  full_vars, _, _ = checkpoint.load_variables(full_dir)
  resumed_vars, _, _ = checkpoint.load_variables(tmp_path)
  chex.assert_trees_all_close(resumed_vars, full_vars, rtol=1e-5, atol=1e-7)
  full_log = [json.loads(x) for x in (full_dir / "metrics.jsonl").read_text().splitlines()]
  resumed_log = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
  assert [r["step"] for r in resumed_log] == [1, 2, 3, 4]
  for want, got in zip(full_log[2:], resumed_log[2:]):
    for name, value in want.items():
      np.testing.assert_allclose(got[name], value, rtol=1e-5, atol=1e-7, err_msg=f"step {want['step']} {name}")


@pytest.mark.slow
def test_one_batch_overfits(stage1_run):
  config, _, summary = stage1_run
  compiled = train.compiled_for(config, train.make_mesh())
  batch = _first_batch(config, compiled)
  variables, _ = train.initial_variables(compiled, config, batch)
  state = {
    **variables,
    "opt_state": compiled.opt_init(variables["params"]),
    "step": jax.device_put(np.int32(0), compiled.replicated),
  }
  watched = ("total", "reg", "occ_0")
  first, last = None, None
  rate = train.learning_rate(train_state.learning_rate_schedule(config.train, summary["steps_per_epoch"]), 0)
  for _ in range(300):
    state, metrics = compiled.step(state, batch, rate)
    last = {k: float(metrics[k]) for k in watched}
    first = first or last
    if all(last[k] <= 0.2 * first[k] for k in watched):
      break
  for name in watched:
    assert last[name] <= 0.2 * first[name], (name, first, last)


@pytest.mark.slow
def test_non_finite_loss_stops_and_keeps_last_good_checkpoint(stage1_run, tmp_path, monkeypatch):
  config, _, summary = stage1_run
  compiled = train.compiled_for(config, train.make_mesh())  # the one train() uses
  real_step = compiled.step

  def nan_images_at_step_3(state, batch, learning_rate):
    if int(state["step"]) == 2:  # the state after step 2 goes into step 3
      batch = {**batch, "veh_images": jnp.full_like(batch["veh_images"], jnp.nan)}
    return real_step(state, batch, learning_rate)

  monkeypatch.setattr(compiled, "step", nan_images_at_step_3)
  with pytest.raises(FloatingPointError, match=r"at step 3 .*last good checkpoint is step 2"):
    train.train(config, tmp_path)
  manager = checkpoint.make_manager(tmp_path)
  assert manager.all_steps() == [2]
  variables, _, _ = checkpoint.load_variables(tmp_path)
  assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(variables))


def test_stage2_requires_a_stage1_checkpoint(tiny_tfds, tmp_path):
  config = _tiny(stage2_config_lib, tiny_tfds)
  config.stage1_workdir = str(tmp_path / "missing_stage1")
  with pytest.raises(FileNotFoundError, match=r"configs/stage1\.py:tiny"):
    train.train(config, tmp_path / "stage2")


@pytest.mark.slow
def test_stage2_freezes_fusion_and_trains_uav_path(stage1_run, stage2_run):
  _, stage1_dir, _ = stage1_run
  config, stage2_dir, summary = stage2_run
  v1, _, _ = checkpoint.load_variables(stage1_dir)
  v2, _, _ = checkpoint.load_variables(stage2_dir)
  assert set(v2["params"]) == {"uav_encoder", "cdsc", "sopt", *FROZEN}
  for collection in ("params", "batch_stats"):
    for group in FROZEN:
      before, after = _flat(v1[collection].get(group, {})), _flat(v2[collection].get(group, {}))
      assert before.keys() == after.keys()
      for path in before:
        assert _bits(before[path]) == _bits(after[path]), f"{collection}/{group}/{path} moved"
  assert summary["warm_start"]["copied_from_stage1"] == sorted(FROZEN)
  assert summary["warm_start"]["fresh"] == ["cdsc", "sopt"]
  status = {r["name"]: r["status"] for r in summary["parameter_groups"]}
  assert status == {
    "uav_encoder": "trainable",
    "cdsc": "trainable",
    "sopt": "trainable",
    "fusion": "frozen",
    "shrink": "frozen",
    "head": "frozen",
  }
  assert {"offset", "z_align", "depth_uav"} <= set(summary["final_metrics"])

  # The UAV encoder moved away from its copy of the vehicle encoder; CDSC and SOPT from their init.
  veh, uav = _flat(v1["params"]["veh_encoder"]), _flat(v2["params"]["uav_encoder"])
  assert any(veh[p].shape == uav[p].shape and not np.array_equal(veh[p], uav[p]) for p in uav if p in veh)
  compiled = train.compiled_for(config, train.make_mesh())
  fresh = compiled.init(jax.random.key(config.seed), _first_batch(config, compiled))["params"]
  for group in ("cdsc", "sopt"):
    init, trained = _flat(fresh[group]), _flat(v2["params"][group])
    assert any(not np.array_equal(init[p], trained[p]) for p in init), group


@pytest.mark.slow
def test_offset_loss_gradient_reaches_cdsc_and_uav_encoder(stage2_run):
  config, workdir, summary = stage2_run
  compiled = train.compiled_for(config, train.make_mesh())
  batch = _first_batch(config, compiled)
  variables, _, _ = checkpoint.load_variables(workdir)
  model = compiled.model

  def offset_only(params):
    out, _ = model.apply(
      {"params": params, "batch_stats": variables["batch_stats"]}, batch, train=True, mutable=["batch_stats"]
    )
    return losses.offset_loss(out["offset"], batch["uav_offset_gt"], batch["uav_mask"], config.loss.offset_beta)

  grads = jax.jit(jax.grad(offset_only))(variables["params"])
  norms = {group: float(optax.tree.norm(g)) for group, g in grads.items()}
  assert norms["sopt"] > 0 and norms["cdsc"] > 0 and norms["uav_encoder"] > 0, norms
  assert norms["fusion"] == 0 and norms["head"] == 0, norms


@pytest.mark.slow
def test_merge_takes_each_path_from_its_stage(stage1_run, stage2_run, tmp_path):
  _, stage1_dir, _ = stage1_run
  _, stage2_dir, _ = stage2_run
  merge.merge(stage1_dir, stage2_dir, tmp_path)
  model, variables, config = checkpoint.load_model(tmp_path)
  assert not config.model.use_sopt and config.data.ego_kind == "vehicle"
  assert config.data.max_vehicles == 3 and config.data.max_uavs == 2
  v1, _, _ = checkpoint.load_variables(stage1_dir)
  v2, _, _ = checkpoint.load_variables(stage2_dir)
  assert set(variables["params"]) == set(merge.FROM_STAGE1) | set(merge.FROM_STAGE2)
  for groups, source in ((merge.FROM_STAGE1, v1), (merge.FROM_STAGE2, v2)):
    for collection in ("params", "batch_stats"):
      for group in groups:
        want, got = _flat(source[collection].get(group, {})), _flat(variables[collection].get(group, {}))
        assert want.keys() == got.keys() and all(_bits(want[p]) == _bits(got[p]) for p in want)

  # The merged model, on vehicle-ego batches with UAVs, runs both paths and
  # takes exactly the merged variables (checked on shapes, without compiling).
  dataset = data_lib.make_dataset(
    config.data, config.data.data_dir, "validate", seed=0, train=False, lidar_range=config.lidar_range
  )
  batch = next(data_lib.iterate(dataset))
  assert batch["uav_mask"].any(), "the tiny validate split should have a UAV in range of a vehicle ego"
  shapes = jax.eval_shape(lambda b: model.init({"params": jax.random.key(0)}, b, train=False), batch)
  assert jax.tree.map(lambda s: s.shape, shapes["params"]) == jax.tree.map(np.shape, variables["params"])
  out = jax.eval_shape(lambda v, b: model.apply(v, b, train=False), variables, batch)
  assert set(out["depth_logits"]) == {"veh", "uav"} and "offset" not in out
  assert out["occupancy"][0].shape[1] == 5


@pytest.mark.slow
def test_data_parallel_step_matches_single_device_loss_and_batch_stats(device_runs):
  runs = device_runs()
  one, four = runs[1], runs[4]
  assert int(one["devices"]) == 1 and int(four["devices"]) == 4
  np.testing.assert_allclose(four["total"], one["total"], rtol=1e-5)
  stats = [k for k in one if k.startswith("batch_stats/")]
  assert stats
  for name in stats:  # BatchNorm statistics are global over the sharded batch
    np.testing.assert_allclose(four[name], one[name], rtol=1e-5, atol=1e-6, err_msg=name)


@pytest.mark.slow
def test_data_parallel_step_matches_single_device_gradients_and_params(device_runs):
  runs = device_runs()
  one, four = runs[1], runs[4]
  grads = [k for k in one if k.startswith("grad/")]
  assert grads
  for name in grads:  # Adam's first moment after one step is 0.1 x the gradient
    scale = np.abs(one[name]).max()
    np.testing.assert_allclose(four[name], one[name], rtol=0, atol=1e-4 * scale + 1e-12, err_msg=name)
  for name in grads:
    param = "params/" + name[len("grad/") :]
    # Adam's first step moves each weight by lr x g / (|g| + eps), i.e. by +-lr: equal
    # wherever the sign of g is clear of the float noise (1e-5 of the leaf's largest |g|).
    clear = np.abs(one[name]) > 1e-3 * np.abs(one[name]).max()
    assert clear.any(), name
    np.testing.assert_allclose(
      four[param][clear], one[param][clear], rtol=0, atol=1e-5 * np.abs(one[param]).max() + 1e-7, err_msg=param
    )


def test_lr_decay_fractions_place_the_decays_at_fractions_of_the_run():
  config = stage1_config_lib.get_config("tiny").train
  config.learning_rate, config.lr_decay_factor, config.steps = 1e-3, 0.1, 200
  config.lr_decay_fractions, config.lr_decay_epochs = (), (1,)  # the configs' default is the fractions
  assert train_state.lr_decay_steps(config, steps_per_epoch=50) == [50]
  config.lr_decay_fractions = (0.7, 0.9)
  assert train_state.lr_decay_steps(config, steps_per_epoch=50) == [140, 180]
  schedule = train_state.learning_rate_schedule(config, steps_per_epoch=50)
  np.testing.assert_allclose(
    [schedule(s) for s in (0, 139, 140, 179, 180, 199)], [1e-3, 1e-3, 1e-4, 1e-4, 1e-5, 1e-5], rtol=1e-6
  )
  config.lr_decay_fractions = (0.7, 1.0)
  with pytest.raises(ValueError, match="lr_decay_fractions"):
    train_state.lr_decay_steps(config, steps_per_epoch=50)


def test_schedule_check_allows_lengthening_before_a_decay_and_refuses_a_moved_decay():
  saved = stage1_config_lib.get_config("tiny").train
  saved.learning_rate, saved.lr_decay_factor, saved.steps, saved.lr_decay_fractions = 1e-3, 0.1, 100, (0.7, 0.9)
  longer = ml_collections.ConfigDict(saved.to_dict())
  longer.steps = 200  # decays move from 70 / 90 to 140 / 180
  train_state.check_schedule_matches(saved, 10, longer, 10, done_steps=70, where="ckpt")
  with pytest.raises(ValueError, match=r"ckpt: cannot resume at step 71.*differs from the saved run's at step 70"):
    train_state.check_schedule_matches(saved, 10, longer, 10, done_steps=71, where="ckpt")
  by_epochs = ml_collections.ConfigDict(saved.to_dict())
  by_epochs.lr_decay_fractions, by_epochs.lr_decay_epochs = (), (5,)  # decay at step 50
  with pytest.raises(ValueError, match="at step 50"):
    train_state.check_schedule_matches(saved, 10, by_epochs, 10, done_steps=60, where="ckpt")


def test_runs_of_any_schedule_share_one_compiled_step_which_applies_the_rate_it_is_given():
  short = stage1_config_lib.get_config("tiny")
  long = ml_collections.ConfigDict(short.to_dict())
  long.train.steps, long.train.lr_decay_fractions, long.train.learning_rate = 400, (0.5,), 5e-4
  mesh = train.make_mesh()
  assert train.compiled_for(short, mesh) is train.compiled_for(long, mesh)

  params = {"veh_encoder": {"w": jnp.ones(3)}, "fusion": {"w": jnp.ones(2)}}
  grads = jax.tree.map(lambda p: 2.0 * p, params)
  for rate in (1e-3, 1e-4):
    optimizer = train_state.make_optimizer(("fusion",), rate)
    updates, _ = optimizer.update(grads, optimizer.init(params), params)
    np.testing.assert_allclose(updates["veh_encoder"]["w"], -rate, rtol=1e-4)  # Adam's first step: -rate * sign
    np.testing.assert_array_equal(updates["fusion"]["w"], 0.0)  # frozen
  # The state keeps optax's count as with the schedule inside Adam: earlier checkpoints restore into it.
  inside = optax.multi_transform(
    {train_state.TRAINABLE: optax.adam(optax.constant_schedule(1e-3)), train_state.FROZEN: optax.set_to_zero()},
    lambda p: train_state.param_labels(p, ("fusion",)),
  )
  assert jax.tree.structure(optimizer.init(params)) == jax.tree.structure(inside.init(params))


@pytest.mark.slow
def test_resuming_with_a_schedule_that_moved_a_taken_decay_is_refused(stage1_run, tmp_path):
  config, workdir, _ = stage1_run
  shutil.copytree(workdir / "checkpoints", tmp_path / "checkpoints")
  moved = _tiny(stage1_config_lib, config.data.data_dir, steps=2 * STAGE1_STEPS, lr_decay_fractions=(0.25,))
  with pytest.raises(ValueError, match=rf"{tmp_path}.*cannot resume at step {STAGE1_STEPS}.*learning-rate schedule"):
    train.train(moved, tmp_path)
  assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir() if p.name.isdigit()) == ["2", "4"]


@pytest.mark.slow
def test_validation_logs_ap_and_keeps_the_best_model_that_merge_takes(validated_stage1_run, stage2_run, tmp_path):
  _, workdir, summary = validated_stage1_run
  rows = training_logs.read_metrics(workdir / "metrics.jsonl")
  names = {f"{validation.PREFIX}/{m}" for m in validation.METRICS}
  assert [s for s, row in rows.items() if names <= set(row)] == [2, STAGE1_STEPS]
  assert all(0.0 <= rows[s][n] <= 1.0 for s in (2, STAGE1_STEPS) for n in names)
  best = json.loads((workdir / "best" / "best.json").read_text())
  assert best == summary["best"]
  metric = f"{validation.PREFIX}/{best['criterion']['metric']}"
  # The best is the first step with the highest score (a tie keeps the earlier one).
  assert best["step"] == max((2, STAGE1_STEPS), key=lambda s: (rows[s][metric], -s))
  assert best["value"] == rows[best["step"]][metric]
  events = [p for p in (workdir / "tb").iterdir() if p.name.startswith("events")]
  assert any(b"validate/bev_ap_0.7" in p.read_bytes() for p in events)

  best_vars, _, best_step = checkpoint.load_variables(workdir / "best")
  latest_vars, _, latest_step = checkpoint.load_variables(workdir)
  assert (best_step, latest_step) == (best["step"], STAGE1_STEPS)
  _, stage2_dir, _ = stage2_run
  for which, want in (("best", best_vars), ("latest", latest_vars)):
    result = merge.merge(workdir, stage2_dir, tmp_path / which, which=which)
    assert result["groups"]["fusion"] == str(checkpoint.model_dir(workdir, which))
    merged, _, _ = checkpoint.load_variables(tmp_path / which)
    chex.assert_trees_all_equal(merged["params"]["veh_encoder"], want["params"]["veh_encoder"])
