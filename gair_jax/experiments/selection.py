"""Model selection on the validate split: candidates from ours' stage 1 (or their own), scored on `validate`.

Layout of the workdir (the Table II one, `gair_jax.experiments.table2`): ours'
main job in the root (`stage1/` is every candidate's start, `stage2/` and
`merged/` the `default` candidate's model), then `selection/NAME/{stage2,
merged,eval_validate}/` per candidate (`default` has only its evaluation
there; a candidate marked `OWN_STAGE1` also trains `selection/NAME/stage1/`
with its `model` changes and its `STAGE1_ONLY` ones, ours' stage-1 length; one with a
`TRAIN_WORLD` generates and builds its train split in `selection/NAME/{raw,tfds}/`), the stage-1 models alone
(3 V) of `default` and of each `OWN_STAGE1` candidate evaluated in
`selection/NAME/eval_stage1_validate/` (a second table: what a candidate's
stage 1 changes before any UAV), `selection/timings.json`, and
`selection.md`, `selection.json`, `selection.png` in the root. Every run whose
output exists is skipped, so the command resumes. Nothing here reads the test
split.
"""

from __future__ import annotations

import json
import pathlib
import time

from matplotlib.figure import Figure
import ml_collections
import numpy as np

from configs.experiments import selection as selection_config
from data_prep.synth import presets
from gair_jax import demo as demo_lib
from gair_jax.evaluate import bootstrap
from gair_jax.evaluate import evaluate as evaluate_lib
from gair_jax.evaluate import matches
from gair_jax.experiments import figures
from gair_jax.experiments import regenerated_data
from gair_jax.experiments import stage2_runs
from gair_jax.experiments import study
from gair_jax.experiments import tables
from gair_jax.train import train as train_lib
from gair_jax.train import training_logs

COMBINATION = "v2v2u"  # every candidate is scored with ours' 3 V + 2 U
STAGE1_COMBINATION = "vehicles"  # a stage-1 model alone is evaluated with ours' 3 V
THRESHOLDS = ("0.3", "0.5", "0.7")
# AP by heading (aligned with the ego's axes / angled), a second table: where a candidate wins or loses.
HEADING_METRICS = (("bev", "0.5"), ("bev", "0.7"))
# The stage-1 table's cells: (subset, mode, IoU); its paired differences to ours' stage 1 are on STAGE1_DIFFERENCES.
STAGE1_METRICS = (
  ("all", "bev", "0.5"),
  ("all", "bev", "0.7"),
  ("aligned", "bev", "0.5"),
  ("angled", "bev", "0.3"),
  ("angled", "bev", "0.5"),
)
STAGE1_DIFFERENCES = (("all", "bev", "0.5"), ("angled", "bev", "0.5"))


def apply_overrides(
  config: ml_collections.ConfigDict, overrides, where: str, what: str = "ours' stage-2 config"
) -> None:
  """Sets every leaf of the nested mapping `overrides` in `config`; ValueError naming `where` for an unknown field."""
  for key, value in overrides.items():
    if key not in config:
      raise ValueError(f"{where}.{key} is not a field of {what}")
    if isinstance(value, (dict, ml_collections.ConfigDict)):
      apply_overrides(config[key], value, f"{where}.{key}", what)
    else:
      config[key] = value


def flatten(overrides, prefix: str = "") -> dict:
  """``{'train.steps': 800, ...}`` of a nested override mapping."""
  flat = {}
  for key, value in overrides.items():
    if isinstance(value, (dict, ml_collections.ConfigDict)):
      flat.update(flatten(value, f"{prefix}{key}."))
    else:
      flat[f"{prefix}{key}"] = value
  return flat


def _plain(value):
  """Tuples as lists (a config keeps a tuple it was given as a list), to compare config values."""
  return [_plain(v) for v in value] if isinstance(value, (list, tuple)) else value


def early_sopt_dz(stage2_dir: pathlib.Path, until: int = 300) -> dict | None:
  """SOPT's predicted and true Δz (m) at the last logged step up to `until` of a stage-2 run; None without SOPT."""
  metrics = stage2_dir / "metrics.jsonl"
  rows = [json.loads(line) for line in metrics.read_text().splitlines()] if metrics.exists() else []
  rows = [r for r in rows if "sopt_dz" in r and r["step"] <= until]
  if not rows:
    return None
  last = max(rows, key=lambda r: r["step"])
  return {"step": last["step"], "predicted": last["sopt_dz"], "true": last["sopt_dz_true"]}


def criterion(ap: dict) -> float:
  """The selection score of an evaluation's `ap` (fractions): the mean of `selection_config.CRITERION`'s APs."""
  return float(np.mean([ap[mode][t] for mode, t in selection_config.CRITERION]))


class Selection(study.Study):
  """The candidates of one workdir; `run()` trains and scores those not yet done and writes the table."""

  name = "selection"

  def __init__(self, config: ml_collections.ConfigDict, workdir):
    self.root = pathlib.Path(workdir) / "selection"  # before the base class checks the candidates' configs
    self.timings_path = self.root / "timings.json"
    super().__init__(config, workdir)

  def dirs(self, name: str) -> dict[str, pathlib.Path]:
    """``stage1``, ``stage2``, ``merged`` and ``eval`` folders of a candidate (ours' models for the default;
    ours' stage 1 unless the candidate trains its own)."""
    dirs = stage2_runs.run_dirs(self.root / name, self.config.split)
    dirs["stage1"] = self.root / name / "stage1" if self.own_stage1(name) else self.ours.stage1_dir
    dirs["eval_stage1"] = self.root / name / f"eval_stage1_{self.config.split}"
    if name == selection_config.DEFAULT:
      dirs.update(stage2=self.ours.stage2_dir, merged=self.ours.merged_dir)
    return dirs

  def own_stage1(self, name: str) -> bool:
    """Whether the candidate trains its own stage 1 (`selection_config.OWN_STAGE1` set in its changes)."""
    return bool(self.config.candidates[name].get(selection_config.OWN_STAGE1, False))

  def changes(self, name: str) -> dict:
    """The candidate's changes to its stage 2 and evaluation: without the `OWN_STAGE1` mark, `STAGE1_ONLY` and
    `TRAIN_WORLD`."""
    marks = (selection_config.OWN_STAGE1, selection_config.STAGE1_ONLY, selection_config.TRAIN_WORLD)
    return {k: v for k, v in self.config.candidates[name].items() if k not in marks}

  def stage1_only_changes(self, name: str) -> dict:
    """The candidate's changes to its own stage 1 alone (`STAGE1_ONLY`), nested like the config."""
    return dict(self.config.candidates[name].get(selection_config.STAGE1_ONLY, {}))

  def train_world(self, name: str) -> dict:
    """The preset fields of the candidate's training data (`TRAIN_WORLD`); empty: it trains on ours'."""
    return dict(self.config.candidates[name].get(selection_config.TRAIN_WORLD, {}))

  def train_data_dir(self, name: str) -> pathlib.Path:
    """The TFDS build the candidate's trainings read: its own train world's, or ours'."""
    return self.root / name / "tfds" if self.train_world(name) else self.ours.tfds

  def listed_changes(self, name: str) -> dict:
    """Every field the candidate changes, flat; its `STAGE1_ONLY` fields prefixed `stage1.`, its `TRAIN_WORLD`
    ones `train_world.`."""
    stage1 = {f"stage1.{k}": v for k, v in flatten(self.stage1_only_changes(name)).items()}
    world = {f"{selection_config.TRAIN_WORLD}.{k}": v for k, v in self.train_world(name).items()}
    return {**flatten(self.changes(name)), **stage1, **world}

  def _where(self, name: str) -> str:
    return f"{self.config_file}: config.candidates.{name}"

  def _apply_model_changes(self, config: ml_collections.ConfigDict, name: str, what: str) -> None:
    """The candidate's `model` changes, set in a stage-1 or evaluation config (`what` names it in errors)."""
    apply_overrides(config.model, self.changes(name).get("model", {}), f"{self._where(name)}.model", what)

  def stage1_config(self, name: str) -> ml_collections.ConfigDict:
    """Ours' stage-1 config (its data, steps and schedule) with the candidate's `model` and `STAGE1_ONLY` changes."""
    c = self.ours.stage_config(self.ours.config.stage1, self.ours.config.stage1_steps)
    self._apply_model_changes(c, name, "ours' stage-1 model")
    where = f"{self._where(name)}.{selection_config.STAGE1_ONLY}"
    apply_overrides(c, self.stage1_only_changes(name), where, "ours' stage-1 config")
    c.data.data_dir = str(self.train_data_dir(name))
    return c

  def stage2_config(self, name: str) -> ml_collections.ConfigDict:
    """Ours' stage-2 config from ours' stage 1 (or the candidate's own) with the candidate's fields changed."""
    c = stage2_runs.ours_stage2_config(self.ours)
    apply_overrides(c, self.changes(name), self._where(name))
    c.stage1_workdir = str(self.dirs(name)["stage1"])
    c.data.data_dir = str(self.train_data_dir(name))
    return c

  def eval_config(self, name: str) -> ml_collections.ConfigDict:
    """Ours' 3 V + 2 U evaluation (frames rule, post-processing) on the selection split, of the candidate's merged
    model, with its `model` changes (anchors change the head's outputs)."""
    c = self.ours.eval_config(COMBINATION)
    c.eval.split = self.config.split
    c.eval.checkpoint_dir = str(self.dirs(name)["merged"])
    self._apply_model_changes(c, name, "ours' eval model")
    return c

  def has_stage1_row(self, name: str) -> bool:
    """Whether the candidate's stage 1 alone is evaluated: the default's (ours') and each own stage 1."""
    return name == selection_config.DEFAULT or self.own_stage1(name)

  def stage1_eval_config(self, name: str) -> ml_collections.ConfigDict:
    """Ours' 3 V evaluation on the selection split of the candidate's stage-1 model, with its `model` changes."""
    c = self.ours.eval_config(STAGE1_COMBINATION)
    c.eval.split = self.config.split
    c.eval.checkpoint_dir = str(self.dirs(name)["stage1"])
    self._apply_model_changes(c, name, "ours' eval model")
    return c

  def evaluate_stage1(self, name: str, record: dict) -> None:
    """The candidate's stage 1 alone on the selection split, skipped when its results exist."""
    out = self.dirs(name)["eval_stage1"]
    if (out / "eval" / "results.json").exists():
      return
    print(f"[selection] [{name}] evaluating its stage 1 alone on {self.config.split!r}", flush=True)
    begin = time.perf_counter()
    evaluate_lib.evaluate(self.stage1_eval_config(name), out)
    record["stage1_eval_seconds"] = round(time.perf_counter() - begin, 1)

  def check(self) -> None:
    """Raises naming the config field when the config cannot select anything honestly."""
    where = self.config_file
    if self.config.split == "test":
      raise ValueError(f"{where}: config.split is 'test'; choosing settings on the split they are reported on")
    if selection_config.DEFAULT not in self.config.candidates or self.config.candidates[selection_config.DEFAULT]:
      raise ValueError(f"{where}: config.candidates needs {selection_config.DEFAULT!r} with no changes (ours' stage 2)")
    for name in self.config.candidates:
      # Unknown fields fail here, before any training.
      self.stage2_config(name)
      self.eval_config(name)
      if self.own_stage1(name):
        self.stage1_config(name)
      elif self.stage1_only_changes(name):
        raise ValueError(
          f"{self._where(name)}.{selection_config.STAGE1_ONLY} changes a stage 1, but the candidate does not set "
          f"{selection_config.OWN_STAGE1} (it would train from ours' stage 1 and change nothing of it)"
        )
      if self.has_stage1_row(name):
        self.stage1_eval_config(name)
      self.check_train_world(name)
      if name != selection_config.DEFAULT and self.changes_nothing(name):
        raise ValueError(
          f"{self._where(name)}: changes nothing, ours' stage 2 already has {flatten(self.changes(name))} "
          "(a winner made the default?): drop the candidate, it would train the default again"
        )

  def check_train_world(self, name: str) -> None:
    """Raises naming the field where the candidate's `TRAIN_WORLD` cannot give a train split that holds ours'."""
    fields = self.train_world(name)
    if not fields:
      return
    where = f"{self._where(name)}.{selection_config.TRAIN_WORLD}"
    unknown = sorted(set(fields) - set(selection_config.TRAIN_WORLD_FIELDS))
    if unknown:
      raise ValueError(
        f"{where}: {unknown} would change the scenes themselves, and then the train split would no longer hold "
        f"ours' scenes; a train world may change only {selection_config.TRAIN_WORLD_FIELDS}"
      )
    if self.ours.config.data_dir:
      raise ValueError(f"{where}: ours trains on the build {self.ours.config.data_dir}, not on generated scenes")
    ours = presets.get_config(self.ours.config.preset).train_scenarios
    if int(fields.get("train_scenarios", ours)) < ours:
      raise ValueError(f"{where}.train_scenarios: {fields['train_scenarios']} is fewer than ours' {ours}")

  def prepare_train_world(self, name: str, record: dict, save) -> None:
    """Generates (ours' preset and seed with the candidate's `TRAIN_WORLD` fields) and builds the candidate's train
    split in `selection/NAME/{raw,tfds}` (`regenerated_data.generate_and_build`; its seconds in `record`, `save()`
    records them), skipped when done."""
    if self.train_world(name):
      regenerated_data.generate_and_build(
        f"selection] [{name}",
        self.ours.config.preset,
        self.ours.config.seed,
        self.root / name,
        ("train",),
        record,
        save,
        **self.train_world(name),
      )

  def changes_nothing(self, name: str) -> bool:
    """Whether every field the candidate sets already has that value in ours' stage-2 config (its `STAGE1_ONLY`
    fields: in ours' stage-1 config; its `TRAIN_WORLD` ones: in ours' preset)."""
    ours_preset = presets.get_config(self.ours.config.preset)
    if any(getattr(ours_preset, k) != v for k, v in self.train_world(name).items()):
      return False
    ours1 = self.ours.stage_config(self.ours.config.stage1, self.ours.config.stage1_steps)
    for ours, changes in (
      (stage2_runs.ours_stage2_config(self.ours), self.changes(name)),
      (ours1, self.stage1_only_changes(name)),
    ):
      for field, value in flatten(changes).items():
        current = ours
        for key in field.split("."):
          current = current[key]
        if _plain(current) != _plain(value):
          return False
    return True

  def run_missing(self) -> None:
    """Runs what is missing: ours through the main job's steps, then every candidate; those from ours' stage 1
    first (a stage 2 each), then those that train their own stage 1 (the longest)."""
    self.root.mkdir(parents=True, exist_ok=True)
    timings = self.timings()
    self.ours.run()
    for name in sorted(self.config.candidates, key=self.own_stage1):
      dirs = self.dirs(name)
      record = timings.setdefault(name, {})
      self.prepare_train_world(name, record, lambda: demo_lib.write_json(self.timings_path, timings))
      if self.own_stage1(name):
        self.train_own_stage1(name, dirs["stage1"], record)
        demo_lib.write_json(self.timings_path, timings)
      if self.has_stage1_row(name):
        self.evaluate_stage1(name, record)
        demo_lib.write_json(self.timings_path, timings)
      stage2_runs.train_merge_evaluate(
        f"selection] [{name}",
        self.stage2_config(name),
        dirs,
        self.eval_config(name),
        record,
        lambda: demo_lib.write_json(self.timings_path, timings),
      )
    demo_lib.write_json(self.timings_path, timings)

  def train_own_stage1(self, name: str, stage1_dir: pathlib.Path, record: dict) -> None:
    """The candidate's own stage 1 (ours' length), skipped when finished; its seconds go in `record`."""
    c = self.stage1_config(name)
    if training_logs.trained_steps(stage1_dir) == int(c.train.steps):
      print(f"[selection] [{name}] own stage 1 already done, skipped")
      return
    print(f"[selection] [{name}] own stage 1, {c.train.steps} steps", flush=True)
    begin = time.perf_counter()
    train_lib.train(c, stage1_dir)
    record["stage1_seconds"] = round(time.perf_counter() - begin, 1)

  def rows(self) -> list[dict]:
    """One dict per candidate: its changes, validate AP, score, frames, stage-2 steps, CPU seconds (summaries)."""
    rows, match_sets = [], {}
    for name in self.config.candidates:
      dirs = self.dirs(name)
      results = json.loads((dirs["eval"] / "eval" / "results.json").read_text())
      if results["split"] != self.config.split:
        raise ValueError(f"{dirs['eval']} holds an evaluation of split {results['split']!r}, not {self.config.split!r}")
      summary = json.loads((dirs["stage2"] / "summary.json").read_text())
      resamples = results.get("bootstrap", {})
      match_sets[name] = matches.load_matches(dirs["eval"])
      heading = tables.subset_aps(
        match_sets[name],
        matches.HEADING_SUBSETS,
        HEADING_METRICS,
        resamples.get("samples", 0),
        resamples.get("seed", 0),
      )
      rows.append(
        {
          "name": name,
          "changes": self.listed_changes(name),
          "own_stage1": self.own_stage1(name),
          "stage1_cpu_seconds": _cpu_seconds(dirs["stage1"]) if self.own_stage1(name) else None,
          "ap": results["ap"],
          "ap_ci95": results.get("ap_ci95"),
          "heading": heading,
          "score": criterion(results["ap"]),
          "num_frames": results["num_frames"],
          "num_gt": results["num_gt"],
          "examples": results.get("frames", {}).get("examples"),
          "gt_sha256": results.get("inputs_sha256", {}).get("gt_boxes"),
          "stage2_steps": summary["steps"],
          "stage2_cpu_seconds": summary.get("cpu_seconds"),
          "sopt_dz": early_sopt_dz(dirs["stage2"]),
          "dirs": {k: str(v) for k, v in dirs.items()},
        }
      )
    stage2_runs.check_same_frames(rows, "the selection's candidates")
    default = next(r for r in rows if r["name"] == selection_config.DEFAULT)
    for row in rows:
      row["score_vs_default"] = self.score_difference(
        row, default, match_sets[row["name"]], match_sets[default["name"]]
      )
    self.add_stage1_rows(rows)
    return rows

  def add_stage1_rows(self, rows: list[dict]) -> None:
    """Puts `stage1` in the rows of `has_stage1_row` candidates: the stage-1 model alone (3 V) on the selection
    split, `STAGE1_METRICS` with intervals and `STAGE1_DIFFERENCES` paired against ours' stage 1."""
    samples, seed = int(self.config.ours.eval.bootstrap_samples), int(self.config.ours.eval.bootstrap_seed)
    stage1_sets = {
      r["name"]: matches.load_matches(self.dirs(r["name"])["eval_stage1"])
      for r in rows
      if self.has_stage1_row(r["name"])
    }
    ours = stage1_sets[selection_config.DEFAULT]
    subsets = sorted({subset for subset, _, _ in STAGE1_METRICS})
    for row in rows:
      if row["name"] not in stage1_sets:
        row["stage1"] = None
        continue
      match_set = stage1_sets[row["name"]]
      aps = tables.subset_aps(match_set, subsets, [(m, t) for _, m, t in STAGE1_METRICS], samples, seed)
      row["stage1"] = {
        "num_frames": match_set.num_frames,
        "cells": {_stage1_key(sub, m, t): aps[sub]["ap"][f"{m}@{t}"] for sub, m, t in STAGE1_METRICS},
        "vs_default": None
        if row["name"] == selection_config.DEFAULT
        else {
          _stage1_key(sub, m, t): tables.paired_cells(match_set, ours, [(m, t)], samples, seed, sub)[0]
          for sub, m, t in STAGE1_DIFFERENCES
        },
      }

  def score_difference(
    self, row: dict, default: dict, candidate: matches.MatchSet, default_set: matches.MatchSet
  ) -> dict:
    """``{'difference', 'low', 'high'}`` of a row's score minus the default's, the interval from the same scenario
    resamples of both match sets (`eval.bootstrap_samples`; ``low`` and ``high`` None without resamples)."""
    eval_c = self.config.ours.eval
    samples, seed = int(eval_c.bootstrap_samples), int(eval_c.bootstrap_seed)
    if not samples:
      return {"difference": row["score"] - default["score"], "low": None, "high": None}
    metrics = [(mode, float(t)) for mode, t in selection_config.CRITERION]
    difference, low, high = bootstrap.paired_mean_difference(candidate, default_set, metrics, samples, seed)
    return {"difference": difference, "low": low, "high": high}

  def stage1_table(self, rows: list[dict]) -> list[str]:
    """Markdown lines of the stage-1 models alone (3 V) of the rows that have one; [] when only ours' has."""
    with_stage1 = [r for r in rows if r["stage1"] is not None]
    if len(with_stage1) < 2:
      return []
    differences = [f"Δ {_stage1_label(*d)} to ours'" for d in STAGE1_DIFFERENCES]
    return [
      "",
      f"Stage 1 alone (3 V, no UAV; the `{self.config.split}` split, {with_stage1[0]['stage1']['num_frames']} frames): "
      "what a candidate's own stage 1 changes before stage 2 adds the UAVs, against ours' stage 1 on the same "
      "resamples:",
      "",
      *tables.table(
        ["stage 1 of", *(_stage1_label(*m) for m in STAGE1_METRICS), *differences],
        [
          [
            r["name"],
            *(tables.subset_cell(r["stage1"]["cells"][_stage1_key(*m)]) for m in STAGE1_METRICS),
            *(
              "—" if r["stage1"]["vs_default"] is None else r["stage1"]["vs_default"][_stage1_key(*d)]
              for d in STAGE1_DIFFERENCES
            ),
          ]
          for r in with_stage1
        ],
      ),
    ]

  def report(self, rows: list[dict]) -> study.Report:
    """selection.md (a row per candidate, the best marked, the verdict), its data and bar chart."""
    best = max(rows, key=lambda r: r["score"])
    default = next(r for r in rows if r["name"] == selection_config.DEFAULT)
    crit = " ".join(f"{'BEV' if m == 'bev' else '3D'} AP@{t}" for m, t in selection_config.CRITERION)
    lines = [
      "# Model selection on the validate split (gair_jax)",
      "",
      f"Config `{self.config_name}`; synthetic preset `{self.config.ours.preset}`. "
      f"Every candidate: ours' stage 2 from ours' stage 1 with the changes listed, merged, evaluated with 3 V + 2 U "
      f"on the `{self.config.split}` split ({rows[0]['num_frames']} frames, {rows[0]['num_gt']} GT boxes, the same for "
      f"every candidate). Score = mean of {crit} (fixed before any run); budget of every switch: "
      f"{selection_config.BUDGET}. The test split is not read. {tables.INTERVALS_NOTE}",
      "",
    ]
    metrics = [(m, t) for m in ("bev", "3d") for t in THRESHOLDS]
    table_rows = [
      [
        r["name"] + (" **(best)**" if r is best else ""),
        ", ".join(f"`{k}={v}`" for k, v in r["changes"].items()) or "none (ours' stage 2)",
        str(r["stage2_steps"]),
        *tables.ap_cells(r["ap"], metrics, r["ap_ci95"]),
        tables.percent(r["score"]),
        "—" if r is default else _difference_cell(r["score_vs_default"]),
        _seconds_cell(r),
        _dz_cell(r["sopt_dz"]),
      ]
      for r in rows
    ]
    columns = [
      "candidate",
      "changes",
      "stage-2 steps",
      *(tables.metric_label(m, t) for m, t in metrics),
      "score",
      "Δ score to the default",
    ]
    lines += tables.table([*columns, "stage-2 CPU s", "SOPT Δz / true (m), step ≤ 300"], table_rows)
    counts = ", ".join(f"{s}: {rows[0]['heading'][s]['num_gt']} GT boxes" for s in matches.HEADING_SUBSETS)
    lines += [
      "",
      "By heading in the ego frame (aligned: within 10° of the ego's axes, where the anchors lie; angled: the rest; "
      f"a detection matched to a label of the other group is left out; {counts}):",
      "",
      *tables.table(
        [
          "candidate",
          *(f"{s}: {tables.metric_label(m, t)}" for s in matches.HEADING_SUBSETS for m, t in HEADING_METRICS),
        ],
        [
          [
            r["name"],
            *(
              tables.subset_cell(r["heading"][s]["ap"][f"{m}@{t}"])
              for s in matches.HEADING_SUBSETS
              for m, t in HEADING_METRICS
            ),
          ]
          for r in rows
        ],
      ),
    ]
    lines += self.stage1_table(rows)
    verdict = (
      f"The validate split keeps the defaults: `{selection_config.DEFAULT}` scores highest."
      if best is default
      else f"The validate split prefers `{best['name']}` ({', '.join(f'{k}={v}' for k, v in best['changes'].items())}) "
      f"over the defaults ({100 * best['score']:.1f} vs {100 * default['score']:.1f}; paired difference "
      f"{_difference_cell(best['score_vs_default'])}{_resolved(best['score_vs_default'])})."
    )
    lines += ["", verdict, "", "![score per candidate](selection.png)", ""]
    data = {"split": self.config.split, "criterion": selection_config.CRITERION, "best": best["name"], "rows": rows}
    return study.Report("\n".join(lines), data, bar_chart(rows, best["name"]))


def _stage1_key(subset: str, mode: str, threshold: str) -> str:
  """A stage-1 row's cell key: ``'angled:bev@0.5'``."""
  return f"{subset}:{mode}@{threshold}"


def _stage1_label(subset: str, mode: str, threshold: str) -> str:
  label = tables.metric_label(mode, threshold)
  return label if subset == "all" else f"{subset}: {label}"


def _difference_cell(diff: dict) -> str:
  """``'+1.9 [-1.2, +5.0]'``: a score difference and its interval in %, ``*`` where it excludes zero."""
  return tables.signed_interval(diff["difference"], diff["low"], diff["high"])


def _resolved(diff: dict) -> str:
  """What the score difference's interval says of the preference, for the verdict."""
  if diff["low"] is None:
    return ", no interval: `eval.bootstrap_samples` is 0"
  if diff["low"] > 0.0 or diff["high"] < 0.0:
    return ": its interval excludes zero"
  return ": its interval includes zero, so the split does not resolve the two; the rule, fixed before any run, still takes the higher score"


def _cpu_seconds(train_dir: pathlib.Path) -> float | None:
  """The training's CPU seconds over every process that ran it (its summary.json); None when not logged."""
  return json.loads((train_dir / "summary.json").read_text()).get("cpu_seconds")


def _seconds_cell(row: dict) -> str:
  """Stage-2 CPU seconds, and the candidate's own stage 1 where it trained one: ``'2147 (+6648 own stage 1)'``."""
  cell = "?" if row["stage2_cpu_seconds"] is None else f"{row['stage2_cpu_seconds']:.0f}"
  if row["own_stage1"]:
    stage1 = row["stage1_cpu_seconds"]
    cell += " (+? own stage 1)" if stage1 is None else f" (+{stage1:.0f} own stage 1)"
  return cell


def _dz_cell(dz: dict | None) -> str:
  return "no SOPT" if dz is None else f"{dz['predicted']:.1f} / {dz['true']:.1f} (step {dz['step']})"


def bar_chart(rows: list[dict], best: str) -> Figure:
  """The validate score of every candidate, the best one highlighted."""
  fig = figures.figure(max(4, 1.6 * len(rows)), 3.4)
  ax = fig.add_subplot(1, 1, 1)
  x = np.arange(len(rows))
  colors = ["#d7191c" if r["name"] == best else "#2b83ba" for r in rows]
  ax.bar(x, [100 * r["score"] for r in rows], color=colors)
  ax.set_xticks(x, [r["name"] for r in rows], fontsize=8)
  ax.set_ylabel("mean AP (%), validate")
  ax.set_title("Stage-2 candidates on the validate split (best in red)", fontsize=10)
  fig.tight_layout()
  return fig


def run(config: ml_collections.ConfigDict, workdir) -> pathlib.Path:
  """Entry point of `python -m gair_jax.experiments selection`."""
  return Selection(config, workdir).run()
