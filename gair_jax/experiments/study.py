"""The shape of every study: the runs it needs, its rows, its report (`NAME.md`, `NAME.json`, `NAME.png`).

A study is a `Study` subclass in `gair_jax/experiments/NAME.py` with its config in
`configs/experiments/NAME.py` (`get_config(variant)`, `small` and `tiny`). It says

  name           the command's and the outputs' name (`python -m gair_jax.experiments NAME`)
  check()        raises ValueError naming the config field when the config cannot describe the study
  run_missing()  runs what is not done yet in the workdir (trainings, evaluations: each skipped when its
                 output exists, so a rerun resumes)
  rows()         the table's rows, read from the workdir (or the records) once the runs are done
  report(rows)   a `Report`: the markdown (`tables` writes its tables), the JSON data and the figure

and `run()` does the rest: check (at construction), run the missing runs, build the rows and the report,
and write the three files atomically. `gair_jax/experiments/paper.py` holds the paper's numbers it prints
beside ours.
"""

from __future__ import annotations

from dataclasses import dataclass
import json
import pathlib
from typing import Any, ClassVar

from matplotlib.figure import Figure
import ml_collections

from gair_jax import demo as demo_lib
from gair_jax.evaluate import plots


@dataclass
class Report:
  """What a study writes: ``markdown`` (NAME.md), ``data`` (NAME.json, plain JSON types) and ``figure`` (NAME.png)."""

  markdown: str
  data: Any
  figure: Figure


def write_report(workdir, name: str, report: Report) -> pathlib.Path:
  """Writes ``report`` as ``NAME.json``, ``NAME.png`` and ``NAME.md`` in ``workdir``; returns the .md path.

  Each file is written to a temporary name and renamed, so a reader never sees half a table.
  """
  workdir = pathlib.Path(workdir)
  demo_lib.write_json(workdir / f"{name}.json", report.data)
  plots.save_figure(report.figure, workdir / f"{name}.png")
  md = workdir / f"{name}.md"
  tmp = md.with_suffix(".md.tmp")
  tmp.write_text(report.markdown)
  tmp.replace(md)
  return md


class Study:
  """One study over one workdir. Subclasses set `name` and write `run_missing`, `rows`, `report` (and `check`).

  Every study is built on OpenCOOD-Air's main job: ``config.ours`` (`configs/demo.py`), run in the
  workdir's root by ``self.ours`` (`gair_jax.demo.Demo`).
  """

  name: ClassVar[str]
  timings_path: pathlib.Path  # where a study that times its runs keeps their seconds (set in its __init__)

  def __init__(self, config: ml_collections.ConfigDict, workdir):
    self.config = config
    self.workdir = pathlib.Path(workdir)
    self.ours = demo_lib.Demo(config.ours, self.workdir)
    self.check()

  @property
  def config_file(self) -> str:
    """The study's config file, as its errors and reports name it: `configs/experiments/NAME.py`."""
    return f"configs/experiments/{self.name}.py"

  @property
  def config_name(self) -> str:
    """The config the study ran with, as its reports print it: `configs/experiments/NAME.py:VARIANT`."""
    return f"{self.config_file}:{self.config.variant}"

  def timings(self) -> dict:
    """The seconds of the runs this workdir has done, from the study's ``timings_path`` (JSON; {} before any)."""
    path = self.timings_path
    return json.loads(path.read_text()) if path.exists() else {}

  def check(self) -> None:
    """Raises ValueError naming the config field when the config cannot describe the study (default: none)."""

  def run_missing(self) -> None:
    """Runs the trainings and evaluations whose outputs the workdir does not hold yet."""
    raise NotImplementedError

  def rows(self) -> Any:
    """The table's rows, from the finished runs (or their records)."""
    raise NotImplementedError

  def report(self, rows) -> Report:
    """The markdown, JSON data and figure of ``rows``."""
    raise NotImplementedError

  def write(self) -> pathlib.Path:
    """Writes NAME.md, NAME.json and NAME.png from the finished runs; returns the .md path."""
    return write_report(self.workdir, self.name, self.report(self.rows()))

  def run(self) -> pathlib.Path:
    """Runs what is missing, then writes the report; returns the path of NAME.md."""
    self.workdir.mkdir(parents=True, exist_ok=True)
    self.run_missing()
    return self.write()
