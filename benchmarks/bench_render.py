"""Renderer speed: paper timestamps per second, this tree's renderer against a reference revision's.

Run: ``python benchmarks/bench_render.py [--reference 82fb081] [--processes 2] [--repeats 3]``

A paper timestamp is what the paper's setup renders per frame: 3 vehicles
(4 cameras each) and 2 UAVs (1 camera each) at 800 x 600, every camera's RGB,
depth and instance buffer, and each agent's visible-object counts (the input
of its visibility map). Each side draws its own `full`-preset world from the
same seed (3 CAVs, 2 UAVs) with its own generator, so a side pays for its own
world's content. The reference is the renderer of a git revision (default: the
last one of world v2), extracted with ``git archive`` into a temporary
folder and run from there; both sides run as fresh subprocesses, alternately,
``--processes`` of them side by side (the generator's ``--workers``), and the
figure is timestamps rendered per wall-clock second over all of them.

Prints per side the timestamps/s and per-camera Mrays/s, and the ratio
this/reference. Nothing is asserted; measure on a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
DEFAULT_REFERENCE = "82fb081"  # world v2's renderer (float64 shading); bd4f3e4 is world v1's
PAPER = dict(num_cavs=3, num_uavs=2, image_width=800, image_height=600)


def _render_timestamps(seed: int, repeats: int) -> dict:
  """In a worker: builds the world and renders `repeats` paper timestamps; returns counts and seconds."""
  import numpy as np

  from data_prep.synth import generator
  from data_prep.synth import presets
  from data_prep.synth import renderer
  from data_prep.synth import visibility

  cfg = presets.get_config("full", **PAPER)
  world = generator.build_world(cfg, np.random.default_rng(seed))
  agents = world.agents(0.0)
  rays = sum(len(a.cameras) for a in agents) * cfg.image_width * cfg.image_height

  def one(t: float) -> None:
    scene = world.scene(t)
    for agent in world.agents(t):
      agent_scene = world.scene_for(scene, agent)
      instances = [renderer.render(agent_scene, cam).instance for cam in agent.cameras]
      visibility.pixel_counts(instances, world.traffic.ids)

  one(0.0)  # warm-up: caches of pixel directions
  start = time.perf_counter()
  for k in range(repeats):
    one(0.1 * (k + 1))
  return {"timestamps": repeats, "seconds": time.perf_counter() - start, "rays": rays}


def _run_side(pythonpath: str, processes: int, seed: int, repeats: int) -> dict:
  """`processes` worker subprocesses side by side; timestamps per wall-clock second over all of them."""
  env = {**os.environ, "PYTHONPATH": pythonpath}
  cmd = [sys.executable, __file__, "--worker", "--seed", str(seed), "--repeats", str(repeats)]
  start = time.perf_counter()
  procs = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True) for _ in range(processes)]
  outs = [json.loads(p.communicate()[0].strip().splitlines()[-1]) for p in procs]
  wall = time.perf_counter() - start
  if any(p.returncode for p in procs):
    raise RuntimeError(f"a render worker failed (PYTHONPATH={pythonpath})")
  timestamps = sum(o["timestamps"] for o in outs)
  busy = max(o["seconds"] for o in outs)  # rendering only, without the workers' start and world building
  return {"timestamps_per_s": timestamps / busy, "wall_s": wall, "rays": outs[0]["rays"]}


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--reference", default=DEFAULT_REFERENCE, help="git revision whose renderer is the reference")
  parser.add_argument("--processes", type=int, default=2, help="render processes side by side (cores to use)")
  parser.add_argument("--repeats", type=int, default=3, help="timestamps each process renders after a warm-up")
  parser.add_argument("--rounds", type=int, default=2, help="alternating reference / this rounds")
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
  args = parser.parse_args()
  if args.worker:
    print(json.dumps(_render_timestamps(args.seed, args.repeats)))
    return
  with tempfile.TemporaryDirectory(prefix="bench_render_ref_") as ref_dir:
    archive = subprocess.run(
      ["git", "-C", str(REPO), "archive", args.reference, "data_prep", "gair_jax"], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", ref_dir], input=archive, check=True)
    sides = {"reference": ref_dir, "this": str(REPO)}
    results = {name: [] for name in sides}
    for _ in range(args.rounds):
      for name, path in sides.items():
        results[name].append(_run_side(path, args.processes, args.seed, args.repeats))
  print(
    f"paper timestamp: {PAPER['num_cavs']} V x 4 cams + {PAPER['num_uavs']} U x 1 cam at "
    f"{PAPER['image_width']}x{PAPER['image_height']}, RGB + depth + instance; {args.processes} processes"
  )
  best = {}
  for name, runs in results.items():
    best[name] = max(r["timestamps_per_s"] for r in runs)
    mrays = best[name] * runs[0]["rays"] / 1e6
    label = f"{name} ({args.reference})" if name == "reference" else name
    print(f"{label:22s} {best[name]:7.3f} timestamps/s  {mrays:7.2f} Mrays/s  (best of {len(runs)} rounds)")
  print(f"ratio this/reference: {best['this'] / best['reference']:.2f}")


if __name__ == "__main__":
  main()
