"""Plotting helpers the studies share: a figure at the report DPI, AP curves with interval bands, grouped bars
(ours beside the paper's)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from dataclasses import field

from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
import numpy as np

from gair_jax.evaluate import plots


def figure(width: float, height: float) -> Figure:
  """An empty figure of ``width x height`` inches at the reports' DPI (drawn without pyplot's global state)."""
  return Figure(figsize=(width, height), dpi=plots.DPI)


def line_with_band(ax: Axes, x, y, low=None, high=None, **style) -> Line2D:
  """Plots ``y`` against ``x`` (markers at the points) and, unless ``low`` is None, the band ``[low, high]``
  in the line's colour; ``style`` goes to `Axes.plot` (``label``, ``linewidth``...). Returns the line."""
  (line,) = ax.plot(x, y, marker="o", markersize=3, **style)
  if low is not None:
    ax.fill_between(x, low, high, color=line.get_color(), alpha=0.2, linewidth=0)
  return line


def ap_axes(ax: Axes, xlabel: str, title: str, legend_fontsize: float | None = None) -> None:
  """Styles an AP-against-something plot: axis labels (AP in %), title, AP from 0, a light grid, and a legend
  when ``legend_fontsize`` is given."""
  ax.set_xlabel(xlabel)
  ax.set_ylabel("AP (%)")
  ax.set_title(title)
  ax.set_ylim(bottom=0)
  ax.grid(alpha=0.3)
  if legend_fontsize:
    ax.legend(fontsize=legend_fontsize)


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
