"""Plotting helpers the studies share: a figure at the report DPI, grouped bars (ours beside the paper's)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from dataclasses import field

from matplotlib.axes import Axes
from matplotlib.figure import Figure
import numpy as np

from gair_jax.evaluate import plots


def figure(width: float, height: float) -> Figure:
  """An empty figure of ``width x height`` inches at the reports' DPI (drawn without pyplot's global state)."""
  return Figure(figsize=(width, height), dpi=plots.DPI)


@dataclass
class Bars:
  """One series of a grouped bar chart: its legend ``label``, one height per group, and `Axes.bar` styling."""

  label: str
  heights: Sequence[float]
  style: dict = field(default_factory=dict)


def grouped_bars(ax: Axes, series: Sequence[Bars], total_width: float = 0.8) -> np.ndarray:
  """Draws ``series`` side by side in each group (group ``g`` centred at ``x = g``); returns the group centres."""
  x = np.arange(len(series[0].heights))
  width = total_width / len(series)
  for i, bars in enumerate(series):
    ax.bar(x + (i - (len(series) - 1) / 2) * width, bars.heights, width, label=bars.label, **bars.style)
  return x


def paper_style(is_paper: bool, alpha: float, **style) -> dict:
  """A bar series' style: the paper's hatched and faded (``alpha``), ours solid."""
  return {**style, "hatch": "//" if is_paper else None, "alpha": alpha if is_paper else 1.0}
