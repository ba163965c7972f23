"""The altitude study (beyond the paper): ours and HEAL tested on UAVs at other altitudes than they were trained at.

Layout: Table II's runs (`gair_jax.experiments.table2.Table2`: ours in the
workdir root, baselines in `baselines/NAME/train`), then under `altitude/`:

  test_A/raw, test_A/tfds   the main test split regenerated with every UAV at A m, and its build
  test_A/visibility         the visibility maps that build labels with (`default_visibility`)
  train_range/raw, /tfds    the main training split regenerated with UAVs at range_altitude ± range_spread
  range/stage2, range/merged  ours' stage 2 on `train_range` from ours' stage 1, merged
  MODEL/alt_A/eval/         MODEL's evaluation (3 V + 2 U) on `test_A`; MODEL is a Table II method or `range`
  timings.json              the seconds of the generations, builds, training and evaluations run

and `altitude.md`, `altitude.json`, `altitude.png` in the workdir. Every step is
skipped when its output exists (`generate_stats.json`, `build_done.json`, a
finished stage 2, `merge_done.json`, `results.json`), so the command resumes.

The same scenes and frames at every altitude: a scenario draws from its own
stream, seeded from (seed, split, index), and a UAV's altitude is one uniform
draw of it whatever the spread, so only the UAVs' heights change; the test
split is generated alone (`generator.generate(splits=...)`) under the names a
whole generation gives it. The labels are those a box visible to an agent of
the sample gets, and what a UAV sees depends on its height: each test split
is built with visibility maps painted with the boxes each agent sees at the
default altitude (`default_visibility`, `build_dataset(visibility_root=...)`),
so every altitude is scored on the main test split's labels. `checks` asserts
it from the evaluations' label digests.
"""

from __future__ import annotations

import json
import pathlib
import time

from matplotlib.figure import Figure
import ml_collections
import numpy as np

from configs.experiments import table2 as table2_config
from data_prep import build as build_lib
from data_prep import reader
from data_prep import synth
from data_prep.opv2v_air import Opv2vAir
from data_prep.synth import visibility as visibility_lib
from data_prep.synth import writer
from gair_jax import demo as demo_lib
from gair_jax import geometry
from gair_jax.evaluate import evaluate as evaluate_lib
from gair_jax.evaluate import matches as matches_lib
from gair_jax.experiments import figures
from gair_jax.experiments import paper
from gair_jax.experiments import regenerated_data
from gair_jax.experiments import stage2_runs
from gair_jax.experiments import study
from gair_jax.experiments import table2 as table2_lib
from gair_jax.experiments import tables
from gair_jax.experiments.tables import METRICS
from gair_jax.experiments.tables import MODE_LABELS

NAME = "altitude"
RANGE = "range"  # the model key of ours' stage 2 trained on the altitude range
COMBINATION = "v2v2u"
# The paired differences the table prints, and the APs the figure plots.
PAIRED_METRICS = (("bev", "0.7"), ("3d", "0.7"))


class Altitude(study.Study):
  """The altitude study over one workdir; `run()` makes the data, trains the range model and evaluates."""

  name = NAME

  def __init__(self, config: ml_collections.ConfigDict, workdir):
    super().__init__(config, workdir)
    self.table2 = table2_lib.Table2(config, self.workdir)
    self.dir = self.workdir / NAME
    self.timings_path = self.dir / "timings.json"
    self.altitudes = sorted(float(a) for a in config.altitudes)
    self.reference = float(synth.get_config(config.ours.preset).uav_altitude)  # m, the models' training altitude
    self.models = [*config.methods, RANGE]
    self.range_dirs = {"stage2": self.dir / RANGE / "stage2", "merged": self.dir / RANGE / "merged"}
    self.bootstrap_samples = int(config.ours.eval.bootstrap_samples)
    self.bootstrap_seed = int(config.ours.eval.bootstrap_seed)

  def check(self) -> None:
    """Raises ValueError naming the field of an unusable sweep."""
    config, where = self.config, f"{self.config_file}: field"
    altitudes = [float(a) for a in config.altitudes]
    default = synth.get_config(config.ours.preset).uav_altitude
    if not altitudes or min(altitudes) <= 0 or len(set(altitudes)) != len(altitudes):
      raise ValueError(f"{where} altitudes is {tuple(config.altitudes)}; expected distinct heights > 0 (m)")
    if default not in altitudes:
      raise ValueError(
        f"{where} altitudes is {tuple(config.altitudes)}; it needs the preset's default {default:g} m "
        "(the altitude the models were trained at, which every difference is taken to)"
      )
    if "opencood_air" not in config.methods or set(config.methods) - set(table2_config.METHODS):
      raise ValueError(
        f"{where} methods is {tuple(config.methods)}; expected 'opencood_air' and some of {table2_config.METHODS}"
      )
    if not 0 <= float(config.range_spread) < float(config.range_altitude):
      raise ValueError(
        f"{where} range_spread is {config.range_spread}; expected 0 <= range_spread < range_altitude "
        f"({config.range_altitude})"
      )

  # ------------------------------------------------------------------ data
  def test_dir(self, altitude: float) -> pathlib.Path:
    """``altitude/test_A`` (``raw/``, ``tfds/``) of altitude ``altitude`` (m)."""
    return self.dir / f"test_{altitude:g}"

  def main_raw(self) -> pathlib.Path:
    """The raw folder the main dataset was built from (its build report's ``raw_dir``)."""
    self.ours.prepare_data()
    report_path = pathlib.Path(Opv2vAir(data_dir=str(self.ours.tfds), file_format="array_record").data_dir)
    report_path = report_path / build_lib.REPORT_NAME
    raw = pathlib.Path(json.loads(report_path.read_text())["raw_dir"])
    if not (raw / "test").is_dir():
      raise FileNotFoundError(
        f"{report_path}: field raw_dir names {raw}, which holds no test split; the study reads the main "
        "dataset's visibility maps there (regenerate it, or point config.ours.data_dir at a build whose raw exists)"
      )
    return raw

  def default_visibility(self, altitude: float, main_raw: pathlib.Path) -> pathlib.Path:
    """``altitude/test_A/visibility``: a `_bev_visibility.png` per agent and frame of ``altitude``'s test split,
    painted with the footprints of the boxes the agent sees at the default altitude (``main_raw``'s frames).

    A box is labelled where its centre falls on a painted pixel of an agent's map, in that agent's frame
    (`data_prep.reader.box_visibility`). A tilted UAV higher or lower sees the ground shifted by a constant
    (a box's centre moves by its height change times the tilt), so the default altitude's maps would label
    other boxes; these maps, drawn in each agent's frame at ``altitude``, label the same ones.
    Raises RuntimeError when a frame's agents or boxes differ from the main test split's.
    """
    root = self.test_dir(altitude) / "visibility"
    done = root / "visibility_done.json"
    if done.exists():
      return root
    print(f"[{NAME}] painting the default altitude's visibility in the {altitude:g} m frames", flush=True)
    main_frames = {(r.scenario, r.timestamp): r for r in reader.list_frames(main_raw, "test")}
    frames = reader.list_frames(self.test_dir(altitude) / "raw", "test")
    for ref in frames:
      main_ref = main_frames.get((ref.scenario, ref.timestamp))
      main = None if main_ref is None else reader.read_frame(main_ref, load_images=False)
      here = reader.read_frame(ref, load_images=False)
      if (
        main is None
        or main_ref.agent_dirs != ref.agent_dirs
        or not np.array_equal(main["boxes_world"], here["boxes_world"])
      ):
        raise RuntimeError(
          f"[{NAME}] {ref.scenario_dir} timestamp {ref.timestamp}: its agents or boxes (yaml fields vehicles, "
          f"lidar_pose) are not those of the main test split's frame in {main_raw / 'test'}: not the same scenes"
        )
      for a, agent_dir in enumerate(ref.agent_dirs):
        to_agent = np.linalg.inv(geometry.pose_to_matrix(here["lidar_poses"][a]))
        boxes = geometry.transform_boxes(to_agent, main["boxes_world"][main["box_visible"][:, a]].astype(np.float64))
        path = ref.agent_file(agent_dir, "_bev_visibility.png", root)
        path.parent.mkdir(parents=True, exist_ok=True)
        writer.write_grey(path, visibility_lib.bev_visibility_map(boxes))
    demo_lib.write_json(done, {"main_raw": str(main_raw), "frames": len(frames)})
    return root

  def make_data(self, folder: pathlib.Path, splits: tuple[str, ...], visibility_root, timings: dict, **overrides):
    """``splits`` of the main dataset (preset, seed) with ``overrides`` in ``folder/{raw,tfds}``
    (`regenerated_data.generate_and_build`), their seconds in ``timings[folder.name]``."""
    regenerated_data.generate_and_build(
      NAME,
      self.config.ours.preset,
      self.config.ours.seed,
      folder,
      splits,
      timings.setdefault(folder.name, {}),
      lambda: demo_lib.write_json(self.timings_path, timings),
      visibility_root,
      **overrides,
    )

  # ------------------------------------------------------------ evaluations
  def checkpoint_dir(self, model: str) -> pathlib.Path:
    return self.range_dirs["merged"] if model == RANGE else self.table2.checkpoint_dir(model)

  def eval_dir(self, model: str, altitude: float) -> pathlib.Path:
    """The folder whose ``eval/`` holds ``model``'s evaluation on the test split at ``altitude``."""
    return self.dir / model / f"alt_{altitude:g}"

  def results_path(self, model: str, altitude: float) -> pathlib.Path:
    return self.eval_dir(model, altitude) / evaluate_lib.EVAL_SUBDIR / "results.json"

  def eval_config(self, model: str, altitude: float) -> ml_collections.ConfigDict:
    """``model``'s 3 V + 2 U evaluation (Table II's settings) on ``altitude``'s test split."""
    c = self.ours.eval_config(COMBINATION)
    c.data.data_dir = str(self.test_dir(altitude) / "tfds")
    c.eval.checkpoint_dir = str(self.checkpoint_dir(model))
    c.eval.num_plot_frames = 0
    return c

  def range_stage2_config(self) -> ml_collections.ConfigDict:
    """Ours' stage-2 config (length, schedule, losses) from ours' stage 1, on the altitude-range training split."""
    c = stage2_runs.ours_stage2_config(self.ours)
    c.data.data_dir = str(self.dir / "train_range" / "tfds")
    return c

  def run_missing(self) -> None:
    """Table II's models where missing, the data, the range model and every evaluation not yet done."""
    self.dir.mkdir(parents=True, exist_ok=True)
    timings = self.timings()
    save = lambda: demo_lib.write_json(self.timings_path, timings)
    self.table2.run_missing(list(self.config.methods))
    for path in (*(self.table2.checkpoint_dir(m) for m in self.config.methods), self.ours.stage1_dir):
      if not path.exists():
        raise FileNotFoundError(
          f"[{NAME}] no checkpoint in {path} (its Table II record came from another workdir); delete the "
          f"record in {self.table2.records.dir} to train it again, then run {NAME} in the same workdir"
        )
    for altitude in self.altitudes:
      overrides = {"uav_altitude": altitude, "uav_altitude_spread": 0.0}
      self.make_data(
        self.test_dir(altitude),
        ("test",),
        lambda a=altitude: self.default_visibility(a, self.main_raw()),
        timings,
        **overrides,
      )
    range_splits = ("train", "validate") if int(self.config.ours.stage2.train.eval_every) else ("train",)
    overrides = {
      "uav_altitude": float(self.config.range_altitude),
      "uav_altitude_spread": float(self.config.range_spread),
    }
    self.make_data(self.dir / "train_range", range_splits, lambda: None, timings, **overrides)
    stage2_runs.train_merge_evaluate(
      f"{NAME}] [{RANGE}",
      self.range_stage2_config(),
      {**self.range_dirs, "eval": self.eval_dir(RANGE, self.reference)},
      self.eval_config(RANGE, self.reference),
      timings.setdefault(RANGE, {}),
      save,
    )
    todo = [(m, a) for m in self.models for a in self.altitudes if not self.results_path(m, a).exists()]
    print(f"[{NAME}] {len(self.models) * len(self.altitudes) - len(todo)} evaluations done, {len(todo)} to run")
    for model, altitude in todo:
      print(f"[{NAME}] evaluating {model} at {altitude:g} m", flush=True)
      begin = time.perf_counter()
      evaluate_lib.evaluate(self.eval_config(model, altitude), self.eval_dir(model, altitude))
      timings.setdefault("eval_seconds", {})[f"{model}@{altitude:g}"] = round(time.perf_counter() - begin, 1)
      save()

  # ------------------------------------------------------------------ rows
  def rows(self) -> list[dict]:
    """One row per (model, altitude), model by model: AP, intervals, the paired differences to the model's
    evaluation at the default altitude, frames and digests."""
    rows = []
    for model in self.models:
      reference = matches_lib.load_matches(self.eval_dir(model, self.reference))
      for altitude in self.altitudes:
        results = json.loads(self.results_path(model, altitude).read_text())
        own = matches_lib.load_matches(self.eval_dir(model, altitude))
        paired = (
          None
          if altitude == self.reference
          else tables.paired_cells(own, reference, PAIRED_METRICS, self.bootstrap_samples, self.bootstrap_seed)
        )
        rows.append(
          {
            "model": model,
            "label": self.label(model),
            "altitude": altitude,
            "ap": results["ap"],
            "ap_ci95": results.get("ap_ci95"),
            "paired_to_reference": paired,
            "num_frames": results["num_frames"],
            "num_gt": results["num_gt"],
            "examples": results["frames"]["examples"],
            "inputs_sha256": results["inputs_sha256"],
            "eval_dir": str(self.eval_dir(model, altitude)),
          }
        )
    return rows

  def range_text(self) -> str:
    """``'40–60 m'``: the altitudes the range model's stage 2 was trained on."""
    low, high = (float(self.config.range_altitude) + s * float(self.config.range_spread) for s in (-1, 1))
    return f"{low:g}–{high:g} m"

  def label(self, model: str) -> str:
    """The table's name of ``model``: the paper's for a Table II method."""
    return f"OpenCOOD-Air, stage 2 on {self.range_text()}" if model == RANGE else paper.label(model)

  def checks(self, rows: list[dict]) -> dict:
    """The study's invariants; RuntimeError where the same labels and frames are not everywhere.

    Also whether the UAVs really moved (the poses the models saw differ between altitudes) and whether the
    default altitude's regeneration gave the main test split's frames, labels and poses (ours' Table II
    evaluation's digests).
    """
    labels = {(tuple(r["examples"]), r["inputs_sha256"]["gt_boxes"]): r["eval_dir"] for r in rows}
    if len(labels) != 1:
      raise RuntimeError(
        f"[{NAME}] the evaluations {sorted(labels.values())} differ in frames or labels (results.json fields "
        f"frames.examples, inputs_sha256.gt_boxes): the altitudes' test splits are not the same scenes; delete "
        f"{self.dir} and run again"
      )
    poses = {r["altitude"]: r["inputs_sha256"]["agent_to_ego"] for r in rows if r["model"] == "opencood_air"}
    main_path = self.ours.eval_dirs[COMBINATION] / evaluate_lib.EVAL_SUBDIR / "results.json"
    main = json.loads(main_path.read_text()) if main_path.exists() else None
    ours_reference = next(r for r in rows if r["model"] == "opencood_air" and r["altitude"] == self.reference)
    return {
      "same_frames_and_labels": True,
      "uav_poses_differ_between_altitudes": len(set(poses.values())) == len(poses),
      "default_altitude_is_main_test_split": None
      if main is None
      else main["frames"]["examples"] == ours_reference["examples"]
      and main["inputs_sha256"] == ours_reference["inputs_sha256"],
    }

  # ---------------------------------------------------------------- report
  def report(self, rows: list[dict]) -> study.Report:
    """altitude.md (a row per model and altitude, with intervals and the differences to the default altitude),
    altitude.json and the AP@0.7 curves."""
    checks = self.checks(rows)
    timings = self.timings()
    data = {
      "config": self.config_name,
      "altitudes": self.altitudes,
      "reference_altitude": self.reference,
      "range": [float(self.config.range_altitude), float(self.config.range_spread)],
      "num_frames": rows[0]["num_frames"],
      "num_gt": rows[0]["num_gt"],
      "checks": checks,
      "timings": timings,
      "rows": rows,
    }
    return study.Report(self.markdown(data), data, curves_figure(rows, self.models, self.reference))

  def markdown(self, data: dict) -> str:
    """altitude.md: what was tested, the checks, one table of every (model, altitude)."""
    checks, ref = data["checks"], f"{self.reference:g} m"
    main = {True: "yes", False: "NO", None: "not checked (no Table II evaluation of ours in the workdir)"}
    lines = [
      "# Robustness to the UAVs' altitude (gair_jax; beyond the paper)",
      "",
      f"Config `{data['config']}`; synthetic preset `{self.config.ours.preset}`. The paper has no such table: "
      f"its UAVs fly at {ref}, and SOPT is what should let a model handle other altitudes. Ours (merged) and "
      f"HEAL are Table II's models, trained with the UAVs at {ref}; the third model is ours' stage 2 retrained "
      f"from ours' stage 1 on the training split regenerated with each UAV's height uniform in {self.range_text()} "
      "(per UAV and scenario), merged. Each is tested with 3 V + 2 U on the test split regenerated with every UAV at the altitude "
      f"of the row (seed and scenes of the main dataset; only the UAVs' heights differ): {data['num_frames']} "
      f"frames, {data['num_gt']} GT boxes, the same frames and labels at every altitude (verified from the "
      "label digests). The labels are the main test split's, the objects the team sees at the default "
      "altitude (each split is built with those boxes painted in its agents' frames, "
      "docs/experiments/altitude.md), so a row's AP is over the same objects whatever the UAVs see from their "
      f"height. The UAVs' poses differ between altitudes: "
      f"{'yes' if checks['uav_poses_differ_between_altitudes'] else 'NO'}; the {ref} split gives the main "
      f"test split's frames, labels and poses: {main[checks['default_altitude_is_main_test_split']]}. "
      f"Δ: the row's AP minus the same model's AP at {ref}. {tables.INTERVALS_NOTE}",
      "",
    ]
    columns = [
      "model",
      "UAV altitude (m)",
      *(tables.metric_label(m, t) for m, t in METRICS),
      *(f"Δ {tables.metric_label(m, t)} to {ref}" for m, t in PAIRED_METRICS),
    ]
    table_rows = [
      [
        r["label"],
        f"{r['altitude']:g}",
        *tables.ap_cells(r["ap"], METRICS, r["ap_ci95"]),
        *(["(reference)"] * len(PAIRED_METRICS) if r["paired_to_reference"] is None else r["paired_to_reference"]),
      ]
      for r in data["rows"]
    ]
    lines += [*tables.table(columns, table_rows), "", f"![AP@0.7 vs UAV altitude]({NAME}.png)", ""]
    return "\n".join(lines)


def curves_figure(rows: list[dict], models: list[str], reference: float) -> Figure:
  """BEV and 3D AP@0.7 against the UAVs' altitude, one line per model, its 95 % intervals as a band."""
  fig = figures.figure(10, 4)
  for i, (mode, threshold) in enumerate(PAIRED_METRICS):
    ax = fig.add_subplot(1, 2, i + 1)
    for model in models:
      own = [r for r in rows if r["model"] == model]
      altitude = np.array([r["altitude"] for r in own])
      ap = np.array([100 * r["ap"][mode][threshold] for r in own])
      low = high = None
      if all(r["ap_ci95"] is not None for r in own):
        low, high = (np.array([100 * r["ap_ci95"][mode][threshold][end] for r in own]) for end in (0, 1))
      figures.line_with_band(ax, altitude, ap, low, high, label=own[0]["label"])
    ax.axvline(reference, color="0.6", linestyle=":", linewidth=1)
    figures.ap_axes(
      ax, "UAV altitude (m)", f"{MODE_LABELS[mode]} AP@{threshold}", legend_fontsize=8 if i == 0 else None
    )
  fig.suptitle(f"AP vs UAV altitude (3 V + 2 U; trained at {reference:g} m; bands: 95 % intervals)")
  fig.tight_layout()
  return fig


def run(config: ml_collections.ConfigDict, workdir) -> pathlib.Path:
  """Entry point of `python -m gair_jax.experiments altitude`."""
  return Altitude(config, workdir).run()
