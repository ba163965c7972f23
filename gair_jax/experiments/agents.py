"""Table III: the merged model evaluated for every team of V vehicles and U UAVs on the same frames and boxes.

Layout: the main job's runs in the workdir root (`gair_jax.demo.Demo`; only
`merged/` is used), then `agents/v{V}_u{U}/eval/` per cell (V = 0: UAVs
only, fused in the ego vehicle's frame), and `agents.md`, `agents.json`,
`agents.png`. Every cell evaluates the samples of the full team
(`require_agents`, 3 V + 2 U slots, on the frames that have them in range)
with only its own agents sending features (`eval.senders`; the others are
masked-out slots), so the frames, the labels and the compiled shapes are the
same in every cell. A cell whose `results.json` exists is skipped.
"""

from __future__ import annotations

import json
import pathlib

from matplotlib.figure import Figure
import ml_collections
import numpy as np
import tqdm

from gair_jax.evaluate import evaluate as evaluate_lib
from gair_jax.evaluate import matches
from gair_jax.experiments import figures
from gair_jax.experiments import paper
from gair_jax.experiments import study
from gair_jax.experiments import tables

NAME = "agents"
# (mode, IoU threshold) of the tables, the paper's (BEV AP@0.7) first.
METRICS = (("bev", "0.7"), ("bev", "0.5"), ("3d", "0.5"), ("3d", "0.7"))
# The cell every other is compared to (paired, on the same frames): the vehicles-only team, 3 V + 0 U.
REFERENCE = (3, 0)
PAIRED_METRICS = (("bev", "0.7"), ("3d", "0.7"))


def cells(config: ml_collections.ConfigDict) -> list[tuple[int, int]]:
  """``(vehicles, uavs)`` of every cell, row by row: the UAV-only row first (if on), then ``vehicles x uavs``."""
  uav_only = [(0, u) for u in config.uavs if u > 0] if config.uav_only else []
  return uav_only + [(int(v), int(u)) for v in config.vehicles for u in config.uavs]


class Agents(study.Study):
  """The cells of Table III over one workdir; `run()` evaluates those not yet done and writes the table."""

  name = NAME

  def __init__(self, config: ml_collections.ConfigDict, workdir):
    super().__init__(config, workdir)
    self.dir = self.workdir / NAME

  def _field_error(self, field: str, message: str) -> ValueError:
    return ValueError(f"{self.config_file}: field {field} {message}")

  def check(self) -> None:
    """Raises ValueError naming the field when the rows, columns and frame requirement disagree."""
    config = self.config
    vehicles, uavs = tuple(int(v) for v in config.vehicles), tuple(int(u) for u in config.uavs)
    if not vehicles or min(vehicles) < 1:
      raise self._field_error("vehicles", f"is {vehicles}; expected counts >= 1 (the ego is one; 0 V rows: uav_only)")
    if not uavs or min(uavs) < 0:
      raise self._field_error("uavs", f"is {uavs}; expected counts >= 0")
    require = tuple(int(n) for n in config.require_agents)
    if len(require) != 2 or require[0] < max(vehicles) or require[1] < max(uavs):
      raise self._field_error(
        "require_agents",
        f"is {require}; expected (vehicles, uavs) covering the largest team, at least ({max(vehicles)}, {max(uavs)})",
      )

  def cell_dir(self, vehicles: int, uavs: int) -> pathlib.Path:
    return self.dir / f"v{vehicles}_u{uavs}"

  def results_path(self, vehicles: int, uavs: int) -> pathlib.Path:
    return self.cell_dir(vehicles, uavs) / evaluate_lib.EVAL_SUBDIR / "results.json"

  def eval_config(self, vehicles: int, uavs: int) -> ml_collections.ConfigDict:
    """The merged model's eval config of one cell: full-team samples, ``(vehicles, uavs)`` sending."""
    c = self.ours.eval_config("v2v2u")
    require = tuple(int(n) for n in self.config.require_agents)
    c.data.max_vehicles, c.data.max_uavs = require
    c.eval.require_agents = require
    c.eval.senders = (vehicles, uavs)
    c.eval.num_plot_frames = 0
    return c

  def run_missing(self) -> None:
    """Runs the main job where unfinished, evaluates the missing cells."""
    self.ours.run()
    todo = [cell for cell in cells(self.config) if not self.results_path(*cell).exists()]
    print(f"[{NAME}] {len(cells(self.config)) - len(todo)} cells done, {len(todo)} to evaluate", flush=True)
    for vehicles, uavs in tqdm.tqdm(todo, desc=f"[{NAME}] cells", unit="cell"):
      print(f"[{NAME}] evaluating {vehicles} V + {uavs} U", flush=True)
      evaluate_lib.evaluate(self.eval_config(vehicles, uavs), self.cell_dir(vehicles, uavs))

  def rows(self) -> dict[tuple[int, int], dict]:
    """Every cell's `results.json`, by ``(vehicles, uavs)``."""
    return {cell: json.loads(self.results_path(*cell).read_text()) for cell in cells(self.config)}

  def paired(self, results: dict[tuple[int, int], dict]) -> dict[str, dict[str, str]]:
    """``{"bev@0.7": {"V,U": cell}}``: each cell's AP minus `REFERENCE`'s, paired on the same frames and
    resamples (`tables.paired_cells`); {} when the reference cell is not in the table."""
    if REFERENCE not in results:
      return {}
    eval_c = self.config.ours.eval
    samples, seed = int(eval_c.bootstrap_samples), int(eval_c.bootstrap_seed)
    reference = matches.load_matches(self.cell_dir(*REFERENCE))
    out = {f"{m}@{t}": {} for m, t in PAIRED_METRICS}
    for cell in results:
      if cell == REFERENCE:
        continue
      diffs = tables.paired_cells(matches.load_matches(self.cell_dir(*cell)), reference, PAIRED_METRICS, samples, seed)
      for (m, t), diff in zip(PAIRED_METRICS, diffs):
        out[f"{m}@{t}"][f"{cell[0]},{cell[1]}"] = diff
    return out

  def report(self, results: dict[tuple[int, int], dict]) -> study.Report:
    """agents.md (a Table III per metric, the paper's statements), agents.json and the heatmaps.

    Raises:
      RuntimeError: the cells did not see the same frames and labels (they
        must, by construction).
    """
    first = next(iter(results.values()))
    same = {
      (tuple(r["frames"]["examples"]), r["num_gt"], r["inputs_sha256"]["gt_boxes"], r["checkpoint"]["step"])
      for r in results.values()
    }
    if len(same) != 1:
      raise RuntimeError(
        f"[{NAME}] the cells of {self.dir} evaluated different frames, labels or checkpoints: {sorted(same)}; "
        "delete the agents/ folder and run again"
      )
    summary = {
      "config": self.config_name,
      "frames": first["frames"],
      "num_frames": first["num_frames"],
      "num_gt": first["num_gt"],
      "checkpoint": first["checkpoint"],
      "require_agents": list(self.config.require_agents),
      "comm_range_m": first["agents"]["comm_range_m"],
      "cells": [
        {"vehicles": v, "uavs": u, "ap": r["ap"], "ap_ci95": r.get("ap_ci95"), "num_detections": r["num_detections"]}
        for (v, u), r in results.items()
      ],
      "paper_bev_ap07": {str(v): {str(u): ap for u, ap in row.items()} for v, row in paper.TABLE3_BEV_AP07.items()},
    }
    summary["claims"] = claims(results)
    summary["paired_to_reference"] = self.paired(results)
    return study.Report(markdown(results, summary, self.config), summary, heatmaps(results, self.config))


def _ap(results: dict, cell: tuple[int, int], mode: str, threshold: str) -> float | None:
  return 100.0 * results[cell]["ap"][mode][threshold] if cell in results else None


def claims(results: dict[tuple[int, int], dict]) -> list[dict]:
  """The paper's Table III statements, checked on ours at BEV AP@0.7 (the paper's metric) and @0.5."""
  out = []
  for threshold in ("0.7", "0.5"):
    ap = lambda v, u, t=threshold: _ap(results, (v, u), "bev", t)
    if ap(1, 1) is not None and ap(3, 0) is not None:
      out.append(
        {
          "claim": "1 V + 1 U beats 3 V",
          "metric": f"BEV AP@{threshold}",
          "ours": [ap(1, 1), ap(3, 0)],
          "paper": [paper.TABLE3_BEV_AP07[1][1], paper.TABLE3_BEV_AP07[3][0]] if threshold == "0.7" else None,
          "holds": ap(1, 1) > ap(3, 0),
        }
      )
    for v in (1, 2, 3):
      if None not in (ap(v, 0), ap(v, 1), ap(v, 2)):
        first, second = ap(v, 1) - ap(v, 0), ap(v, 2) - ap(v, 1)
        theirs = paper.TABLE3_BEV_AP07[v]
        out.append(
          {
            "claim": f"with {v} V, the first UAV adds more than the second (diminishing returns)",
            "metric": f"BEV AP@{threshold}",
            "ours": [first, second],
            "paper": [theirs[1] - theirs[0], theirs[2] - theirs[1]] if threshold == "0.7" else None,
            "holds": first > second,
          }
        )
  return out


def _cell_text(results, cell, mode, threshold, with_paper: bool) -> str:
  if cell not in results:
    return "—"
  r = results[cell]
  text = tables.ap_cells(r["ap"], ((mode, threshold),), r.get("ap_ci95"))[0]
  if with_paper:
    theirs = paper.TABLE3_BEV_AP07.get(cell[0], {}).get(cell[1])
    text += f" ({theirs})" if theirs is not None else " (—)"
  return text


def markdown(results: dict, summary: dict, config: ml_collections.ConfigDict) -> str:
  """agents.md: one Table III per metric (rows V, columns U), the paper's numbers beside BEV AP@0.7."""
  frames = summary["frames"]
  v_req, u_req = summary["require_agents"]
  rows = sorted({v for v, _ in results})
  columns = sorted({u for _, u in results} | set(int(u) for u in config.uavs))
  lines = [
    "# Table III: agent combinations (gair_jax)",
    "",
    f"Config `{summary['config']}`; the merged OpenCOOD-Air model of `{summary['checkpoint']['dir']}` "
    f"(step {summary['checkpoint']['step']}); synthetic preset `{config.ours.preset}`, split "
    f"`{config.ours.eval.split}`. Frames: the {frames['qualifying']} of {frames['with_vehicle_ego']} whose "
    f"default ego has at least {v_req} vehicles (itself counted) and {u_req} UAVs within "
    f"{summary['comm_range_m']:g} m"
    + (f", the first {frames['evaluated']} evaluated" if frames["evaluated"] < frames["qualifying"] else "")
    + f". Every cell: the same {summary['num_frames']} frames and {summary['num_gt']} GT boxes (the boxes "
    f"visible to any of the {v_req} V + {u_req} U; label digests identical), its first V vehicles (the ego "
    "first) and U UAVs (nearest first) sending features, the other agents masked out. V = 0: the UAVs "
    f"only, fused in the ego vehicle's frame. {tables.INTERVALS_NOTE} Ours in %, the paper's in parentheses.",
    "",
  ]
  for mode, threshold in METRICS:
    with_paper = (mode, threshold) == ("bev", "0.7")
    title = tables.metric_label(mode, threshold) + (" — ours (paper's 2D AP@0.7, OPV2V-Air)" if with_paper else "")
    lines += [f"## {title}", ""]
    lines += tables.table(
      ["V \\ U", *(str(u) for u in columns)],
      [[str(v), *(_cell_text(results, (v, u), mode, threshold, with_paper) for u in columns)] for v in rows],
    )
    lines.append("")
  for key, per_cell in summary["paired_to_reference"].items():
    mode, threshold = key.split("@")
    v_ref, u_ref = REFERENCE
    lines += [f"## Δ {tables.metric_label(mode, threshold)} to {v_ref} V + {u_ref} U (paired)", ""]
    lines += tables.table(
      ["V \\ U", *(str(u) for u in columns)],
      [[str(v), *(per_cell.get(f"{v},{u}", "—") for u in columns)] for v in rows],
    )
    lines.append("")
  lines += ["## The paper's statements, on ours", ""]
  lines += tables.table(
    ["statement", "metric", "ours", "paper", "holds"],
    [
      [
        claim["claim"],
        claim["metric"],
        " vs ".join(f"{x:.1f}" for x in claim["ours"]),
        " vs ".join(str(x) for x in claim["paper"]) if claim["paper"] else "—",
        "yes" if claim["holds"] else "no",
      ]
      for claim in summary["claims"]
    ],
  )
  lines += ["", f"![Table III heatmaps]({NAME}.png)", ""]
  return "\n".join(lines)


def heatmaps(results: dict[tuple[int, int], dict], config: ml_collections.ConfigDict) -> Figure:
  """Ours (BEV AP@0.5, BEV AP@0.7, 3D AP@0.7) beside the paper's 2D AP@0.7, rows V, columns U."""
  rows = sorted({v for v, _ in results})
  columns = sorted(int(u) for u in config.uavs)
  panels = [
    ("ours: BEV AP@0.5", lambda v, u: _ap(results, (v, u), "bev", "0.5")),
    ("ours: BEV AP@0.7", lambda v, u: _ap(results, (v, u), "bev", "0.7")),
    ("ours: 3D AP@0.7", lambda v, u: _ap(results, (v, u), "3d", "0.7")),
    ("paper: 2D AP@0.7 (OPV2V-Air)", lambda v, u: paper.TABLE3_BEV_AP07.get(v, {}).get(u)),
  ]
  fig = figures.figure(3.2 * len(panels), 3.4)
  for i, (title, value) in enumerate(panels):
    ax = fig.add_subplot(1, len(panels), i + 1)
    grid = np.array([[np.nan if value(v, u) is None else value(v, u) for u in columns] for v in rows], float)
    top = np.nanmax(grid) if np.isfinite(grid).any() else 1.0
    ax.imshow(np.ma.masked_invalid(grid), cmap="viridis", vmin=0.0, vmax=max(top, 1e-6), aspect="auto")
    for r in range(len(rows)):
      for c in range(len(columns)):
        text = "—" if np.isnan(grid[r, c]) else f"{grid[r, c]:.1f}"
        dark = not np.isnan(grid[r, c]) and grid[r, c] <= 0.6 * top  # viridis: dark at the low end
        ax.text(c, r, text, ha="center", va="center", color="white" if dark else "black", fontsize=9)
    ax.set_xticks(range(len(columns)), [str(u) for u in columns])
    ax.set_yticks(range(len(rows)), [str(v) for v in rows])
    ax.set_xlabel("UAVs")
    ax.set_ylabel("vehicles")
    ax.set_title(title, fontsize=9)
  fig.suptitle("Table III: agent combinations (ours: synthetic data, same frames and boxes in every cell)", fontsize=10)
  fig.tight_layout()
  return fig


def run(config: ml_collections.ConfigDict, workdir) -> pathlib.Path:
  """Entry point of `python -m gair_jax.experiments agents`."""
  return Agents(config, workdir).run()
