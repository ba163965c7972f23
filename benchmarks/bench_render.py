"""Renderer speed: agent frames (all of one agent's cameras) per second.

Run: ``python benchmarks/bench_render.py [--repeats 3]``

One `full`-preset scenario (7 CAVs, 7 UAVs, a 6 x 6-block town) is rendered
at the `tiny` (160 x 120) and `full` (800 x 600) resolutions, for a vehicle
agent (4 cameras) and a UAV agent (1 nadir camera). Prints frames/s, camera
rays per second, and the full/tiny ratios measured in the same run (the
reference is the tiny resolution; pixel count grows 25x).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from data_prep.synth import generator
from data_prep.synth import presets
from data_prep.synth import renderer


def _frames_per_second(world: generator.World, scene, agent, repeats: int) -> float:
  agent_scene = world.scene_for(scene, agent)
  for cam in agent.cameras:  # warm-up (also fills the pixel-direction cache)
    renderer.render(agent_scene, cam)
  start = time.perf_counter()
  for _ in range(repeats):
    for cam in agent.cameras:
      renderer.render(agent_scene, cam)
  return repeats / (time.perf_counter() - start)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__)
  parser.add_argument("--repeats", type=int, default=3)
  parser.add_argument("--seed", type=int, default=0)
  args = parser.parse_args()
  base = presets.get_config("full")
  rng = np.random.default_rng(args.seed)
  world = generator.build_world(base, rng)
  scene = world.scene(0.0)
  print(f"scene: {len(world.town.buildings.yaws)} buildings, {len(world.traffic.ids)} vehicles")
  results = {}
  for name, (w, h) in (("tiny", (160, 120)), ("full", (800, 600))):
    sized = dataclasses.replace(world, cfg=dataclasses.replace(base, image_width=w, image_height=h))
    agents = sized.agents(0.0)
    vehicle = next(a for a in agents if a.kind == "vehicle")
    uav = next(a for a in agents if a.kind == "uav")
    for kind, agent in (("vehicle", vehicle), ("uav", uav)):
      fps = _frames_per_second(sized, scene, agent, args.repeats)
      results[(name, kind)] = fps
      rays = fps * len(agent.cameras) * w * h
      print(f"{name:4s} {w}x{h} {kind:7s} ({len(agent.cameras)} cams): {fps:8.2f} frames/s  {rays / 1e6:6.2f} Mrays/s")
  for kind in ("vehicle", "uav"):
    ratio = results[("full", kind)] / results[("tiny", kind)]
    print(f"ratio full/tiny frames/s ({kind}): {ratio:.3f}  (pixels x25; ideal linear scaling = 0.040)")


if __name__ == "__main__":
  main()
