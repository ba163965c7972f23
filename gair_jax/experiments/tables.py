"""Markdown tables of the studies: a header, a separator and one line per row, from cells already formatted.

One convention for every study's AP: ``55.9 [52.1, 59.8]``, the AP in % and
its 95 % scenario-bootstrap interval in brackets (`gair_jax.evaluate.bootstrap`,
docs/evaluation.md); a paired difference to a reference row, from the same
resamples, is signed, ``+3.4 [+0.8, +6.1] *``, the ``*`` marking an interval
that excludes zero (`INTERVALS_NOTE` says so under each table).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from gair_jax.evaluate import bootstrap
from gair_jax.evaluate.matches import MatchSet
from gair_jax.evaluate.matches import VISIBILITY_SUBSETS

# The AP columns the studies tabulate, and how a mode is written in their tables.
METRICS = (("bev", "0.5"), ("bev", "0.7"), ("3d", "0.5"), ("3d", "0.7"))
MODE_LABELS = {"bev": "BEV", "3d": "3D"}
# What every study says under its tables about the brackets and the stars.
INTERVALS_NOTE = (
  "AP in %, VOC all-point, global sort; [low, high]: its 95 % interval from a bootstrap over the split's "
  "scenarios. Δ: a paired difference of AP on the same frames and resamples, * where its interval excludes zero."
)


def metric_label(mode: str, threshold: str) -> str:
  """`BEV AP@0.7` of ``("bev", "0.7")``."""
  return f"{MODE_LABELS[mode]} AP@{threshold}"


def percent(fraction: float) -> str:
  """An AP (a fraction) as the tables print it: in %, one decimal."""
  return f"{100 * fraction:.1f}"


def interval(ap: float | None, bounds: Sequence[float] | None = None) -> str:
  """``'55.9 [52.1, 59.8]'``: an AP (fraction) in % with its interval ``[low, high]``; ``'55.9'`` without one,
  ``'–'`` for an AP that does not exist (a subset without labels)."""
  if ap is None:
    return "–"
  return percent(ap) if bounds is None else f"{percent(ap)} [{percent(bounds[0])}, {percent(bounds[1])}]"


def ap_cells(ap: dict, metrics: Iterable[tuple[str, str]] = METRICS, intervals: dict | None = None) -> list[str]:
  """``ap[mode][threshold]`` (fractions, an evaluation's `ap`) in % for each ``(mode, threshold)``, each with its
  interval from ``intervals[mode][threshold]`` (an evaluation's `ap_ci95`) when given."""
  return [interval(ap[m][t], None if intervals is None else intervals[m][t]) for m, t in metrics]


def results_cells(results: dict, metrics: Iterable[tuple[str, str]] = METRICS) -> list[str]:
  """`ap_cells` of an evaluation's results (`results.json`: ``ap`` and, with intervals, ``ap_ci95``)."""
  return ap_cells(results["ap"], metrics, results.get("ap_ci95"))


def signed(fraction: float, digits: int = 1) -> str:
  """A difference of AP (fractions) in %, signed: ``'+3.4'``; a value that rounds to zero is ``'+0.0'``."""
  return f"{round(100 * fraction, digits) + 0.0:+.{digits}f}"


def difference(diff: bootstrap.PairedDifference | None, value: float | None = None) -> str:
  """``'+3.4 [+0.8, +6.1] *'``: a paired difference in % with its interval, ``*`` where it excludes zero.

  ``value`` alone (no resamples: ``eval.bootstrap_samples = 0``) prints the difference only.
  """
  if diff is None:
    return "—" if value is None else signed(value)
  return signed_interval(diff.difference, diff.low, diff.high)


def signed_interval(value: float, low: float | None, high: float | None) -> str:
  """``'+3.4 [+0.8, +6.1] *'`` of a difference and its interval (fractions; ``*`` where it excludes zero, with two
  decimals where a bound would round to zero), ``'+3.4'`` without an interval (``low`` None)."""
  if low is None:
    return signed(value)
  excludes_zero = low > 0.0 or high < 0.0
  # An interval that excludes zero by less than 0.05 points would print a bound of +0.0 beside its star: two decimals.
  digits = 2 if excludes_zero and min(abs(low), abs(high)) < 0.0005 else 1
  cell = f"{signed(value, digits)} [{signed(low, digits)}, {signed(high, digits)}]"
  return cell + (" *" if excludes_zero else "")


def paired_cells(
  a: MatchSet,
  b: MatchSet,
  metrics: Iterable[tuple[str, str]],
  samples: int,
  seed: int,
  subset: str = "all",
) -> list[str]:
  """`difference` cells of ``AP_a - AP_b`` for each ``(mode, threshold)``, on the same ``samples`` resamples
  (``seed``); ValueError when the two sets are not of the same frames (`bootstrap.check_same_frames`)."""
  cells = []
  for mode, threshold in metrics:
    if samples:
      cells.append(difference(bootstrap.paired_difference(a, b, mode, float(threshold), subset, samples, seed)))
    else:
      bootstrap.check_same_frames(a, b)
      ap_a, ap_b = (m.curve(mode, float(threshold), subset).ap for m in (a, b))
      cells.append(difference(None, ap_a - ap_b))
  return cells


def subset_aps(
  match_set: MatchSet, subsets: Iterable[str], metrics: Iterable[tuple[str, str]], samples: int, seed: int
) -> dict:
  """AP of label subsets (`gair_jax.evaluate.matches.SUBSETS`) of one evaluation, for a study's table.

  Returns:
    ``{subset: {'num_gt': count, 'ap': {'mode@threshold': {'ap', 'ci95'} | None}}}``: None for a subset
    without labels (or whose visibility flags the match set lacks); ``ci95`` ``[low, high]`` from ``samples``
    scenario resamples (``seed``), None when ``samples`` is 0.
  """
  out = {}
  metrics = tuple(metrics)
  for subset in subsets:
    available = match_set.has_visibility or subset not in VISIBILITY_SUBSETS
    count = int(match_set.num_gt_per_frame(subset).sum()) if available else 0
    cells = {}
    for mode, threshold in metrics:
      if not count:
        cells[f"{mode}@{threshold}"] = None
      elif samples:
        i = bootstrap.ap_interval(match_set, mode, float(threshold), subset, samples, seed)
        cells[f"{mode}@{threshold}"] = {"ap": i.ap, "ci95": [i.low, i.high]}
      else:
        cells[f"{mode}@{threshold}"] = {"ap": match_set.curve(mode, float(threshold), subset).ap, "ci95": None}
    out[subset] = {"num_gt": count, "ap": cells}
  return out


def subset_cell(cell: dict | None) -> str:
  """One `subset_aps` cell as `interval` text ('–' for None)."""
  return interval(None, None) if cell is None else interval(cell["ap"], cell["ci95"])


def line(cells: Sequence[str]) -> str:
  """One markdown table line: ``| a | b |``; an empty cell is written ``| |``."""
  return "|" + "".join(f" {cell} |" if cell else " |" for cell in cells)


def table(columns: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
  """The lines of a markdown table: ``columns`` as its header, then one line per row of cells."""
  return [line(columns), "|" + "---|" * len(columns), *(line(row) for row in rows)]
