"""The spread over seeds (issue 34): Table II's headline pair trained and tested again with other seeds.

An AP interval (`gair_jax.evaluate.bootstrap`) says how much an AP moves with the test scenarios; it says
nothing of how much it moves when the same recipe is trained again from another initialisation, or on
another draw of the synthetic world. This study measures both for `config.methods` (ours and HEAL):

  run (W, T)          a Table II (`table2.Table2`) of `methods` on world seed W (`ours.seed`: the synthetic
                      dataset, every split) with training seed T (`ours.stage1.seed`, `ours.stage2.seed`, the
                      baselines' `seed`). The reference run, (ours.seed, ours.stage1.seed) of the config, is
                      Table II itself: the workdir's root and its records.
  WORKDIR/seeds/wW_tT every other run's workdir; its records in `RECORDS_DIR/seeds/wW_tT/` (tiny: the run's
                      workdir); a run of the reference world reads the root's dataset.

and `seeds.md`, `seeds.json`, `seeds.png` in the workdir: every run's AP with its interval, each method's mean
and range over the runs, and ours − HEAL run by run (paired, on each run's own test split) with whether its
sign holds in every run. Each run resumes like Table II (a method with a record is not run again).
"""

from __future__ import annotations

import pathlib

from matplotlib.figure import Figure
import ml_collections
import numpy as np

from configs.experiments import table2 as table2_config
from gair_jax.evaluate import bootstrap
from gair_jax.experiments import figures
from gair_jax.experiments import paper
from gair_jax.experiments import records as records_lib
from gair_jax.experiments import study
from gair_jax.experiments import table2 as table2_lib
from gair_jax.experiments import tables
from gair_jax.experiments.tables import METRICS
from gair_jax.experiments.tables import MODE_LABELS

NAME = "seeds"
COMBINATION = "v2v2u"
OURS, REFERENCE_METHOD = "opencood_air", "heal"  # the pair whose difference the study follows across runs
PAIRED_METRICS = table2_lib.PAIRED_METRICS


def run_name(run: tuple[int, int]) -> str:
  """``'w1_t0'``: the folder name of run (world seed, training seed)."""
  return f"w{run[0]}_t{run[1]}"


class Seeds(study.Study):
  """The seed study over one workdir; `run()` trains and evaluates the runs not recorded yet."""

  name = NAME

  def __init__(self, config: ml_collections.ConfigDict, workdir):
    super().__init__(config, workdir)
    self.runs = [(int(w), int(t)) for w, t in config.runs]
    self.reference_run = (int(config.ours.seed), int(config.ours.stage1.seed))
    self.tables = {run: table2_lib.Table2(self.run_config(run), self.run_dir(run)) for run in self.runs}
    self.bootstrap_samples = int(config.ours.eval.bootstrap_samples)
    self.bootstrap_seed = int(config.ours.eval.bootstrap_seed)

  def check(self) -> None:
    """Raises ValueError naming the field of runs or methods the study cannot use."""
    where = f"{self.config_file}: field"
    runs = [tuple(run) for run in self.config.runs]
    reference = (self.config.ours.seed, self.config.ours.stage1.seed)
    if len(set(runs)) != len(runs) or any(len(r) != 2 or min(r) < 0 for r in runs):
      raise ValueError(f"{where} runs is {runs}; expected distinct (world seed, training seed) pairs of seeds >= 0")
    if reference not in runs or len(runs) < 2:
      raise ValueError(
        f"{where} runs is {runs}; it needs Table II's own run {reference} (ours.seed, ours.stage1.seed), which "
        "is the workdir's root, and at least one other"
      )
    if OURS not in self.config.methods or set(self.config.methods) - set(table2_config.METHODS):
      raise ValueError(
        f"{where} methods is {tuple(self.config.methods)}; expected {OURS!r} and some of {table2_config.METHODS}"
      )

  # ------------------------------------------------------------------ runs
  def run_dir(self, run: tuple[int, int]) -> pathlib.Path:
    """The workdir of ``run``: the root for the reference run, ``seeds/wW_tT`` for the others."""
    return self.workdir if run == self.reference_run else self.workdir / NAME / run_name(run)

  def run_config(self, run: tuple[int, int]) -> ml_collections.ConfigDict:
    """Table II's config with ``run``'s world and training seeds, its own records, the root's data where the
    world is the reference's."""
    c = self.config.copy_and_resolve_references()
    if run == self.reference_run:
      return c
    world, training = run
    c.ours.seed = world
    c.ours.stage1.seed = training
    c.ours.stage2.seed = training
    c.ours.data_dir = str(self.ours.tfds) if world == self.reference_run[0] else ""
    c.records_dir = f"{c.records_dir}/{NAME}/{run_name(run)}" if c.records_dir else ""
    return c

  def run_missing(self) -> None:
    """Each run's missing trainings and evaluations (the reference run first: the others may read its data)."""
    for run in sorted(self.runs, key=lambda r: r != self.reference_run):
      print(f"[{NAME}] run {run_name(run)} in {self.run_dir(run)}", flush=True)
      if run != self.reference_run and run[0] == self.reference_run[0]:
        self.ours.prepare_data()
      self.tables[run].run_missing(list(self.config.methods))

  # ------------------------------------------------------------------ rows
  def rows(self) -> list[dict]:
    """One row per (run, method): AP and intervals (3 V + 2 U), test frames, the data; ours' row also holds
    its paired differences to HEAL's on that run's frames (``minus_reference``)."""
    rows = []
    for run in self.runs:
      table = self.tables[run]
      found = {r.payload["method"]: r for r in table.recorded_rows()}
      missing = [m for m in self.config.methods if m not in found]
      if missing:
        raise RuntimeError(
          f"[{NAME}] run {run_name(run)}: no record of {missing} in {table.records.dir}; run the study to make them"
        )
      sets = {
        m: records_lib.unpack_matches(found[m].payload["matches"][COMBINATION], f"{found[m].path}: payload.matches")
        for m in self.config.methods
      }
      for method in self.config.methods:
        payload = found[method].payload
        row = {
          "world_seed": run[0],
          "training_seed": run[1],
          "method": method,
          "label": paper.label(method),
          "ap": payload["ap"][COMBINATION],
          "ap_ci95": self.intervals(sets[method]),
          "num_frames": payload["num_frames"],
          "num_gt": payload["num_gt"],
          "dataset": found[method].dataset,
          "train_seconds": payload.get("train_seconds"),
          "workdir": str(self.run_dir(run)),
        }
        if method == OURS and REFERENCE_METHOD in sets:
          row["minus_reference"] = self.differences(sets[OURS], sets[REFERENCE_METHOD])
        rows.append(row)
    return rows

  def intervals(self, match_set) -> dict | None:
    """``{mode: {threshold: [low, high]}}`` of one evaluation (None without resamples)."""
    if not self.bootstrap_samples:
      return None
    computed = bootstrap.ap_intervals(match_set, ("all",), samples=self.bootstrap_samples, seed=self.bootstrap_seed)
    return bootstrap.intervals_record(computed)["all"]

  def differences(self, ours, reference) -> dict:
    """``{'bev@0.7': {'difference', 'low', 'high', 'excludes_zero'}}``: ours − HEAL on the same frames (the
    bounds None without resamples)."""
    out = {}
    for mode, threshold in PAIRED_METRICS:
      if self.bootstrap_samples:
        d = bootstrap.paired_difference(
          ours, reference, mode, float(threshold), "all", self.bootstrap_samples, self.bootstrap_seed
        )
        out[f"{mode}@{threshold}"] = {
          "difference": d.difference,
          "low": d.low,
          "high": d.high,
          "excludes_zero": d.excludes_zero,
        }
      else:
        bootstrap.check_same_frames(ours, reference)
        value = ours.curve(mode, float(threshold)).ap - reference.curve(mode, float(threshold)).ap
        out[f"{mode}@{threshold}"] = {"difference": value, "low": None, "high": None, "excludes_zero": None}
    return out

  # --------------------------------------------------------------- summary
  def summary(self, rows: list[dict]) -> dict:
    """``{method: {'bev@0.7': {'mean', 'min', 'max', 'runs'}}}``: each AP over the runs."""
    out = {}
    for method in self.config.methods:
      own = [r for r in rows if r["method"] == method]
      out[method] = {}
      for mode, threshold in METRICS:
        values = np.array([r["ap"][mode][threshold] for r in own])
        out[method][f"{mode}@{threshold}"] = {
          "mean": float(values.mean()),
          "min": float(values.min()),
          "max": float(values.max()),
          "runs": len(values),
        }
    return out

  @staticmethod
  def conclusions(rows: list[dict]) -> dict:
    """``{'bev@0.7': {'verdict', 'excludes_zero_in', 'runs'}}``: whether ours − HEAL keeps its sign in every run.

    ``verdict``: ``'ours ahead in every run'``, ``'HEAL ahead in every run'`` or ``'the sign changes between
    runs'``; ``excludes_zero_in``: in how many runs its interval excludes zero (None without resamples).
    """
    paired = [r["minus_reference"] for r in rows if "minus_reference" in r]
    out = {}
    for mode, threshold in PAIRED_METRICS:
      key = f"{mode}@{threshold}"
      values = [p[key]["difference"] for p in paired]
      if all(v > 0 for v in values):
        verdict = f"{paper.label(OURS)} ahead in every run"
      elif all(v < 0 for v in values):
        verdict = f"{paper.label(REFERENCE_METHOD)} ahead in every run"
      else:
        verdict = "the sign changes between runs"
      flags = [p[key]["excludes_zero"] for p in paired]
      out[key] = {
        "verdict": verdict,
        "excludes_zero_in": None if any(f is None for f in flags) else sum(flags),
        "runs": len(values),
      }
    return out

  # ---------------------------------------------------------------- report
  def report(self, rows: list[dict]) -> study.Report:
    """seeds.md (every run, the mean and range, ours − HEAL run by run), seeds.json and the per-run AP figure."""
    summary = self.summary(rows)
    conclusions = self.conclusions(rows) if any("minus_reference" in r for r in rows) else {}
    resamples = (
      f"{self.bootstrap_samples} resamples of each run's test scenarios, seed {self.bootstrap_seed}"
      if self.bootstrap_samples
      else "none: ours.eval.bootstrap_samples = 0"
    )
    reference = run_name(self.reference_run)
    lines = [
      f"# The spread over seeds: {', '.join(paper.label(m) for m in self.config.methods)} (3 V + 2 U, gair_jax)",
      "",
      f"Config `{self.config_name}`; synthetic preset `{self.config.ours.preset}`. A run `wW_tT` trains every "
      "method of Table II's recipe on world seed W (the synthetic dataset: every split) with training seed T, and "
      f"tests it on that world's test split; `{reference}` is Table II's own run. Intervals: {resamples}. "
      f"{tables.INTERVALS_NOTE}",
      "",
      "## Every run",
      "",
      *tables.table(
        ["run", "method", *(tables.metric_label(m, t) for m, t in METRICS), "test frames / GT", "data"],
        [
          [
            run_name((r["world_seed"], r["training_seed"])),
            r["label"],
            *tables.ap_cells(r["ap"], METRICS, r["ap_ci95"]),
            f"{r['num_frames']} / {r['num_gt']}",
            records_lib.describe_dataset(r["dataset"]),
          ]
          for r in rows
        ],
      ),
      "",
      f"## Mean [min, max] over the {len(self.runs)} runs",
      "",
      *tables.table(
        ["method", *(tables.metric_label(m, t) for m, t in METRICS)],
        [
          [
            paper.label(method),
            *(
              f"{tables.percent(s['mean'])} [{tables.percent(s['min'])}, {tables.percent(s['max'])}]"
              for s in (summary[method][f"{m}@{t}"] for m, t in METRICS)
            ),
          ]
          for method in self.config.methods
        ],
      ),
      "",
    ]
    if conclusions:
      ours, heal = paper.label(OURS), paper.label(REFERENCE_METHOD)
      lines += [
        f"## {ours} − {heal}, run by run (paired, each run's test frames)",
        "",
        *tables.table(
          ["run", *(f"Δ {tables.metric_label(m, t)}" for m, t in PAIRED_METRICS)],
          [
            [run_name((r["world_seed"], r["training_seed"])), *self._difference_cells(r["minus_reference"])]
            for r in rows
            if "minus_reference" in r
          ],
        ),
        "",
        *tables.table(
          ["", *(f"Δ {tables.metric_label(m, t)}" for m, t in PAIRED_METRICS)],
          [
            ["holds?", *(conclusions[f"{m}@{t}"]["verdict"] for m, t in PAIRED_METRICS)],
            ["interval excludes 0 in", *(self._excludes_cell(conclusions[f"{m}@{t}"]) for m, t in PAIRED_METRICS)],
          ],
        ),
        "",
      ]
    lines += [f"![AP per run]({NAME}.png)", ""]
    data = {
      "config": self.config_name,
      "runs": [list(run) for run in self.runs],
      "reference_run": list(self.reference_run),
      "rows": rows,
      "summary": summary,
      "conclusions": conclusions,
    }
    return study.Report("\n".join(lines), data, runs_figure(rows, list(self.config.methods)))

  @staticmethod
  def _difference_cells(paired: dict) -> list[str]:
    cells = (paired[f"{mode}@{threshold}"] for mode, threshold in PAIRED_METRICS)
    return [tables.signed_interval(d["difference"], d["low"], d["high"]) for d in cells]

  @staticmethod
  def _excludes_cell(conclusion: dict) -> str:
    if conclusion["excludes_zero_in"] is None:
      return "— (no resamples)"
    return f"{conclusion['excludes_zero_in']} of {conclusion['runs']} runs"


def runs_figure(rows: list[dict], methods: list[str]) -> Figure:
  """Each run's AP (a point with its 95 % interval) per method, one panel per metric of `PAIRED_METRICS`."""
  fig = figures.figure(4 * len(PAIRED_METRICS), 4)
  runs = sorted({(r["world_seed"], r["training_seed"]) for r in rows})
  offsets = np.linspace(-0.2, 0.2, len(runs)) if len(runs) > 1 else np.zeros(1)
  for i, (mode, threshold) in enumerate(PAIRED_METRICS):
    ax = fig.add_subplot(1, len(PAIRED_METRICS), i + 1)
    for offset, run in zip(offsets, runs):
      own = {r["method"]: r for r in rows if (r["world_seed"], r["training_seed"]) == run}
      x = np.arange(len(methods)) + offset
      ap = np.array([100 * own[m]["ap"][mode][threshold] for m in methods])
      if all(own[m]["ap_ci95"] is not None for m in methods):
        bounds = np.array([[100 * b for b in own[m]["ap_ci95"][mode][threshold]] for m in methods])
        yerr = np.abs(bounds.T - ap)
      else:
        yerr = None
      ax.errorbar(x, ap, yerr=yerr, fmt="o", markersize=4, capsize=3, label=run_name(run))
    ax.set_xticks(np.arange(len(methods)), [paper.label(m) for m in methods])
    ax.set_ylabel("AP (%)")
    ax.set_title(f"{MODE_LABELS[mode]} AP@{threshold}")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3, axis="y")
    if i == 0:
      ax.legend(fontsize=8, title="run")
  fig.suptitle("AP per run (world seed w, training seed t; 3 V + 2 U; bars: 95 % intervals)")
  fig.tight_layout()
  return fig


def run(config: ml_collections.ConfigDict, workdir) -> pathlib.Path:
  """Entry point of `python -m gair_jax.experiments seeds`."""
  return Seeds(config, workdir).run()
