"""TFDS build throughput: frames per second at 1 and 2 `data_prep.build` workers, in one run.

    python benchmarks/bench_build.py [--preset small] [--workers 1 2] [--timestamps 48]

Generates one train scenario of the preset (`data_prep.synth.generate`, trimmed
to `--timestamps` frames) once, then builds its `train` split into a fresh
temporary data_dir for each worker count and reports frames/s, camera
megapixels/s and the speed-up over the first count. The goal of issue 31 is
>= 1.7x at 2 workers; only a quiet machine with at least 2 free cores gives a
meaningful figure. Measured 2026-12-22 (quiet machine, small, 48 frames): 3.47 frames/s at 1 worker,
6.10 at 2 (1.76x); OPV2V's train split projected 2.9 h / 1.7 h. With 8 frames the second worker's start-up
(its imports) ate the gain: 1.02x.

It also projects the hours for OPV2V's train split from the megapixel rate:
6,764 frames (OPV2V's paper), an assumed mean of 3 connected vehicles per frame
(OPV2V has 2 to 7), 4 cameras of 800 x 600 each plus one depth map per camera
(OPV2V-H), i.e. a decode + encode of 2 x 800 x 600 pixels per camera, which
the small preset's cameras are rated on as well (its RGB and depth PNGs).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from data_prep import build
from data_prep import reader
from data_prep import synth

OPV2V_TRAIN_FRAMES = 6764
OPV2V_AGENTS_PER_FRAME = 3.0  # assumed mean
OPV2V_CAMERA_MEGAPIXELS = 4 * 0.8 * 0.6  # per agent: 4 cameras of 800 x 600


def camera_megapixels(raw: pathlib.Path) -> float:
  """Total megapixels of the train split's camera images (each also has a depth map of its size)."""
  total = 0
  for ref in reader.list_frames(raw, "train"):
    frame = reader.read_frame(ref)
    total += sum(image.shape[0] * image.shape[1] for image in frame["camera_images"])
  return total / 1e6


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--preset", default="small")
  parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
  parser.add_argument("--timestamps", type=int, default=48)  # 8 frames: the pool's start-up dominates (1.02x)
  args = parser.parse_args()
  with tempfile.TemporaryDirectory(prefix="bench_build_") as tmp:
    root = pathlib.Path(tmp)
    raw = root / "raw"
    synth.generate(
      preset=args.preset, out_dir=raw, seed=0, train_scenarios=1, validate_scenarios=0, test_scenarios=0,
      timestamps=args.timestamps,
    )  # fmt: skip
    frames = len(reader.list_frames(raw, "train"))
    megapixels = camera_megapixels(raw)
    print(f"[{args.preset}] {frames} train frames, {megapixels:.2f} camera megapixels")
    base = None
    for workers in args.workers:
      start = time.perf_counter()
      build.build_dataset(raw, root / f"tfds_w{workers}", splits=["train"], workers=workers)
      seconds = time.perf_counter() - start
      base = base or seconds
      hours = OPV2V_TRAIN_FRAMES * OPV2V_AGENTS_PER_FRAME * OPV2V_CAMERA_MEGAPIXELS / (megapixels / seconds) / 3600
      print(
        f"  workers={workers}: {frames / seconds:.2f} frames/s, {megapixels / seconds:.2f} camera MP/s, "
        f"{base / seconds:.2f}x of workers={args.workers[0]}; OPV2V train projected {hours:.1f} h"
      )


if __name__ == "__main__":
  main()
