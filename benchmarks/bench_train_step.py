r"""Training-step time and peak memory of the stage-1 model, tiny and full.

  python benchmarks/bench_train_step.py [--variants tiny,full] [--steps 3] [--full_vehicles 1]

Each variant runs in its own subprocess (so its peak memory is its own) on a
synthetic batch with the shapes of `docs/data_format.md` §3 (random images
and depths, plausible camera geometry, a few boxes): compile time, median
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


def _camera_to_agent_vehicle(yaw_deg: float):
  import numpy as np  # pylint: disable=g-import-not-at-top
  # OpenCV axes (x right, y down, z forward) of a camera looking along agent +x, then yawed.
  base = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
  c, s = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
  m = np.eye(4)
  m[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ base
  m[:3, 3] = [0.0, 0.0, 1.6]
  return m


def synthetic_batch(config, batch_size: int, seed: int = 0) -> dict:
  """A §3 batch of `config.data`'s shapes: random content, valid geometry (ego frame = agent frames)."""
  import numpy as np  # pylint: disable=g-import-not-at-top
  rng = np.random.default_rng(seed)
  d = config.data
  b, m = batch_size, d.max_boxes
  batch = {"ego_kind": np.zeros((b,), np.int32), "ego_pose": np.zeros((b, 6), np.float32)}
  half = config.lidar_range[3] * 0.8
  boxes = np.zeros((b, m, 7), np.float32)
  boxes[:, :, :2] = rng.uniform(-half, half, (b, m, 2))
  boxes[:, :, 2:6] = [-1.0, 4.2, 1.8, 1.5]
  boxes[:, :, 6] = rng.uniform(-np.pi, np.pi, (b, m))
  mask = np.zeros((b, m), bool)
  mask[:, :8] = True
  batch.update(gt_boxes=boxes, gt_mask=mask, gt_ids=np.where(mask, np.arange(m), -1).astype(np.int32))
  uav_nadir = np.eye(4)
  uav_nadir[:3, :3] = [[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]
  groups = (("veh", d.max_vehicles, 4, d.veh_final_dim, 30.0),
            ("uav", d.max_uavs, 1, d.uav_final_dim, 50.0))
  for g, n, cams, (h, w), depth_scale in groups:
    k = np.array([[w / 2.0, 0.0, w / 2.0], [0.0, w / 2.0, h / 2.0], [0.0, 0.0, 1.0]], np.float32)
    cam_to_agent = (np.stack([_camera_to_agent_vehicle(90.0 * i) for i in range(cams)]) if g == "veh"
                    else uav_nadir[None])
    batch.update({
        f"{g}_mask": np.ones((b, n), bool),
        f"{g}_ids": np.broadcast_to(np.arange(n, dtype=np.int32), (b, n)).copy(),
        f"{g}_images": rng.normal(size=(b, n, cams, h, w, 3)).astype(np.float32),
        f"{g}_depth": rng.uniform(0.5, 1.5, (b, n, cams, h, w)).astype(np.float32) * depth_scale,
        f"{g}_intrinsics": np.broadcast_to(k, (b, n, cams, 3, 3)).copy(),
        f"{g}_cam_to_agent": np.broadcast_to(cam_to_agent, (b, n, cams, 4, 4)).astype(np.float32),
        f"{g}_post_rot": np.broadcast_to(np.eye(3, dtype=np.float32), (b, n, cams, 3, 3)).copy(),
        f"{g}_post_trans": np.zeros((b, n, cams, 3), np.float32),
        f"{g}_agent_to_ego": np.broadcast_to(np.eye(4, dtype=np.float32), (b, n, 4, 4)).copy(),
        f"{g}_pose": np.zeros((b, n, 6), np.float32),
        f"{g}_gt_boxes": np.broadcast_to(boxes[:, None], (b, n, m, 7)).copy(),
        f"{g}_gt_mask": np.broadcast_to(mask[:, None], (b, n, m)).copy(),
    })
  batch["uav_offset_gt"] = np.zeros((b, d.max_uavs, 3), np.float32)
  return batch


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
  from gair_jax.train import train  # pylint: disable=g-import-not-at-top

  config = stage1.get_config(variant)
  if variant == "full":
    config.data.batch_size = 1
    config.data.max_vehicles = full_vehicles
  mesh = train.make_mesh()
  compiled = train.compiled_for(config, steps_per_epoch=1000, mesh=mesh)
  batch = train.global_batch(synthetic_batch(config, config.data.batch_size), compiled.batch_sharding)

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
