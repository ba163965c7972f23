r"""`python -m gair_jax.visualize scene RAW ...`: the raw-scene plot of `data_prep.visualize`.

  python -m gair_jax.visualize scene RAW --split test --scenario 2021_08_20_21_10_24 \
      --timestamp 000068 [--ego 641] --out scene.png

Raw OPV2V folders are `data_prep`'s to read, and `gair_jax` imports nothing
of `data_prep`, so this command runs `python -m data_prep.visualize` with the
same arguments in a child process and exits with its status. The plotting
pieces that scene is drawn with are `gair_jax.evaluate.plots`.
"""

from __future__ import annotations

from collections.abc import Sequence
import subprocess
import sys


def main(argv: Sequence[str]) -> int:
  """Runs `python -m data_prep.visualize *argv`; returns its exit status."""
  return subprocess.call([sys.executable, "-m", "data_prep.visualize", *argv])


if __name__ == "__main__":
  sys.exit(main(sys.argv[1:]))
