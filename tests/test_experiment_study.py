"""The shape every study shares (`gair_jax.experiments.study`) and its markdown tables, on a toy study."""

from __future__ import annotations

import json

import ml_collections
import pytest

from configs import demo
from gair_jax.experiments import figures
from gair_jax.experiments import study
from gair_jax.experiments import tables


def test_a_table_is_a_header_a_separator_and_a_line_per_row_with_empty_cells_kept():
  lines = tables.table(["method", "BEV AP@0.7", "paper"], [["HEAL", tables.percent(0.5594), ""], ["ours", "—", "71"]])
  assert lines == ["| method | BEV AP@0.7 | paper |", "|---|---|---|", "| HEAL | 55.9 | |", "| ours | — | 71 |"]
  ap = {"bev": {"0.5": 0.25, "0.7": 0.125}, "3d": {"0.5": 0.5, "0.7": 0.0}}
  assert tables.ap_cells(ap) == ["25.0", "12.5", "50.0", "0.0"]
  assert tables.metric_label("3d", "0.5") == "3D AP@0.5"


class Toy(study.Study):
  """A study of its own logic only: one 'run' per item of `config.names`, a row each, a table and a bar chart."""

  name = "toy"

  def check(self) -> None:
    if not self.config.names:
      raise ValueError(f"{self.config_file}: field names is empty")

  def run_missing(self) -> None:
    for item in self.config.names:
      done = self.workdir / "toy" / f"{item}.json"
      if not done.exists():
        done.parent.mkdir(parents=True, exist_ok=True)
        done.write_text(json.dumps({"item": item, "ap": 0.1 * len(item)}))

  def rows(self) -> list[dict]:
    return [json.loads((self.workdir / "toy" / f"{item}.json").read_text()) for item in self.config.names]

  def report(self, rows: list[dict]) -> study.Report:
    lines = [
      f"Config `{self.config_name}`.",
      "",
      *tables.table(["item", "AP"], [[r["item"], tables.percent(r["ap"])] for r in rows]),
    ]
    fig = figures.figure(3, 2)
    figures.grouped_bars(fig.add_subplot(1, 1, 1), [figures.Bars("AP", [r["ap"] for r in rows])])
    return study.Report("\n".join(lines) + "\n", rows, fig)


def _config(names) -> ml_collections.ConfigDict:
  c = ml_collections.ConfigDict()
  c.variant = "tiny"
  c.ours = demo.get_config("tiny")
  c.names = names
  return c


def test_a_study_runs_what_is_missing_and_writes_its_three_files(tmp_path):
  markdown = Toy(_config(("a", "bb")), tmp_path).run()
  assert markdown == tmp_path / "toy.md"
  assert (
    markdown.read_text()
    == "Config `configs/experiments/toy.py:tiny`.\n\n| item | AP |\n|---|---|\n| a | 10.0 |\n| bb | 20.0 |\n"
  )
  assert json.loads((tmp_path / "toy.json").read_text()) == [{"item": "a", "ap": 0.1}, {"item": "bb", "ap": 0.2}]
  assert (tmp_path / "toy.png").stat().st_size > 1000
  assert not list(tmp_path.glob("*.tmp"))
  with pytest.raises(ValueError, match=r"configs/experiments/toy\.py: field names"):
    Toy(_config(()), tmp_path)
