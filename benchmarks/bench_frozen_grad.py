r"""What taking gradients of the trainable groups only saves when Table IV trains its compressor alone.

  python benchmarks/bench_frozen_grad.py [--variant tiny|small] [--repeats 5] [--ratio 4]

The compressor's training step (`gair_jax.experiments.compression`): the merged
model (vehicle ego, 3 V + 2 U, no SOPT) with `model.compression_ratio`, every
group but `compressor` frozen, on a `gair_jax.data.synthetic` batch of the
variant's shapes. In one process it times, interleaved, the loss gradient as
`train.Compiled` takes it (`train_state.grad_of_trainable`: the compressor
only, so the frozen encoders have no backward and frozen groups no weight
gradients) against the gradient over every group (the step before that
change, whose frozen gradients `set_to_zero` then discarded), and the whole
jitted train step; prints medians, their ratio and XLA's FLOPs of both.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--variant", default="tiny", choices=("tiny", "small"))
  parser.add_argument("--repeats", type=int, default=5)
  parser.add_argument("--ratio", type=int, default=4)
  args = parser.parse_args()

  import jax
  import jax.numpy as jnp

  from configs import stage1
  from gair_jax.data import synthetic
  from gair_jax.train import train
  from gair_jax.train import train_state

  config = stage1.get_config(args.variant)
  config.data.max_vehicles, config.data.max_uavs = 3, 2
  config.model.use_sopt = False
  config.model.compression_ratio = args.ratio
  config.train.frozen_modules = ("cdsc", "fusion", "head", "shrink", "uav_encoder", "veh_encoder")
  mesh = train.make_mesh()
  compiled = train.compiled_for(config, mesh=mesh)
  batch = train.global_batch(synthetic.synthetic_batch(config, config.data.batch_size), compiled.batch_sharding)
  variables = compiled.init(jax.random.key(0), batch)
  params, stats = variables["params"], variables.get("batch_stats", {})
  step0 = jnp.zeros((), jnp.int32)
  grads = {
    "compressor_only": jax.jit(train_state.grad_of_trainable(compiled.loss_fn, compiled.frozen)),
    "every_group": jax.jit(train_state.grad_of_trainable(compiled.loss_fn, ())),
  }
  executables = {name: fn.lower(params, stats, batch, step0).compile() for name, fn in grads.items()}
  # The step donates its state: give it copies, so `params` and `stats` stay alive for the gradients.
  state = jax.tree.map(jnp.copy, {**variables, "opt_state": compiled.opt_init(params), "step": step0})
  rate = jnp.float32(config.train.learning_rate)
  step_exe = compiled.step.lower(state, batch, rate).compile()
  times = {name: [] for name in (*executables, "train_step")}
  for exe in executables.values():  # warm-up
    jax.block_until_ready(exe(params, stats, batch, step0))
  state, _ = step_exe(state, batch, rate)
  for _ in range(args.repeats):  # interleaved, so load on the machine hits both alike
    for name, exe in executables.items():
      start = time.perf_counter()
      jax.block_until_ready(exe(params, stats, batch, step0))
      times[name].append(time.perf_counter() - start)
    start = time.perf_counter()
    state, metrics = step_exe(state, batch, rate)
    jax.block_until_ready(metrics["total"])
    times["train_step"].append(time.perf_counter() - start)
  median = {name: statistics.median(t) for name, t in times.items()}

  def flops(exe):
    analysis = exe.cost_analysis()
    analysis = analysis[0] if isinstance(analysis, (list, tuple)) else analysis
    return float(analysis["flops"]) if analysis and "flops" in analysis else None

  gflops = {name: flops(exe) for name, exe in executables.items()}
  print(
    json.dumps(
      {
        "variant": args.variant,
        "ratio": args.ratio,
        "batch": config.data.batch_size,
        "agents": [3, 2],
        "device": f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}",
        "median_s": {k: round(v, 4) for k, v in median.items()},
        "every_group_over_compressor_only": round(median["every_group"] / median["compressor_only"], 2),
        "gflops": {k: round(v / 1e9, 2) if v else None for k, v in gflops.items()},
        "all_times_s": {k: [round(x, 4) for x in v] for k, v in times.items()},
      },
      indent=1,
    )
  )


if __name__ == "__main__":
  main()
