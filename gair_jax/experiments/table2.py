"""Table II: every method trained on one dataset with one budget, evaluated on the same test frames.

Layout of the workdir: the main job's steps for OpenCOOD-Air (`raw/`, `tfds/`,
`stage1/`, `stage2/`, `merged/`, `eval_vehicles/`, `eval_v2v2u/`, as
`gair_jax.demo` writes them), then `baselines/NAME/{train,eval_v2v2u,eval_vehicles}/`
for each baseline, and `table2.md`, `table2.json`, `table2.png`. Every run
whose output exists is skipped, so the command resumes.

A finished method's row is also written as a record
(`gair_jax.experiments.records`, study `table2`, in `config.records_dir`): a
method with a record under today's config is neither trained nor evaluated
again, even in a fresh workdir, and the table is written from the records.
A record keeps each evaluation's match set (`matches.npz`, packed), so every
interval and paired difference of the table is computed from the records
alone, on the same scenario resamples for every method
(`ours.eval.bootstrap_samples` / `bootstrap_seed`); and the identity of
the data it was made from: the table refuses records of two datasets, and a
run that is about to train a method first refuses records of other data than
today's. A
baseline's training stopped by a signal is carried beside the records
(`gair_jax.experiments.carry`) and resumes from there in a fresh workdir.
`config.methods` picks which methods one command runs; the table lists every
method of `table2_config.METHODS` that has a record.
"""

from __future__ import annotations

import json
import pathlib
import time

import jax
from matplotlib.figure import Figure
import ml_collections
import numpy as np

from configs.experiments import table2 as table2_config
from gair_jax import checkpoint
from gair_jax import demo as demo_lib
from gair_jax import geometry
from gair_jax.data import sample as sample_lib
from gair_jax.evaluate import bootstrap
from gair_jax.evaluate import evaluate as evaluate_lib
from gair_jax.evaluate import matches
from gair_jax.experiments import carry
from gair_jax.experiments import figures
from gair_jax.experiments import paper
from gair_jax.experiments import records as records_lib
from gair_jax.experiments import study
from gair_jax.experiments import tables
from gair_jax.train import preemption
from gair_jax.train import train as train_lib
from gair_jax.train import training_logs

STUDY = "table2"
THRESHOLDS = ("0.3", "0.5", "0.7")
# The reference rows every method's paired differences are taken to (when recorded).
REFERENCES = ("opencood_air", "heal")
# The differences and the AP by who sees the object that the table prints (3 V + 2 U).
PAIRED_METRICS = (("bev", "0.5"), ("bev", "0.7"), ("3d", "0.7"))
SUBSET_METRICS = (("bev", "0.5"), ("bev", "0.7"))
# The row's record of AP by label subset -> its subsets (`gair_jax.evaluate.matches`).
SUBSET_RECORDS = {"visibility": matches.VISIBILITY_SUBSETS, "heading": matches.HEADING_SUBSETS}


def _parameters(checkpoint_dir: pathlib.Path) -> tuple[int, int]:
  """``(deployed parameters, of which the fusion's)`` of a checkpoint (SOPT, training-only, left out)."""
  variables, _, _ = checkpoint.load_variables(checkpoint_dir)
  params = {k: v for k, v in variables["params"].items() if k != "sopt"}
  count = lambda tree: int(sum(np.size(x) for x in jax.tree.leaves(tree)))
  return count(params), count(params.get("fusion", {}))


def bev_grid(model_config: ml_collections.ConfigDict) -> tuple[int, int]:
  """``(H, W)`` of the vehicle encoder's BEV map, the grid every collaborator's map is sent on."""
  enc = model_config.veh_encoder
  height, width = (int(round((b[1] - b[0]) / b[2])) // int(np.prod(enc.bev.strides)) for b in (enc.xbound, enc.ybound))
  return height, width


def bytes_per_agent(model_config: ml_collections.ConfigDict) -> int:
  """Bytes one collaborator sends per frame (float32) when it sends its whole BEV feature map, ``H x W x C``.

  A fusion that sends part of its maps (Where2comm) reports what it sent instead (`sent_bytes`).
  """
  height, width = bev_grid(model_config)
  return 4 * height * width * int(model_config.veh_encoder.bev.filters[-1])


def sent_bytes(row: dict) -> str:
  """The table's bytes / agent / frame: what was measured on the 3 V + 2 U test, or the whole map's size."""
  measured = row.get("bytes_sent_per_agent")
  if measured is None:
    return f"{row['bytes_per_agent']:,}"
  return f"{measured:,.0f} (measured)"


class Table2(study.Study):
  """The runs of Table II over one workdir; `run()` does those not yet done and writes the table."""

  name = STUDY

  def __init__(self, config: ml_collections.ConfigDict, workdir):
    super().__init__(config, workdir)
    self.timings_path = self.workdir / "table2_timings.json"
    self.records = records_lib.Records(records_lib.directory(config, self.workdir), STUDY)
    # A record depends on Table II's own fields only (a study built on Table II, as the
    # pose-noise one, adds fields of its own to the config).
    self.record_config = records_lib.recorded_config(config, keys=table2_config.get_config(config.variant).keys())
    self.bootstrap_samples = int(config.ours.eval.bootstrap_samples)
    self.bootstrap_seed = int(config.ours.eval.bootstrap_seed)

  def check(self) -> None:
    """Raises ValueError naming `methods` when it lists a method Table II does not have."""
    unknown = set(self.config.methods) - set(table2_config.METHODS)
    if unknown:
      raise ValueError(f"{self.config_file}: methods {self.config.methods} must be among {table2_config.METHODS}")

  def _baseline_dir(self, name: str) -> pathlib.Path:
    return self.workdir / "baselines" / name

  def eval_dir(self, name: str, combination: str) -> pathlib.Path:
    """Where method ``name``'s evaluation with agents ``combination`` (`v2v2u`, `vehicles`) is written."""
    if name == "opencood_air":
      return self.ours.eval_dirs[combination]
    return self._baseline_dir(name) / f"eval_{combination}"

  def checkpoint_dir(self, name: str) -> pathlib.Path:
    """Where method ``name``'s trained model is (ours: the merged model)."""
    return self.ours.merged_dir if name == "opencood_air" else self._baseline_dir(name) / "train"

  def trained_checkpoint(self, name: str, study_name: str, study_record: pathlib.Path) -> pathlib.Path:
    """Method ``name``'s checkpoint for a study built on Table II whose own record (``study_record``) is missing.

    Raises FileNotFoundError when the workdir has none (its Table II record came from another workdir),
    naming the record to delete so that it trains again.
    """
    checkpoint_dir = self.checkpoint_dir(name)
    if not checkpoint_dir.exists():
      raise FileNotFoundError(
        f"[{study_name}] {name}: no record in {study_record} and no checkpoint in {checkpoint_dir} (its Table II "
        f"record came from an earlier workdir); delete {self.records.path(name)} to train it again, then run "
        f"{study_name} in the same workdir"
      )
    return checkpoint_dir

  def train_baseline(self, name: str) -> None:
    c = table2_config.baseline_config(self.config.variant, name, self.config.baseline_steps)
    c.data.data_dir = str(self.ours.tfds)
    c.seed = int(self.config.ours.stage1.seed)  # the run's training seed (the seed study varies it)
    train_lib.train(c, self._baseline_dir(name) / "train")

  def evaluate_baseline(self, name: str, combination: str) -> None:
    c = self.ours.eval_config(combination)
    c.eval.checkpoint_dir = str(self.checkpoint_dir(name))
    evaluate_lib.evaluate(c, self.eval_dir(name, combination))

  def recorded(self, name: str, dataset: dict | None = None) -> dict | None:
    """Method ``name``'s row from its record; None if it has none (ValueError if made under another config,
    or from another dataset than ``dataset`` when given)."""
    return self.records.get(name, self.record_config, dataset)

  def dataset(self) -> dict:
    """The identity of the workdir's data (`records.dataset_identity`), making the data first if needed."""
    self.ours.prepare_data()
    return records_lib.dataset_identity(self.ours.tfds)

  def run(self, methods=None) -> pathlib.Path:
    """Runs those of ``methods`` (default: the config's) without a record, then writes the table; returns its path."""
    self.workdir.mkdir(parents=True, exist_ok=True)
    self.run_missing(methods)
    return self.write()

  def run_missing(self, methods=None) -> None:
    """Trains and evaluates those of ``methods`` (default: the config's) without a record (ours through the
    main job's steps) and records each one's row."""
    methods = self.config.methods if methods is None else methods
    todo = [name for name in methods if self.recorded(name) is None]
    for name in methods:
      if name not in todo:
        print(f"[{STUDY}] {name}: recorded in {self.records.path(name)}, skipped", flush=True)
    if not todo:
      return
    dataset = self.dataset()
    for name in table2_config.METHODS:  # records of other data would refuse the new rows' table: before any training
      if name not in todo:
        self.recorded(name, dataset)
    for name in todo:
      seconds = self._run_ours() if name == "opencood_air" else self._run_baseline(name)
      self.records.put(name, self.record_config, self.row(name, seconds), dataset)
      carry.discard(self.carry_dir(name))

  def _run_ours(self) -> float:
    """Runs the main job's missing steps; returns ours' training seconds (stage 1 + stage 2 + merge)."""
    demo_timings = self.ours.run()
    return round(sum((demo_timings.get(k) or {}).get("seconds") or 0.0 for k in ("stage1", "stage2", "merge")), 1)

  def _baseline_vehicles(self) -> int:
    """Vehicles per training sample of the baselines (ours' stage-1 count of the variant: 1 in `small`)."""
    return int(table2_config.baseline_config(self.config.variant, "heal", 1).data.max_vehicles)

  def carry_dir(self, name: str) -> pathlib.Path:
    """Where baseline ``name``'s interrupted training is carried to the next machine (`carry`)."""
    return self.records.dir.parent / "unfinished" / STUDY / name

  def _run_baseline(self, name: str) -> float | None:
    """Trains (or resumes, also from a carried run) and evaluates baseline ``name``; returns its training
    seconds over every attempt. A signal that stops the training carries it (`carry.save`) and re-raises."""
    timings = self.timings()
    train_dir = self._baseline_dir(name) / "train"
    if training_logs.trained_steps(train_dir) != self.config.baseline_steps:
      sha256 = records_lib.config_sha256(self.record_config)
      carried = carry.restore(self.carry_dir(name), train_dir, sha256)
      if carried is not None:
        print(f"[{STUDY}] {name}: resuming at step {carried['step']} from {self.carry_dir(name)}", flush=True)
        timings[name] = carried["seconds"]
      elif carry.latest_checkpoint(train_dir) is None:
        timings.pop(name, None)  # from step 0: the seconds of a deleted earlier run do not count
      self.ours.prepare_data()  # a fresh workdir whose ours is recorded has no dataset yet
      print(f"[{STUDY}] {name}: training {self.config.baseline_steps} steps", flush=True)
      begin = time.perf_counter()
      try:
        self.train_baseline(name)
      except preemption.TrainingInterrupted:
        timings[name] = round(timings.get(name, 0.0) + time.perf_counter() - begin, 1)
        demo_lib.write_json(self.timings_path, timings)
        dest = carry.save(train_dir, self.carry_dir(name), timings[name], sha256)
        print(f"[{STUDY}] {name}: carried to {dest}; commit it to resume on another machine", flush=True)
        raise
      timings[name] = round(timings.get(name, 0.0) + time.perf_counter() - begin, 1)
      demo_lib.write_json(self.timings_path, timings)
    for combination in self.config.combinations:
      if not (self.eval_dir(name, combination) / "eval" / "results.json").exists():
        print(f"[{STUDY}] {name}: evaluating {combination}", flush=True)
        self.evaluate_baseline(name, combination)
    return timings.get(name)

  def trainings(self, name: str) -> list[tuple[pathlib.Path, ml_collections.ConfigDict]]:
    """``(workdir, config)`` of each training of method ``name``: ours' two stages, a baseline's one."""
    if name == "opencood_air":
      return [(self.ours.stage1_dir, self.config.ours.stage1), (self.ours.stage2_dir, self.config.ours.stage2)]
    config = table2_config.baseline_config(self.config.variant, name, self.config.baseline_steps)
    return [(self._baseline_dir(name) / "train", config)]

  def training_columns(self, name: str) -> dict:
    """Epochs, images seen per agent kind and seconds of method ``name``'s trainings, from their summary.json.

    ``epochs``: each training's steps / steps per epoch (one pass over the training frames). ``images_seen``:
    ``{'vehicle': n, 'uav': n}``, steps x batch x agent slots x cameras per agent summed over the trainings
    (slots: an agent out of comm range still counts). ``summary_seconds`` / ``summary_cpu_seconds``: the
    trainings' wall and CPU seconds, each over every process that ran it (a summary without ``processes``,
    written before that, counts its last process only; without ``cpu_seconds``, None).
    """
    epochs, images, seconds, cpu_seconds = [], {"vehicle": 0, "uav": 0}, 0.0, 0.0
    for workdir, config in self.trainings(name):
      summary = json.loads((workdir / "summary.json").read_text())
      epochs.append(round(summary["steps"] / summary["steps_per_epoch"], 2))
      samples = summary["steps"] * config.data.batch_size
      images["vehicle"] += samples * config.data.max_vehicles * sample_lib.VEHICLE_CAMERAS
      images["uav"] += samples * config.data.max_uavs * sample_lib.UAV_CAMERAS
      seconds += summary["wall_seconds"]
      cpu_seconds = (
        None if cpu_seconds is None or "cpu_seconds" not in summary else cpu_seconds + summary["cpu_seconds"]
      )
    return {
      "epochs": epochs,
      "images_seen": images,
      "summary_seconds": round(seconds, 1),
      "summary_cpu_seconds": None if cpu_seconds is None else round(cpu_seconds, 1),
    }

  def row(self, name: str, train_seconds: float | None) -> dict:
    """Method ``name``'s row from its checkpoint and evaluations: parameters, bytes sent, steps, seconds, AP."""
    ckpt = self.checkpoint_dir(name)
    _, run_config, _ = checkpoint.load_variables(ckpt)
    params, fusion_params = _parameters(ckpt)
    steps = (
      self.config.ours.stage1_steps + self.config.ours.stage2_steps
      if name == "opencood_air"
      else self.config.baseline_steps
    )
    results = {
      c: json.loads((self.eval_dir(name, c) / "eval" / "results.json").read_text()) for c in self.config.combinations
    }
    return {
      "method": name,
      "label": paper.label(name),
      "params": params,
      "fusion_params": fusion_params,
      "fusion": run_config.model.fusion.name,
      "bytes_per_agent": bytes_per_agent(run_config.model),
      "bytes_sent_per_agent": results["v2v2u"].get("communication", {}).get("bytes_per_agent_float32"),
      "steps": steps,
      "train_seconds": train_seconds,
      **self.training_columns(name),
      "ap": {c: results[c]["ap"] for c in results},
      "num_frames": results["v2v2u"]["num_frames"],
      "num_gt": results["v2v2u"]["num_gt"],
      # Every interval and paired difference of the table comes from these (`records.pack_matches`).
      "matches": {c: records_lib.pack_matches(matches.load_matches(self.eval_dir(name, c))) for c in results},
    }

  def recorded_rows(self) -> list[records_lib.Record]:
    """The record of every Table II method that has one, in the table's order, all of one dataset (ValueError
    naming two records of different data, `records.same_dataset`)."""
    found = [self.records.read(name, self.record_config) for name in table2_config.METHODS]
    found = [r for r in found if r is not None]
    records_lib.same_dataset(found)
    return found

  def rows(self) -> list[dict]:
    """The row of every recorded Table II method, in the table's order, with its intervals and paired
    differences computed from the recorded match sets (`row_statistics`); the packed sets left out."""
    found = self.recorded_rows()
    sets = {
      r.payload["method"]: {
        c: records_lib.unpack_matches(text, f"{r.path}: payload.matches.{c}")
        for c, text in r.payload["matches"].items()
      }
      for r in found
    }
    rows = []
    for record in found:
      row = {k: v for k, v in record.payload.items() if k != "matches"}
      row["dataset"] = record.dataset
      row.update(self.row_statistics(row["method"], sets))
      rows.append(row)
    return rows

  def row_statistics(self, method: str, sets: dict[str, dict]) -> dict:
    """A method's intervals (`ap_ci95`, per combination), its AP by who sees the object (`visibility`, 3 V + 2 U)
    and its paired differences to each recorded `REFERENCES` row (`paired`: formatted cells, 3 V + 2 U).

    Every one on the same resamples (``bootstrap_samples``, ``bootstrap_seed``: none when 0).
    """
    samples, seed = self.bootstrap_samples, self.bootstrap_seed
    own = sets[method]
    intervals = {}
    if samples:
      for combination, match_set in own.items():
        computed = bootstrap.ap_intervals(match_set, ("all",), samples=samples, seed=seed)
        intervals[combination] = bootstrap.intervals_record(computed)["all"]
    v2v2u = own["v2v2u"]
    by_subset = {
      record: tables.subset_aps(v2v2u, subsets, SUBSET_METRICS, samples, seed)
      for record, subsets in SUBSET_RECORDS.items()
    }
    paired = {
      reference: tables.paired_cells(v2v2u, sets[reference]["v2v2u"], PAIRED_METRICS, samples, seed)
      for reference in REFERENCES
      if reference in sets and reference != method
    }
    scenarios = len(set(v2v2u.frame_scenario.tolist()))
    return {"ap_ci95": intervals, **by_subset, "paired": paired, "num_scenarios": scenarios}

  def report(self, rows: list[dict]) -> study.Report:
    """table2.md: the methods (the paper's AP@0.7 and parameters beside ours), their AP with intervals, the
    paired differences to ours and to HEAL, AP by who sees the object; and its bar chart."""
    frames = {(r["num_frames"], r["num_gt"]) for r in rows}
    methods = [r["method"] for r in rows]
    ap_metrics = [(m, t) for m in ("bev", "3d") for t in THRESHOLDS]
    dataset = records_lib.describe_dataset(rows[0]["dataset"]) if rows else "none (no record)"
    scenarios = min((r["num_scenarios"] for r in rows), default=0)
    resamples = (
      f"{self.bootstrap_samples} resamples of the test split's {scenarios} scenario(s), seed {self.bootstrap_seed}, "
      "the same for every method"
      + (
        " (one scenario: nothing to resample, every interval has zero width and says nothing)" if scenarios < 2 else ""
      )
      if self.bootstrap_samples
      else "none: ours.eval.bootstrap_samples = 0"
    )
    lines = [
      "# Table II: collaborative detection, 3 vehicles + 2 UAVs (gair_jax)",
      "",
      f"Config `{self.config_name}`; synthetic preset "
      f"`{self.config.ours.preset}`; data {dataset}; test frames / GT boxes: {sorted(frames)} (the same for every "
      f"method). Baselines: one stage on {self._baseline_vehicles()} V + 2 U samples, UAVs as pseudo-vehicles; "
      "OpenCOOD-Air: stage 1 + stage 2 + merge; every training the same epochs (passes over the training frames). "
      "Images seen: steps x batch x agent slots x cameras, vehicle / UAV cameras; train s / CPU s: the trainings' "
      "wall and CPU seconds over every process that ran them, resumes included (their summaries; CPU s counts "
      "every thread and does not change when the training is paused or another job shares the machine). "
      f"Intervals: {resamples}. {tables.INTERVALS_NOTE}",
      "",
      *tables.table(
        ["method", "fusion", "params (M)", "fusion params (M)", "bytes / agent / frame", "steps", "epochs"]
        + ["images seen V / U", "train s", "CPU s", "paper BEV / 3D AP@0.7", "paper params (M)"],
        [self._method_row(r) for r in rows],
      ),
      "",
      "## AP, 3 V + 2 U (and 3 V only)",
      "",
      *tables.table(
        ["method", *(tables.metric_label(m, t) for m, t in ap_metrics), "3 V only: BEV AP@0.7", "3 V only: 3D AP@0.7"],
        [self._ap_row(r, ap_metrics) for r in rows],
      ),
      "",
    ]
    for reference in REFERENCES:
      if reference not in methods:
        continue
      name = paper.label(reference)
      lines += [
        f"## Δ to {name}: AP − {name}'s AP, 3 V + 2 U (paired)",
        "",
        *tables.table(
          ["method", *(f"Δ {tables.metric_label(m, t)}" for m, t in PAIRED_METRICS)],
          [[r["label"], *r["paired"].get(reference, ["—"] * len(PAIRED_METRICS))] for r in rows],
        ),
        "",
      ]
    lines += self._subset_table(
      rows,
      "visibility",
      "## AP by who sees the object, 3 V + 2 U",
      "A label is seen by a vehicle when a camera of one of the team's vehicles sees it, seen only by a UAV when "
      "no vehicle does; a detection matched to a label of the other group is left out (docs/evaluation.md).",
    )
    lines += self._subset_table(
      rows,
      "heading",
      "## AP by heading in the ego frame, 3 V + 2 U",
      "The anchors lie along the ego's axes (0° and 90°); a label is aligned when its yaw is within "
      f"{geometry.OFF_GRID_DEG:g}° of one of them, angled otherwise; a detection matched to a label of the other "
      "group is left out.",
    )
    lines += [
      "![AP@0.7 per method](table2.png)",
      "",
    ]
    return study.Report("\n".join(lines), rows, bar_chart(rows))

  @staticmethod
  def _method_row(r: dict) -> list[str]:
    """The cells of one method's line of table2.md's first table: what it is, its cost, the paper's numbers."""
    theirs = paper.TABLE2[r["method"]]
    seconds = r.get("summary_seconds", r["train_seconds"])  # the trainings' summaries (wall)
    seconds = "?" if seconds is None else f"{seconds:.0f}"
    cpu_seconds = r.get("summary_cpu_seconds")
    cpu_seconds = "?" if cpu_seconds is None else f"{cpu_seconds:.0f}"
    images = r.get("images_seen")
    images = f"{images['vehicle']:,} / {images['uav']:,}" if images else "?"
    epochs = " + ".join(f"{e:g}" for e in r.get("epochs", [])) or "?"
    return [
      r["label"],
      r["fusion"],
      f"{r['params'] / 1e6:.2f}",
      f"{r['fusion_params'] / 1e6:.2f}",
      sent_bytes(r),
      str(r["steps"]),
      epochs,
      images,
      seconds,
      cpu_seconds,
      f"{theirs['bev']} / {theirs['iou3d']}",
      str(theirs["params_m"]),
    ]

  @staticmethod
  def _ap_row(r: dict, metrics) -> list[str]:
    """One method's AP cells with intervals: 3 V + 2 U at every metric, 3 V only at AP@0.7 ('not run')."""
    intervals = r["ap_ci95"]
    cells = tables.ap_cells(r["ap"]["v2v2u"], metrics, intervals.get("v2v2u"))
    if "vehicles" in r["ap"]:
      cells += tables.ap_cells(r["ap"]["vehicles"], (("bev", "0.7"), ("3d", "0.7")), intervals.get("vehicles"))
    else:
      cells += ["not run", "not run"]
    return [r["label"], *cells]

  @staticmethod
  def _subset_table(rows: list[dict], record: str, title: str, text: str) -> list[str]:
    """The lines of one table of AP by label subset (``record``: a `SUBSET_RECORDS` key), every method a row."""
    subsets = SUBSET_RECORDS[record]
    labels = evaluate_lib.SUBSET_LABELS
    counts = ", ".join(f"{labels[s]}: {rows[0][record][s]['num_gt']} GT boxes" for s in subsets) if rows else ""
    return [
      title,
      "",
      f"{text} {counts} ('–': no label of the group).",
      "",
      *tables.table(
        ["method", *(f"{labels[s]}: {tables.metric_label(m, t)}" for s in subsets for m, t in SUBSET_METRICS)],
        [
          [
            r["label"],
            *(tables.subset_cell(r[record][s]["ap"][f"{m}@{t}"]) for s in subsets for m, t in SUBSET_METRICS),
          ]
          for r in rows
        ],
      ),
      "",
    ]


def bar_chart(rows: list[dict]) -> Figure:
  """BEV and 3D AP@0.5 / @0.7 (3 V + 2 U) per method, ours beside the paper's AP@0.7."""
  fig = figures.figure(9, 4)
  ax = fig.add_subplot(1, 1, 1)
  series = [
    ("BEV AP@0.5", lambda r: r["ap"]["v2v2u"]["bev"]["0.5"]),
    ("BEV AP@0.7", lambda r: r["ap"]["v2v2u"]["bev"]["0.7"]),
    ("3D AP@0.7", lambda r: r["ap"]["v2v2u"]["3d"]["0.7"]),
    ("paper BEV AP@0.7", lambda r: paper.TABLE2[r["method"]]["bev"] / 100),
  ]
  bars = [
    figures.Bars(label, [100 * value(r) for r in rows], figures.paper_style(label.startswith("paper"), 0.6))
    for label, value in series
  ]
  x = figures.grouped_bars(ax, bars)
  ax.set_xticks(x, [r["label"] for r in rows], rotation=15)
  ax.set_ylabel("AP (%)")
  ax.set_title("Table II: 3 vehicles + 2 UAVs (ours: synthetic data; paper: OPV2V-Air)")
  ax.legend(fontsize=8)
  fig.tight_layout()
  return fig


def run(config: ml_collections.ConfigDict, workdir) -> pathlib.Path:
  """Entry point of `python -m gair_jax.experiments table2`."""
  return Table2(config, workdir).run()
