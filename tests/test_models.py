"""Shapes and geometry of the OpenCOOD-Air modules (tiny config, one init per module).

Whole-model functions are jitted with XLA's backend optimisations off
(`FAST_COMPILE`): on this CPU that cuts compile time about 3x, and these tests
check values and shapes, not speed.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from configs.common import base_config
from configs.model import model_config
from gair_jax import models
from gair_jax import xla_options
from gair_jax.data import synthetic
from gair_jax.models import bev_backbone
from gair_jax.models import camera_encoder
from gair_jax.models import cdsc
from gair_jax.models import convnext
from gair_jax.models import fusion
from gair_jax.models import head
from gair_jax.models import lift_splat
from gair_jax.models import sopt
from gair_jax.models import warp

IMAGE_HW = (96, 128)
FAST_COMPILE = xla_options.RUN_ONCE_COMPILER_OPTIONS
# Camera looking along the agent's +x axis: OpenCV x -> agent -y, y -> -z, z -> +x.
FORWARD_CAMERA = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], np.float32)


def pose_matrix(x, y, yaw_deg):
  c, s = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
  m = np.eye(4, dtype=np.float32)
  m[:2, :2] = [[c, -s], [s, c]]
  m[:2, 3] = [x, y]
  return m


def fake_batch(num_veh, num_uav, veh_mask=None):
  """One-sample `tiny` batch with `num_veh` vehicles and `num_uav` UAVs (a UAV ego without vehicles)."""
  config = base_config("tiny")
  config.data.ego_kind = "vehicle" if num_veh else "uav"
  batch = synthetic.synthetic_batch(config, 1, num_vehicles=num_veh, num_uavs=num_uav)
  if veh_mask is not None:
    batch["veh_mask"] = np.asarray(veh_mask, bool)[None]
  return batch


def fast_jit(fn, *args):
  """``fn`` compiled for ``args`` with low XLA optimisation."""
  return jax.jit(fn).lower(*args).compile(FAST_COMPILE)


_EVAL_CACHE = {}


def apply_eval(model, variables, batch):
  """``model.apply(variables, batch, train=False)``, compiled once per model and batch shapes."""
  key = (id(model), tuple(sorted((k, v.shape) for k, v in batch.items())), tuple(sorted(variables["params"])))
  if key not in _EVAL_CACHE:
    _EVAL_CACHE[key] = fast_jit(lambda v, b: model.apply(v, b, train=False), variables, batch)
  return _EVAL_CACHE[key](variables, batch)


@pytest.fixture(scope="module")
def tiny():
  cfg = model_config("tiny")
  model = models.build_model(cfg)
  batch = fake_batch(2, 1)
  init = lambda b: model.init({"params": jax.random.key(0)}, b, train=False)
  variables = fast_jit(init, batch)(batch)
  return cfg, model, variables


def sub_variables(variables, *path):
  out = {}
  for collection in ("params", "batch_stats"):
    tree = variables[collection]
    for key in path:
      tree = tree.get(key, {}) if isinstance(tree, dict) else tree[key]
    out[collection] = tree
  return {k: v for k, v in out.items() if v}


def shapes(tree):
  return jax.tree.map(lambda x: tuple(x.shape), tree)


def test_parameter_groups_match_the_contract(tiny):
  _, _, variables = tiny
  assert set(variables["params"]) == {"veh_encoder", "uav_encoder", "cdsc", "sopt", "fusion", "shrink", "head"}
  # Stage 2 initialises the UAV encoder from the vehicle encoder: same tree, same shapes.
  assert shapes(variables["params"]["veh_encoder"]) == shapes(variables["params"]["uav_encoder"])


@pytest.mark.slow
def test_full_model_with_vehicles_and_uavs(tiny):
  cfg, model, variables = tiny
  out = apply_eval(model, variables, fake_batch(2, 1))
  assert out["cls_logits"].shape == (1, 32, 32, 2)
  assert out["reg"].shape == (1, 32, 32, 2, 7)
  assert out["dir_logits"].shape == (1, 32, 32, 2, 2)
  assert [o.shape for o in out["occupancy"]] == [(1, 3, 32, 32), (1, 3, 16, 16), (1, 3, 8, 8)]
  assert out["depth_logits"]["veh"].shape == (1, 2, 4, 12, 16, 16)
  assert out["depth_logits"]["uav"].shape == (1, 1, 1, 12, 16, 16)
  assert out["offset"].shape == (1, 1, 3)
  assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(out))
  assert models.anchors.make_anchors(cfg).shape[:3] == out["cls_logits"].shape[1:]


def test_masked_agent_contributes_nothing(tiny):
  _, model, variables = tiny
  batch = fake_batch(2, 1, veh_mask=[True, False])
  changed = dict(batch, veh_images=batch["veh_images"].copy())
  changed["veh_images"][:, 1] = 100.0
  a = apply_eval(model, variables, batch)
  b = apply_eval(model, variables, changed)
  np.testing.assert_allclose(a["cls_logits"], b["cls_logits"], atol=1e-5)
  np.testing.assert_allclose(a["reg"], b["reg"], atol=1e-5)


def test_vehicles_only_stage1_batch(tiny):
  _, model, variables = tiny
  stage1 = {k: v for k, v in variables["params"].items() if k in ("veh_encoder", "fusion", "shrink", "head")}
  stage1_vars = {"params": stage1, "batch_stats": variables["batch_stats"]}
  out = apply_eval(model, stage1_vars, fake_batch(2, 0))
  assert out["cls_logits"].shape == (1, 32, 32, 2)
  assert set(out["depth_logits"]) == {"veh"} and "offset" not in out
  assert [o.shape[1] for o in out["occupancy"]] == [2, 2, 2]


@pytest.mark.slow
def test_uav_only_with_sopt(tiny):
  cfg, model, variables = tiny
  stage2 = {k: v for k, v in variables["params"].items() if k != "veh_encoder"}
  stage2_vars = {"params": stage2, "batch_stats": variables["batch_stats"]}
  out = apply_eval(model, stage2_vars, fake_batch(0, 1))
  assert out["reg"].shape == (1, 32, 32, 2, 7)
  assert set(out["depth_logits"]) == {"uav"}
  assert out["offset"].shape == (1, 1, 3)
  assert bool(jnp.all(jnp.abs(out["offset"]) <= cfg.sopt.clip))


def test_module_output_shapes(tiny):
  cfg, _, variables = tiny
  batch = fake_batch(2, 1)
  names = ("images", "intrinsics", "cam_to_agent", "post_rot", "post_trans", "mask")
  fields = [batch[f"veh_{f}"] for f in names]
  s = cfg.sopt

  def run_modules(variables, fields, agent_to_ego):
    bev, depth = camera_encoder.CameraEncoder(cfg.veh_encoder).apply(
      sub_variables(variables, "veh_encoder"), *fields, train=False
    )
    backbone = bev_backbone.BEVBackbone(
      cfg.veh_encoder.bev.layer_nums, cfg.veh_encoder.bev.strides, cfg.veh_encoder.bev.filters
    )
    bev_out = backbone.apply(
      sub_variables(variables, "veh_encoder", "bev_backbone"),
      jnp.ones((3, 64, 64, 16)),
      jnp.array([True, True, False]),
      train=False,
    )
    theta = warp.pairwise_affine(agent_to_ego, (51.2, 51.2))
    kinds = jnp.zeros(fields[-1].shape, jnp.int32)
    fused, aux = (
      fusion.get("pyramid")
      .module(cfg.fusion)
      .apply(sub_variables(variables, "fusion"), bev, fields[-1], theta, kinds, train=False)
    )
    shrunk = head.Shrink(cfg.shrink.channels).apply(sub_variables(variables, "shrink"), fused)
    heads = head.AnchorHead(2).apply(sub_variables(variables, "head"), shrunk)
    block = convnext.ConvNeXtBlock().apply(sub_variables(variables, "cdsc", "block0"), jnp.ones((2, 32, 32, 16)))
    converted = cdsc.CDSC(cfg.cdsc.dim, cfg.cdsc.num_blocks, 16, 2.0).apply(
      sub_variables(variables, "cdsc"), jnp.ones((2, 16, 16, 16))
    )
    offset = sopt.SOPT(s.dim, s.num_layers, s.num_heads, s.mlp_ratio, s.patch, s.clip, s.output_scale).apply(
      sub_variables(variables, "sopt"), converted
    )
    return dict(
      encoder=(bev, depth),
      bev_backbone=bev_out,
      fusion=(fused, aux["occupancy"]),
      shrink=shrunk,
      head=heads,
      convnext=block,
      cdsc=converted,
      sopt=offset,
    )

  out = shapes(
    fast_jit(run_modules, variables, fields, batch["veh_agent_to_ego"])(variables, fields, batch["veh_agent_to_ego"])
  )
  assert out["encoder"] == ((1, 2, 32, 32, 16), (1, 2, 4, 12, 16, 16))
  assert out["bev_backbone"] == (3, 32, 32, 16)
  assert out["fusion"] == ((1, 32, 32, 48), ((1, 2, 32, 32), (1, 2, 16, 16), (1, 2, 8, 8)))
  assert out["shrink"] == (1, 32, 32, 32)
  assert out["head"] == {"cls_logits": (1, 32, 32, 2), "reg": (1, 32, 32, 2, 7), "dir_logits": (1, 32, 32, 2, 2)}
  assert out["convnext"] == (2, 32, 32, 16)
  assert out["cdsc"] == (2, 32, 32, 16)
  assert out["sopt"] == (2, 3)


@pytest.mark.slow
def test_frozen_modules_keep_their_batch_stats_in_training(tiny):
  cfg, _, variables = tiny
  frozen = ("fusion", "shrink", "head")  # stage 2's train.frozen_modules
  # Of the frozen groups only the fusion has BatchNorms (shrink and head are plain convs).
  assert set(variables["batch_stats"]) & set(frozen) == {"fusion"}
  model = models.build_model(cfg, frozen)
  batch = fake_batch(2, 1)
  train_apply = fast_jit(lambda v, b: model.apply(v, b, train=True, mutable=["batch_stats"]), variables, batch)
  _, updates = train_apply(variables, batch)
  jax.tree.map(np.testing.assert_array_equal, updates["batch_stats"]["fusion"], variables["batch_stats"]["fusion"])
  # In the same call the (trainable) encoder did update its statistics.
  before = jax.tree.leaves(variables["batch_stats"]["veh_encoder"])
  after = jax.tree.leaves(updates["batch_stats"]["veh_encoder"])
  assert any(not np.array_equal(a, b) for a, b in zip(before, after))


def test_warp_moves_feature_to_ego_cell():
  # 32x32 map, 1.6 m cells over +-25.6 m; agent rotated 90 deg and translated.
  n, cell, half = 32, 1.6, 25.6
  feature = np.zeros((n, n, 1), np.float32)
  ax, ay = 4.0, -2.4  # agent-frame point at a cell centre
  feature[int((ay + half) / cell), int((ax + half) / cell), 0] = 1.0
  centres = -half + cell * (np.arange(n) + 0.5)
  warp_fn = jax.jit(warp.warp_affine)
  for tx, ty in ((9.6, -3.2), (10.0, 0.0)):
    theta = warp.normalized_affine(jnp.asarray(pose_matrix(tx, ty, 90.0)), (2 * half, 2 * half))
    out = np.asarray(warp_fn(jnp.asarray(feature), theta))[..., 0]
    ex, ey = -ay + tx, ax + ty  # R(90) (x, y) = (-y, x), plus translation
    assert out.sum() == pytest.approx(1.0, abs=1e-5)
    assert (out * centres[None, :]).sum() == pytest.approx(ex, abs=1e-4)  # cols = x
    assert (out * centres[:, None]).sum() == pytest.approx(ey, abs=1e-4)  # rows = y
    if (tx, ty) == (9.6, -3.2):
      row, col = np.unravel_index(np.argmax(out), out.shape)
      assert (row, col) == (int((ey + half) / cell), int((ex + half) / cell))
      assert out[row, col] == pytest.approx(1.0, abs=1e-5)


def test_splat_puts_known_depth_into_right_cell():
  cfg = model_config("tiny").veh_encoder
  h, w, s = IMAGE_HW[0], IMAGE_HW[1], cfg.image.downsample
  depths = lift_splat.lid_depth_bins(cfg.ddiscr)
  raw_k = np.array([[128.0, 0, 128.0], [0, 128.0, 96.0], [0, 0, 1]], np.float32)  # 192x256 raw
  # Augmentation: resize by 0.5 then shift by (-3, 2) pixels.
  post_rot = np.diag([0.5, 0.5, 1.0]).astype(np.float32)
  post_trans = np.array([-3.0, 2.0, 0.0], np.float32)
  cam = np.eye(4, dtype=np.float32)
  cam[:3, :3] = FORWARD_CAMERA
  cam[:3, 3] = [1.0, 0.5, 1.5]
  i, j, k = 5, 10, 9
  c = 3
  lifted = np.zeros((1, 1, 1, h // s, w // s, len(depths), c), np.float32)
  lifted[0, 0, 0, i, j, k] = [1.0, 2.0, 3.0]
  one = (None, None, None)
  points = lift_splat.frustum_to_agent(
    jnp.asarray(lift_splat.frustum((h, w), s, depths)),
    raw_k[one],
    cam[one],
    post_rot[one],
    post_trans[one],
    jnp.ones((1, 1, 1), bool),
  )
  bev = np.asarray(
    lift_splat.splat(jnp.asarray(lifted), points, jnp.ones((1, 1, 1), bool), cfg.xbound, cfg.ybound, cfg.zbound)
  )
  # Expected: augmented pixel -> raw pixel -> camera ray at depth d -> agent frame.
  u_aug, v_aug, d = s * j + s // 2, s * i + s // 2, depths[k]
  u, v = (u_aug - post_trans[0]) / 0.5, (v_aug - post_trans[1]) / 0.5
  p_cam = d * np.linalg.inv(raw_k) @ np.array([u, v, 1.0])
  p = FORWARD_CAMERA @ p_cam + cam[:3, 3]
  row = int(np.floor((p[1] - cfg.ybound[0]) / cfg.ybound[2]))
  col = int(np.floor((p[0] - cfg.xbound[0]) / cfg.xbound[2]))
  assert bev.shape == (1, 1, 64, 64, c)
  np.testing.assert_allclose(bev[0, 0, row, col], [1.0, 2.0, 3.0], rtol=1e-6)
  assert bev.sum() == pytest.approx(6.0)
  # An invalid camera contributes nothing.
  empty = lift_splat.splat(jnp.asarray(lifted), points, jnp.zeros((1, 1, 1), bool), cfg.xbound, cfg.ybound, cfg.zbound)
  assert float(jnp.abs(empty).sum()) == 0.0
