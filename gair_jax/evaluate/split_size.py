r"""How many test scenarios an AP interval of a given width needs, measured on an evaluation's own matches.

  python -m gair_jax.evaluate.split_size RUN_DIR [--mode bev] [--iou 0.7] [--target 0.03] [--sizes 6,12,24,48]

RUN_DIR is an evaluation's workdir (its ``eval/matches.npz``) on a split of S
scenarios. For each size k of ``--sizes`` (at most S) it draws ``--draws``
random subsets of k scenarios (without replacement) and on each the scenario
bootstrap's 95 % interval (`gair_jax.evaluate.bootstrap`: k scenarios drawn with
replacement from the subset), and reports the mean half-width (high - low) / 2
per k. The AP of a set of independent scenarios spreads as 1 / sqrt(k), so
the least-squares fit ``half_width = c / sqrt(k)`` over the measured sizes
says how many scenarios ``--target`` needs (issue 34: about +-3 points for
ours' BEV AP@0.7). The subsets are of this model's frames: a model with
another AP has another spread.
"""

from __future__ import annotations

from collections.abc import Sequence
import math

from absl import app
from absl import flags
import numpy as np

from gair_jax.evaluate import bootstrap
from gair_jax.evaluate import matches as matches_lib
from gair_jax.evaluate.matches import MatchSet


def subset_weights(matches: MatchSet, chosen: Sequence[str], samples: int, rng: np.random.Generator) -> np.ndarray:
  """``(samples, F)`` frame weights: ``len(chosen)`` scenarios drawn with replacement from ``chosen`` (others 0)."""
  names = np.asarray(chosen, str)
  counts = rng.multinomial(len(names), np.full(len(names), 1.0 / len(names)), size=samples)
  column = {name: k for k, name in enumerate(names)}
  weights = np.zeros((samples, matches.num_frames))
  for frame, scenario in enumerate(np.asarray(matches.frame_scenario, str)):
    if scenario in column:
      weights[:, frame] = counts[:, column[scenario]]
  return weights


def half_widths_by_size(
  matches: MatchSet,
  mode: str,
  iou_threshold: float,
  sizes: Sequence[int],
  draws: int = 8,
  samples: int = 500,
  seed: int = 0,
) -> dict[int, float]:
  """``{k: mean half-width}`` of the 95 % interval of the AP over ``draws`` random subsets of k scenarios."""
  scenarios = np.unique(np.asarray(matches.frame_scenario, str))
  too_big = [k for k in sizes if not 2 <= k <= len(scenarios)]
  if too_big:
    raise ValueError(
      f"gair_jax/evaluate/split_size.py: sizes {too_big} are not between 2 and the {len(scenarios)} scenarios "
      "of the evaluation"
    )
  rng = np.random.default_rng(seed)
  out = {}
  for k in sizes:
    widths = []
    repeats = 1 if k == len(scenarios) else draws  # the whole split is one subset
    for _ in range(repeats):
      chosen = rng.choice(scenarios, size=k, replace=False)
      aps = bootstrap.weighted_ap(matches, mode, iou_threshold, subset_weights(matches, chosen, samples, rng))
      low, high = np.percentile(aps, [2.5, 97.5])
      widths.append((high - low) / 2.0)
    out[int(k)] = float(np.mean(widths))
  return out


def fit_scenarios(half_widths: dict[int, float], target: float) -> tuple[float, int]:
  """``(c, k)``: the least-squares ``half_width = c / sqrt(k)`` and the scenarios it needs for ``target``."""
  sizes = np.array(sorted(half_widths), np.float64)
  inv_sqrt = 1.0 / np.sqrt(sizes)
  widths = np.array([half_widths[int(k)] for k in sizes])
  c = float(inv_sqrt @ widths / (inv_sqrt @ inv_sqrt))
  return c, math.ceil((c / target) ** 2)


def report(run_dir, mode: str, iou_threshold: float, sizes: Sequence[int], target: float, **kwargs) -> str:
  """The markdown the command prints: one row per size, then the fit and the scenarios ``target`` needs."""
  match_set = matches_lib.load_matches(run_dir)
  widths = half_widths_by_size(match_set, mode, iou_threshold, sizes, **kwargs)
  c, needed = fit_scenarios(widths, target)
  whole = bootstrap.ap_interval(match_set, mode, iou_threshold, samples=kwargs.get("samples", 500))
  lines = [
    f"{mode.upper()} AP@{iou_threshold:g} of {run_dir}: {100 * whole.ap:.1f} % on "
    f"{len(np.unique(match_set.frame_scenario))} scenarios ({match_set.num_frames} frames)",
    "",
    "| scenarios | mean half-width (points) |",
    "|---|---|",
    *[f"| {k} | {100 * w:.1f} |" for k, w in widths.items()],
    "",
    f"fit: half-width = {100 * c:.1f} / sqrt(k) points; +-{100 * target:g} points needs about {needed} scenarios",
  ]
  return "\n".join(lines)


def main(argv) -> None:
  if len(argv) != 2:
    raise app.UsageError("name one evaluation workdir (the folder holding eval/matches.npz)")
  kwargs = dict(draws=flags.FLAGS.draws, samples=flags.FLAGS.samples, seed=flags.FLAGS.seed)
  sizes = [int(k) for k in flags.FLAGS.sizes]
  print(report(argv[1], flags.FLAGS.mode, flags.FLAGS.iou, sizes, flags.FLAGS.target, **kwargs))


if __name__ == "__main__":
  flags.DEFINE_enum("mode", "bev", ["bev", "3d"], "BEV or 3D AP.")
  flags.DEFINE_float("iou", 0.7, "IoU threshold (one of the evaluation's).")
  flags.DEFINE_float("target", 0.03, "Wanted half-width of the 95 % interval (a fraction: 0.03 = 3 points).")
  flags.DEFINE_list("sizes", ["6", "12", "24", "48"], "Subset sizes in scenarios (each at most the split's).")
  flags.DEFINE_integer("draws", 8, "Random subsets per size.")
  flags.DEFINE_integer("samples", 500, "Bootstrap resamples per subset.")
  flags.DEFINE_integer("seed", 0, "Seeds the subsets and the resamples.")
  app.run(main)
