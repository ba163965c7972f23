r"""Training-step time and peak memory of the stage-1 model, tiny and full.

  python benchmarks/bench_train_step.py [--variants tiny,full] [--steps 3] [--full_vehicles 1]

Each variant runs in its own subprocess (so its peak memory is its own) on a
`gair_jax.data.synthetic` batch with the shapes of `docs/data_format.md` §3
(random images and depths, OPV2V camera geometry, a few boxes): compile time, median
jitted train-step time (forward + backward + Adam), median forward-only time
(`train=False`) as the reference measured in the same process, their ratio,
and peak memory (max RSS on CPU; the device's peak bytes in use on GPU).
`tiny` uses its config's batch; `full` uses batch 1 and `--full_vehicles`
vehicles (the paper's V = 3 needs tens of GB on a CPU).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import resource
import statistics
import subprocess
import sys
import time

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]


def _time(fn, repeats: int) -> list[float]:
  import jax  # pylint: disable=g-import-not-at-top
  times = []
  for _ in range(repeats):
    start = time.perf_counter()
    jax.block_until_ready(fn())
    times.append(time.perf_counter() - start)
  return times


def run_one(variant: str, steps: int, full_vehicles: int) -> dict:
  """Measures one variant in this process; returns the figures."""
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  from configs import stage1  # pylint: disable=g-import-not-at-top
  from gair_jax.data import synthetic  # pylint: disable=g-import-not-at-top
  from gair_jax.train import train  # pylint: disable=g-import-not-at-top

  config = stage1.get_config(variant)
  if variant == "full":
    config.data.batch_size = 1
    config.data.max_vehicles = full_vehicles
  mesh = train.make_mesh()
  compiled = train.compiled_for(config, steps_per_epoch=1000, mesh=mesh)
  batch = train.global_batch(synthetic.synthetic_batch(config, config.data.batch_size), compiled.batch_sharding)

  start = time.perf_counter()
  variables = jax.block_until_ready(compiled.init(jax.random.key(0), batch))
  init_s = time.perf_counter() - start
  variables = {"params": variables["params"], "batch_stats": variables.get("batch_stats", {})}
  forward_exe = compiled.forward.lower(variables, batch).compile()
  forward_times = _time(lambda: forward_exe(variables, batch)["cls_logits"], steps + 1)[1:]
  state = {**variables, "opt_state": compiled.opt_init(variables["params"]),
           "step": jax.device_put(jnp.zeros((), jnp.int32), compiled.replicated)}
  start = time.perf_counter()
  step_exe = compiled.step.lower(state, batch).compile()
  compile_s = time.perf_counter() - start
  holder = {"state": state}

  def one_step():
    holder["state"], metrics = step_exe(holder["state"], batch)
    return metrics["total"]

  one_step()  # warm-up
  step_times = _time(one_step, steps)
  device = jax.devices()[0]
  stats = device.memory_stats() if device.platform == "gpu" else None
  step_s, forward_s = statistics.median(step_times), statistics.median(forward_times)
  return {
      "variant": variant, "device": f"{device.platform}:{device.device_kind}",
      "batch": config.data.batch_size, "vehicles": config.data.max_vehicles,
      "image_hw": list(config.data.veh_final_dim),
      "params": int(sum(x.size for x in jax.tree.leaves(variables["params"]))),
      "init_compile_and_run_s": round(init_s, 2), "step_compile_s": round(compile_s, 2),
      "train_step_s": round(step_s, 4), "forward_s": round(forward_s, 4),
      "train_over_forward": round(step_s / forward_s, 2),
      "peak_rss_gb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2),
      "peak_device_gb": round(stats["peak_bytes_in_use"] / 2**30, 2) if stats else None,
  }


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--variants", default="tiny,full")
  parser.add_argument("--steps", type=int, default=3, help="timed steps per variant (after a warm-up)")
  parser.add_argument("--full_vehicles", type=int, default=1)
  parser.add_argument("--one", help=argparse.SUPPRESS)
  args = parser.parse_args()
  if args.one:
    print(json.dumps(run_one(args.one, args.steps, args.full_vehicles)))
    return
  rows = []
  for variant in args.variants.split(","):
    proc = subprocess.run([sys.executable, __file__, "--one", variant, "--steps", str(args.steps),
                           "--full_vehicles", str(args.full_vehicles)],
                          cwd=REPO_ROOT, capture_output=True, text=True, check=False,
                          env={**os.environ, "PYTHONPATH": str(REPO_ROOT)})
    if proc.returncode:
      print(f"{variant}: failed\n{proc.stderr[-2000:]}")
      continue
    rows.append(json.loads(proc.stdout.strip().splitlines()[-1]))
  for row in rows:
    print(json.dumps(row))
  if rows:
    cols = ("variant", "device", "batch", "vehicles", "params", "step_compile_s", "train_step_s", "forward_s",
            "train_over_forward", "peak_rss_gb", "peak_device_gb")
    print(" | ".join(cols))
    for row in rows:
      print(" | ".join(str(row[c]) for c in cols))


if __name__ == "__main__":
  main()
