r"""The main job, end to end, resumable: `python -m gair_jax.demo --workdir runs/demo`.

Steps, each skipped when its output already exists and is complete:

  generate  synthetic ground-air scenes (`python -m data_prep.synth`)  -> WORKDIR/raw
  build     the `opv2v_air` TFDS shards (`python -m data_prep.build`)  -> WORKDIR/tfds
  stage1    vehicle-only detector (`configs/stage1.py`)                 -> WORKDIR/stage1
  stage2    UAV encoder + CDSC + SOPT, fusion frozen                    -> WORKDIR/stage2
  merge     deployable V2V2U model (`gair_jax.train.merge`)             -> WORKDIR/merged
  eval_v2v  merged model, 3 vehicles, no UAV                      -> WORKDIR/eval_vehicles
  eval_v2v2u merged model, 3 vehicles + 2 UAVs                    -> WORKDIR/eval_v2v2u
  report    WORKDIR/report.md with the AP table, curves and pictures

An interrupted run continues where it stopped: generation keeps finished
scenarios, TFDS builds are atomic, training resumes from its last checkpoint
(SIGTERM or Ctrl-C during training saves one at the current step first).

The two data steps run `data_prep`'s commands in child processes (the
generator's statistics come back as the JSON it prints), because `gair_jax`
imports nothing of `data_prep`; the other steps run in this process.
"""

from __future__ import annotations

import json
import os
import pathlib
import platform
import subprocess
import sys
import time
from typing import Callable

from absl import app
from absl import flags
from absl import logging
import jax
import ml_collections
from ml_collections import config_flags

import configs
from gair_jax import checkpoint
from gair_jax.evaluate import evaluate as evaluate_lib
from gair_jax.train import merge as merge_lib
from gair_jax.train import preemption
from gair_jax.train import train as train_lib
from gair_jax.train import training_logs


class Demo:
  """The demo's steps over one workdir; `run()` executes those not yet done."""

  def __init__(self, config: ml_collections.ConfigDict, workdir):
    self.config = config
    self.workdir = pathlib.Path(workdir)
    self.raw = self.workdir / "raw"
    # A TFDS build given in the config (e.g. of real OPV2V-Air folders) replaces the generated data.
    self.tfds = pathlib.Path(config.data_dir) if config.data_dir else self.workdir / "tfds"
    self.stage1_dir = self.workdir / "stage1"
    self.stage2_dir = self.workdir / "stage2"
    self.merged_dir = self.workdir / "merged"
    self.eval_dirs = {"vehicles": self.workdir / "eval_vehicles", "v2v2u": self.workdir / "eval_v2v2u"}
    self.timings_path = self.workdir / "timings.json"

  # ------------------------------------------------------------------ steps
  def data_steps(self) -> list[tuple[str, Callable[[], bool], Callable[[], None]]]:
    """`(name, is_done, run)` of the steps that make the dataset; none when `config.data_dir` names a build."""
    if self.config.data_dir:
      return []
    return [
      ("generate", lambda: (self.raw / "generate_stats.json").exists(), self.generate),
      ("build", lambda: (self.tfds / "build_done.json").exists(), self.build),
    ]

  def prepare_data(self) -> None:
    """Runs the data steps not yet done (for the runs that train on this dataset without the main job)."""
    for name, is_done, run_step in self.data_steps():
      if not is_done():
        print(f"[demo] {name} ...", flush=True)
        run_step()

  def steps(self) -> list[tuple[str, Callable[[], bool], Callable[[], None]]]:
    """`(name, is_done, run)` for every step, in order."""
    return self.data_steps() + [
      ("stage1", lambda: self._trained(self.stage1_dir, self.config.stage1_steps), self.train_stage1),
      ("stage2", lambda: self._trained(self.stage2_dir, self.config.stage2_steps), self.train_stage2),
      ("merge", lambda: (self.merged_dir / "merge_done.json").exists(), self.merge),
      ("eval_vehicles", lambda: self._evaluated("vehicles"), lambda: self.evaluate("vehicles")),
      ("eval_v2v2u", lambda: self._evaluated("v2v2u"), lambda: self.evaluate("v2v2u")),
    ]

  def generate(self) -> None:
    stats = json.loads(
      _run_command(
        "data_prep.synth",
        f"--preset={self.config.preset}",
        f"--out={self.raw}",
        f"--seed={self.config.seed}",
        f"--workers={os.cpu_count() or 1}",
      )
    )
    write_json(self.raw / "generate_stats.json", stats)

  def build(self) -> None:
    report = _run_command("data_prep.build", f"--raw={self.raw}", f"--data_dir={self.tfds}")
    print(report, end="")
    write_json(self.tfds / "build_done.json", {"report": report.splitlines()})

  def _stage_config(self, stage_config: ml_collections.ConfigDict, steps: int) -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict(stage_config.to_dict())
    c.data.data_dir = str(self.tfds)
    c.train.steps = steps
    return c

  def train_stage1(self) -> None:
    train_lib.train(self._stage_config(self.config.stage1, self.config.stage1_steps), self.stage1_dir)

  def train_stage2(self) -> None:
    c = self._stage_config(self.config.stage2, self.config.stage2_steps)
    c.stage1_workdir = str(self.stage1_dir)
    train_lib.train(c, self.stage2_dir)

  def merge(self) -> None:
    result = merge_lib.merge(self.stage1_dir, self.stage2_dir, self.merged_dir)
    # The folders read: a run's best model by its validation while training where it kept one, else its latest.
    write_json(
      self.merged_dir / "merge_done.json",
      {"stage1": result["groups"]["fusion"], "stage2": result["groups"]["uav_encoder"]},
    )

  def eval_config(self, combination: str) -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict(self.config.eval.to_dict())
    c.data.data_dir = str(self.tfds)
    vehicles, uavs = self.config.vehicles_only if combination == "vehicles" else self.config.vehicles_and_uavs
    c.data.max_vehicles, c.data.max_uavs = vehicles, uavs
    c.eval.checkpoint_dir = str(self.merged_dir)
    return c

  def evaluate(self, combination: str) -> None:
    evaluate_lib.evaluate(self.eval_config(combination), self.eval_dirs[combination])

  def _trained(self, workdir: pathlib.Path, steps: int) -> bool:
    return training_logs.trained_steps(workdir) == steps

  def _evaluated(self, combination: str) -> bool:
    return (self.eval_dirs[combination] / "eval" / "results.json").exists()

  # -------------------------------------------------------------- running
  def run(self) -> dict:
    """Runs every step not yet done, records its time, writes the report; returns the timings."""
    self.workdir.mkdir(parents=True, exist_ok=True)
    timings = json.loads(self.timings_path.read_text()) if self.timings_path.exists() else {}
    for name, is_done, run_step in self.steps():
      if is_done():
        print(f"[demo] {name}: already done, skipped")
        timings.setdefault(name, {"seconds": None})["skipped_last_run"] = True
        continue
      print(f"[demo] {name} ...", flush=True)
      start = time.perf_counter()
      run_step()
      timings[name] = {"seconds": round(time.perf_counter() - start, 1), "skipped_last_run": False}
      write_json(self.timings_path, timings)
      print(f"[demo] {name}: {timings[name]['seconds']} s", flush=True)
    write_json(self.timings_path, timings)
    report = self.write_report(timings)
    print(f"[demo] report: {report}")
    return timings

  # --------------------------------------------------------------- report
  def _stage1_model_note(self) -> str:
    """Which stage-1 model the merge took: the best by validation while training, or the latest checkpoint."""
    best = checkpoint.best_record(self.stage1_dir)
    if best is None:
      return (
        "Stage 1's latest checkpoint went into the merged model (no validation while training; "
        "`--config.stage1.train.eval_every=N` keeps the best on the validate split)."
      )
    wanted = best["criterion"]
    return (
      f"Stage 1's best model went into the merged model: step {best['step']}, {wanted['metric']} = "
      f"{100 * best['value']:.1f} % on {wanted['frames']} `{wanted['split']}` frames (validation while training)."
    )

  def write_report(self, timings: dict) -> pathlib.Path:
    """Writes WORKDIR/report.md (tables + links to the PNGs the steps wrote)."""
    results = {k: json.loads((d / "eval" / "results.json").read_text()) for k, d in self.eval_dirs.items()}
    gen_path = self.raw / "generate_stats.json"
    gen = json.loads(gen_path.read_text()) if gen_path.exists() else {}
    lines = [
      "# OpenCOOD-Air (gair_jax) demo report",
      "",
      f"Command: `python -m gair_jax.demo --workdir {self.workdir}"
      + ("" if self.config.variant == "small" else f" --config configs/demo.py:{self.config.variant}")
      + "`",
      "",
      (
        f"Data: the TFDS build in `{self.tfds}`"
        if self.config.data_dir
        else f"Synthetic preset `{self.config.preset}`, seed {self.config.seed}"
      )
      + f"; stage 1: {self.config.stage1_steps} steps, "
      f"stage 2: {self.config.stage2_steps} steps; evaluated on the `{self.config.eval.eval.split}` split.",
      "",
      self._stage1_model_note(),
      "",
      "## Detection AP (%)",
      "",
      "| agents | frames | BEV AP@0.3 | BEV AP@0.5 | BEV AP@0.7 | 3D AP@0.3 | 3D AP@0.5 | 3D AP@0.7 |",
      "|---|---|---|---|---|---|---|---|",
    ]
    names = {"vehicles": "Vehicles (3 V)", "v2v2u": "V2V2U (3 V + 2 UAV)"}
    for key, res in results.items():
      cells = [f"{100 * res['ap'][mode][str(t)]:.1f}" for mode in ("bev", "3d") for t in (0.3, 0.5, 0.7)]
      lines.append(f"| {names[key]} | {res.get('num_frames', '?')} | " + " | ".join(cells) + " |")
    lines += ["", "AP: VOC all-point, detections ranked over the whole split (HEAL's global sort).", ""]
    lines += [
      "## Training curves",
      "",
      f"![stage 1]({os.path.relpath(self.stage1_dir / 'loss_curves.png', self.workdir)})",
      f"![stage 2]({os.path.relpath(self.stage2_dir / 'loss_curves.png', self.workdir)})",
      "",
    ]
    lines += ["## Detections (V2V2U, merged model)", ""]
    v2v2u_eval = self.eval_dirs["v2v2u"] / "eval"
    for png in sorted(v2v2u_eval.glob("frame_*.png")) + sorted(v2v2u_eval.glob("pr_curves.png")):
      lines.append(f"![{png.stem}]({os.path.relpath(png, self.workdir)})")
    lines += ["", "## Data", "", "| split | scenarios | frames | MB |", "|---|---|---|---|"]
    for split in ("train", "validate", "test"):
      s = gen.get(split, {})
      lines.append(f"| {split} | {s.get('scenarios', '?')} | {s.get('frames', '?')} | {s.get('bytes', 0) / 1e6:.1f} |")
    lines += ["", "## Time per step", "", "| step | seconds |", "|---|---|"]
    for name, t in timings.items():
      seconds = t.get("seconds")
      note = " (from an earlier run)" if t.get("skipped_last_run") else ""
      lines.append(f"| {name} | {seconds if seconds is not None else '?'}{note} |")
    lines += [
      "",
      "## Machine",
      "",
      f"- {platform.platform()}, Python {platform.python_version()}",
      f"- {os.cpu_count()} CPU cores; JAX {jax.__version__} on {jax.devices()[0].platform} "
      f"({jax.device_count()} device(s))",
      "",
    ]
    report = self.workdir / "report.md"
    report.write_text("\n".join(lines))
    return report


def _run_command(module: str, *args: str) -> str:
  """Runs `python -m module *args` (its stderr, e.g. progress bars, to ours); returns its stdout.

  Raises:
    RuntimeError: naming the command and its exit status, when it fails.
  """
  command = [sys.executable, "-m", module, *args]
  result = subprocess.run(command, stdout=subprocess.PIPE, text=True, check=False)
  if result.returncode:
    raise RuntimeError(f"`{' '.join(command)}` exited with status {result.returncode}:\n{result.stdout}")
  return result.stdout


def write_json(path: pathlib.Path, data) -> None:
  """Writes JSON atomically (temporary file + rename)."""
  path.parent.mkdir(parents=True, exist_ok=True)
  tmp = path.with_suffix(path.suffix + ".tmp")
  tmp.write_text(json.dumps(data, indent=2) + "\n")
  tmp.replace(path)


def main(argv) -> None:
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  logging.set_verbosity(logging.WARNING)  # orbax logs every file it writes at INFO
  try:
    Demo(flags.FLAGS.config, flags.FLAGS.workdir).run()
  except preemption.TrainingInterrupted as stopped:  # SIGTERM / Ctrl-C while training: the checkpoint is saved
    print(f"[demo] {stopped}", file=sys.stderr)
    sys.exit(stopped.exit_code)


def define_flags() -> None:
  """Command-line flags, defined only when this module is the program."""
  config_flags.DEFINE_config_file(
    "config",
    os.path.join(os.path.dirname(configs.__file__), "demo.py"),
    "Demo config file (configs/demo.py[:tiny]).",
    lock_config=True,
  )
  flags.DEFINE_string("workdir", "runs/demo", "Folder for every output of the demo.")


if __name__ == "__main__":
  define_flags()
  app.run(main)
