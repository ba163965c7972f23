"""Every Table II baseline builds, on 3 vehicles + 2 UAVs as pseudo-vehicles, with its loss terms."""

from __future__ import annotations

import collections

from flax import traverse_util
import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from configs.experiments import table2
from gair_jax import models
from gair_jax import xla_options
from gair_jax.data import synthetic
from gair_jax.models import batch_norm
from gair_jax.models import camera_encoder
from gair_jax.models import conv
from gair_jax.train import losses


@pytest.mark.parametrize("name", table2.BASELINES)
def test_baseline_model_and_losses_trace_with_uavs_as_pseudo_vehicles(name):
  config = table2.baseline_config("tiny", name, steps=2)
  batch = jax.tree.map(jnp.asarray, synthetic.synthetic_batch(config, 2))
  assert batch["veh_images"].shape[1] == 3 and batch["uav_images"].shape[1] == 2
  model = models.build_model(config.model)

  def loss_terms(rng):
    variables = model.init({"params": rng, "dropout": rng}, batch, train=False)
    out, _ = model.apply(variables, batch, train=True, mutable=["batch_stats"], rngs={"dropout": rng})
    return variables["params"], out, losses.compute_losses(out, batch, config.model, config.loss)

  conv_modules = set()

  def record_convs(next_fun, args, kwargs, context):
    if isinstance(context.module, (nn.Conv, nn.ConvTranspose)):
      conv_modules.add(type(context.module))
    return next_fun(*args, **kwargs)

  with nn.intercept_methods(record_convs):
    params, out, terms = jax.eval_shape(loss_terms, jax.random.key(0))
  # Every convolution, the fusion's own included, is `gair_jax.models.conv`'s (GEMM backward on CPU).
  assert conv_modules and conv_modules <= {conv.Conv, conv.ConvTranspose}, conv_modules
  # Pseudo-vehicles: the vehicle encoder serves both groups; no UAV encoder, CDSC or SOPT.
  assert "veh_encoder" in params and not {"uav_encoder", "cdsc", "sopt"} & set(params)
  assert set(out["depth_logits"]) == {"veh", "uav"}
  assert out["cls_logits"].shape[0] == 2 and "offset" not in out
  assert ("occ_0" in terms) == (name == "heal")
  assert ("confidence" in terms) == (name == "where2comm")
  # HEAL's camera V2VNet trains per-agent heads before its fusion (supervise_single).
  assert {"cls_single", "reg_single", "dir_single"} <= set(terms) if name == "v2vnet" else "cls_single" not in terms
  assert terms["total"].shape == ()


@pytest.mark.slow
def test_pseudo_vehicles_share_the_vehicle_encoders_batch_statistics():
  """Vehicles and UAVs go through the vehicle encoder in one pass: one set of BatchNorm statistics.

  At test the grouped pass equals one pass per group (running averages); in training the image trunk's
  statistics are those of every valid camera image of both groups together, updated once.
  """
  config = table2.baseline_config("tiny", "heal", steps=2)
  batch = jax.tree.map(jnp.asarray, synthetic.synthetic_batch(config, 1))
  batch["uav_mask"] = batch["uav_mask"].at[0, 1].set(False)
  names = ("images", "intrinsics", "cam_to_agent", "post_rot", "post_trans", "mask")
  groups = [[batch[f"{g}_{f}"] for f in names] for g in ("veh", "uav")]
  cfg = config.model
  encoder = camera_encoder.CameraEncoder(cfg.veh_encoder)
  geometry = (cfg.veh_encoder, cfg.uav_encoder)
  trunk = camera_encoder.ImageTrunk(
    ml_collections.ConfigDict(dict(cfg.veh_encoder.image, num_depth_bins=int(cfg.veh_encoder.ddiscr[2])))
  )
  grouped_fields = [tuple(f) for f in zip(*groups)]

  def run(variables):
    grouped, _ = encoder.apply(variables, *grouped_fields, train=False, geometry=geometry)
    separate = [encoder.apply(variables, *fields, train=False, geometry=g)[0] for fields, g in zip(groups, geometry)]
    _, updated = encoder.apply(variables, *grouped_fields, train=True, geometry=geometry, mutable=["batch_stats"])
    images = jnp.concatenate([f[0].reshape((-1,) + f[0].shape[3:]) for f in groups])
    valid = jnp.concatenate([jnp.broadcast_to(f[5][:, :, None], f[0].shape[:3]).reshape(-1) for f in groups])
    trunk_vars = {c: v["image_trunk"] for c, v in variables.items()}
    _, trunk_updated = trunk.apply(trunk_vars, images, valid, True, mutable=["batch_stats"])
    return grouped, separate, updated["batch_stats"]["image_trunk"], trunk_updated["batch_stats"]

  variables = (
    jax.jit(lambda f: encoder.init(jax.random.key(0), *f, train=False, geometry=geometry))
    .lower(grouped_fields)
    .compile(xla_options.RUN_ONCE_COMPILER_OPTIONS)(grouped_fields)
  )
  grouped, separate, encoder_stats, trunk_stats = (
    jax.jit(run).lower(variables).compile(xla_options.RUN_ONCE_COMPILER_OPTIONS)(variables)
  )
  assert [g.shape for g in grouped] == [(1, 3, 32, 32, 16), (1, 2, 32, 32, 16)]
  for got, want in zip(grouped, separate):
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-5)
  assert not np.any(np.asarray(grouped[1][0, 1]))  # the masked UAV sends nothing
  flat = lambda tree: traverse_util.flatten_dict(tree, sep="/")
  want = flat(trunk_stats)
  assert flat(encoder_stats).keys() == want.keys()
  for path, value in flat(encoder_stats).items():
    np.testing.assert_allclose(np.asarray(value), np.asarray(want[path]), rtol=1e-5, atol=1e-6, err_msg=path)
  # The update moved the statistics away from their initial values (mean 0, var 1): it was a real update.
  stem_mean = next(value for path, value in want.items() if path.startswith("stem/") and path.endswith("mean"))
  assert not np.allclose(np.asarray(stem_mean), 0.0)


def _batch_norm_calls(config, batch) -> collections.Counter:
  """How often each BatchNorm of ``config.model`` runs in one training forward (traced, not compiled)."""
  model = models.build_model(config.model)
  calls = collections.Counter()

  def count(next_fun, args, kwargs, context):
    if context.method_name == "__call__" and isinstance(context.module, batch_norm.BatchNorm):
      calls["/".join(context.module.scope.path)] += 1
    return next_fun(*args, **kwargs)

  def forward(rng):
    variables = model.init({"params": rng, "dropout": rng}, batch, train=False)
    calls.clear()
    with nn.intercept_methods(count):
      model.apply(variables, batch, train=True, mutable=["batch_stats"], rngs={"dropout": rng})

  jax.eval_shape(forward, jax.random.key(0))
  return calls


# BatchNorms that run twice per forward on purpose: Where2comm's deblocks, as HEAL's code calls them (per
# agent for the confidence maps, then on the fused levels; docs/baselines.md).
_TWICE_BY_DESIGN = {"where2comm": "fusion/backbone/deblock"}


@pytest.mark.parametrize("name", (*table2.BASELINES, "opencood_air"))
def test_every_batch_norm_runs_once_per_forward(name):
  """A BatchNorm called twice trains on each call's batch statistics but tests on running averages of both."""
  if name == "opencood_air":
    config = table2.get_config("tiny").ours.stage1  # its model with vehicles and UAVs: the merged model's forward
    config.data.max_vehicles, config.data.max_uavs = 3, 2
  else:
    config = table2.baseline_config("tiny", name, steps=2)
  batch = jax.tree.map(jnp.asarray, synthetic.synthetic_batch(config, 2))
  calls = _batch_norm_calls(config, batch)
  assert calls and any(path.startswith("veh_encoder/") for path in calls)
  twice = {path for path, n in calls.items() if n > 1}
  allowed = _TWICE_BY_DESIGN.get(name)
  assert {p for p in twice if not (allowed and p.startswith(allowed))} == set(), sorted(twice)


def test_baselines_train_on_ours_optimizer_and_schedule():
  """Same steps, batch, rate and decays as ours' stage 1 (the paper's Adam 1e-3, x0.1 at 40 % / 80 %)."""
  ours = table2.stage1.get_config("small").train
  for name in table2.BASELINES:
    train = table2.baseline_config("small", name, steps=1620).train
    assert train.learning_rate == pytest.approx(ours.learning_rate) == pytest.approx(1e-3)
    assert (train.steps, tuple(train.lr_decay_fractions)) == (1620, tuple(ours.lr_decay_fractions))
