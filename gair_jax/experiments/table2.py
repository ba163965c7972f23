"""Table II: every method trained on one dataset with one budget, evaluated on the same test frames.

Layout of the workdir: the main job's steps for OpenCOOD-Air (`raw/`, `tfds/`,
`stage1/`, `stage2/`, `merged/`, `eval_vehicles/`, `eval_v2v2u/`, as
`gair_jax.demo` writes them), then `baselines/NAME/{train,eval_v2v2u,eval_vehicles}/`
for each baseline, and `table2.md`, `table2.json`, `table2.png`. Every run
whose output exists is skipped, so the command resumes.

A finished method's row is also written as a record
(`gair_jax.experiments.records`, study `table2`, in `config.records_dir`): a
method with a record under today's config is neither trained nor evaluated
again, even in a fresh workdir, and the table is written from the records. A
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
import ml_collections
import numpy as np
from matplotlib.figure import Figure

from configs.experiments import table2 as table2_config
from gair_jax import checkpoint
from gair_jax import demo as demo_lib
from gair_jax.data import sample as sample_lib
from gair_jax.evaluate import evaluate as evaluate_lib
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
    train_lib.train(c, self._baseline_dir(name) / "train")

  def evaluate_baseline(self, name: str, combination: str) -> None:
    c = self.ours.eval_config(combination)
    c.eval.checkpoint_dir = str(self.checkpoint_dir(name))
    evaluate_lib.evaluate(c, self.eval_dir(name, combination))

  def recorded(self, name: str) -> dict | None:
    """Method ``name``'s row from its record; None if it has none (ValueError if made under another config)."""
    return self.records.get(name, self.record_config)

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
    for name in todo:
      seconds = self._run_ours() if name == "opencood_air" else self._run_baseline(name)
      self.records.put(name, self.record_config, self.row(name, seconds))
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
    (slots: an agent out of comm range still counts). ``summary_seconds``: the trainings' wall seconds.
    """
    epochs, images, seconds = [], {"vehicle": 0, "uav": 0}, 0.0
    for workdir, config in self.trainings(name):
      summary = json.loads((workdir / "summary.json").read_text())
      epochs.append(round(summary["steps"] / summary["steps_per_epoch"], 2))
      samples = summary["steps"] * config.data.batch_size
      images["vehicle"] += samples * config.data.max_vehicles * sample_lib.VEHICLE_CAMERAS
      images["uav"] += samples * config.data.max_uavs * sample_lib.UAV_CAMERAS
      seconds += summary["wall_seconds"]
    return {"epochs": epochs, "images_seen": images, "summary_seconds": round(seconds, 1)}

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
    }

  def rows(self) -> list[dict]:
    """The recorded row of every Table II method that has one, in the table's order."""
    rows = [self.recorded(name) for name in table2_config.METHODS]
    return [r for r in rows if r is not None]

  def report(self, rows: list[dict]) -> study.Report:
    """table2.md (one row per recorded method, the paper's AP@0.7 and parameters beside ours) and its bar chart."""
    frames = {(r["num_frames"], r["num_gt"]) for r in rows}
    columns = (
      ["method", "fusion", "params (M)", "fusion params (M)", "bytes / agent / frame", "steps", "epochs"]
      + ["images seen V / U", "train s"]
      + [tables.metric_label(m, t) for m in ("bev", "3d") for t in THRESHOLDS]
      + ["3 V only: BEV / 3D AP@0.7", "paper BEV / 3D AP@0.7", "paper params (M)"]
    )
    lines = [
      "# Table II: collaborative detection, 3 vehicles + 2 UAVs (gair_jax)",
      "",
      f"Config `{self.config_name}`; synthetic preset "
      f"`{self.config.ours.preset}`; test frames / GT boxes: {sorted(frames)} (the same for every method). "
      f"Baselines: one stage on {self._baseline_vehicles()} V + 2 U samples, UAVs as pseudo-vehicles; OpenCOOD-Air: "
      "stage 1 + stage 2 + merge; every training the same epochs (passes over the training frames). Images seen: "
      "steps x batch x agent slots x cameras, vehicle / UAV cameras; train s: the trainings' summaries. "
      "AP in %, VOC all-point, global sort.",
      "",
      *tables.table(columns, [self._table_row(r) for r in rows]),
      "",
      "![AP@0.7 per method](table2.png)",
      "",
    ]
    return study.Report("\n".join(lines), rows, bar_chart(rows))

  @staticmethod
  def _table_row(r: dict) -> list[str]:
    """The cells of one method's line of table2.md."""
    ap, theirs = r["ap"]["v2v2u"], paper.TABLE2[r["method"]]
    veh = r["ap"].get("vehicles")
    vehicles_only = f"{100 * veh['bev']['0.7']:.1f} / {100 * veh['3d']['0.7']:.1f}" if veh else "not run"
    seconds = r.get("summary_seconds", r["train_seconds"])  # the trainings' summaries; older records: the timings
    seconds = "?" if seconds is None else f"{seconds:.0f}"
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
      *tables.ap_cells(ap, [(m, t) for m in ("bev", "3d") for t in THRESHOLDS]),
      vehicles_only,
      f"{theirs['bev']} / {theirs['iou3d']}",
      str(theirs["params_m"]),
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
