"""Table IV: detection AP against the compression of what every collaborator sends.

Layout of the workdir: OpenCOOD-Air's main job in the root (`gair_jax.demo.Demo`:
`merged/`, `eval_v2v2u/`, ...), shared with Table II; then
`compression/ratio_R/{train,eval_v2v2u}/` for every ratio R > 1, and
`compression.md`, `compression.json`, `compression.png`. The 1x row is the
merged model as it is (`merged/`, `eval_v2v2u/`): it has no compressor. Every
run whose output exists is skipped, so the command resumes.
"""

from __future__ import annotations

import json
import pathlib
import time

import ml_collections
import numpy as np
from matplotlib.figure import Figure

from configs import common
from configs.experiments import compression as compression_config
from gair_jax import demo as demo_lib
from gair_jax.evaluate import evaluate as evaluate_lib
from gair_jax.evaluate import plots
from gair_jax.experiments import table2
from gair_jax.models import compressor
from gair_jax.train import checkpoint
from gair_jax.train import train as train_lib
from gair_jax.train import training_logs
from gair_jax.experiments import outputs

COMBINATION = "v2v2u"
THRESHOLDS = ("0.5", "0.7")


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


class Compression:
  """The runs of Table IV over one workdir; `run()` does those not yet done and writes the table."""

  def __init__(self, config: ml_collections.ConfigDict, workdir):
    self.config = config
    self.workdir = pathlib.Path(workdir)
    self.ours = demo_lib.Demo(config.ours, self.workdir)
    self.root = self.workdir / "compression"
    self.timings_path = self.root / "timings.json"

  def train_dir(self, ratio: int) -> pathlib.Path:
    return self.ours.merged_dir if ratio == 1 else self.root / f"ratio_{ratio}" / "train"

  def eval_dir(self, ratio: int) -> pathlib.Path:
    return self.ours.eval_dirs[COMBINATION] if ratio == 1 else self.root / f"ratio_{ratio}" / f"eval_{COMBINATION}"

  def _trained(self, ratio: int) -> bool:
    return training_logs.trained_steps(self.train_dir(ratio)) == self.config.steps

  def _evaluated(self, ratio: int) -> bool:
    return (self.eval_dir(ratio) / "eval" / "results.json").exists()

  def train_config(self, ratio: int, merged_config: ml_collections.ConfigDict, groups) -> ml_collections.ConfigDict:
    """The compressor's training config: the merged model's model, data and loss; only `compressor` trains.

    Args:
      ratio: the compression ratio (> 1).
      merged_config: the merged run's config (`checkpoint.load_variables`).
      groups: the merged model's parameter groups, all frozen.
    """
    cfg = self.config
    channels = int(merged_config.model.veh_encoder.bev.filters[-1])
    stride = compressor.smallest_stride(channels, ratio)
    if not stride:
      raise ValueError(
        f"configs/experiments/compression.py: ratios has {ratio}, which no compression_stride up to 8 reaches "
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

  def evaluate(self, ratio: int) -> None:
    c = self.ours.eval_config(COMBINATION)  # the 1x row's evaluation, on this ratio's checkpoint
    c.eval.checkpoint_dir = str(self.train_dir(ratio))
    evaluate_lib.evaluate(c, self.eval_dir(ratio))

  def run(self) -> pathlib.Path:
    """Runs what is missing (ours through the main job's steps), then writes the table; returns its path."""
    self.workdir.mkdir(parents=True, exist_ok=True)
    self.ours.run()
    self.root.mkdir(parents=True, exist_ok=True)
    timings = json.loads(self.timings_path.read_text()) if self.timings_path.exists() else {}
    merged = None
    for ratio in self.config.ratios:
      if ratio == 1:
        print("[compression] 1x: the merged model as it is (no compressor, not retrained)", flush=True)
        continue
      if self._trained(ratio):
        print(f"[compression] {ratio}x: trained, skipped", flush=True)
      else:
        if merged is None:
          variables, merged_config, _ = checkpoint.load_variables(self.ours.merged_dir)
          merged = (merged_config, sorted(variables["params"]))
        config = self.train_config(ratio, *merged)
        print(
          f"[compression] {ratio}x: training the compressor (stride {config.model.compression_stride}) "
          f"{self.config.steps} steps from {self.ours.merged_dir}",
          flush=True,
        )
        begin = time.perf_counter()
        train_lib.train(config, self.train_dir(ratio))
        timings[f"train_{ratio}"] = round(time.perf_counter() - begin, 1)
        demo_lib.write_json(self.timings_path, timings)
      if self._evaluated(ratio):
        print(f"[compression] {ratio}x: evaluated, skipped", flush=True)
      else:
        print(f"[compression] {ratio}x: evaluating {COMBINATION}", flush=True)
        begin = time.perf_counter()
        self.evaluate(ratio)
        timings[f"eval_{ratio}"] = round(time.perf_counter() - begin, 1)
        demo_lib.write_json(self.timings_path, timings)
    return self.write_table(timings)

  def rows(self) -> list[dict]:
    """One dict per ratio: message shape, bytes sent (float32 / float16), steps, AP, frames."""
    rows = []
    for ratio in self.config.ratios:
      _, run_config, _ = checkpoint.load_variables(self.train_dir(ratio))
      model = run_config.model
      if int(model.compression_ratio) != ratio:
        raise ValueError(
          f"{self.train_dir(ratio)}: its model.compression_ratio is {model.compression_ratio}, the table's row is {ratio}"
        )
      stride = int(model.compression_stride) if ratio > 1 else 1
      full = map_shape(model)
      message = compressor.message_shape(*full, ratio, stride) if ratio > 1 else full
      values = int(np.prod(message))
      results = json.loads((self.eval_dir(ratio) / "eval" / "results.json").read_text())
      rows.append(
        {
          "ratio": ratio,
          "message_shape": list(message),
          "stride": stride,
          "bytes_float32": 4 * values,
          "bytes_float16": 2 * values,
          "steps": 0 if ratio == 1 else training_logs.trained_steps(self.train_dir(ratio)),
          "ap": results["ap"],
          "num_frames": results["num_frames"],
          "num_gt": results["num_gt"],
          "checkpoint": str(self.train_dir(ratio)),
        }
      )
    return rows

  def write_table(self, timings: dict) -> pathlib.Path:
    """Writes compression.md, compression.json and compression.png; returns the .md path."""
    rows = self.rows()
    frames = sorted({(r["num_frames"], r["num_gt"]) for r in rows})
    base = {m: rows[0]["ap"][m]["0.7"] for m in ("bev", "3d")} if rows[0]["ratio"] == 1 else None
    trained = [r for r in rows if r["ratio"] > 1]
    lines = [
      "# Table IV: compression of what each collaborator sends, 3 vehicles + 2 UAVs (gair_jax)",
      "",
      f"Config `configs/experiments/compression.py:{self.config.variant}`; synthetic preset "
      f"`{self.config.ours.preset}`; test frames / GT boxes: "
      + ", ".join(f"{n} frames, {g} boxes" for n, g in frames)
      + " (the same for every row). 1x is the merged model as it is (no compressor, not retrained); every "
      f"other row is HEAL's naive compressor trained {self.config.steps} steps from `merged/` "
      f"(Adam {self.config.learning_rate}, x0.1 at {list(self.config.lr_decay_fractions)} of the steps, batch "
      f"{self.config.batch_size}, {self.config.train_agents[0]} V + {self.config.train_agents[1]} U vehicle-ego "
      "samples) with every other group frozen. Only non-ego agents' maps are compressed. Bytes: one agent's "
      "message per frame (H x W x C / ratio values); float16 is that message cast to float16 (the evaluation "
      "runs it in float32). AP in %, VOC all-point, global sort.",
      "",
      "| compression | message H x W x C | bytes / agent / frame (float32) | (float16) | steps | "
      "BEV AP@0.5 | BEV AP@0.7 | 3D AP@0.5 | 3D AP@0.7 | BEV / 3D AP@0.7 kept (% of 1x) | "
      "paper 2D / 3D AP@0.7 | paper kept (% of original) |",
      "|" + "---|" * 12,
    ]
    for r in rows:
      ap, paper = r["ap"], compression_config.PAPER.get(r["ratio"])
      cells = [f"{100 * ap[m][t]:.1f}" for m in ("bev", "3d") for t in THRESHOLDS]
      kept = (
        " / ".join(f"{100 * ap[m]['0.7'] / base[m]:.0f}" if base and base[m] > 0 else "n/a" for m in ("bev", "3d"))
        if base
        else "n/a"
      )
      paper_cells = f"{paper['bev']} / {paper['iou3d']}" if paper else "—"
      paper_kept = (
        f"{100 * paper['bev'] / compression_config.PAPER[1]['bev']:.0f} / "
        f"{100 * paper['iou3d'] / compression_config.PAPER[1]['iou3d']:.0f}"
        if paper
        else "—"
      )
      label = "1x (original)" if r["ratio"] == 1 else f"{r['ratio']}x"
      if r["stride"] > 1:
        label += f" (1/{r['stride']} resolution)"
      lines.append(
        f"| {label} | {' x '.join(str(d) for d in r['message_shape'])} | {r['bytes_float32']:,} | "
        f"{r['bytes_float16']:,} | {r['steps']} | " + " | ".join(cells) + f" | {kept} | {paper_cells} | {paper_kept} |"
      )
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
    seconds = [timings.get(f"train_{r['ratio']}") for r in trained]
    if trained and all(s is not None for s in seconds):
      lines += ["", f"Compressor training took {', '.join(f'{s:.0f} s' for s in seconds)} (this machine, this run)."]
    lines += ["", "![AP against bytes sent](compression.png)", ""]
    return outputs.write_study(self.workdir, "compression", "\n".join(lines), rows, ap_figure(rows))


def ap_figure(rows: list[dict]) -> Figure:
  """Left: our BEV / 3D AP@0.5 and @0.7 against float32 bytes per agent (log x). Right: AP@0.7 vs ratio, ours and the paper's."""
  fig = Figure(figsize=(11, 4), dpi=plots.DPI)
  left, right = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
  sent = [r["bytes_float32"] for r in rows]
  for color, (mode, name) in enumerate((("bev", "BEV"), ("3d", "3D"))):
    for t, style in zip(THRESHOLDS, ("--", "-")):
      values = [100 * r["ap"][mode][t] for r in rows]
      left.plot(sent, values, style, marker="o", color=f"C{color}", label=f"{name} AP@{t}")
  for r in rows:
    left.annotate(f"{r['ratio']}x", (r["bytes_float32"], 100 * r["ap"]["bev"]["0.7"]), fontsize=7)
  left.set_xscale("log")
  left.set_xlabel("bytes one agent sends per frame (float32, log scale)")
  left.set_ylabel("AP (%)")
  left.set_title("ours: AP against bytes sent (3 V + 2 U)")
  left.legend(fontsize=8)
  ratios = [r["ratio"] for r in rows]
  paper = [r for r in rows if r["ratio"] in compression_config.PAPER]
  for color, (mode, key, name) in enumerate((("bev", "bev", "BEV"), ("3d", "iou3d", "3D"))):
    right.plot(
      ratios, [100 * r["ap"][mode]["0.7"] for r in rows], "-", marker="o", color=f"C{color}", label=f"ours {name}"
    )
    right.plot(
      [r["ratio"] for r in paper],
      [compression_config.PAPER[r["ratio"]][key] for r in paper],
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
  right.legend(fontsize=8)
  fig.tight_layout()
  return fig


def run(config: ml_collections.ConfigDict, workdir) -> pathlib.Path:
  """Entry point of `python -m gair_jax.experiments compression`."""
  ratios = tuple(config.ratios)
  if not ratios or any(int(r) != r or r < 1 for r in ratios) or len(set(ratios)) != len(ratios):
    raise ValueError(f"configs/experiments/compression.py: ratios must be distinct positive integers, got {ratios}")
  if config.steps < 1:
    raise ValueError(f"configs/experiments/compression.py: steps must be >= 1, got {config.steps}")
  return Compression(config, workdir).run()
