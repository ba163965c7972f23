"""Command line: ``python -m data_prep.synth --preset tiny --out RAW --seed 0``."""

from __future__ import annotations

import argparse
import json

from data_prep.synth import generator
from data_prep.synth import presets


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(prog="python -m data_prep.synth", description=__doc__)
  parser.add_argument("--preset", choices=sorted(presets.PRESETS), default="tiny")
  parser.add_argument("--out", required=True, help="output root (gets train/ validate/ test/)")
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--workers", type=int, default=1, help="processes rendering scenarios side by side")
  args = parser.parse_args(argv)
  stats = generator.generate(args.preset, args.out, seed=args.seed, progress=True, workers=args.workers)
  print(json.dumps(stats, indent=2))


if __name__ == "__main__":
  main()
