"""What a training run writes besides checkpoints: TensorBoard, metrics.jsonl, loss curves, summary.

Files in the workdir:
- `tb/`: TensorBoard event files (tensorboardX), one scalar per metric;
- `metrics.jsonl`: one `{"step": s, <metric>: value, ...}` line per logged step,
  and one `{"step": s, "validate/<metric>": value, ...}` line per validation,
  appended across resumed runs (the latest value of a step's metric wins);
- `loss_curves.png`: every metric against the step, written at the end;
- `summary.json`: the run's summary dict;
- `cost.json`: the wall and CPU seconds spent on the training so far, summed
  over every process that ran it (`TrainingCost`).
"""

from __future__ import annotations

import json
import pathlib
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from tensorboardX import SummaryWriter

from gair_jax import files

COST_FILE = "cost.json"
_COST_FIELDS = ("wall_seconds", "cpu_seconds", "processes")


def read_metrics(path) -> dict[int, dict[str, float]]:
  """`{step: metrics}` of a `metrics.jsonl`: the lines of one step (training and validation) joined, a metric
  logged twice (a resumed run) at its last value."""
  rows = {}
  path = pathlib.Path(path)
  if path.exists():
    for line in path.read_text().splitlines():
      row = json.loads(line)
      rows.setdefault(int(row.pop("step")), {}).update(row)
  return dict(sorted(rows.items()))


def plot_metrics(rows: dict[int, dict[str, float]], png_path) -> None:
  """One panel per metric (log y for positive series) against the step."""
  names = sorted({k for row in rows.values() for k in row})
  if not names:
    return
  cols = min(4, len(names))
  nrows = -(-len(names) // cols)
  fig, axes = plt.subplots(nrows, cols, figsize=(3.2 * cols, 2.4 * nrows), squeeze=False)
  for ax, name in zip(axes.flat, names):
    steps = [s for s, row in rows.items() if name in row]
    values = [rows[s][name] for s in steps]
    ax.plot(steps, values, lw=1.2)
    if values and min(values) > 0:
      ax.set_yscale("log")
    ax.set_title(name, fontsize=9)
    ax.set_xlabel("step", fontsize=8)
    ax.tick_params(labelsize=7)
  for ax in list(axes.flat)[len(names) :]:
    ax.axis("off")
  fig.tight_layout()
  fig.savefig(png_path, dpi=110)
  plt.close(fig)


class TrainingLog:
  """Per-step scalars to TensorBoard and metrics.jsonl; the PNG and summary at the end."""

  def __init__(self, workdir, enabled: bool = True):
    self.workdir = pathlib.Path(workdir)
    self.enabled = enabled
    self._writer = None
    if enabled:
      self.workdir.mkdir(parents=True, exist_ok=True)
      self._writer = SummaryWriter(str(self.workdir / "tb"))

  @property
  def metrics_path(self) -> pathlib.Path:
    return self.workdir / "metrics.jsonl"

  def write(self, step: int, metrics: dict[str, float], prefix: str = "train") -> None:
    """Logs `metrics` of `step`: TensorBoard `prefix/name`; metrics.jsonl `name` (`prefix/name` unless 'train')."""
    if not self.enabled:
      return
    for name, value in metrics.items():
      self._writer.add_scalar(f"{prefix}/{name}", value, step)
    named = metrics if prefix == "train" else {f"{prefix}/{k}": v for k, v in metrics.items()}
    with self.metrics_path.open("a") as f:
      f.write(json.dumps({"step": step, **named}) + "\n")

  def close(self) -> None:
    """Flushes and closes the TensorBoard writer (a run that stops early; `finish` calls it too)."""
    if self._writer is not None:
      self._writer.close()
      self._writer = None

  def finish(self, summary: dict, groups_table: str) -> None:
    """Writes summary.json and loss_curves.png, prints the parameter-group table and final losses."""
    if not self.enabled:
      return
    self.close()
    plot_metrics(read_metrics(self.metrics_path), self.workdir / "loss_curves.png")
    files.write_json_atomic(self.workdir / "summary.json", summary)
    print(groups_table)
    final = summary.get("final_metrics", {})
    if final:
      print("final: " + ", ".join(f"{k}={v:.4g}" for k, v in final.items()))
    print(f"wrote {self.workdir / 'summary.json'}")


def trained_steps(workdir) -> int | None:
  """The step count of the finished run in `workdir` (its summary.json), or None while it has none."""
  summary = pathlib.Path(workdir) / "summary.json"
  return json.loads(summary.read_text()).get("steps") if summary.exists() else None


def read_cost(workdir) -> dict:
  """`cost.json` of `workdir` (``wall_seconds``, ``cpu_seconds``, ``processes``); zeros when it has none."""
  path = pathlib.Path(workdir) / COST_FILE
  if not path.exists():
    return dict.fromkeys(_COST_FIELDS, 0)
  try:
    cost = json.loads(path.read_text())
  except json.JSONDecodeError as error:
    raise ValueError(f"{path}: not JSON ({error}); delete it to count this training's cost from now on") from None
  for field in _COST_FIELDS:
    if not isinstance(cost.get(field), (int, float)) or cost[field] < 0:
      raise ValueError(f"{path}: field {field!r} is {cost.get(field)!r}, expected a number >= 0")
  return {field: cost[field] for field in _COST_FIELDS}


class TrainingCost:
  """The seconds spent on one training, summed over every process that ran it.

  A resumed process starts from what the earlier ones wrote to `cost.json`; a
  training that starts from step 0 starts from zero. `save` (at every
  checkpoint and at the end) rewrites the file atomically, so the time a
  process spent after its last checkpoint (one killed without saving) is not
  counted. CPU seconds are this process's, every thread and compiles included
  (with several hosts, process 0's): unlike the wall time, a paused process or
  another job on the machine does not change them.
  """

  def __init__(self, workdir, resuming: bool, enabled: bool = True):
    self.path = pathlib.Path(workdir) / COST_FILE
    self.enabled = enabled
    self._earlier = read_cost(workdir) if resuming else dict.fromkeys(_COST_FIELDS, 0)
    self._wall, self._cpu = time.time(), time.process_time()

  def totals(self) -> dict:
    """``{'wall_seconds', 'cpu_seconds', 'processes'}`` of every process so far, this one included."""
    return {
      "wall_seconds": round(self._earlier["wall_seconds"] + time.time() - self._wall, 2),
      "cpu_seconds": round(self._earlier["cpu_seconds"] + time.process_time() - self._cpu, 2),
      "processes": int(self._earlier["processes"]) + 1,
    }

  def save(self) -> dict:
    """Writes `totals` to `cost.json` (process 0 only) and returns them."""
    totals = self.totals()
    if self.enabled:
      files.write_json_atomic(self.path, totals)
    return totals
