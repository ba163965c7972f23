"""Tests of the baseline fusion modules (gair_jax/models/fusion/) on `tiny` shapes.

Every module is built once per test module from its `tiny` config
(``configs/fusion.py``, i.e. the module's ``default_config``) and called only through ``jax.jit`` with every input traced, on one
shape: B = 2 samples, N = 3 agent slots, the tiny encoder's 32x32x16 BEV map.
"""

from __future__ import annotations

import functools
import types

import flax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from configs import fusion as fusion_configs
from gair_jax.models import fusion as fusion_registry
from gair_jax.models import warp
from gair_jax.models.fusion import where2comm

B, N, GRID, CHANNELS = 2, 3, 32, 16
EXTENT = (32.0, 32.0)  # 1 m input cells


def pose(yaw_deg: float, tx: float, ty: float) -> np.ndarray:
  """Agent -> ego transform: yaw about z, then a translation (m)."""
  m = np.eye(4, dtype=np.float32)
  c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
  m[:2, :2] = [[c, -s], [s, c]]
  m[:2, 3] = [tx, ty]
  return m


def default_inputs():
  """Random features; sample 1's agent 2 is absent; agent 2 is a UAV."""
  rng = np.random.default_rng(0)
  features = rng.normal(size=(B, N, GRID, GRID, CHANNELS)).astype(np.float32)
  agent_mask = np.array([[True, True, True], [True, True, False]])
  to_ego = np.stack([np.stack([np.eye(4, dtype=np.float32), pose(90.0, -8.0, 4.0), pose(30.0, 5.0, -3.0)])] * B)
  theta = warp.pairwise_affine(jnp.asarray(to_ego), EXTENT)
  kind = np.array([[0, 0, 1], [0, 1, 1]], np.int32)
  return jnp.asarray(features), jnp.asarray(agent_mask), theta, jnp.asarray(kind)


def replace_params(params, predicate, value: float):
  """``params`` with every leaf whose path satisfies ``predicate`` set to ``value``."""
  flat = flax.traverse_util.flatten_dict(params)
  return flax.traverse_util.unflatten_dict(
    {k: (jnp.full_like(v, value) if predicate(k) else v) for k, v in flat.items()}
  )


def without_dropout(config):
  """``config`` with every dropout rate 0, so train mode is deterministic."""
  for section in ("agent_attention", "window_attention", "feed_forward"):
    if section in config:
      config[section].dropout = 0.0
  if "dropout" in config:
    config.dropout = 0.0
  return config


@functools.cache
def initial_variables(name: str):
  """Parameters and BatchNorm state of ``name``'s tiny module (they do not depend on dropout)."""
  module = fusion_registry.get(name).module(fusion_configs.fusion_config(name, "tiny"))
  return jax.jit(lambda key: module.init({"params": key}, *default_inputs(), train=False))(jax.random.key(0))


@functools.cache
def build(name: str, dropout: bool = False, random_topk: bool = False):
  """The tiny module of ``name`` with its variables and jitted eval / train calls (built once)."""
  config = fusion_configs.fusion_config(name, "tiny")
  if random_topk:
    config.random_topk_in_training = True
  if not dropout:
    config = without_dropout(config)
  module = fusion_registry.get(name).module(config)
  apply_eval = jax.jit(lambda v, *args: module.apply(v, *args, train=False))

  @jax.jit
  def apply_train(v, rng, *args):
    return module.apply(v, *args, train=True, rngs={"dropout": rng}, mutable=["batch_stats"])

  return types.SimpleNamespace(
    name=name,
    module=module,
    config=config,
    inputs=default_inputs(),
    variables=initial_variables(name),
    apply_eval=apply_eval,
    apply_train=apply_train,
  )


@pytest.fixture(scope="module", params=fusion_configs.NAMES)
def fusion(request):
  return build(request.param)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["v2xvit", "cobevt"])
def test_dropout_is_active_in_training(name):
  fusion = build(name, dropout=True)
  run = lambda seed: np.asarray(fusion.apply_train(fusion.variables, jax.random.key(seed), *fusion.inputs)[0][0])
  assert np.max(np.abs(run(0) - run(1))) > 1e-3
  np.testing.assert_array_equal(run(0), run(0))


def test_output_shape_and_stride(fusion):
  stride = fusion_registry.get(fusion.name).output_stride(fusion.config)
  assert stride == 2
  fused, aux = fusion.apply_eval(fusion.variables, *fusion.inputs)
  side = GRID // stride
  assert fused.shape == (B, side, side, fusion.config.shrink.dims[-1])
  assert bool(jnp.all(jnp.isfinite(fused)))
  if fusion.name == "where2comm":
    assert aux["confidence_logits"].shape == (B, N, side, side, fusion.config.num_anchors)
    assert aux["communication_mask"].shape == (B, N, side, side)
    assert aux["sent_cells"].shape == (B,)
    assert aux["sent_cells_per_level"].shape == (B, len(fusion.config.backbone.filters))
    assert aux["sent_values"].shape == (B,)
  elif fusion.name == "v2vnet":  # HEAL's supervise_single: each agent's own head, in its own frame
    a = fusion.config.num_anchors
    assert aux["single_cls_logits"].shape == (B, N, side, side, a)
    assert aux["single_reg"].shape == (B, N, side, side, a, 7)
    assert aux["single_dir_logits"].shape == (B, N, side, side, a, fusion.config.num_dir_bins)
  else:
    assert aux == {}


@pytest.mark.slow
def test_absent_agent_is_as_if_it_were_not_there(fusion):
  """An absent third slot holding garbage (NaN included), a wrong kind and wrong warps gives
  the outputs of the same call with that slot removed.

  Train mode, so BatchNorm batch statistics are on (dropout is off in these builds).
  """
  features, _, theta, kind = fusion.inputs
  agent_mask = jnp.array([[True, True, False]] * B)
  rng = np.random.default_rng(1)
  garbage = features.at[:, 2].set(1e4 * rng.normal(size=(B,) + features.shape[2:]))
  garbage = garbage.at[:, 2, 0, 0, 0].set(jnp.nan)
  bad_theta = theta.at[:, 2].set(rng.normal(size=(B,) + theta.shape[2:]))
  bad_theta = bad_theta.at[:, :, 2].set(rng.normal(size=(B, N, 2, 3)))
  bad_kind = kind.at[:, 2].set(1 - kind[:, 2])
  key = jax.random.key(3)
  (fused3, aux3), stats3 = fusion.apply_train(fusion.variables, key, garbage, agent_mask, bad_theta, bad_kind)
  (fused2, aux2), stats2 = fusion.apply_train(
    fusion.variables, key, features[:, :2], agent_mask[:, :2], theta[:, :2, :2], kind[:, :2]
  )
  close = lambda a, b: np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)
  close(fused3, fused2)
  jax.tree.map(close, stats3, stats2)
  assert aux3.keys() == aux2.keys()
  for key_name in aux3:
    per_agent = aux3[key_name].ndim > 2
    close(aux3[key_name][:, :2] if per_agent else aux3[key_name], aux2[key_name])


def expected_ego_cell(to_ego: np.ndarray, centre_xy, cell: float) -> np.ndarray:
  """``(row, col)`` of the ego output cell that an agent-frame point lands in."""
  x, y = (to_ego @ np.array([centre_xy[0], centre_xy[1], 0.0, 1.0]))[:2]
  return np.floor((np.array([y, x]) + np.array(EXTENT)[::-1] / 2) / cell).astype(int)


def test_agent_feature_lands_in_the_warped_ego_cell(fusion):
  """A bump in agent 1's own map shows up where its 90-degree pose puts it in the ego output.

  Agent 1 sits at yaw 90 degrees, 8 m behind and 4 m left of the ego; a 2x2-cell
  bump at its frame's (x, y) = (3, -5) m must land at ego (-3, 7) m. The response
  is the channel-summed change of the fused map; its centroid (cells above half
  the peak) must be within one output cell of the expected one, which no wrong
  pose (no rotation, the opposite rotation, no translation) comes within 3 cells
  of. The cell-mixing attention outputs are switched off (V2X-ViT's window
  attention, CoBEVT's window / grid attention) so that the response stays
  local; the warp then is the only thing that moves features between frames.
  Where2comm's confidence head is set to send every cell.
  """
  to_ego = pose(90.0, -8.0, 4.0)
  stride = fusion_registry.get(fusion.name).output_stride(fusion.config)
  cell = EXTENT[0] / GRID * stride
  expected = expected_ego_cell(to_ego, (3.0, -5.0), cell)
  for wrong in (pose(0.0, -8.0, 4.0), pose(-90.0, -8.0, 4.0), pose(90.0, 0.0, 0.0)):
    assert np.max(np.abs(expected_ego_cell(wrong, (3.0, -5.0), cell) - expected)) >= 3

  rng = np.random.default_rng(2)
  base = np.zeros((B, N, GRID, GRID, CHANNELS), np.float32)
  base[:, :2] = rng.normal(size=(B, 2, GRID, GRID, CHANNELS))
  bumped = base.copy()
  bumped[:, 1, 10:12, 18:20] += 1.0  # rows = y: [-6, -4) m, cols = x: [2, 4) m
  agent_mask = jnp.array([[True, True, False]] * B)
  all_to_ego = np.stack([np.stack([np.eye(4, dtype=np.float32), to_ego, np.eye(4)])] * B)
  theta = warp.pairwise_affine(jnp.asarray(all_to_ego, jnp.float32), EXTENT)
  kind = jnp.array([[0, 1, 0]] * B, jnp.int32)

  params = flax.core.unfreeze(fusion.variables)["params"]
  if fusion.name == "v2xvit":
    params = replace_params(params, lambda k: "window_attention" in k[0] and k[-2] == "out", 0.0)
  elif fusion.name == "cobevt":
    params = replace_params(params, lambda k: k[-2] == "out" and k[-3].endswith("_attention"), 0.0)
  elif fusion.name == "where2comm":
    params = replace_params(params, lambda k: k == ("confidence_head", "kernel"), 0.0)
    params = replace_params(params, lambda k: k == ("confidence_head", "bias"), 10.0)
  variables = {**fusion.variables, "params": params}
  run = lambda f: np.asarray(fusion.apply_eval(variables, jnp.asarray(f), agent_mask, theta, kind)[0])
  response = np.abs(run(bumped) - run(base)).sum(axis=-1)[0]
  strong = response >= 0.5 * response.max()
  rows, cols = np.nonzero(strong)
  weights = response[strong]
  centroid = np.array([rows @ weights, cols @ weights]) / weights.sum()
  assert np.all(np.abs(centroid - expected) <= 1.0), (centroid, expected)


@pytest.mark.slow
def test_gradients_are_finite(fusion):
  """Train-mode gradients w.r.t. parameters and features are finite; absent slots get none."""
  features, agent_mask, theta, kind = fusion.inputs

  @jax.jit
  def grads(params, features):
    def loss(params, features):
      (fused, aux), _ = fusion.apply_train(
        {**fusion.variables, "params": params}, jax.random.key(4), features, agent_mask, theta, kind
      )
      total = jnp.mean(fused**2)
      for name in ("confidence_logits", "single_cls_logits"):
        if name in aux:
          total = total + jnp.mean(aux[name] ** 2)
      return total

    return jax.grad(loss, argnums=(0, 1))(params, features)

  param_grads, feature_grads = grads(fusion.variables["params"], features)
  leaves = jax.tree.leaves(param_grads)
  assert all(bool(jnp.all(jnp.isfinite(g))) for g in leaves)
  assert sum(float(jnp.sum(jnp.abs(g))) for g in leaves) > 0
  assert bool(jnp.all(jnp.isfinite(feature_grads)))
  assert float(jnp.max(jnp.abs(feature_grads[0, 1]))) > 0
  assert float(jnp.max(jnp.abs(feature_grads[1, 2]))) == 0.0


def test_pairwise_affine_matches_ego_warp_and_composes():
  to_ego = np.stack([np.stack([np.eye(4, dtype=np.float32), pose(35.0, 4.0, -6.0), pose(-120.0, -3.0, 2.5)])])
  extent = (40.0, 30.0)
  theta = np.asarray(warp.pairwise_affine(jnp.asarray(to_ego), extent))
  np.testing.assert_allclose(theta[:, 0], warp.normalized_affine(jnp.asarray(to_ego), extent), atol=1e-6)
  for i in range(N):
    np.testing.assert_allclose(theta[0, i, i], [[1, 0, 0], [0, 1, 0]], atol=1e-6)
  # A point of frame i, in normalised coordinates, maps to that point seen from frame j.
  scale = np.array([2.0 / extent[0], 2.0 / extent[1]])
  point_i = np.array([5.0, -3.0, 0.0, 1.0])
  for i in range(N):
    for j in range(N):
      point_j = np.linalg.inv(to_ego[0, j]) @ to_ego[0, i] @ point_i
      sampled = theta[0, i, j] @ np.array([*(point_i[:2] * scale), 1.0])
      np.testing.assert_allclose(sampled, point_j[:2] * scale, atol=1e-5)


def test_select_cells_counts_only_confident_non_ego_cells():
  """Hand-set confidences: one isolated confident cell lights up its 5x5 Gaussian footprint
  minus the 4 corners (21 cells at threshold 0.01), 8 cells in a map corner; the ego's
  and absent agents' cells are never counted."""
  logits = np.full((B, N, 16, 16, 2), -20.0, np.float32)
  logits[0, 0, 3, 3, 0] = 20.0  # ego: sends nothing, counts nothing
  logits[0, 1, 5, 5, 0] = 20.0  # 21 cells
  logits[0, 2, 10, 9, 1] = 20.0  # 21 cells (other anchor)
  logits[1, 1, 0, 0, 1] = 20.0  # map corner: 8 cells
  logits[1, 2, 7, 7, 0] = 20.0  # absent agent
  agent_mask = jnp.array([[True, True, True], [True, True, False]])
  confidence = where2comm.smoothed_confidence(jnp.asarray(logits), 5, 1.0)
  mask = where2comm.select_cells(confidence, agent_mask, 0.01)
  np.testing.assert_array_equal(np.asarray(jnp.sum(mask[:, 1:], axis=(1, 2, 3))), [42, 8])
  np.testing.assert_array_equal(np.asarray(mask[:, 0]), 1.0)
  np.testing.assert_array_equal(np.asarray(mask[1, 2]), 0.0)
  footprint = np.asarray(mask[0, 1, 3:8, 3:8])
  np.testing.assert_array_equal(footprint[[0, 0, 4, 4], [0, 4, 0, 4]], 0.0)
  assert footprint.sum() == 21


def test_select_cells_random_top_k_keeps_the_most_confident():
  confidence = jax.random.uniform(jax.random.key(5), (B, N, 8, 8))
  agent_mask = jnp.array([[True, True, True], [True, True, False]])
  mask = np.asarray(where2comm.select_cells(confidence, agent_mask, 0.01, jnp.array([0.25, 0.5])))
  conf = np.asarray(confidence)
  for b, keep in ((0, 16), (1, 32)):
    for j in range(1, N):
      if not agent_mask[b, j]:
        assert mask[b, j].sum() == 0
        continue
      assert mask[b, j].sum() == keep
      assert conf[b, j][mask[b, j] > 0].min() > conf[b, j][mask[b, j] == 0].max()
  np.testing.assert_array_equal(mask[:, 0], 1.0)


def test_where2comm_sends_what_its_confidence_head_says():
  """All cells sent: every present non-ego cell counts; none sent: the non-ego features
  no longer reach the fused map."""
  fusion = build("where2comm")
  features, agent_mask, theta, kind = fusion.inputs
  side = GRID // 2

  def with_bias(bias):
    params = flax.core.unfreeze(fusion.variables)["params"]
    params = replace_params(params, lambda k: k == ("confidence_head", "kernel"), 0.0)
    params = replace_params(params, lambda k: k == ("confidence_head", "bias"), bias)
    return {**fusion.variables, "params": params}

  _, aux = fusion.apply_eval(with_bias(10.0), features, agent_mask, theta, kind)
  non_ego = np.array([2, 1])
  np.testing.assert_array_equal(np.asarray(aux["sent_cells"]), non_ego * side * side)
  level_cells = [(GRID // s) ** 2 for s in np.cumprod(fusion.config.backbone.strides)]
  np.testing.assert_array_equal(np.asarray(aux["sent_cells_per_level"]), non_ego[:, None] * np.array(level_cells)[None])
  # One agent's whole multi-level map, whatever the number of senders.
  full_map_values = sum(c * f for c, f in zip(level_cells, fusion.config.backbone.filters))
  assert where2comm.map_values(fusion.config, GRID, GRID) == full_map_values
  np.testing.assert_array_equal(np.asarray(aux["sent_values"]), full_map_values)

  silent = with_bias(-10.0)
  fused, aux = fusion.apply_eval(silent, features, agent_mask, theta, kind)
  np.testing.assert_array_equal(np.asarray(aux["sent_cells"]), 0)
  np.testing.assert_array_equal(np.asarray(aux["sent_values"]), 0)
  other = features.at[:, 1:].set(jax.random.normal(jax.random.key(6), features[:, 1:].shape))
  np.testing.assert_allclose(fusion.apply_eval(silent, other, agent_mask, theta, kind)[0], fused, atol=1e-6)


def test_where2comm_random_top_k_in_training():
  """With ``random_topk_in_training`` every present non-ego agent of a sample sends the
  same number of cells, drawn from the 'dropout' stream (at init the threshold sends none)."""
  fusion = build("where2comm", random_topk=True)
  features, agent_mask, theta, kind = fusion.inputs
  side = GRID // 2
  counts = []
  for seed in (7, 8):
    (_, aux), _ = fusion.apply_train(fusion.variables, jax.random.key(seed), features, agent_mask, theta, kind)
    per_agent = np.asarray(jnp.sum(aux["communication_mask"], axis=(2, 3)))
    assert per_agent[0, 1] == per_agent[0, 2] <= side * side
    assert per_agent[1, 2] == 0
    counts.append(per_agent[:, 1])
  assert np.any(counts[0] != counts[1])
  assert np.any(np.concatenate(counts) > 0)


def test_fusion_config_rejects_unknown_names():
  with pytest.raises(ValueError, match="configs/fusion.py"):
    fusion_configs.fusion_config("attfuse", "tiny")
  with pytest.raises(ValueError, match="configs/fusion.py"):
    fusion_configs.fusion_config("v2vnet", "huge")


def test_full_settings_are_heal_camera_yaml():
  v2xvit = fusion_configs.fusion_config("v2xvit", "full")
  assert v2xvit.depth == 3 and v2xvit.agent_attention.heads == 8
  assert list(v2xvit.window_attention.windows) == [4, 8, 16]
  assert list(v2xvit.window_attention.heads) == [16, 8, 4]
  cobevt = fusion_configs.fusion_config("cobevt", "full")
  assert (cobevt.depth, cobevt.dim_head, cobevt.window, cobevt.mlp_dim) == (3, 32, 4, 256)
  v2vnet = fusion_configs.fusion_config("v2vnet", "full")
  assert v2vnet.num_iterations == 2 and list(v2vnet.backbone.layer_nums) == [3, 5, 8]
  assert list(v2vnet.shrink.dims) == [256] and list(v2vnet.shrink.strides) == [2]
