"""The shape every study shares (`gair_jax.experiments.study`) and its markdown tables, on a toy study."""

from __future__ import annotations

import json

import ml_collections
import numpy as np
import pytest

from configs import demo
from gair_jax.evaluate import bootstrap
from gair_jax.evaluate import matches
from gair_jax.experiments import figures
from gair_jax.experiments import study
from gair_jax.experiments import tables


def test_a_table_is_a_header_a_separator_and_a_line_per_row_with_empty_cells_kept():
  lines = tables.table(["method", "BEV AP@0.7", "paper"], [["HEAL", tables.percent(0.5594), ""], ["ours", "—", "71"]])
  assert lines == ["| method | BEV AP@0.7 | paper |", "|---|---|---|", "| HEAL | 55.9 | |", "| ours | — | 71 |"]
  ap = {"bev": {"0.5": 0.25, "0.7": 0.125}, "3d": {"0.5": 0.5, "0.7": 0.0}}
  assert tables.ap_cells(ap) == ["25.0", "12.5", "50.0", "0.0"]
  assert tables.metric_label("3d", "0.5") == "3D AP@0.5"


def test_every_ap_is_printed_with_its_interval_and_every_difference_signed_with_its_mark():
  assert tables.interval(0.559, (0.521, 0.598)) == "55.9 [52.1, 59.8]"
  assert tables.interval(0.559) == "55.9" and tables.interval(None) == "–"
  ap = {"bev": {"0.5": 0.25, "0.7": 0.125}, "3d": {"0.5": 0.5, "0.7": 0.0}}
  ci = {"bev": {"0.5": [0.2, 0.3], "0.7": [0.1, 0.15]}, "3d": {"0.5": [0.4, 0.6], "0.7": [0.0, 0.0]}}
  assert tables.ap_cells(ap, (("bev", "0.7"),), ci) == ["12.5 [10.0, 15.0]"]
  assert tables.results_cells({"ap": ap, "ap_ci95": ci}, (("3d", "0.5"),)) == ["50.0 [40.0, 60.0]"]
  assert tables.results_cells({"ap": ap}, (("3d", "0.5"),)) == ["50.0"]  # evaluated without intervals
  diff = lambda low, high: bootstrap.PairedDifference("bev", 0.7, "all", 0.5, 0.466, 0.034, low, high, 1000)
  assert tables.difference(diff(0.008, 0.061)) == "+3.4 [+0.8, +6.1] *"
  assert tables.difference(diff(-0.01, 0.061)) == "+3.4 [-1.0, +6.1]"
  assert tables.difference(None, -0.02) == "-2.0" and tables.difference(None) == "—"
  # Nothing prints as an interval of zeros with a star, nor as "-0.0".
  assert tables.signed_interval(0.0003, 0.0001, 0.0005) == "+0.03 [+0.01, +0.05] *"
  assert tables.signed_interval(0.0, 0.0, 0.0) == "+0.0 [+0.0, +0.0]"
  assert tables.signed_interval(-0.00001, -0.0004, 0.0003) == "+0.0 [+0.0, +0.0]"


def test_paired_cells_are_the_paired_differences_of_the_same_frames():
  gt = np.array([[0, 0, 0, 4, 2, 1.5, 0], [10, 0, 0, 4, 2, 1.5, 0]], float)
  frame = lambda boxes, scores: {"pred_boxes": np.asarray(boxes, float), "pred_scores": np.asarray(scores, float)}
  both = [{**frame(gt, [0.9, 0.8]), "gt_boxes": gt}, {**frame(gt, [0.7, 0.6]), "gt_boxes": gt}]
  half = [{**frame(gt[:1], [0.9]), "gt_boxes": gt}, {**frame(gt[:1], [0.7]), "gt_boxes": gt}]
  a = matches.match_frames(both, (0.7,), scenarios=["s0", "s1"])
  b = matches.match_frames(half, (0.7,), scenarios=["s0", "s1"])
  want = bootstrap.paired_difference(a, b, "bev", 0.7, samples=200, seed=3)
  assert tables.paired_cells(a, b, (("bev", "0.7"),), 200, 3) == [tables.difference(want)]
  assert tables.paired_cells(a, b, (("bev", "0.7"),), 0, 3) == ["+50.0"]  # AP 1.0 against 0.5, no resamples
  other = matches.match_frames(both[:1], (0.7,), scenarios=["s0"])
  with pytest.raises(ValueError, match="same frames and labels"):
    tables.paired_cells(a, other, (("bev", "0.7"),), 0, 3)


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
