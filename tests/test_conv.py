"""The GEMM convolutions of `gair_jax.models.conv` against XLA's, values and both gradients."""

from __future__ import annotations

import flax.linen as nn
import jax
from jax import lax
import jax.extend
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from configs import stage2
from gair_jax import models
from gair_jax import xla_options
from gair_jax.data import synthetic
from gair_jax.models import conv
from gair_jax.train import losses

# XLA's backend optimisations off: compiles ~3x faster; these tests check values, not speed.
FAST_COMPILE = xla_options.RUN_ONCE_COMPILER_OPTIONS

# (kernel, C_in, C_out, groups, stride, padding): dense, few-channel, grouped, depthwise and 1x1 forms.
CONV_CASES = [
  (3, 8, 8, 1, 1, ((1, 1), (1, 1))),
  (3, 8, 12, 1, 2, ((1, 1), (1, 1))),
  (3, 6, 6, 1, 3, ((2, 0), (1, 2))),
  (5, 4, 8, 1, 1, ((0, 0), (0, 0))),
  (3, 3, 8, 1, 2, ((1, 1), (1, 1))),  # the RGB stem: XLA's own weight gradient
  (3, 8, 16, 4, 1, ((1, 1), (1, 1))),
  (3, 8, 16, 4, 2, ((1, 1), (1, 1))),
  (3, 8, 8, 2, 2, ((0, 0), (0, 0))),
  (3, 8, 8, 8, 1, ((1, 1), (1, 1))),
  (7, 8, 8, 8, 1, ((3, 3), (3, 3))),
  (3, 8, 8, 8, 2, ((1, 1), (1, 1))),
  (1, 8, 16, 1, 1, ((0, 0), (0, 0))),
  (1, 8, 16, 1, 2, ((0, 0), (0, 0))),
  (1, 8, 16, 2, 1, ((0, 0), (0, 0))),
]


def _xla(x, kernel, strides, padding, groups):
  return lax.conv_general_dilated(
    x, kernel, strides, padding, feature_group_count=groups, dimension_numbers=("NHWC", "HWIO", "NHWC")
  )


def _value_and_grads(fn, x, kernel, dy):
  """`fn`'s value and both vector-Jacobian products, compiled as one program (fewer compiles than op by op)."""

  def both(x, kernel, dy):
    y, vjp = jax.vjp(fn, x, kernel)
    return (y,) + vjp(dy)

  return jax.jit(both).lower(x, kernel, dy).compile(FAST_COMPILE)(x, kernel, dy)


@pytest.fixture
def float64():
  jax.config.update("jax_enable_x64", True)
  yield
  jax.config.update("jax_enable_x64", False)


@pytest.mark.parametrize("k,cin,cout,groups,stride,padding", CONV_CASES)
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_gemm_conv_equals_xla_conv_and_its_gradients(k, cin, cout, groups, stride, padding, dtype, request):
  if dtype == "float64":
    request.getfixturevalue("float64")
  rng = np.random.default_rng(k * 100 + cin + groups + stride)
  x = jnp.asarray(rng.normal(size=(2, 9, 10, cin)), dtype)
  kernel = jnp.asarray(rng.normal(size=(k, k, cin // groups, cout)), dtype)
  strides = (stride, stride)
  reference = lambda a, b: _xla(a, b, strides, padding, groups)
  ours = lambda a, b: conv.gemm_conv(a, b, strides, padding, groups)
  dy = jnp.asarray(rng.normal(size=reference(x, kernel).shape), dtype)
  tol = 1e-12 if dtype == "float64" else 1e-4
  for got, want in zip(_value_and_grads(ours, x, kernel, dy), _value_and_grads(reference, x, kernel, dy)):
    assert got.shape == want.shape and got.dtype == want.dtype
    np.testing.assert_allclose(got, want, rtol=tol, atol=tol * float(jnp.max(jnp.abs(want))))


@pytest.mark.parametrize("stride", [2, 4])
@pytest.mark.parametrize("padding", ["SAME", "VALID"])
@pytest.mark.parametrize("use_bias", [False, True])
def test_conv_transpose_gemm_equals_flax_with_the_same_parameters(stride, padding, use_bias, float64):
  x = jax.random.normal(jax.random.key(stride), (2, 5, 6, 8), jnp.float64)
  flax_layer = nn.ConvTranspose(
    4, (stride, stride), strides=(stride, stride), padding=padding, use_bias=use_bias, param_dtype=jnp.float64
  )
  ours = conv.ConvTranspose(
    4, (stride, stride), strides=(stride, stride), padding=padding, use_bias=use_bias, param_dtype=jnp.float64
  )
  params = flax_layer.init(jax.random.key(0), x)
  assert jax.tree.map(jnp.shape, ours.init(jax.random.key(0), x)) == jax.tree.map(jnp.shape, params)
  params = jax.tree.map(lambda p: p + jax.random.normal(jax.random.key(1), p.shape, p.dtype), params)
  with conv.implementation("gemm"):
    y_ours, vjp_ours = jax.vjp(ours.apply, params, x)
  y_flax, vjp_flax = jax.vjp(flax_layer.apply, params, x)
  dy = jax.random.normal(jax.random.key(2), y_flax.shape, jnp.float64)
  np.testing.assert_allclose(y_ours, y_flax, rtol=1e-12, atol=1e-12)
  for got, want in zip(jax.tree.leaves(vjp_ours(dy)), jax.tree.leaves(vjp_flax(dy))):
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-11)


@pytest.mark.parametrize("groups", [1, 4, 8])
def test_conv_module_keeps_flax_parameters_and_matches_it(groups):
  x = jax.random.normal(jax.random.key(0), (2, 7, 9, 8))
  flax_layer = nn.Conv(8, (3, 3), strides=(2, 2), padding=1, feature_group_count=groups)
  ours = conv.Conv(8, (3, 3), strides=(2, 2), padding=1, feature_group_count=groups)
  params = flax_layer.init(jax.random.key(1), x)
  assert jax.tree.map(jnp.shape, ours.init(jax.random.key(1), x)) == jax.tree.map(jnp.shape, params)
  np.testing.assert_array_equal(ours.init(jax.random.key(1), x)["params"]["kernel"], params["params"]["kernel"])
  loss = lambda layer: jax.value_and_grad(lambda p: jnp.sum(jnp.sin(layer.apply(p, x))))(params)
  with conv.implementation("gemm"):
    value, grads = loss(ours)
  want_value, want_grads = loss(flax_layer)
  np.testing.assert_allclose(value, want_value, rtol=1e-5)
  for got, want in zip(jax.tree.leaves(grads), jax.tree.leaves(want_grads)):
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)


def _conv_primitives(fn, *args):
  """``feature_group_count`` of every convolution in the jaxpr of ``fn`` (nested jaxprs included)."""
  found = []

  def visit(jaxpr):
    for eqn in jaxpr.eqns:
      if eqn.primitive.name == "conv_general_dilated":
        found.append(eqn.params["feature_group_count"])
      for sub in jax.extend.core.jaxprs_in_params(eqn.params):
        visit(sub)

  visit(jax.make_jaxpr(fn)(*args).jaxpr)
  return found


def test_gemm_backward_has_no_grouped_xla_convolution_and_xla_keeps_lax():
  x = jnp.ones((1, 8, 8, 16))
  layer = conv.Conv(16, (3, 3), padding=1, feature_group_count=8, use_bias=False)
  params = layer.init(jax.random.key(0), x)

  # One function per implementation: the choice is made while tracing, and traces are cached.
  def grad():
    return jax.grad(lambda p: jnp.sum(layer.apply(p, x) ** 2))

  with conv.implementation("gemm"):
    groups = _conv_primitives(grad(), params)
    assert groups and set(groups) == {1}
  with conv.implementation("xla"):
    assert 8 in _conv_primitives(grad(), params)


def test_auto_is_gemm_on_cpu_and_unknown_names_are_refused():
  assert jax.default_backend() == "cpu"
  assert conv.resolved_implementation() == "gemm"
  with conv.implementation("xla"):
    assert conv.resolved_implementation() == "xla"
  with pytest.raises(ValueError, match="conv_impl must be one of"):
    with conv.implementation("cudnn"):
      pass


@pytest.mark.slow
def test_whole_model_loss_and_gradients_do_not_depend_on_the_implementation():
  """Tiny stage-2 model (UAV encoder, CDSC, pyramid, head: every conv kind), loss + gradient."""
  config = stage2.get_config("tiny")
  batch = jax.tree.map(jnp.asarray, synthetic.synthetic_batch(config, 2))
  results = {}
  for impl in ("xla", "gemm"):
    config.model.conv_impl = impl
    model = models.build_model(config.model)
    init = lambda b, model=model: model.init({"params": jax.random.key(0)}, b, train=False)
    variables = jax.jit(init).lower(batch).compile(FAST_COMPILE)(batch)  # eager: one compile per op, ~30 s

    def loss(params, model=model, variables=variables):
      out, _ = model.apply(
        {"params": params, "batch_stats": variables["batch_stats"]}, batch, train=True, mutable=["batch_stats"]
      )
      return losses.compute_losses(out, batch, config.model, config.loss)["total"]

    grad_fn = jax.jit(jax.value_and_grad(loss)).lower(variables["params"]).compile(FAST_COMPILE)
    results[impl] = grad_fn(variables["params"])
  (loss_xla, grads_xla), (loss_gemm, grads_gemm) = results["xla"], results["gemm"]
  np.testing.assert_allclose(loss_gemm, loss_xla, rtol=1e-5)
  flat_xla = jax.tree_util.tree_flatten_with_path(grads_xla)[0]
  flat_gemm = jax.tree.leaves(grads_gemm)
  assert len(flat_xla) == len(flat_gemm) > 50
  global_norm = float(optax.tree.norm(grads_xla))
  # float32 rounding differs between the two: on an AMD EPYC (2026-12-25) the whole gradient differs by 9e-4 of its
  # norm and the worst leaf, a BatchNorm of the fusion's first block, by 0.9 % (batch 2: BatchNorm's small variances
  # amplify rounding); a wrong convolution (padding, a flipped or transposed kernel) changes leaves by O(1).
  whole = float(optax.tree.norm(jax.tree.map(jnp.subtract, grads_gemm, grads_xla)))
  assert whole <= 3e-3 * global_norm, (whole, global_norm)
  for (path, want), got in zip(flat_xla, flat_gemm):
    # Leaves whose true gradient is ~0 (a conv right before a BatchNorm: its bias) hold
    # rounding noise in both; they are held to the scale of the whole gradient.
    error = float(jnp.linalg.norm(got - want))
    assert error <= 3e-2 * float(jnp.linalg.norm(want)) + 1e-6 * global_norm, (
      jax.tree_util.keystr(path),
      error,
      float(jnp.linalg.norm(want)),
    )
