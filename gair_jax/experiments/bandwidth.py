"""Where2comm's bandwidth study: its Table II model at several send thresholds, AP against the bytes sent.

Layout: Table II's runs (`gair_jax.experiments.table2.Table2`; Where2comm in
`baselines/where2comm/train`), then `bandwidth/threshold{T}/eval/` per
evaluation, and `bandwidth.md`, `bandwidth.json`, `bandwidth.png`. An
evaluation whose `results.json` exists is skipped.

Every evaluation is Table II's 3 V + 2 U one on its test frames, with
`eval.send_threshold` replacing the threshold the model was trained with: a
collaborator sends the cells whose smoothed confidence exceeds it, and the
evaluation measures what it sent (`results.json`'s `communication`, from the
model's `sent_values`). The methods that send whole maps are the table's
reference rows, from their Table II records.

Once every threshold is evaluated the study is recorded
(`gair_jax.experiments.records`, study `bandwidth`) and not evaluated again,
even where the checkpoint is gone.
"""

from __future__ import annotations

import json
import pathlib

from matplotlib.figure import Figure
import ml_collections
import numpy as np
import tqdm

from configs.experiments import table2 as table2_config
from gair_jax.evaluate import evaluate as evaluate_lib
from gair_jax.experiments import figures
from gair_jax.experiments import records as records_lib
from gair_jax.experiments import study
from gair_jax.experiments import table2 as table2_lib
from gair_jax.experiments import tables
from gair_jax.experiments.tables import METRICS
from gair_jax.experiments.tables import MODE_LABELS
from gair_jax.models.fusion import where2comm

NAME = "bandwidth"
METHOD = "where2comm"
# What the table needs of an evaluation's results.json, and all its record keeps.
RECORDED_RESULTS = ("ap", "ap_ci95", "num_frames", "num_gt", "communication", "frames")


class Bandwidth(study.Study):
  """The evaluations of the study over one workdir; `run()` does the missing ones and writes the table."""

  name = NAME

  def __init__(self, config: ml_collections.ConfigDict, workdir):
    super().__init__(config, workdir)
    self.table2 = table2_lib.Table2(config, self.workdir)
    self.dir = self.workdir / NAME
    self.thresholds = sorted(float(t) for t in config.thresholds)
    self.records = records_lib.Records(records_lib.directory(config, self.workdir), NAME)
    self.record_config = records_lib.recorded_config(config)
    model = table2_config.baseline_config(config.variant, METHOD, config.baseline_steps).model
    self.trained_threshold = float(model.fusion.threshold)
    # Values of one collaborator's whole multi-level map: the 100 % of "map sent".
    self.map_values = where2comm.map_values(model.fusion, *table2_lib.bev_grid(model))

  def check(self) -> None:
    """Raises ValueError naming the field for an unusable sweep."""
    thresholds = [float(t) for t in self.config.thresholds]
    if not thresholds or len(set(thresholds)) != len(thresholds) or not all(0.0 <= t < 1.0 for t in thresholds):
      raise ValueError(
        f"{self.config_file}: field thresholds is {tuple(self.config.thresholds)}; expected distinct values in [0, 1)"
      )

  def results_path(self, threshold: float) -> pathlib.Path:
    return self.dir / f"threshold{threshold:g}" / evaluate_lib.EVAL_SUBDIR / "results.json"

  def eval_config(self, threshold: float) -> ml_collections.ConfigDict:
    """Table II's 3 V + 2 U eval config of Where2comm's model, sending above ``threshold``."""
    c = self.table2.ours.eval_config("v2v2u")
    c.eval.checkpoint_dir = str(self.table2.checkpoint_dir(METHOD))
    c.eval.num_plot_frames = 0
    c.eval.send_threshold = threshold
    return c

  def run_missing(self) -> None:
    """Trains / evaluates Where2comm's Table II run where unfinished, evaluates every threshold not yet
    done, records the sweep once complete."""
    if self.records.get(METHOD, self.record_config) is None:
      self.table2.run([METHOD])
      self.table2.trained_checkpoint(METHOD, NAME, self.records.path(METHOD))
      todo = [t for t in self.thresholds if not self.results_path(t).exists()]
      print(f"[{NAME}] {len(self.thresholds) - len(todo)} evaluations done, {len(todo)} to run", flush=True)
      for threshold in tqdm.tqdm(todo, desc=f"[{NAME}] thresholds", unit="eval"):
        evaluate_lib.evaluate(self.eval_config(threshold), self.results_path(threshold).parent.parent)
      evaluations = []
      for threshold in self.thresholds:
        results = json.loads(self.results_path(threshold).read_text())
        evaluations.append({"threshold": threshold, "results": {k: results[k] for k in RECORDED_RESULTS}})
      self.records.put(METHOD, self.record_config, {"evaluations": evaluations}, self.table2.dataset())
    else:
      print(f"[{NAME}] {METHOD}: recorded in {self.records.path(METHOD)}, skipped", flush=True)

  def evaluations(self) -> list[dict]:
    """The recorded evaluation of every threshold: ``{"threshold", "results"}``."""
    return self.records.get(METHOD, self.record_config)["evaluations"]

  def dataset(self) -> dict:
    """The one data identity of the study's record and of Table II's (ValueError naming two that differ)."""
    return records_lib.same_dataset([self.records.read(METHOD, self.record_config), *self.table2.recorded_rows()])

  def rows(self) -> list[dict]:
    """One row per threshold: bytes one collaborator sent per frame, the share of its cells, AP."""
    evaluations = self.evaluations()
    frames = {(e["results"]["num_frames"], e["results"]["num_gt"]) for e in evaluations}
    if len(frames) != 1:
      raise RuntimeError(f"[{NAME}] the evaluations differ in frames or boxes {sorted(frames)}; delete {self.dir}")
    rows = []
    for e in evaluations:
      sent = e["results"]["communication"]
      rows.append(
        {
          "threshold": e["threshold"],
          "trained": e["threshold"] == self.trained_threshold,
          "bytes_per_agent": sent["bytes_per_agent_float32"],
          "sent_percent": 100.0 * sent["values_per_agent"] / self.map_values,
          "ap": e["results"]["ap"],
          "ap_ci95": e["results"].get("ap_ci95"),
        }
      )
    return rows

  def report(self, rows: list[dict]) -> study.Report:
    """bandwidth.md (a row per threshold, the whole-map methods as references), its data and figure."""
    first = self.evaluations()[0]["results"]
    dataset = self.dataset()
    references = [r for r in self.table2.rows() if r["method"] != METHOD]
    lines = [
      "# Where2comm: AP against the bytes each collaborator sends (gair_jax)",
      "",
      f"Config `{self.config_name}`; synthetic preset "
      f"`{self.config.ours.preset}`; Where2comm's Table II model, 3 V + 2 U, {first['num_frames']} test frames, "
      f"{first['num_gt']} GT boxes. A collaborator sends the cells whose smoothed confidence exceeds the "
      f"threshold (trained with {self.trained_threshold:g}), at every backbone level; 100 % = its whole "
      f"multi-level map, {4 * self.map_values:,} bytes. Bytes: float32, mean over the frames. Data "
      f"{records_lib.describe_dataset(dataset)}. {tables.INTERVALS_NOTE}",
      "",
    ]
    metric_columns = [tables.metric_label(m, t) for m, t in METRICS]
    lines += tables.table(
      ["send threshold", "map sent (%)", "bytes / agent / frame", *metric_columns],
      [
        [
          f"{r['threshold']:g}" + (" (trained)" if r["trained"] else ""),
          f"{r['sent_percent']:.2f}",
          f"{r['bytes_per_agent']:,.0f}",
          *tables.ap_cells(r["ap"], METRICS, r["ap_ci95"]),
        ]
        for r in rows
      ],
    )
    if references:
      lines += ["", "The methods that send their whole encoder map (Table II records, same frames):", ""]
      lines += tables.table(
        ["method", "bytes / agent / frame", *metric_columns],
        [
          [
            r["label"],
            f"{r['bytes_per_agent']:,}",
            *tables.ap_cells(r["ap"]["v2v2u"], METRICS, r["ap_ci95"].get("v2v2u")),
          ]
          for r in references
        ],
      )
    lines += ["", f"![AP against bytes sent]({NAME}.png)", ""]
    data = {"config": self.config_name, "dataset": dataset, "rows": rows, "references": references}
    return study.Report("\n".join(lines), data, bandwidth_figure(rows, references))


def bandwidth_figure(rows: list[dict], references: list[dict]) -> Figure:
  """BEV and 3D AP@0.5 / @0.7 against bytes sent: Where2comm's thresholds as a line, whole-map methods as points."""
  fig = figures.figure(11, 4)
  for i, mode in enumerate(("bev", "3d")):
    ax = fig.add_subplot(1, 2, i + 1)
    sent = np.asarray([max(r["bytes_per_agent"], 1.0) for r in rows])
    for threshold in ("0.5", "0.7"):
      (line,) = ax.plot(
        sent, [100 * r["ap"][mode][threshold] for r in rows], marker="o", label=f"Where2comm AP@{threshold}"
      )
      for ref, marker in zip(references, "s^vDP*"):
        ax.scatter(
          ref["bytes_per_agent"],
          100 * ref["ap"]["v2v2u"][mode][threshold],
          marker=marker,
          color=line.get_color(),
          label=f"{ref['label']} AP@{threshold}",
        )
    for r in rows:
      ax.annotate(f"{r['threshold']:g}", (max(r["bytes_per_agent"], 1.0), 100 * r["ap"][mode]["0.5"]), fontsize=7)
    ax.set_xscale("log")
    xlabel = "bytes one collaborator sends per frame (float32; 0 drawn at 1)"
    figures.ap_axes(ax, xlabel, f"{MODE_LABELS[mode]} AP (labels: send threshold)", legend_fontsize=6)
  fig.suptitle("Where2comm: AP against bandwidth (3 V + 2 U; synthetic data)")
  fig.tight_layout()
  return fig


def run(config: ml_collections.ConfigDict, workdir) -> pathlib.Path:
  """Entry point of `python -m gair_jax.experiments bandwidth`."""
  return Bandwidth(config, workdir).run()
