"""What every experiment writes at the end: `NAME.md`, `NAME.json` and `NAME.png` in its workdir."""

from __future__ import annotations

import pathlib

from matplotlib.figure import Figure

from gair_jax import demo as demo_lib
from gair_jax.evaluate import plots

# The AP columns the studies tabulate, and how a mode is written in their tables.
METRICS = (("bev", "0.5"), ("bev", "0.7"), ("3d", "0.5"), ("3d", "0.7"))
MODE_LABELS = {"bev": "BEV", "3d": "3D"}


def write_study(workdir, name: str, markdown: str, data, figure: Figure) -> pathlib.Path:
  """Writes the table (`markdown`), its numbers (`data`, JSON) and its picture; returns the .md path.

  Each file is written to a temporary name and renamed, so a reader never sees half a table.
  """
  workdir = pathlib.Path(workdir)
  demo_lib.write_json(workdir / f"{name}.json", data)
  plots.save_figure(figure, workdir / f"{name}.png")
  md = workdir / f"{name}.md"
  tmp = md.with_suffix(".md.tmp")
  tmp.write_text(markdown)
  tmp.replace(md)
  return md
