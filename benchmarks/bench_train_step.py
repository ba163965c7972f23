r"""Training-step time, throughput, memory and MFU of the stage-1 model; a PyTorch twin of Pyramid Fusion.

  python benchmarks/bench_train_step.py [--variants tiny,full] [--steps 3] [--warmup 3] [--full_vehicles 1]
      [--dtype float32|bfloat16] [--conv_impl xla,gemm] [--peak_flops F]
  python benchmarks/bench_train_step.py --twin [--twin_hw 128] [--twin_agents 1,3] [--conv_impl xla,gemm]

Variants: each runs in its own subprocess (so its peak memory is its own) on
a `gair_jax.data.synthetic` batch with the shapes of `docs/data_format.md` §3
(random images and depths, OPV2V camera geometry, a few boxes) on the default JAX device
(CPU or GPU, no change needed). Four executables are timed: the jitted train
step (forward + backward + Adam), the forward-only pass (`train=False`), the
training-mode forward + loss alone (`train_forward_s`, batch statistics, no
gradient) and the same with the gradient of the trainable groups and no
optimizer (`gradient_s`). Each runs `--warmup` times untimed, then each of
`--steps` rounds runs the four in turn, each twice in a row, and times the
second run (`interleaved_times`); every figure is a median over the rounds.
Printed: compile time, the step's time, camera images per second (batch x
agents x cameras / step time), the forward time and the step's ratio to it,
the backward's share `backward_over_forward` (the median over rounds of
`(gradient - train_forward) / train_forward`, the two timed in the same
round), the rest of the step (`optimizer_s` = step - gradient: Adam and the
update), peak memory (the device's peak bytes in use on GPU, max RSS on CPU), the step's FLOPs from XLA's cost analysis and MFU =
FLOPs / (step time x the device's peak FLOP/s, `PEAK_FLOPS` or --peak_flops;
n/a on CPU unless given). `--dtype bfloat16` sets `model.dtype` (float32
params, bfloat16 compute; `gair_jax/train/mixed_precision.py`). `tiny` uses its
config's batch; `full` uses batch 1 and `--full_vehicles` vehicles (the
paper's V = 3 needs tens of GB on a CPU).

`--twin`: one train step (forward, backward, Adam 1e-3) and one forward of
`gair_jax.models.fusion.pyramid.PyramidFusion` with HEAL's full config
(`configs/model.py` full `model.fusion`) against its PyTorch twin
(`benchmarks/pyramid_twin_torch.py`, CPU, needs the `bench` extra:
`pip install -e .[bench]`) on 2 samples x N agents of 64 x H x W BEV features,
2 CPU threads each (JAX in a subprocess with `JAX_PLATFORMS=cpu`), loss =
mean square of the fused map + of each occupancy level. Parameter counts and
output shapes must agree or the run fails. `--conv_impl` runs the JAX side once
per named `gair_jax.models.conv` implementation.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib.util
import json
import os
import pathlib
import resource
import statistics
import subprocess
import sys
import time

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
TWIN_THREADS = 2
TWIN_BATCH = 2
TWIN_CHANNELS = 64
# Extent (m) of the twin's BEV grid: HEAL's full +-51.2 m.
TWIN_EXTENT = 102.4

# Dense peak FLOP/s of one device (public datasheet figures, no sparsity), keyed by a substring of
# `device.device_kind`, checked in order: (bfloat16 on tensor cores, float32 on the non-tensor units).
# H100 SXM5 (kind "NVIDIA H100 80GB HBM3"): 989.4 TFLOP/s BF16, 66.9 TFLOP/s FP32; H100 PCIe: 756 / 51.2;
# H200: the H100 SXM's compute; A100 (SXM4 and PCIe): 312 / 19.5. XLA's default float32 precision on
# these GPUs may run convolutions and matmuls on TF32 tensor cores, so float32 MFU against the
# non-tensor peak can exceed 1. Other GPUs: pass --peak_flops. With several devices the cost analysis
# is taken to be that of one device's partitioned program, so MFU is per device.
PEAK_FLOPS = (
  ("H100 PCIe", {"bfloat16": 756e12, "float32": 51.2e12}),
  ("H100 80GB HBM3", {"bfloat16": 989.4e12, "float32": 66.9e12}),
  ("H200", {"bfloat16": 989.4e12, "float32": 66.9e12}),
  ("A100", {"bfloat16": 312e12, "float32": 19.5e12}),
)


def _time(fn, repeats: int) -> list[float]:
  import jax

  times = []
  for _ in range(repeats):
    start = time.perf_counter()
    jax.block_until_ready(fn())
    times.append(time.perf_counter() - start)
  return times


def interleaved_times(calls: dict, rounds: int, warmup: int) -> dict[str, list[float]]:
  """Seconds of each call in `calls` (name -> no-argument function), `rounds` times each.

  Every call first runs `warmup` times untimed (the first calls of a freshly
  compiled executable run slower). Then each round runs every call twice in a
  row, in turn, and times the second run. So each timed call follows a run of
  itself, as a training's steps do (timed straight after another executable,
  `tiny`'s training-mode forward read slower and its gradient faster than back
  to back: backward / forward 2.11-2.18 against 2.52-2.67 in one process), and
  a drift in the machine's speed (2 shared cores) falls on every call alike
  instead of on whichever was timed in that stretch.
  """
  for fn in calls.values():
    _time(fn, warmup)
  times = {name: [] for name in calls}
  for _ in range(rounds):
    for name, fn in calls.items():
      times[name].extend(_time(fn, 2)[1:])
  return times


def conv_implementation(name: str | None):
  """`gair_jax.models.conv.implementation(name)`, or no context when `name` is None."""
  if name is None:
    return contextlib.nullcontext()
  from gair_jax.models import conv

  return conv.implementation(name)


def step_flops(compiled) -> float | None:
  """FLOPs of one call of a compiled executable from XLA's cost analysis (None when unavailable)."""
  try:
    analysis = compiled.cost_analysis()
  except NotImplementedError:
    return None
  if isinstance(analysis, (list, tuple)):  # older JAX: one dict per computation
    analysis = analysis[0] if analysis else None
  if not analysis or "flops" not in analysis:
    return None
  return float(analysis["flops"])


def peak_flops_of(device_kind: str, dtype: str) -> float | None:
  """`PEAK_FLOPS` of the first key found in `device_kind`, or None (CPU, unknown GPU)."""
  for key, peaks in PEAK_FLOPS:
    if key in device_kind:
      return peaks[dtype]
  return None


def peak_memory_gb(device) -> tuple[float, str]:
  """`(GB, source)`: the device's peak bytes in use when it reports them (GPU), else this process's max RSS."""
  stats = device.memory_stats() if device.platform != "cpu" else None
  if stats and "peak_bytes_in_use" in stats:
    return round(stats["peak_bytes_in_use"] / 2**30, 2), "device"
  return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2), "max_rss"


def run_one(
  variant: str,
  steps: int,
  warmup: int,
  full_vehicles: int,
  dtype: str,
  conv_impl: str | None,
  peak_flops: float | None,
) -> dict:
  """Measures one variant in this process; returns the figures."""
  import jax
  import jax.numpy as jnp

  from configs import stage1
  from gair_jax.data import synthetic
  from gair_jax.train import train

  config = stage1.get_config(variant)
  config.train.xla_optimizations = True  # the step as trainings run it (`tiny` turns the passes off for CI)
  if variant == "full":
    config.data.batch_size = 1
    config.data.max_vehicles = full_vehicles
  config.model.dtype = dtype
  if conv_impl is not None:
    config.model.conv_impl = conv_impl
  mesh = train.make_mesh()
  compiled = train.compiled_for(config, mesh=mesh)
  local_batch = synthetic.synthetic_batch(config, config.data.batch_size)
  images_per_step = sum(int(local_batch[f"{g}_images"][..., 0, 0, 0].size) for g in ("veh", "uav"))
  batch = train.global_batch(local_batch, compiled.batch_sharding)

  start = time.perf_counter()
  variables = jax.block_until_ready(compiled.init(jax.random.key(0), batch))
  init_s = time.perf_counter() - start
  variables = {"params": variables["params"], "batch_stats": variables.get("batch_stats", {})}
  executables = {
    "forward": compiled.forward.lower(variables, batch).compile(),
    "train_forward": compiled.loss.lower(variables, batch).compile(),
    "gradient": compiled.gradient.lower(variables, batch).compile(),
  }
  # The step donates its state: it gets its own copy of the variables.
  state = {
    **jax.tree.map(jnp.copy, variables),
    "opt_state": compiled.opt_init(variables["params"]),
    "step": jax.device_put(jnp.zeros((), jnp.int32), compiled.replicated),
  }
  start = time.perf_counter()
  rate = jnp.float32(config.train.learning_rate)
  step_exe = compiled.step.lower(state, batch, rate).compile()
  compile_s = time.perf_counter() - start
  flops = step_flops(step_exe)
  holder = {"state": state}

  def one_step():
    holder["state"], metrics = step_exe(holder["state"], batch, rate)
    return metrics["total"]

  calls = {name: functools.partial(exe, variables, batch) for name, exe in executables.items()}
  calls["step"] = one_step
  times = interleaved_times(calls, steps, warmup)
  device = jax.devices()[0]
  step_s, forward_s = statistics.median(times["step"]), statistics.median(times["forward"])
  train_forward_s = statistics.median(times["train_forward"])
  gradient_s = statistics.median(times["gradient"])
  # Paired per round: each round's gradient against the same round's training-mode forward.
  backward_over_forward = statistics.median(
    (gradient - forward) / forward for gradient, forward in zip(times["gradient"], times["train_forward"])
  )
  peak = peak_flops or peak_flops_of(device.device_kind, dtype)
  memory_gb, memory_source = peak_memory_gb(device)
  return {
    "variant": variant,
    "device": f"{device.platform}:{device.device_kind}",
    "dtype": dtype,
    "conv_impl": conv_impl,
    "batch": config.data.batch_size,
    "vehicles": config.data.max_vehicles,
    "image_hw": list(config.data.veh_final_dim),
    "images_per_step": images_per_step,
    "params": int(sum(x.size for x in jax.tree.leaves(variables["params"]))),
    "init_compile_and_run_s": round(init_s, 2),
    "step_compile_s": round(compile_s, 2),
    "train_step_s": round(step_s, 4),
    "images_per_s": round(images_per_step / step_s, 2),
    "forward_s": round(forward_s, 4),
    "train_over_forward": round(step_s / forward_s, 2),
    "train_forward_s": round(train_forward_s, 4),
    "gradient_s": round(gradient_s, 4),
    "backward_over_forward": round(backward_over_forward, 2),
    "optimizer_s": round(step_s - gradient_s, 4),
    "peak_memory_gb": memory_gb,
    "memory_source": memory_source,
    "gflops_per_step": round(flops / 1e9, 1) if flops else None,
    "peak_flops": peak,
    "mfu": round(flops / (step_s * peak), 4) if flops and peak else "n/a",
  }


def twin_inputs(num_agents: int, hw: int, seed: int = 0):
  """The twin's inputs: ``(features (B, N, C, H, W) float32, agent_mask (B, N) bool, theta (B, N, 2, 3))``.

  Agent 0 is the ego (identity); agent ``i`` sits ``8 i`` m ahead and ``5 i`` m
  left of it, yawed ``20 i`` degrees (plus a per-sample offset), and theta is
  `gair_jax.models.warp.normalized_affine` of that pose on a square
  `TWIN_EXTENT` grid.
  """
  import numpy as np

  rng = np.random.default_rng(seed)
  features = rng.normal(size=(TWIN_BATCH, num_agents, TWIN_CHANNELS, hw, hw)).astype(np.float32)
  theta = np.zeros((TWIN_BATCH, num_agents, 2, 3), np.float32)
  for b in range(TWIN_BATCH):
    for i in range(num_agents):
      yaw = np.deg2rad(20.0 * i + 7.0 * b * (i > 0))
      rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
      to_agent_trans = -rot.T @ np.array([8.0 * i, 5.0 * i])
      theta[b, i, :, :2] = rot.T
      theta[b, i, :, 2] = to_agent_trans * 2.0 / TWIN_EXTENT
  return features, np.ones((TWIN_BATCH, num_agents), bool), theta


def twin_pyramid_config() -> dict:
  """HEAL's Pyramid Fusion config: `model.fusion` of configs/model.py's full variant, without its name."""
  from configs import model as model_configs

  config = model_configs.model_config("full").fusion.to_dict()
  del config["name"]
  return config


def run_twin_jax(num_agents: int, hw: int, steps: int, conv_impl: str | None) -> dict:
  """Times PyramidFusion's train step (Adam 1e-3) and forward in this process; returns the figures."""
  import jax
  import jax.numpy as jnp
  import ml_collections
  import numpy as np
  import optax

  from gair_jax.models.fusion import pyramid

  features, agent_mask, theta = twin_inputs(num_agents, hw)
  # Pyramid Fusion reads row 0 of the pairwise matrices (every agent into the ego's frame).
  pairwise = np.broadcast_to(theta[:, None], (TWIN_BATCH, num_agents) + theta.shape[1:])
  inputs = (
    jnp.asarray(np.moveaxis(features, 2, -1)),
    jnp.asarray(agent_mask),
    jnp.asarray(pairwise),
    jnp.zeros((TWIN_BATCH, num_agents), jnp.int32),
  )
  module = pyramid.PyramidFusion(ml_collections.ConfigDict(twin_pyramid_config()))
  tx = optax.adam(1e-3)

  def init(rng, inputs):
    with conv_implementation(conv_impl):
      return module.init(rng, *inputs, train=False)

  def loss_fn(params, batch_stats, inputs):
    with conv_implementation(conv_impl):
      (fused, aux), updates = module.apply(
        {"params": params, "batch_stats": batch_stats}, *inputs, train=True, mutable=["batch_stats"]
      )
    loss = jnp.mean(fused**2) + sum(jnp.mean(o**2) for o in aux["occupancy"])
    return loss, updates["batch_stats"]

  def step(state, inputs):
    (loss, batch_stats), grads = jax.value_and_grad(loss_fn, has_aux=True)(
      state["params"], state["batch_stats"], inputs
    )
    updates, opt_state = tx.update(grads, state["opt_state"], state["params"])
    return {
      "params": optax.apply_updates(state["params"], updates),
      "batch_stats": batch_stats,
      "opt_state": opt_state,
    }, loss

  def forward(variables, inputs):
    with conv_implementation(conv_impl):
      return module.apply(variables, *inputs, train=False)

  variables = jax.jit(init)(jax.random.key(0), inputs)
  forward_exe = jax.jit(forward).lower(variables, inputs).compile()
  fused, aux = forward_exe(variables, inputs)  # warm-up
  forward_s = statistics.median(_time(lambda: forward_exe(variables, inputs), steps))
  # The step donates its state, so `variables` is not used after this point.
  state = {**variables, "opt_state": tx.init(variables["params"])}
  start = time.perf_counter()
  step_exe = jax.jit(step, donate_argnums=0).lower(state, inputs).compile()
  compile_s = time.perf_counter() - start
  holder = {"state": state}

  def one_step():
    holder["state"], loss = step_exe(holder["state"], inputs)
    return loss

  one_step()  # warm-up
  step_s = statistics.median(_time(one_step, steps))
  return {
    "params": int(sum(x.size for x in jax.tree.leaves(variables["params"]))),
    "fused_shape": list(fused.shape),
    "occupancy_shapes": [list(o.shape) for o in aux["occupancy"]],
    "train_step_s": step_s,
    "forward_s": forward_s,
    "compile_s": compile_s,
    "device": f"{jax.devices()[0].platform}",
    "version": jax.__version__,
  }


def _subprocess_json(argv: list[str], extra_env: dict | None = None) -> dict | None:
  """Runs this script with `argv`; returns the JSON of its last stdout line, or None after printing stderr."""
  proc = subprocess.run(
    [sys.executable, __file__, *argv],
    cwd=REPO_ROOT,
    capture_output=True,
    text=True,
    check=False,
    env={**os.environ, "PYTHONPATH": str(REPO_ROOT), **(extra_env or {})},
  )
  if proc.returncode:
    print(f"{' '.join(argv)}: failed\n{proc.stderr[-2000:]}")
    return None
  return json.loads(proc.stdout.strip().splitlines()[-1])


def _print_table(cols, rows) -> None:
  print(" | ".join(cols))
  for row in rows:
    print(" | ".join("-" if row[c] is None else str(row[c]) for c in cols))


def twin(args, conv_impls) -> int:
  """`--twin`: PyramidFusion in JAX against its PyTorch twin; returns the exit status."""
  if importlib.util.find_spec("torch") is None:
    print(
      "--twin needs PyTorch, which is not installed: `pip install -e .[bench]` (CPU wheels: "
      "`pip install torch --index-url https://download.pytorch.org/whl/cpu`).",
      file=sys.stderr,
    )
    return 2
  # Both frameworks on the same first TWIN_THREADS CPUs (the JAX subprocess inherits the affinity;
  # XLA:CPU sizes its thread pool by it).
  os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:TWIN_THREADS])
  sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
  import pyramid_twin_torch

  pyramid = twin_pyramid_config()
  torch_params = pyramid_twin_torch.parameter_count(pyramid_twin_torch.PyramidFusion(TWIN_CHANNELS, **pyramid))
  print(
    f"PyramidFusion {pyramid}; inputs {TWIN_BATCH} x N x {TWIN_CHANNELS} x {args.twin_hw} x {args.twin_hw}, "
    f"{TWIN_THREADS} threads each"
  )
  rows = []
  for num_agents in (int(n) for n in args.twin_agents.split(",")):
    jax_rows = []
    for impl in conv_impls:
      argv = ["--twin_one", str(num_agents), "--twin_hw", str(args.twin_hw), "--steps", str(args.steps)]
      result = _subprocess_json(argv + (["--conv_impl", impl] if impl else []), {"JAX_PLATFORMS": "cpu"})
      if result is None:
        return 1
      print(f"parameters: JAX {result['params']:,} | PyTorch {torch_params:,}")
      if result["params"] != torch_params:
        print(
          f"FAIL: the PyTorch twin has {torch_params:,} parameters, PyramidFusion {result['params']:,}; "
          "benchmarks/pyramid_twin_torch.py no longer matches gair_jax/models/fusion/pyramid.py",
          file=sys.stderr,
        )
        return 1
      jax_rows.append({**result, "framework": f"jax {result['version']}", "conv_impl": impl or "-"})
    features, agent_mask, theta = twin_inputs(num_agents, args.twin_hw)
    torch_row = pyramid_twin_torch.run(pyramid, features, agent_mask, theta, args.steps, TWIN_THREADS)
    for row in jax_rows:
      for key in ("fused_shape", "occupancy_shapes"):
        if row[key] != torch_row[key]:
          print(f"FAIL: {key} JAX {row[key]} vs PyTorch {torch_row[key]}", file=sys.stderr)
          return 1
    for row in [*jax_rows, {**torch_row, "framework": f"torch {torch_row['version']}", "conv_impl": "-"}]:
      rows.append(
        {
          "agents": num_agents,
          "framework": row["framework"],
          "conv_impl": row["conv_impl"],
          "params": row["params"],
          "fused_shape": "x".join(map(str, row["fused_shape"])),
          "compile_s": round(row["compile_s"], 1) if "compile_s" in row else "-",
          "train_step_s": round(row["train_step_s"], 3),
          "forward_s": round(row["forward_s"], 3),
          "step_jax_over_torch": round(row["train_step_s"] / torch_row["train_step_s"], 2),
          "forward_jax_over_torch": round(row["forward_s"] / torch_row["forward_s"], 2),
        }
      )
  _print_table(
    (
      "agents",
      "framework",
      "conv_impl",
      "params",
      "fused_shape",
      "compile_s",
      "train_step_s",
      "forward_s",
      "step_jax_over_torch",
      "forward_jax_over_torch",
    ),
    rows,
  )
  return 0


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--variants", default="tiny,full")
  parser.add_argument(
    "--steps",
    type=int,
    default=3,
    help="timed rounds per variant (each times every executable once); --twin: timed steps per framework",
  )
  parser.add_argument(
    "--warmup",
    type=int,
    default=3,
    help="untimed calls of each executable before the rounds (variants only; --twin warms up once)",
  )
  parser.add_argument("--full_vehicles", type=int, default=1)
  parser.add_argument(
    "--dtype",
    default="float32",
    choices=("float32", "bfloat16"),
    help="model.dtype: compute dtype (params stay float32)",
  )
  parser.add_argument(
    "--conv_impl",
    help="comma-separated model.conv_impl values (e.g. xla,gemm), one row each; default the config's ('auto')",
  )
  parser.add_argument("--peak_flops", type=float, help="device peak FLOP/s for MFU (default: PEAK_FLOPS by GPU)")
  parser.add_argument("--twin", action="store_true", help="PyramidFusion (JAX) against its PyTorch twin")
  parser.add_argument("--twin_hw", type=int, default=128, help="BEV height = width of the twin's inputs")
  parser.add_argument("--twin_agents", default="1,3", help="comma-separated agent counts N of the twin")
  parser.add_argument("--one", help=argparse.SUPPRESS)
  parser.add_argument("--twin_one", type=int, help=argparse.SUPPRESS)
  args = parser.parse_args()
  if args.one:
    print(
      json.dumps(
        run_one(args.one, args.steps, args.warmup, args.full_vehicles, args.dtype, args.conv_impl, args.peak_flops)
      )
    )
    return
  if args.twin_one:
    print(json.dumps(run_twin_jax(args.twin_one, args.twin_hw, args.steps, args.conv_impl)))
    return
  conv_impls = args.conv_impl.split(",") if args.conv_impl else [None]
  if args.twin:
    sys.exit(twin(args, conv_impls))
  rows = []
  for variant in args.variants.split(","):
    for impl in conv_impls:
      argv = [
        "--one",
        variant,
        "--steps",
        str(args.steps),
        "--warmup",
        str(args.warmup),
        "--full_vehicles",
        str(args.full_vehicles),
        "--dtype",
        args.dtype,
      ] + (["--conv_impl", impl] if impl else [])
      argv += ["--peak_flops", str(args.peak_flops)] if args.peak_flops else []
      row = _subprocess_json(argv)
      if row is not None:
        rows.append(row)
  for row in rows:
    print(json.dumps(row))
  if rows:
    _print_table(
      (
        "variant",
        "device",
        "dtype",
        "conv_impl",
        "batch",
        "vehicles",
        "images_per_step",
        "params",
        "step_compile_s",
        "train_step_s",
        "images_per_s",
        "forward_s",
        "train_over_forward",
        "train_forward_s",
        "gradient_s",
        "backward_over_forward",
        "optimizer_s",
        "peak_memory_gb",
        "memory_source",
        "gflops_per_step",
        "mfu",
      ),
      rows,
    )


if __name__ == "__main__":
  main()
