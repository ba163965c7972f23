"""Input-pipeline throughput: samples per second, camera augmentation on vs off.

    python benchmarks/bench_pipeline.py [--sizes tiny small] [--samples 48] [--threads 0]

For each size it generates a few synthetic scenes (`data_prep.synth.generate`
with that preset, trimmed to a few frames), builds the `opv2v_air` TFDS dataset
in a temporary folder and times the training pipeline of `configs.common` of
that variant (3 vehicles + 2 UAVs, pose noise on). The reference in the same
run is the same pipeline with augmentation off (HEAL's deterministic eval
resize + crop), so the ratio is the cost of the random augmentation.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from configs.common import base_config
from data_prep import build
from data_prep import synth
from gair_jax.data import iterate
from gair_jax.data import make_dataset

# Generator overrides that keep each size to a handful of training frames.
SCENE_OVERRIDES = dict(train_scenarios=1, validate_scenarios=1, test_scenarios=1, timestamps=4)


def build_tfds(size: str, root: pathlib.Path) -> pathlib.Path:
  raw, data_dir = root / f"{size}_raw", root / f"{size}_tfds"
  start = time.perf_counter()
  synth.generate(preset=size, out_dir=raw, seed=0, **SCENE_OVERRIDES)
  build.build_dataset(raw_dir=raw, data_dir=data_dir, splits=["train"])
  print(f"[{size}] generated and built in {time.perf_counter() - start:.1f} s")
  return data_dir


def samples_per_second(size: str, data_dir: pathlib.Path, *, augment: bool, samples: int, threads: int) -> float:
  cfg = base_config(size)
  cfg.data.augment = augment
  cfg.data.read_threads = threads
  cfg.data.pose_noise_pos_std, cfg.data.pose_noise_yaw_std = 0.2, 0.2
  ds = make_dataset(
    cfg.data,
    data_dir,
    "train",
    seed=0,
    train=True,
    lidar_range=cfg.lidar_range,
    process_index=0,
    process_count=1,
    num_epochs=None,
  )
  it = iterate(ds)
  next(it)  # warm up: opens the shards, fills caches
  batches = max(1, samples // cfg.data.batch_size)
  start = time.perf_counter()
  for _ in range(batches):
    next(it)
  return batches * cfg.data.batch_size / (time.perf_counter() - start)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--sizes", nargs="+", default=["tiny", "small"], choices=["tiny", "small", "full"])
  parser.add_argument("--samples", type=int, default=48)
  parser.add_argument("--threads", type=int, default=0, help="grain read threads (0 = in the caller)")
  args = parser.parse_args()
  with tempfile.TemporaryDirectory() as tmp:
    rows = []
    for size in args.sizes:
      data_dir = build_tfds(size, pathlib.Path(tmp))
      cfg = base_config(size).data
      plain = samples_per_second(size, data_dir, augment=False, samples=args.samples, threads=args.threads)
      augmented = samples_per_second(size, data_dir, augment=True, samples=args.samples, threads=args.threads)
      rows.append((size, f"{cfg.veh_final_dim}", plain, augmented))
    print(
      f"\ntrain pipeline, {args.threads} read threads, samples = (frame, ego) with 3 vehicles x 4 cameras"
      " + 2 UAVs x 1 camera at most"
    )
    print(f"{'size':<6} {'final_dim':<11} {'no-aug samples/s':>17} {'aug samples/s':>14} {'aug / no-aug':>13}")
    for size, dim, plain, augmented in rows:
      print(f"{size:<6} {dim:<11} {plain:>17.1f} {augmented:>14.1f} {augmented / plain:>13.2f}")


if __name__ == "__main__":
  main()
