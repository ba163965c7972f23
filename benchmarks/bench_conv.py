r"""Every convolution of a model config, timed as XLA's and as `gair_jax.models.conv`'s GEMM form.

  python benchmarks/bench_conv.py [--config stage1|stage2] [--variant tiny|small|full] [--repeats 3]

Traces the model once (`model.init` on a `gair_jax.data.synthetic` batch)
with a flax interceptor that records the input shape, kernel, stride,
padding and groups of every `conv.Conv` / `conv.ConvTranspose` call, then
times each distinct shape, jitted, forward and forward + both gradients,
under ``conv.implementation("xla")`` and ``("gemm")`` in the same process.
Prints one row per shape (count = how many layers share it), the gemm / xla
ratios, and the totals weighted by count: the reference for the default
choice of `model.conv_impl` on this backend.
"""

from __future__ import annotations

import argparse
import collections

import jax
import jax.numpy as jnp
import numpy as np

from configs import stage1
from configs import stage2
from gair_jax.models import conv
import layer_calls


def conv_calls(config) -> collections.Counter:
  """``Counter`` of ``(kind, input shape, features, kernel, strides, padding, groups)`` of one init."""
  calls = collections.Counter()

  def record(next_fun, args, kwargs, context):
    module = context.module
    if context.method_name == "__call__" and isinstance(module, (conv.Conv, conv.ConvTranspose)):
      kind = "transpose" if isinstance(module, conv.ConvTranspose) else "conv"
      padding = module.padding if isinstance(module.padding, (int, str)) else tuple(tuple(p) for p in module.padding)
      strides = module.strides or 1
      calls[
        (
          kind,
          tuple(args[0].shape),
          module.features,
          tuple(module.kernel_size),
          (strides, strides) if isinstance(strides, int) else tuple(strides),
          padding,
          getattr(module, "feature_group_count", 1),
        )
      ] += 1
    return next_fun(*args, **kwargs)

  layer_calls.trace_model_init(config, record)
  return calls


def time_call(call, repeats: int) -> dict:
  """Seconds of forward and of forward + both gradients, per implementation."""
  kind, shape, features, kernel, strides, padding, groups = call
  if kind == "transpose":
    layer = conv.ConvTranspose(features, kernel, strides=strides, use_bias=False)
  else:
    layer = conv.Conv(features, kernel, strides=strides, padding=padding, feature_group_count=groups, use_bias=False)
  x = jnp.asarray(np.random.default_rng(0).normal(size=shape), jnp.float32)
  params = layer.init(jax.random.key(0), x)
  result = {}
  for impl in ("xla", "gemm"):
    with conv.implementation(impl):
      forward = jax.jit(layer.apply)
      both = jax.jit(jax.grad(lambda p, v: jnp.sum(layer.apply(p, v) ** 2), argnums=(0, 1)))
      result[impl] = (
        layer_calls.best_of(forward, (params, x), repeats),
        layer_calls.best_of(both, (params, x), repeats),
      )
  return result


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--config", default="stage1", choices=("stage1", "stage2"))
  parser.add_argument("--variant", default="small", choices=("tiny", "small", "full"))
  parser.add_argument("--repeats", type=int, default=3)
  args = parser.parse_args()
  config = {"stage1": stage1, "stage2": stage2}[args.config].get_config(args.variant)
  calls = conv_calls(config)
  print(
    f"{args.config}:{args.variant} on {jax.devices()[0].device_kind}: {sum(calls.values())} conv "
    f"layers, {len(calls)} distinct shapes; ms, best of {args.repeats}"
  )
  header = ("kind", "input", "out", "k", "s", "g", "n", "xla fwd", "xla f+b", "gemm fwd", "gemm f+b", "f+b gemm/xla")
  print(" | ".join(header))
  totals = np.zeros(4)
  for call, count in sorted(calls.items(), key=lambda kv: -np.prod(kv[0][1])):
    t = time_call(call, args.repeats)
    row = np.array([t["xla"][0], t["xla"][1], t["gemm"][0], t["gemm"][1]]) * 1e3
    totals += count * row
    kind, shape, features, kernel, strides, _, groups = call
    print(
      " | ".join(
        [
          kind,
          "x".join(map(str, shape)),
          str(features),
          f"{kernel[0]}x{kernel[1]}",
          str(strides[0]),
          str(groups),
          str(count),
        ]
        + [f"{v:.2f}" for v in row]
        + [f"{row[3] / row[1]:.2f}"]
      ),
      flush=True,
    )
  print(
    f"total over layers: xla fwd {totals[0]:.1f} ms, f+b {totals[1]:.1f} ms | gemm fwd "
    f"{totals[2]:.1f} ms, f+b {totals[3]:.1f} ms | f+b gemm/xla {totals[3] / totals[1]:.2f}"
  )


if __name__ == "__main__":
  main()
