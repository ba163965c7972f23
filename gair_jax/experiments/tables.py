"""Markdown tables of the studies: a header, a separator and one line per row, from cells already formatted."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

# The AP columns the studies tabulate, and how a mode is written in their tables.
METRICS = (("bev", "0.5"), ("bev", "0.7"), ("3d", "0.5"), ("3d", "0.7"))
MODE_LABELS = {"bev": "BEV", "3d": "3D"}


def metric_label(mode: str, threshold: str) -> str:
  """`BEV AP@0.7` of ``("bev", "0.7")``."""
  return f"{MODE_LABELS[mode]} AP@{threshold}"


def percent(fraction: float) -> str:
  """An AP (a fraction) as the tables print it: in %, one decimal."""
  return f"{100 * fraction:.1f}"


def ap_cells(ap: dict, metrics: Iterable[tuple[str, str]] = METRICS) -> list[str]:
  """``ap[mode][threshold]`` (fractions, an evaluation's `ap`) in % for each ``(mode, threshold)``."""
  return [percent(ap[mode][threshold]) for mode, threshold in metrics]


def line(cells: Sequence[str]) -> str:
  """One markdown table line: ``| a | b |``; an empty cell is written ``| |``."""
  return "|" + "".join(f" {cell} |" if cell else " |" for cell in cells)


def table(columns: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
  """The lines of a markdown table: ``columns`` as its header, then one line per row of cells."""
  return [line(columns), "|" + "---|" * len(columns), *(line(row) for row in rows)]
