r"""Every BatchNorm of a model config, timed as flax's ``nn.BatchNorm`` and as `gair_jax.models.batch_norm`.

  python benchmarks/bench_batch_norm.py [--config stage1|stage2|heal|v2vnet|v2xvit|cobevt|where2comm]
      [--variant tiny|small|full] [--repeats 5]

Traces the model once (`model.init` on a `gair_jax.data.synthetic` batch; a
baseline name means its Table II one-stage config) with a flax interceptor
that records the input shape of every `batch_norm.BatchNorm` call and whether
it is masked, then times each distinct shape, jitted, in training mode
(batch statistics, running averages updated), forward and forward + the
gradients of input, scale and bias: flax's BatchNorm with the per-sample mask
broadcast to the input (what `blocks.MaskedBatchNorm` ran before) against
`batch_norm.BatchNorm`, in the same process, on every third sample masked out.
Prints one row per shape (count = how many layers share it), the ours / flax
ratios and the totals weighted by count.
"""

from __future__ import annotations

import argparse
import collections

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from configs import stage1
from configs import stage2
from configs.experiments import table2
from gair_jax.models import batch_norm
import layer_calls


def batch_norm_calls(config) -> collections.Counter:
  """``Counter`` of ``(input shape, masked)`` over the BatchNorm calls of one init."""
  calls = collections.Counter()

  def record(next_fun, args, kwargs, context):
    if context.method_name == "__call__" and isinstance(context.module, batch_norm.BatchNorm):
      valid = args[1] if len(args) > 1 else kwargs.get("valid")
      calls[(tuple(args[0].shape), valid is not None)] += 1
    return next_fun(*args, **kwargs)

  layer_calls.trace_model_init(config, record)
  return calls


def time_call(shape, masked: bool, repeats: int) -> dict:
  """Seconds of the training-mode forward and of forward + gradients, flax's and ours."""
  rng = np.random.default_rng(0)
  x = jnp.asarray(rng.normal(1.0, 2.0, size=shape), jnp.float32)
  valid = jnp.arange(shape[0]) % 3 != 2 if masked else None
  mask = None if valid is None else jnp.broadcast_to(valid.reshape((-1,) + (1,) * (x.ndim - 1)), shape)
  layers = {
    "flax": (nn.BatchNorm(use_running_average=False, momentum=0.99, epsilon=1e-3), "mask", mask),
    "ours": (batch_norm.BatchNorm(use_running_average=False, momentum=0.99, epsilon=1e-3), "valid", valid),
  }
  result = {}
  for name, (layer, keyword, selection) in layers.items():
    variables = layer.init(jax.random.key(0), x, **{keyword: selection})

    def apply(params, v, selection, layer=layer, keyword=keyword, variables=variables):
      return layer.apply({**variables, "params": params}, v, mutable=["batch_stats"], **{keyword: selection})

    forward = jax.jit(apply)
    both = jax.jit(jax.grad(lambda p, v, s, apply=apply: jnp.sum(apply(p, v, s)[0] ** 2), argnums=(0, 1)))
    args = (variables["params"], x, selection)
    result[name] = (layer_calls.best_of(forward, args, repeats), layer_calls.best_of(both, args, repeats))
  return result


def _config(name: str, variant: str):
  if name in table2.BASELINES:
    return table2.baseline_config(variant, name, steps=1)
  return {"stage1": stage1, "stage2": stage2}[name].get_config(variant)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--config", default="heal", choices=("stage1", "stage2") + table2.BASELINES)
  parser.add_argument("--variant", default="small", choices=("tiny", "small", "full"))
  parser.add_argument("--repeats", type=int, default=5)
  args = parser.parse_args()
  calls = batch_norm_calls(_config(args.config, args.variant))
  print(
    f"{args.config}:{args.variant} on {jax.devices()[0].device_kind}: {sum(calls.values())} BatchNorms, "
    f"{len(calls)} distinct shapes; ms, best of {args.repeats}"
  )
  print(" | ".join(("input", "masked", "n", "flax fwd", "flax f+b", "ours fwd", "ours f+b", "f+b ours/flax")))
  totals = np.zeros(4)
  for (shape, masked), count in sorted(calls.items(), key=lambda kv: -np.prod(kv[0][0])):
    t = time_call(shape, masked, args.repeats)
    row = np.array([*t["flax"], *t["ours"]]) * 1e3
    totals += count * row
    cells = ["x".join(map(str, shape)), "yes" if masked else "no", str(count)]
    print(" | ".join(cells + [f"{v:.2f}" for v in row] + [f"{row[3] / row[1]:.2f}"]), flush=True)
  print(
    f"total over layers: flax fwd {totals[0]:.1f} ms, f+b {totals[1]:.1f} ms | ours fwd {totals[2]:.1f} ms, "
    f"f+b {totals[3]:.1f} ms | f+b ours/flax {totals[3] / totals[1]:.2f}"
  )


if __name__ == "__main__":
  main()
