"""Every Table II baseline builds, on 3 vehicles + 2 UAVs as pseudo-vehicles, with its loss terms."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from configs.experiments import table2
from gair_jax import models
from gair_jax.data import synthetic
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

  params, out, terms = jax.eval_shape(loss_terms, jax.random.key(0))
  # Pseudo-vehicles: the vehicle encoder serves both groups; no UAV encoder, CDSC or SOPT.
  assert "veh_encoder" in params and not {"uav_encoder", "cdsc", "sopt"} & set(params)
  assert set(out["depth_logits"]) == {"veh", "uav"}
  assert out["cls_logits"].shape[0] == 2 and "offset" not in out
  assert ("occ_0" in terms) == (name == "heal")
  assert ("confidence" in terms) == (name == "where2comm")
  assert terms["total"].shape == ()
