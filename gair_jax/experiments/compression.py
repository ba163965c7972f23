"""Table IV: detection AP against the compression of what every collaborator sends.

Layout of the workdir: OpenCOOD-Air's main job in the root (`gair_jax.demo.Demo`:
`merged/`, `eval_v2v2u/`, ...), shared with Table II; then
`compression/ratio_R/{train,eval_v2v2u}/` for every ratio R > 1, and
`compression.md`, `compression.json`, `compression.png`. The 1x row is the
merged model as it is (`merged/`, `eval_v2v2u/`): it has no compressor. With
`trained_ratio_1` the control row, a compressor at ratio 1 trained exactly as
the others (it sends all C channels), is in `compression/ratio_1_trained/`.
Every run whose output exists is skipped, so the command resumes.
"""

from __future__ import annotations

import json
import pathlib
import time

from matplotlib.figure import Figure
import ml_collections
import numpy as np

from configs import common
from gair_jax import checkpoint
from gair_jax import demo as demo_lib
from gair_jax.evaluate import evaluate as evaluate_lib
from gair_jax.evaluate import matches
from gair_jax.experiments import figures
from gair_jax.experiments import paper
from gair_jax.experiments import study
from gair_jax.experiments import table2
from gair_jax.experiments import tables
from gair_jax.models import compressor
from gair_jax.train import train as train_lib
from gair_jax.train import training_logs

COMBINATION = "v2v2u"
THRESHOLDS = ("0.5", "0.7")
# The paired differences of every row to each 1x row.
PAIRED_METRICS = (("bev", "0.7"), ("3d", "0.7"))

# A row of the table: (ratio, trained). (1, False) is the merged model as it is; every other row trains a
# compressor at that ratio, (1, True) being the control that compresses nothing.
Row = tuple[int, bool]


def map_shape(model_config: ml_collections.ConfigDict) -> tuple[int, int, int]:
  """``(H, W, C)`` of the BEV map an agent sends uncompressed (the one `table2.bytes_per_agent` counts)."""
  enc = model_config.veh_encoder
  stride = int(np.prod(enc.bev.strides))
  h, w = (int(round((b[1] - b[0]) / b[2])) // stride for b in (enc.ybound, enc.xbound))
  shape = (h, w, int(enc.bev.filters[-1]))
  assert 4 * int(np.prod(shape)) == table2.bytes_per_agent(model_config), shape
  return shape


def _section(base: ml_collections.ConfigDict, run: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
  """A flat config section: today's fields of `base`, overridden by every field the run has."""
  return ml_collections.ConfigDict({**base.to_dict(), **run.to_dict()})


class Compression(study.Study):
  """The runs of Table IV over one workdir; `run()` does those not yet done and writes the table."""

  name = "compression"

  def __init__(self, config: ml_collections.ConfigDict, workdir):
    super().__init__(config, workdir)
    self.root = self.workdir / "compression"
    self.timings_path = self.root / "timings.json"

  def check(self) -> None:
    ratios = tuple(self.config.ratios)
    if not ratios or any(int(r) != r or r < 1 for r in ratios) or len(set(ratios)) != len(ratios):
      raise ValueError(f"{self.config_file}: ratios must be distinct positive integers, got {ratios}")
    if self.config.steps < 1:
      raise ValueError(f"{self.config_file}: steps must be >= 1, got {self.config.steps}")

  def table_rows(self) -> list[Row]:
    """The rows in table order: `ratios`, with the trained 1x control after the 1x row when asked for."""
    rows = [(int(r), r > 1) for r in self.config.ratios]
    if self.config.trained_ratio_1:
      rows.insert(1 if (1, False) in rows else 0, (1, True))
    return rows

  def _run_dir(self, row: Row) -> pathlib.Path:
    return self.root / f"ratio_{_key(row)}"

  def train_dir(self, row: Row) -> pathlib.Path:
    return self._run_dir(row) / "train" if row[1] else self.ours.merged_dir

  def eval_dir(self, row: Row) -> pathlib.Path:
    return self._run_dir(row) / f"eval_{COMBINATION}" if row[1] else self.ours.eval_dirs[COMBINATION]

  def _trained(self, row: Row) -> bool:
    return training_logs.trained_steps(self.train_dir(row)) == self.config.steps

  def _evaluated(self, row: Row) -> bool:
    return (self.eval_dir(row) / "eval" / "results.json").exists()

  def train_config(self, ratio: int, merged_config: ml_collections.ConfigDict, groups) -> ml_collections.ConfigDict:
    """The compressor's training config: the merged model's model, data and loss; only `compressor` trains.

    Args:
      ratio: the compression ratio (1 builds the compressor anyway: the control row).
      merged_config: the merged run's config (`checkpoint.load_variables`).
      groups: the merged model's parameter groups, all frozen.
    """
    cfg = self.config
    channels = int(merged_config.model.veh_encoder.bev.filters[-1])
    stride = compressor.smallest_stride(channels, ratio)
    if not stride:
      raise ValueError(
        f"{self.config_file}: ratios has {ratio}, which no compression_stride up to 8 reaches "
        f"with C={channels} BEV channels"
      )
    c = common.base_config(merged_config.get("variant", cfg.variant))
    c.lidar_range = list(merged_config.lidar_range)
    c.seed = merged_config.seed
    c.model = ml_collections.ConfigDict(merged_config.model.to_dict())
    c.data = _section(c.data, merged_config.data)
    c.loss = _section(c.loss, merged_config.loss)
    c.stage = f"compression {ratio}x"
    c.model.compression_ratio = int(ratio)
    c.model.compression_stride = int(stride)
    c.model.compressor_at_ratio_1 = ratio == 1
    c.model.use_sopt = False
    c.data.data_dir = str(self.ours.tfds)
    c.data.ego_kind = "vehicle"
    c.data.max_vehicles, c.data.max_uavs = (int(n) for n in cfg.train_agents)
    c.data.batch_size = int(cfg.batch_size)
    c.train.init_workdir = str(self.ours.merged_dir)
    c.train.frozen_modules = tuple(sorted(set(groups) - {"compressor"}))
    c.train.steps = int(cfg.steps)
    c.train.learning_rate = float(cfg.learning_rate)
    c.train.lr_decay_fractions = tuple(cfg.lr_decay_fractions)
    c.train.checkpoint_every = int(cfg.checkpoint_every)
    c.train.xla_optimizations = bool(cfg.xla_optimizations)
    return c

  def evaluate(self, row: Row) -> None:
    c = self.ours.eval_config(COMBINATION)  # the 1x row's evaluation, on this row's checkpoint
    c.eval.checkpoint_dir = str(self.train_dir(row))
    evaluate_lib.evaluate(c, self.eval_dir(row))

  def run_missing(self) -> None:
    """Runs what is missing (ours through the main job's steps, then every compressor)."""
    self.ours.run()
    self.root.mkdir(parents=True, exist_ok=True)
    timings = self.timings()
    merged = None
    for row in self.table_rows():
      ratio, trained = row
      name = label(row)
      if not trained:
        print(f"[compression] {name}: the merged model as it is (no compressor, not retrained)", flush=True)
        continue
      if self._trained(row):
        print(f"[compression] {name}: trained, skipped", flush=True)
      else:
        if merged is None:
          variables, merged_config, _ = checkpoint.load_variables(self.ours.merged_dir)
          merged = (merged_config, sorted(variables["params"]))
        config = self.train_config(ratio, *merged)
        print(
          f"[compression] {name}: training the compressor (stride {config.model.compression_stride}) "
          f"{self.config.steps} steps from {self.ours.merged_dir}",
          flush=True,
        )
        begin = time.perf_counter()
        train_lib.train(config, self.train_dir(row))
        timings[f"train_{_key(row)}"] = round(time.perf_counter() - begin, 1)
        demo_lib.write_json(self.timings_path, timings)
      if self._evaluated(row):
        print(f"[compression] {name}: evaluated, skipped", flush=True)
      else:
        print(f"[compression] {name}: evaluating {COMBINATION}", flush=True)
        begin = time.perf_counter()
        self.evaluate(row)
        timings[f"eval_{_key(row)}"] = round(time.perf_counter() - begin, 1)
        demo_lib.write_json(self.timings_path, timings)

  def rows(self) -> list[dict]:
    """One dict per table row: message shape, bytes sent (float32 / float16), steps, AP, frames."""
    rows = []
    for row in self.table_rows():
      ratio, trained = row
      _, run_config, _ = checkpoint.load_variables(self.train_dir(row))
      model = run_config.model
      if int(model.compression_ratio) != ratio or compressor.enabled(model) != trained:
        raise ValueError(
          f"{self.train_dir(row)}: its model has compression_ratio {model.compression_ratio} and "
          f"compressor_at_ratio_1 {model.compressor_at_ratio_1}; the table's row is {label(row)}"
        )
      stride = int(model.compression_stride) if trained else 1
      full = map_shape(model)
      message = compressor.message_shape(*full, ratio, stride)
      values = int(np.prod(message))
      results = json.loads((self.eval_dir(row) / "eval" / "results.json").read_text())
      rows.append(
        {
          "ratio": ratio,
          "trained": trained,
          "label": label(row),
          "message_shape": list(message),
          "stride": stride,
          "bytes_float32": 4 * values,
          "bytes_float16": 2 * values,
          "steps": training_logs.trained_steps(self.train_dir(row)) if trained else 0,
          "ap": results["ap"],
          "ap_ci95": results.get("ap_ci95"),
          "num_frames": results["num_frames"],
          "num_gt": results["num_gt"],
          "checkpoint": str(self.train_dir(row)),
          "eval_dir": str(self.eval_dir(row)),
        }
      )
    return rows

  def report(self, rows: list[dict]) -> study.Report:
    """compression.md (a row per ratio, AP kept against each 1x row, the paper's beside), its data and figure."""
    timings = self.timings()
    frames = sorted({(r["num_frames"], r["num_gt"]) for r in rows})
    references = [r for r in rows if r["ratio"] == 1]  # the 1x original, then the trained control
    trained = [r for r in rows if r["trained"]]
    control = (
      f" `1x (trained, not compressed)` is the control: the same compressor at ratio 1 (all C channels sent, full "
      f"resolution) trained exactly as the others, so a compressed row below the control is what compression "
      f"costs, and the control above the original is what the extra {self.config.steps} collaborative steps buy."
      if any(r["trained"] for r in references)
      else ""
    )
    lines = [
      "# Table IV: compression of what each collaborator sends, 3 vehicles + 2 UAVs (gair_jax)",
      "",
      f"Config `{self.config_name}`; synthetic preset "
      f"`{self.config.ours.preset}`; test frames / GT boxes: "
      + ", ".join(f"{n} frames, {g} boxes" for n, g in frames)
      + " (the same for every row). 1x (original) is the merged model as it is (no compressor, not retrained); "
      f"every trained row is HEAL's naive compressor trained {self.config.steps} steps from `merged/` "
      f"(Adam {self.config.learning_rate}, x0.1 at {list(self.config.lr_decay_fractions)} of the steps, batch "
      f"{self.config.batch_size}, {self.config.train_agents[0]} V + {self.config.train_agents[1]} U vehicle-ego "
      f"samples) with every other group frozen.{control} Only non-ego agents' maps are compressed. Bytes: one "
      "agent's message per frame (H x W x C / ratio values); float16 is that message cast to float16 (the "
      f"evaluation runs it in float32). {tables.INTERVALS_NOTE} Kept: BEV / 3D AP@0.7 as % of each 1x row.",
      "",
    ]
    columns = [
      "compression",
      "message H x W x C",
      "bytes / agent / frame (float32)",
      "(float16)",
      "steps",
      *(tables.metric_label(m, t) for m in ("bev", "3d") for t in THRESHOLDS),
      *(f"kept (% of {r['label']})" for r in references),
      "paper 2D / 3D AP@0.7",
      "paper kept (% of original)",
    ]
    lines += tables.table(columns, [_table_row(r, references) for r in rows])
    paired = self.paired(rows, references)
    for r in rows:
      r["paired"] = paired[r["label"]]
    lines += [
      "",
      "## Δ to each 1x row (paired: AP − the 1x row's AP on the same frames and resamples)",
      "",
      *tables.table(
        [
          "compression",
          *(f"Δ {tables.metric_label(m, t)} to {ref['label']}" for ref in references for m, t in PAIRED_METRICS),
        ],
        [[r["label"], *(c for ref in references for c in paired[r["label"]][ref["label"]])] for r in rows],
      ),
    ]
    strided = [r for r in trained if r["stride"] > 1]
    if strided:
      lines += [
        "",
        "Ratios beyond the C BEV channels cannot be reached on channels alone; "
        + ", ".join(
          f"{r['ratio']}x sends {r['message_shape'][2]} channel(s) at 1/{r['stride']} resolution" for r in strided
        )
        + " (a strided encoder conv, a transposed conv at the receiver; the paper's HEAL-sized C = 64 reaches "
        "64x with one full-resolution channel).",
      ]
    seconds = [timings.get(f"train_{_key((r['ratio'], True))}") for r in trained]
    if trained and all(s is not None for s in seconds):
      lines += [
        "",
        "Compressor training took "
        + ", ".join(f"{s:.0f} s ({r['label']})" for s, r in zip(seconds, trained))
        + " (this machine, this run).",
      ]
    lines += ["", "![AP against bytes sent](compression.png)", ""]
    return study.Report("\n".join(lines), rows, ap_figure(rows))

  def paired(self, rows: list[dict], references: list[dict]) -> dict[str, dict[str, list[str]]]:
    """``{row label: {reference label: cells}}``: `tables.paired_cells` of each row to each 1x row
    (``'—'`` for a row against itself)."""
    eval_c = self.config.ours.eval
    samples, seed = int(eval_c.bootstrap_samples), int(eval_c.bootstrap_seed)
    sets = {r["label"]: matches.load_matches(r["eval_dir"]) for r in rows}
    return {
      r["label"]: {
        ref["label"]: ["—"] * len(PAIRED_METRICS)
        if ref is r
        else tables.paired_cells(sets[r["label"]], sets[ref["label"]], PAIRED_METRICS, samples, seed)
        for ref in references
      }
      for r in rows
    }


def _table_row(r: dict, references: list[dict]) -> list[str]:
  """The cells of one ratio's line of compression.md; ``references`` are the 1x rows its AP is kept against."""
  ap = r["ap"]
  theirs = paper.TABLE4.get(r["ratio"]) if r["ratio"] > 1 or not r["trained"] else None
  kept = [
    " / ".join(
      f"{100 * ap[m]['0.7'] / ref['ap'][m]['0.7']:.0f}" if ref["ap"][m]["0.7"] > 0 else "n/a" for m in ("bev", "3d")
    )
    for ref in references
  ]
  paper_cells = f"{theirs['bev']} / {theirs['iou3d']}" if theirs else "—"
  paper_kept = (
    f"{100 * theirs['bev'] / paper.TABLE4[1]['bev']:.0f} / {100 * theirs['iou3d'] / paper.TABLE4[1]['iou3d']:.0f}"
    if theirs
    else "—"
  )
  return [
    r["label"] + (f" (1/{r['stride']} resolution)" if r["stride"] > 1 else ""),
    " x ".join(str(d) for d in r["message_shape"]),
    f"{r['bytes_float32']:,}",
    f"{r['bytes_float16']:,}",
    str(r["steps"]),
    *tables.ap_cells(ap, [(m, t) for m in ("bev", "3d") for t in THRESHOLDS], r["ap_ci95"]),
    *kept,
    paper_cells,
    paper_kept,
  ]


def label(row: Row) -> str:
  """The row's name in the table: `1x (original)`, `1x (trained, not compressed)`, `4x`, ..."""
  ratio, trained = row
  if ratio == 1:
    return "1x (trained, not compressed)" if trained else "1x (original)"
  return f"{ratio}x"


def _key(row: Row) -> str:
  """The row's key in timings.json and its folder name after `ratio_`: `1_trained`, `4`, ..."""
  return "1_trained" if row == (1, True) else str(row[0])


def ap_figure(rows: list[dict]) -> Figure:
  """Left: our BEV / 3D AP@0.5 and @0.7 against float32 bytes per agent (log x). Right: AP@0.7 vs ratio, ours and the paper's.

  Lines join the rows of one model family: the untrained 1x original alone (stars), the trained compressors
  (the 1x control, when there is one, and every compressed ratio; circles).
  """
  fig = figures.figure(11, 4)
  left, right = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
  families = [(False, "*", " (1x original)"), (True, "o", "")]
  for trained, marker, suffix in families:
    family = [r for r in rows if r["trained"] == trained]
    if not family:
      continue
    sent = [r["bytes_float32"] for r in family]
    for color, (mode, name) in enumerate((("bev", "BEV"), ("3d", "3D"))):
      for t, style in zip(THRESHOLDS, ("--", "-")):
        values = [100 * r["ap"][mode][t] for r in family]
        left.plot(sent, values, style, marker=marker, color=f"C{color}", label=f"{name} AP@{t}{suffix}")
      right.plot(
        [r["ratio"] for r in family],
        [100 * r["ap"][mode]["0.7"] for r in family],
        "-",
        marker=marker,
        color=f"C{color}",
        label=f"ours {name}{suffix}",
      )
  for r in rows:
    left.annotate(r["label"].split(" (")[0], (r["bytes_float32"], 100 * r["ap"]["bev"]["0.7"]), fontsize=7)
  left.set_xscale("log")
  left.set_xlabel("bytes one agent sends per frame (float32, log scale)")
  left.set_ylabel("AP (%)")
  left.set_title("ours: AP against bytes sent (3 V + 2 U)")
  left.legend(fontsize=7)
  ratios = sorted({r["ratio"] for r in rows})
  reported = [r for r in ratios if r in paper.TABLE4]
  for color, (key, name) in enumerate((("bev", "BEV"), ("iou3d", "3D"))):
    right.plot(
      reported,
      [paper.TABLE4[r][key] for r in reported],
      ":",
      marker="s",
      color=f"C{color}",
      label=f"paper {name}",
    )
  right.set_xscale("log")
  right.set_xticks(ratios, [f"{r}x" for r in ratios])
  right.set_xlabel("compression ratio (log scale)")
  right.set_ylabel("AP@0.7 (%)")
  right.set_title("AP@0.7: ours (synthetic data) vs paper (OPV2V-Air)")
  right.legend(fontsize=7)
  fig.tight_layout()
  return fig


def run(config: ml_collections.ConfigDict, workdir) -> pathlib.Path:
  """Entry point of `python -m gair_jax.experiments compression`."""
  return Compression(config, workdir).run()
