"""A fusion method added by this file alone: registered, trained, checkpointed and applied by the normal path.

`MeanFusion` averages the present agents' maps warped into the ego frame and
mixes channels with a 1x1 conv; each agent also scores its own cells
(``toy_scores``), supervised on its own boxes by the auxiliary loss
``toy_scores`` at the config's ``aux_weight``. Nothing outside this file knows it.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from configs import stage1 as stage1_config_lib
from gair_jax import checkpoint
from gair_jax.data import synthetic
from gair_jax.models import anchors
from gair_jax.models import fusion
from gair_jax.models import head_losses
from gair_jax.models import warp
from gair_jax.train import train


class MeanFusion(nn.Module):
  """``(features (B, N, H, W, C), mask, theta, kind, train) -> ((B, H, W, dim), {"toy_scores": (B, N, H, W, A)})``."""

  config: ml_collections.ConfigDict
  frozen_bn: bool = False

  @nn.compact
  def __call__(self, features, agent_mask, pairwise_theta, agent_kind, train: bool):
    del agent_kind, train
    b, n = features.shape[:2]
    scores = nn.Conv(self.config.num_anchors, (1, 1), name="scores")(features.reshape((b * n,) + features.shape[2:]))
    warped = warp.warp_agents(features, pairwise_theta[:, 0])
    weights = agent_mask.astype(features.dtype)[:, :, None, None, None]
    mean = jnp.sum(warped * weights, axis=1) / jnp.maximum(jnp.sum(weights, axis=1), 1.0)
    fused = nn.relu(nn.Conv(self.config.dim, (1, 1), name="mix")(mean))
    return fused, {"toy_scores": scores.reshape((b, n) + scores.shape[1:])}


def default_config(variant: str = "full", num_anchors: int = 2, num_dir_bins: int = 2) -> ml_collections.ConfigDict:
  del num_dir_bins
  fusion.interface.check_variant("toy_mean", variant)
  return ml_collections.ConfigDict(
    dict(name="toy_mean", dim={"full": 128, "small": 32, "tiny": 16}[variant], num_anchors=num_anchors, aux_weight=0.5)
  )


def toy_score_terms(out, agent_targets, fusion_config, loss_config):
  labels = head_losses.absent_agents_ignored(agent_targets.targets["labels"], agent_targets.mask)
  loss = head_losses.weighted_focal_cls(
    head_losses.flatten_agents(out["toy_scores"]), head_losses.flatten_agents(labels), loss_config
  )
  return {"toy_scores": fusion_config.aux_weight * loss / jnp.maximum(jnp.sum(agent_targets.mask), 1.0)}


FUSION = fusion.register(
  fusion.Fusion(
    name="toy_mean",
    module=MeanFusion,
    default_config=default_config,
    output_stride=lambda config: 1,
    aux_losses=(toy_score_terms,),
  )
)


def _toy_config(data_dir):
  config = stage1_config_lib.get_config("tiny")
  config.model.fusion = fusion.get("toy_mean").default_config(
    "tiny", len(config.model.anchor.yaws_deg), config.model.targets.num_dir_bins
  )
  config.data.source = "synthetic"
  config.data.data_dir = str(data_dir)
  config.train.steps = config.train.checkpoint_every = 2
  return config


@pytest.mark.slow
def test_a_fusion_registered_by_its_own_file_trains_and_applies(tmp_path):
  assert "toy_mean" in fusion.names() and "toy_mean" not in fusion.NAMES
  config = _toy_config(tmp_path / "no_dataset")
  summary = train.train(config, tmp_path / "run")
  metrics = summary["final_metrics"]
  assert summary["steps"] == 2 and "toy_scores" in metrics and "occ_0" not in metrics
  assert all(np.isfinite(v) for v in metrics.values())

  model, variables, saved = checkpoint.load_model(tmp_path / "run")
  assert saved.model.fusion.name == "toy_mean" and set(variables["params"]["fusion"]) == {"scores", "mix"}
  batch = jax.tree.map(jnp.asarray, synthetic.synthetic_batch(saved, 1))
  out = jax.jit(lambda v, b: model.apply(v, b, train=False))(variables, batch)
  hf, wf = anchors.feature_grid(saved.model)[:2]
  assert out["cls_logits"].shape == (1, hf, wf, len(saved.model.anchor.yaws_deg))
  assert out["toy_scores"].shape == (1, config.data.max_vehicles, hf, wf, 2)
