"""Convolutions whose backward runs as GEMMs on XLA:CPU, drop-in for ``nn.Conv`` / ``nn.ConvTranspose``.

XLA:CPU has no fast path for the weight gradient of a convolution, none for
grouped or depthwise convolutions at all, and none for the weight gradient of
a transposed convolution (``../shared/reference/xla_cpu_training.md``: a
grouped 3x3 weight gradient ran ~110x the dense one's). `Conv` and
`ConvTranspose` keep flax's modules, parameters and initialisers exactly
(``kernel (kh, kw, C_in / groups, C_out)``, ``bias (C_out,)``), so checkpoints
and HEAL-shaped weights load unchanged; only the arithmetic differs, and only
under the ``"gemm"`` implementation:

* 1x1 convolutions: one ``dot_general`` (per group) on the strided input.
* depthwise (``groups == C_in == C_out``): a sum of ``kh * kw`` shifted
  per-channel products, whose gradients are shifted sums too.
* every other ``kh x kw`` convolution: a ``jax.custom_vjp`` whose forward and
  input gradient are XLA's dense convolution (grouped kernels expanded to a
  block-diagonal dense kernel while ``C_in <= _BLOCK_DIAGONAL_MAX_CHANNELS``,
  since XLA's dense path beats its grouped one even at ``groups`` times the
  FLOPs) and whose weight gradient is one GEMM per kernel tap (XLA's own
  weight gradient for inputs of at most 4 channels, the RGB stem).
* transposed convolutions with kernel == stride (the pyramid's deconvs): one
  GEMM to ``s * s * C_out`` channels, then depth-to-space.

Which implementation runs is decided while tracing: ``"xla"`` (plain
``lax`` convolutions, what GPUs and TPUs want), ``"gemm"``, or ``"auto"``
(``"gemm"`` on the CPU backend, ``"xla"`` elsewhere). The model enters
``implementation(model.conv_impl)`` around its body; outside any such block
the choice is ``"auto"``. The choice is read at trace time and is not part of
any jit cache key: trace a function once per implementation (the model's
config, which names it, is part of the cache key of training's compiled
step). Shapes are NHWC / HWIO throughout.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
import contextlib
import contextvars
import functools

import flax.linen as nn
import jax
from jax import lax
import jax.numpy as jnp

IMPLEMENTATIONS = ("auto", "xla", "gemm")

# Grouped kernels are expanded to block-diagonal dense ones up to this input width.
_BLOCK_DIAGONAL_MAX_CHANNELS = 256
# Ungrouped convs with at most this many input channels (the RGB stem) keep XLA's own weight
# gradient: per-tap GEMMs over 3-channel slices ran 4x slower on (24, 192, 256, 3) images.
_NATIVE_WEIGHT_GRADIENT_MAX_CHANNELS = 4

_IMPLEMENTATION = contextvars.ContextVar("gair_jax_conv_impl", default="auto")


@contextlib.contextmanager
def implementation(name: str) -> Iterator[None]:
  """Makes the convolutions traced inside the block use implementation ``name``."""
  if name not in IMPLEMENTATIONS:
    raise ValueError(f"model config: conv_impl must be one of {IMPLEMENTATIONS}, got {name!r}")
  token = _IMPLEMENTATION.set(name)
  try:
    yield
  finally:
    _IMPLEMENTATION.reset(token)


def resolved_implementation() -> str:
  """``"xla"`` or ``"gemm"``: the implementation in force, with ``"auto"`` resolved by backend."""
  name = _IMPLEMENTATION.get()
  if name == "auto":
    return "gemm" if jax.default_backend() == "cpu" else "xla"
  return name


def _taps(padded: jax.Array, kernel_hw, strides, out_hw) -> Iterator[tuple[int, int, jax.Array]]:
  """Yields ``(i, j, x_ij)``: the strided input window of kernel tap (i, j), ``(N, Ho, Wo, C)``."""
  (kh, kw), (sh, sw), (ho, wo) = kernel_hw, strides, out_hw
  for i in range(kh):
    for j in range(kw):
      yield (
        i,
        j,
        lax.slice(
          padded,
          (0, i, j, 0),
          (padded.shape[0], i + sh * (ho - 1) + 1, j + sw * (wo - 1) + 1, padded.shape[3]),
          (1, sh, sw, 1),
        ),
      )


def _out_hw(in_hw, kernel_hw, strides, padding):
  return tuple((size + lo + hi - k) // s + 1 for size, k, s, (lo, hi) in zip(in_hw, kernel_hw, strides, padding))


def _pad(x: jax.Array, padding) -> jax.Array:
  return jnp.pad(x, ((0, 0), tuple(padding[0]), tuple(padding[1]), (0, 0)))


def block_diagonal(kernel: jax.Array, groups: int) -> jax.Array:
  """``(kh, kw, C / g, O)`` grouped kernel -> the ``(kh, kw, C, O)`` dense kernel of the same conv."""
  kh, kw, cg, out = kernel.shape
  per_group = kernel.reshape(kh, kw, cg, groups, out // groups)
  dense = jnp.einsum("hwcgo,gq->hwqcgo", per_group, jnp.eye(groups, dtype=kernel.dtype))
  return dense.reshape(kh, kw, groups * cg, out)


def _xla_conv(x, kernel, strides, padding, groups):
  return lax.conv_general_dilated(
    x, kernel, strides, padding, feature_group_count=groups, dimension_numbers=("NHWC", "HWIO", "NHWC")
  )


def _dense_forward(x, kernel, strides, padding, groups):
  """XLA's dense path for the forward (block-diagonal kernel where that is the faster one)."""
  if groups > 1 and x.shape[-1] <= _BLOCK_DIAGONAL_MAX_CHANNELS:
    return _xla_conv(x, block_diagonal(kernel, groups), strides, padding, 1)
  return _xla_conv(x, kernel, strides, padding, groups)


def tap_weight_gradient(x, dy, kernel_hw, strides, padding, groups) -> jax.Array:
  """Weight gradient ``(kh, kw, C / g, O)`` of a conv as one GEMM per kernel tap.

  Args:
    x: ``(N, H, W, C)`` conv input.
    dy: ``(N, Ho, Wo, O)`` gradient of the conv output.
    kernel_hw, strides: ``(kh, kw)``, ``(sh, sw)``.
    padding: ``((lo_h, hi_h), (lo_w, hi_w))``.
    groups: feature groups ``g``.
  """
  n, ho, wo, out = dy.shape
  cin = x.shape[-1]
  dy_groups = dy.reshape(n * ho * wo, groups, out // groups)
  taps = []
  for _, _, window in _taps(_pad(x, padding), kernel_hw, strides, (ho, wo)):
    window = window.reshape(n * ho * wo, groups, cin // groups)
    taps.append(jnp.einsum("mgc,mgo->cgo", window, dy_groups).reshape(cin // groups, out))
  return jnp.stack(taps).reshape(kernel_hw + (cin // groups, out))


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3, 4))
def _conv_tap_grad(x, kernel, strides, padding, groups):
  return _dense_forward(x, kernel, strides, padding, groups)


def _conv_tap_grad_fwd(x, kernel, strides, padding, groups):
  return _dense_forward(x, kernel, strides, padding, groups), (x, kernel)


def _conv_tap_grad_bwd(strides, padding, groups, residuals, dy):
  x, kernel = residuals
  _, input_vjp = jax.vjp(lambda v: _dense_forward(v, kernel, strides, padding, groups), x)
  (dx,) = input_vjp(dy)
  if groups == 1 and x.shape[-1] <= _NATIVE_WEIGHT_GRADIENT_MAX_CHANNELS:
    _, kernel_vjp = jax.vjp(lambda k: _xla_conv(x, k, strides, padding, 1), kernel)
    (dkernel,) = kernel_vjp(dy)
  else:
    dkernel = tap_weight_gradient(x, dy, kernel.shape[:2], strides, padding, groups)
  return dx, dkernel.astype(kernel.dtype)


_conv_tap_grad.defvjp(_conv_tap_grad_fwd, _conv_tap_grad_bwd)


def _pointwise(x, kernel, strides, padding, groups):
  """1x1 conv as a (grouped) GEMM on the padded, strided input."""
  x = _pad(x, padding)[:, :: strides[0], :: strides[1], :]
  n, h, w, cin = x.shape
  out = kernel.shape[-1]
  if groups == 1:
    return jnp.einsum("nhwc,co->nhwo", x, kernel[0, 0])
  y = jnp.einsum(
    "nhwgc,cgo->nhwgo",
    x.reshape(n, h, w, groups, cin // groups),
    kernel[0, 0].reshape(cin // groups, groups, out // groups),
  )
  return y.reshape(n, h, w, out)


def _depthwise(x, kernel, strides, padding):
  """Depthwise conv (kernel ``(kh, kw, 1, C)``) as a sum of shifted per-channel products."""
  out_hw = _out_hw(x.shape[1:3], kernel.shape[:2], strides, padding)
  y = None
  for i, j, window in _taps(_pad(x, padding), kernel.shape[:2], strides, out_hw):
    term = window * kernel[i, j, 0]
    y = term if y is None else y + term
  return y


def gemm_conv(x: jax.Array, kernel: jax.Array, strides: Sequence[int], padding, groups: int = 1) -> jax.Array:
  """The ``"gemm"`` form of ``lax.conv_general_dilated`` (NHWC, HWIO, no dilation).

  Args:
    x: ``(N, H, W, C)``.
    kernel: ``(kh, kw, C / groups, O)``.
    strides: ``(sh, sw)``.
    padding: ``((lo_h, hi_h), (lo_w, hi_w))``.
    groups: feature groups.

  Returns:
    ``(N, Ho, Wo, O)``, equal to XLA's convolution up to float rounding.
  """
  strides = tuple(int(s) for s in strides)
  padding = tuple((int(lo), int(hi)) for lo, hi in padding)
  kh, kw, cg, out = kernel.shape
  if kh == kw == 1:
    return _pointwise(x, kernel, strides, padding, groups)
  if cg == 1 and groups == out == x.shape[-1]:
    return _depthwise(x, kernel, strides, padding)
  return _conv_tap_grad(x, kernel, strides, padding, groups)


_NHWC_HWIO = lax.ConvDimensionNumbers(lhs_spec=(0, 3, 1, 2), rhs_spec=(3, 2, 0, 1), out_spec=(0, 3, 1, 2))


def conv_general_dilated(
  lhs,
  rhs,
  window_strides,
  padding,
  lhs_dilation=None,
  rhs_dilation=None,
  dimension_numbers=None,
  feature_group_count=1,
  precision=None,
  **kwargs,
):
  """``lax.conv_general_dilated`` with `gemm_conv` where the implementation is ``"gemm"``.

  Only undilated 2-D NHWC / HWIO convolutions take the GEMM form; everything
  else (and everything under ``"xla"``) is passed to ``lax`` unchanged.
  """
  dims = lax.conv_dimension_numbers(lhs.shape, rhs.shape, dimension_numbers)
  undilated = all(d == 1 for d in (lhs_dilation or ())) and all(d == 1 for d in (rhs_dilation or ()))
  if (
    resolved_implementation() == "gemm"
    and lhs.ndim == 4
    and dims == _NHWC_HWIO
    and undilated
    and not kwargs.get("preferred_element_type")
  ):
    if isinstance(padding, str):
      padding = lax.padtype_to_pads(lhs.shape[1:3], rhs.shape[:2], window_strides, padding)
    return gemm_conv(lhs, rhs, window_strides, padding, feature_group_count)
  return lax.conv_general_dilated(
    lhs,
    rhs,
    window_strides,
    padding,
    lhs_dilation=lhs_dilation,
    rhs_dilation=rhs_dilation,
    dimension_numbers=dimension_numbers,
    feature_group_count=feature_group_count,
    precision=precision,
    **kwargs,
  )


class Conv(nn.Conv):
  """``nn.Conv`` (same fields, parameters and initialisers) through `conv_general_dilated`."""

  conv_general_dilated: nn.linear.ConvGeneralDilatedT | None = conv_general_dilated


def depth_to_space_transpose(x: jax.Array, kernel: jax.Array) -> jax.Array:
  """``lax.conv_transpose`` with kernel == stride (``transpose_kernel=False``) as one GEMM.

  ``x (N, H, W, C)``, ``kernel (s, s, C, O)`` -> ``(N, s H, s W, O)``: each
  input cell fills its own ``s x s`` output block through the spatially
  flipped kernel, ``y[n, s h + i, s w + j] = x[n, h, w] @ kernel[s - 1 - i, s - 1 - j]``.
  """
  n, h, w, _ = x.shape
  sh, sw, _, out = kernel.shape
  y = jnp.einsum("nhwc,ijco->nhiwjo", x, kernel[::-1, ::-1])
  return y.reshape(n, h * sh, w * sw, out)


class ConvTranspose(nn.ConvTranspose):
  """``nn.ConvTranspose`` (same fields and parameters); kernel == stride runs as a GEMM under ``"gemm"``.

  The GEMM form serves 2-D inputs with ``kernel_size == strides``, no kernel
  dilation and ``transpose_kernel=False``, where ``'SAME'`` and ``'VALID'``
  padding coincide; every other case is flax's own ``lax.conv_transpose``.
  """

  @nn.compact
  def __call__(self, inputs: jax.Array) -> jax.Array:
    kernel_size = tuple(self.kernel_size) if not isinstance(self.kernel_size, int) else (self.kernel_size,)
    strides = tuple(self.strides) if self.strides is not None else (1,) * len(kernel_size)
    gemm_form = (
      resolved_implementation() == "gemm"
      and inputs.ndim == 4
      and len(kernel_size) == 2
      and kernel_size == strides
      and self.padding in ("SAME", "VALID")
      and not self.transpose_kernel
      and self.mask is None
      and all(d == 1 for d in (self.kernel_dilation or (1,)))
    )
    if not gemm_form:
      return super().__call__(inputs)
    kernel = self.param("kernel", self.kernel_init, kernel_size + (inputs.shape[-1], self.features), self.param_dtype)
    bias = self.param("bias", self.bias_init, (self.features,), self.param_dtype) if self.use_bias else None
    inputs, kernel, bias = self.promote_dtype(inputs, kernel, bias, dtype=self.dtype)
    y = depth_to_space_transpose(inputs, kernel)
    return y if bias is None else y + bias
