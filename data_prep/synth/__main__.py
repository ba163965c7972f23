"""Command line: ``python -m data_prep.synth --preset tiny --out RAW --seed 0 [--workers N]``.

Prints the generator's statistics (`generator.generate`'s return value) as JSON
on stdout; the progress bar goes to stderr.
"""

from __future__ import annotations

import json

from absl import app
from absl import flags

from data_prep.synth import generator
from data_prep.synth import presets


def main(argv) -> None:
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  f = flags.FLAGS
  stats = generator.generate(f.preset, f.out, seed=f.seed, progress=True, workers=f.workers)
  print(json.dumps(stats, indent=2))


def define_flags() -> None:
  """The command's flags, defined only when this module is the program."""
  flags.DEFINE_enum("preset", "tiny", sorted(presets.PRESETS), "Synthetic dataset preset.")
  flags.DEFINE_string("out", None, "Output root (gets train/ validate/ test/).")
  flags.DEFINE_integer("seed", 0, "Dataset seed; the same seed gives the same bytes.")
  flags.DEFINE_integer("workers", 1, "Processes rendering scenarios side by side.")
  flags.mark_flags_as_required(["out"])


if __name__ == "__main__":
  define_flags()
  app.run(main)
