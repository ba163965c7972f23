"""Table V: stage 2 with CDSC on / off x SOPT on / off from one stage-1 checkpoint, and the CDSC feature figure.

Layout of the workdir (the Table II one, `gair_jax.experiments.table2`): ours'
main job in the root (`stage1/` is every cell's start; `stage2/`, `merged/`,
`eval_v2v2u/` are the CDSC + SOPT cell when `config.stage2_steps` is ours'
stage-2 length), then for every other cell
`ablation/cdsc{0,1}_sopt{0,1}/{stage2,merged,eval_v2v2u}/`, and
`ablation/timings.json`, `ablation/features.npz` (the figure's maps);
`ablation.md`, `ablation.json`, `ablation.png` (AP per cell beside the paper)
and `ablation_features.png` (the paper's figure of UAV BEV features before /
after CDSC). Every run whose output exists is skipped, so the command resumes.
"""

from __future__ import annotations

import json
import pathlib

import jax
import jax.numpy as jnp
from matplotlib.figure import Figure
import ml_collections
import numpy as np

from configs.experiments import ablation as ablation_config
from gair_jax import checkpoint
from gair_jax import demo as demo_lib
from gair_jax.data import pipeline
from gair_jax.evaluate import evaluate as evaluate_lib
from gair_jax.evaluate import feature_plots
from gair_jax.evaluate import matches
from gair_jax.evaluate import plots
from gair_jax.experiments import figures
from gair_jax.experiments import paper
from gair_jax.experiments import stage2_runs
from gair_jax.experiments import study
from gair_jax.experiments import tables
from gair_jax.experiments.tables import METRICS
from gair_jax.models import cdsc as cdsc_lib
from gair_jax.models import opencood_air
from gair_jax.models import warp
from gair_jax.train import training_logs

COMBINATION = "v2v2u"  # every cell is evaluated with ours' 3 V + 2 U
# Every cell's paired differences to the full model (CDSC + SOPT).
PAIRED_METRICS = (("bev", "0.7"), ("3d", "0.7"))
_CAPTURED = (("veh_encoder",), ("uav_encoder",), ("cdsc",))


def _mark(cell: str, switch: str) -> str:
  return "✓" if ablation_config.parse_cell(cell)[("cdsc", "sopt").index(switch)] else "−"


# ------------------------------------------------------------------ features
def feature_maps_fn(model, uav_slot: int):
  """Jitted ``(variables, batch) -> maps``: the figure's BEV maps of every sample of a vehicle-ego batch, ego frame.

  ``maps``: ``veh`` ``(B, H, W, C)`` (the ego vehicle's encoder map, slot 0),
  ``uav_encoder`` ``(B, H_u, W_u, C_u)`` (UAV ``uav_slot``'s encoder map, before
  CDSC) and ``uav_fused`` ``(B, H, W, C)`` (what the fusion receives from that
  UAV: CDSC's output, or without CDSC the encoder map resampled to the vehicle
  grid); both UAV maps are warped into the ego frame with the fusion's warp.
  The maps are the modules' outputs, captured from one forward of the model.
  """
  config = model.config
  extent = opencood_air.grid_extent(config.veh_encoder)

  def capture(module, method_name):
    return method_name == "__call__" and tuple(module.path) in _CAPTURED

  def run(variables, batch):
    _, state = model.apply(variables, batch, train=False, capture_intermediates=capture)
    found = state["intermediates"]
    veh = found["veh_encoder"]["__call__"][0][0][:, 0]
    raw = found["uav_encoder"]["__call__"][0][0][:, uav_slot]
    if config.use_cdsc:
      b, u = batch["uav_images"].shape[:2]
      fused = found["cdsc"]["__call__"][0].reshape((b, u) + veh.shape[1:])[:, uav_slot]
    else:
      fused = cdsc_lib.rescale(raw, opencood_air.uav_scale(config))
    theta = warp.normalized_affine(batch["uav_agent_to_ego"][:, uav_slot].astype(jnp.float32), extent)
    to_ego = jax.vmap(warp.warp_affine)
    return {"veh": veh, "uav_encoder": to_ego(raw, theta), "uav_fused": to_ego(fused, theta)}

  return jax.jit(run)


class Ablation(study.Study):
  """The runs of Table V over one workdir; `run()` does those not yet done and writes the table and figures."""

  name = "ablation"

  def __init__(self, config: ml_collections.ConfigDict, workdir):
    super().__init__(config, workdir)
    self.root = self.workdir / "ablation"
    self.timings_path = self.root / "timings.json"
    self.features_path = self.root / "features.npz"

  @property
  def steps(self) -> int:
    """Every cell's stage-2 length (`config.stage2_steps`, or ours' when 0)."""
    return int(self.config.stage2_steps or self.config.ours.stage2_steps)

  @property
  def ours_is_a_cell(self) -> bool:
    """Whether the CDSC + SOPT cell is ours' own stage 2 (Table V's length is ours')."""
    return self.steps == int(self.config.ours.stage2_steps)

  # ------------------------------------------------------------------ cells
  def cell_dirs(self, cell: str) -> dict[str, pathlib.Path]:
    """``stage2``, ``merged`` and ``eval`` folders of a cell (ours' own for OURS when it has Table V's length)."""
    if cell == ablation_config.OURS and self.ours_is_a_cell:
      return {"stage2": self.ours.stage2_dir, "merged": self.ours.merged_dir, "eval": self.ours.eval_dirs[COMBINATION]}
    return stage2_runs.run_dirs(self.root / cell, COMBINATION)

  def stage2_config(self, cell: str) -> ml_collections.ConfigDict:
    """Ours' stage-2 config (its schedule, data) from ours' stage 1, Table V's steps, the cell's two switches."""
    c = stage2_runs.ours_stage2_config(self.ours)
    c.train.steps = self.steps
    c.model.use_cdsc, c.model.use_sopt = ablation_config.parse_cell(cell)
    return c

  def eval_config(self, merged_dir: pathlib.Path) -> ml_collections.ConfigDict:
    """Ours' 3 V + 2 U evaluation (same split, frames and post-processing) of a merged model."""
    c = self.ours.eval_config(COMBINATION)
    c.eval.checkpoint_dir = str(merged_dir)
    return c

  def run_cell(self, cell: str, timings: dict) -> None:
    """Stage 2, merge and evaluation of one cell, each skipped when its output exists."""
    dirs = self.cell_dirs(cell)
    stage2_runs.train_merge_evaluate(
      f"ablation] [{cell}",
      self.stage2_config(cell),
      dirs,
      self.eval_config(dirs["merged"]),
      timings.setdefault(cell, {}),
      lambda: demo_lib.write_json(self.timings_path, timings),
    )

  def check(self) -> None:
    """Raises naming the config field when the config cannot describe Table V."""
    for cell in self.config.cells:
      ablation_config.parse_cell(cell)
    if not self.ours_is_a_cell and ablation_config.OURS not in self.config.cells:
      raise ValueError(
        f"configs/experiments/ablation.py: config.cells must include {ablation_config.OURS} when "
        f"config.stage2_steps={self.steps} differs from ours' stage 2 ({self.config.ours.stage2_steps} steps): "
        "it is then trained here, and the figure reads it"
      )
    model = self.config.ours.stage2.model
    if not (model.use_cdsc and model.use_sopt):
      raise ValueError(
        "configs/experiments/ablation.py: config.ours.stage2.model must have use_cdsc and use_sopt on "
        f"(ours' stage 2 is Table V's {ablation_config.OURS} cell), got "
        f"use_cdsc={model.use_cdsc}, use_sopt={model.use_sopt}"
      )
    off = self.config.figure.cdsc_off_cell
    if off and (off not in self.config.cells or ablation_config.parse_cell(off)[0]):
      raise ValueError(
        f"configs/experiments/ablation.py: config.figure.cdsc_off_cell={off!r} must be '' or one of "
        f"config.cells with CDSC off ({[c for c in self.config.cells if not ablation_config.parse_cell(c)[0]]})"
      )
    if self.config.figure.mode not in feature_plots.MODES:
      raise ValueError(
        f"configs/experiments/ablation.py: config.figure.mode must be one of {feature_plots.MODES}, "
        f"got {self.config.figure.mode!r}"
      )

  def run_missing(self) -> None:
    """Runs what is missing (ours through the main job's steps, every cell, the figure's maps) and draws the
    features figure."""
    self.root.mkdir(parents=True, exist_ok=True)
    timings = self.timings()
    self.ours.run()
    for cell in self.config.cells:
      if self.cell_dirs(cell)["stage2"] != self.ours.stage2_dir:
        self.run_cell(cell, timings)
    demo_lib.write_json(self.timings_path, timings)
    if self.config.figure.num_frames > 0:
      if not self.features_path.exists():
        print(f"[ablation] feature maps of {self.config.figure.num_frames} test frame(s)", flush=True)
        self.save_features()
      plots.save_figure(self.features_figure(), self.workdir / "ablation_features.png")

  # ---------------------------------------------------------------- figure
  def save_features(self) -> None:
    """Writes `ablation/features.npz`: the figure's maps of the first test frames with the UAV slot filled."""
    figure = self.config.figure
    slot = int(figure.uav_slot)
    c = self.eval_config(self.cell_dirs(ablation_config.OURS)["merged"])
    if slot >= c.data.max_uavs:
      raise ValueError(
        f"configs/experiments/ablation.py: config.figure.uav_slot={slot} but the evaluation has "
        f"{c.data.max_uavs} UAV slots"
      )
    # The evaluation's own frames, in its order (`evaluate.select_frames`, `evaluate.eval_dataset`).
    source = pipeline.open_split(c.data.data_dir, c.eval.split)
    index, _ = evaluate_lib.select_frames(c, source)
    batch_size, dataset = evaluate_lib.eval_dataset(c, source, index)
    merged_dirs = {"ours": self.cell_dirs(ablation_config.OURS)["merged"]}
    if figure.cdsc_off_cell:
      merged_dirs["cdsc_off"] = self.cell_dirs(figure.cdsc_off_cell)["merged"]
    loaded = {}
    for key, folder in merged_dirs.items():
      model, variables, _ = checkpoint.load_model(folder)
      loaded[key] = (feature_maps_fn(model, slot), variables)
    kept: dict[str, list] = {"frame": [], "gt_boxes": [], "agent_positions": [], "agent_kinds": []}
    frame = 0
    for batch in dataset:
      batch, count = evaluate_lib.pad_batch(batch, batch_size)
      wanted = [i for i in range(count) if batch["uav_mask"][i, slot]]
      if wanted:
        maps = {k: jax.device_get(fn(variables, batch)) for k, (fn, variables) in loaded.items()}
        for i in wanted[: figure.num_frames - len(kept["frame"])]:
          for name, value in (
            ("veh", maps["ours"]["veh"][i]),
            ("uav_encoder", maps["ours"]["uav_encoder"][i]),
            ("uav_cdsc", maps["ours"]["uav_fused"][i]),
          ) + ((("uav_cdsc_off", maps["cdsc_off"]["uav_fused"][i]),) if "cdsc_off" in maps else ()):
            kept.setdefault(name, []).append(value)
          kept["frame"].append(int(index[frame + i, 0]))  # the example's index in the split
          kept["gt_boxes"].append(batch["gt_boxes"][i][batch["gt_mask"][i]])
          positions, kinds, _ = evaluate_lib.agents_in_ego(batch, i)
          kept["agent_positions"].append(positions.astype(np.float32))
          kept["agent_kinds"].append(kinds)
      frame += count
      if len(kept["frame"]) >= figure.num_frames:
        break
    if not kept["frame"]:
      raise ValueError(f"the {c.eval.split!r} split has no frame with UAV slot {slot} (config.figure.uav_slot) filled")
    arrays = {k: np.stack(v) for k, v in kept.items() if k not in ("gt_boxes", "agent_positions", "agent_kinds")}
    for name in ("gt_boxes", "agent_positions", "agent_kinds"):  # ragged: one array per frame
      arrays.update({f"{name}_{j}": v for j, v in enumerate(kept[name])})
    tmp = self.features_path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(self.features_path)

  def features_figure(self) -> Figure:
    """The paper's figure of UAV features before / after CDSC, from `ablation/features.npz`."""
    data = dict(np.load(self.features_path))
    off = self.config.figure.cdsc_off_cell
    columns = [
      ("veh", "ego vehicle: veh_encoder BEV"),
      ("uav_encoder", "UAV: uav_encoder BEV (before CDSC)"),
      ("uav_cdsc", "UAV: CDSC output (into the fusion)"),
      ("uav_cdsc_off", f"UAV into the fusion without CDSC ({off})"),
    ]
    rows = []
    for j, frame in enumerate(data["frame"]):
      rows.append(
        {
          "title": f"{self.config.ours.eval.split} example {int(frame)}",
          "panels": [(title, data[key][j]) for key, title in columns if key in data],
          "gt_boxes": data[f"gt_boxes_{j}"],
          "agents": (data[f"agent_positions_{j}"], data[f"agent_kinds_{j}"]),
        }
      )
    encoder = self.config.ours.stage1.model.veh_encoder  # every map covers the vehicle grid
    bev_range = (encoder.xbound[0], encoder.ybound[0], encoder.xbound[1], encoder.ybound[1])
    return feature_plots.feature_panels_figure(
      rows,
      bev_range,
      mode=self.config.figure.mode,
      title="UAV BEV features before / after CDSC, ego frame",
    )

  # ----------------------------------------------------------------- table
  def rows(self) -> list[dict]:
    """One dict per cell: switches, AP (3 V + 2 U), frames, stage-2 steps / CPU seconds / trainables / final losses."""
    rows = []
    for cell in self.config.cells:
      dirs = self.cell_dirs(cell)
      use_cdsc, use_sopt = ablation_config.parse_cell(cell)
      results = json.loads((dirs["eval"] / "eval" / "results.json").read_text())
      summary = json.loads((dirs["stage2"] / "summary.json").read_text())
      rows.append(
        {
          "cell": cell,
          "use_cdsc": use_cdsc,
          "use_sopt": use_sopt,
          "ap": results["ap"],
          "ap_ci95": results.get("ap_ci95"),
          "num_frames": results["num_frames"],
          "num_gt": results["num_gt"],
          # Which examples and labels were scored (evaluations written before these fields lack them).
          "examples": results.get("frames", {}).get("examples"),
          "gt_sha256": results.get("inputs_sha256", {}).get("gt_boxes"),
          "paper": paper.TABLE5[cell],
          "stage2_steps": summary["steps"],
          "stage2_cpu_seconds": summary.get("cpu_seconds"),  # over every process that trained it
          "stage2_trainable_params": sum(g["count"] for g in summary["parameter_groups"] if g["status"] == "trainable"),
          "stage2_final_metrics": summary["final_metrics"],
          "dirs": {k: str(v) for k, v in dirs.items()},
        }
      )
    return rows

  def report(self, rows: list[dict]) -> study.Report:
    """ablation.md (a row per cell beside the paper's, the no-UAV reference), its data and bar chart."""
    stage2_runs.check_same_frames(rows, "Table V's cells")
    frames = sorted({(r["num_frames"], r["num_gt"]) for r in rows})
    vehicles_path = self.ours.eval_dirs["vehicles"] / "eval" / "results.json"
    vehicles = json.loads(vehicles_path.read_text()) if vehicles_path.exists() else None
    stage1_steps = training_logs.trained_steps(self.ours.stage1_dir)
    c2 = self.config.ours.stage2.train
    decays = (
      f"fractions {tuple(c2.lr_decay_fractions)} of the run"
      if c2.lr_decay_fractions
      else f"epochs {tuple(c2.lr_decay_epochs)}"
    )
    ours_cell = (
      "CDSC ✓ + SOPT ✓ is ours' own stage 2 (`stage2/`)."
      if self.ours_is_a_cell
      else f"CDSC ✓ + SOPT ✓ is trained here like the other cells (`ablation/{ablation_config.OURS}/`): Table V's "
      f"length (`config.stage2_steps`) is not ours' stage 2's ({self.config.ours.stage2_steps} steps)."
    )
    lines = [
      "# Table V: ablation of CDSC and SOPT (gair_jax)",
      "",
      f"Config `{self.config_name}`; synthetic preset `{self.config.ours.preset}`. "
      f"Every cell: stage 2 from ours' stage 1 (`stage1/`, {stage1_steps} steps), {self.steps} "
      f"steps of ours' stage-2 schedule (Adam {c2.learning_rate:g}, x{c2.lr_decay_factor:g} at {decays}, "
      f"batch {self.config.ours.stage2.data.batch_size}), "
      "merged, evaluated with 3 V + 2 U on the same test frames: "
      + ", ".join(f"{n} frames / {g} GT boxes" for n, g in frames)
      + " (`check_same_frames`: the same counts, and example lists and label digests where recorded)"
      + f". {ours_cell} CDSC −: the UAV encoder's BEV map goes to the frozen "
      "fusion as it is, bilinearly resampled onto the vehicle grid (no 1×1 convs, no ConvNeXt blocks). SOPT −: no SOPT, "
      f"no L_offset, no L_z_align, no t_z calibration. {tables.INTERVALS_NOTE} Δ: to the full model (CDSC ✓ "
      "SOPT ✓). Paper: OPV2V-Air.",
      "",
    ]
    columns = [
      "CDSC",
      "SOPT",
      *(tables.metric_label(m, t) for m, t in METRICS),
      *(f"Δ {tables.metric_label(m, t)}" for m, t in PAIRED_METRICS),
      "paper 2D AP@0.5 / @0.7",
      "paper 3D AP@0.5 / @0.7",
      "BEV AP@0.3",
      "3D AP@0.3",
      "stage-2 trainable params",
      "stage-2 CPU s",
    ]
    at_03 = lambda r: tables.ap_cells(r["ap"], (("bev", "0.3"), ("3d", "0.3")), r.get("ap_ci95"))
    paired = self.paired(rows)
    table_rows = []
    for r in rows:
      r["paired"] = paired[r["cell"]]
      theirs = r["paper"]
      seconds = "?" if r["stage2_cpu_seconds"] is None else f"{r['stage2_cpu_seconds']:.0f}"
      table_rows.append(
        [
          _mark(r["cell"], "cdsc"),
          _mark(r["cell"], "sopt"),
          *tables.ap_cells(r["ap"], METRICS, r["ap_ci95"]),
          *r["paired"],
          f"{theirs['bev']['0.5']} / {theirs['bev']['0.7']}",
          f"{theirs['3d']['0.5']} / {theirs['3d']['0.7']}",
          *at_03(r),
          f"{r['stage2_trainable_params']:,}",
          seconds,
        ]
      )
    if vehicles is not None:
      no_pair = ["—"] * len(PAIRED_METRICS)  # other labels (no UAV in the team): no paired difference
      table_rows.append(
        ["3 V only, no UAV", "(stage 1)", *tables.results_cells(vehicles), *no_pair, "", "", *at_03(vehicles), "", ""]
      )
    lines += tables.table(columns, table_rows)
    lines += [
      "",
      "The last row, for reference, is the merged model without UAVs (= ours' stage 1) on the same frames.",
      "",
      "![AP per cell](ablation.png)",
      "",
    ]
    if (self.workdir / "ablation_features.png").exists():
      lines += ["## UAV BEV features before / after CDSC", "", "![features](ablation_features.png)", ""]
    data = {"frames": frames, "rows": rows, "vehicles_only": vehicles}
    return study.Report("\n".join(lines), data, bar_chart(rows))

  def paired(self, rows: list[dict]) -> dict[str, list[str]]:
    """``{cell: cells}``: `tables.paired_cells` of each cell to the full model's (``'—'`` for itself)."""
    eval_c = self.config.ours.eval
    samples, seed = int(eval_c.bootstrap_samples), int(eval_c.bootstrap_seed)
    sets = {r["cell"]: matches.load_matches(r["dirs"]["eval"]) for r in rows}
    full = sets.get(ablation_config.OURS)
    return {
      cell: ["—"] * len(PAIRED_METRICS)
      if full is None or cell == ablation_config.OURS
      else tables.paired_cells(found, full, PAIRED_METRICS, samples, seed)
      for cell, found in sets.items()
    }


def bar_chart(rows: list[dict]) -> Figure:
  """BEV and 3D AP@0.5 / @0.7 per cell, ours (solid) beside the paper's (hatched)."""
  fig = figures.figure(9, 4)
  ax = fig.add_subplot(1, 1, 1)
  colors = ("#2b83ba", "#abdda4", "#d7191c", "#fdae61")
  series = []
  for color, (mode, t) in zip(colors, METRICS):
    ours = [100 * r["ap"][mode][t] for r in rows]
    theirs = [r["paper"][mode][t] for r in rows]
    for who, heights in (("ours", ours), ("paper", theirs)):
      style = figures.paper_style(who == "paper", 0.55, color=color)
      series.append(figures.Bars(f"{tables.metric_label(mode, t)} ({who})", heights, style))
  x = figures.grouped_bars(ax, series)
  names = [f"CDSC {_mark(r['cell'], 'cdsc')} SOPT {_mark(r['cell'], 'sopt')}" for r in rows]
  ax.set_xticks(x, names)
  ax.set_ylabel("AP (%)")
  ax.set_ylim(0, 100)
  ax.set_title("Table V: 3 vehicles + 2 UAVs (ours: synthetic data, solid; paper: OPV2V-Air, hatched)", fontsize=10)
  ax.legend(fontsize=7, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.1))
  fig.tight_layout()
  return fig


def run(config: ml_collections.ConfigDict, workdir) -> pathlib.Path:
  """Entry point of `python -m gair_jax.experiments ablation`."""
  return Ablation(config, workdir).run()
