"""The pose-noise study: every Table II method evaluated under Gaussian pose noise, several seeds per level.

Layout: Table II's runs (`gair_jax.experiments.table2.Table2`: ours in the
workdir root, baselines in `baselines/NAME/train`), then
`pose_noise/METHOD/sigma{S}_seed{K}/eval/` per evaluation (sigma 0 once, as
`sigma0.00_seed{first seed}`: without noise no draw is made and every seed
gives the same inputs), and `pose_noise.md`, `pose_noise.json`,
`pose_noise.png`. An evaluation whose `results.json` exists is skipped.

The same draws for every method: evaluation neither shuffles nor augments, so
a sample's generator depends only on the eval config's `seed` and the
sample's position among the evaluated frames (`gair_jax.data.pipeline`), and
the eval configs of two methods differ only in `eval.checkpoint_dir`. Each
evaluation records a digest of the `agent_to_ego` its model saw; the table
checks that they agree across methods at each (sigma, seed) and that the
labels' digest never changes.

A method whose evaluations are all done is recorded (`gair_jax.experiments.records`,
study `pose_noise`: what the table needs of each evaluation's results) and not
evaluated again, even where its checkpoint is gone; the table is written from
the records of every Table II method that has one, so a baseline trained in a
later session joins the curves of the methods recorded before it.
"""

from __future__ import annotations

import json
import pathlib

from matplotlib.figure import Figure
import ml_collections
import numpy as np
import tqdm

from configs.experiments import table2 as table2_config
from gair_jax.evaluate import evaluate as evaluate_lib
from gair_jax.experiments import figures
from gair_jax.experiments import paper
from gair_jax.experiments import records as records_lib
from gair_jax.experiments import study
from gair_jax.experiments import table2 as table2_lib
from gair_jax.experiments import tables
from gair_jax.experiments.tables import METRICS
from gair_jax.experiments.tables import MODE_LABELS

NAME = "pose_noise"
# What the table needs of an evaluation's results.json, and all its record keeps.
RECORDED_RESULTS = ("ap", "ap_ci95", "bootstrap", "num_frames", "num_gt", "frames", "inputs_sha256")


class PoseNoise(study.Study):
  """The evaluations of the pose-noise study over one workdir; `run()` does the missing ones and the table."""

  name = NAME

  def __init__(self, config: ml_collections.ConfigDict, workdir):
    super().__init__(config, workdir)
    self.table2 = table2_lib.Table2(config, self.workdir)
    self.dir = self.workdir / NAME
    self.sigmas = sorted(float(s) for s in config.sigmas)
    self.seeds = [int(s) for s in config.seeds]
    self.records = records_lib.Records(records_lib.directory(config, self.workdir), NAME)
    self.record_config = records_lib.recorded_config(config)

  def check(self) -> None:
    """Raises ValueError naming the field for an unusable sweep."""
    config = self.config
    where = f"{self.config_file}: field"
    sigmas = [float(s) for s in config.sigmas]
    if not sigmas or min(sigmas) < 0 or len(set(sigmas)) != len(sigmas):
      raise ValueError(f"{where} sigmas is {tuple(config.sigmas)}; expected distinct noise levels >= 0")
    if 0.0 not in sigmas:
      raise ValueError(
        f"{where} sigmas is {tuple(config.sigmas)}; it needs 0 (the clean AP the retention is relative to)"
      )
    if not config.seeds or len(set(int(s) for s in config.seeds)) != len(config.seeds):
      raise ValueError(f"{where} seeds is {tuple(config.seeds)}; expected distinct integers")
    if len(config.require_agents) not in (0, 2):
      raise ValueError(f"{where} require_agents is {tuple(config.require_agents)}; expected () or (vehicles, uavs)")
    unknown = set(config.methods) - set(table2_config.METHODS)
    if unknown or not config.methods:
      raise ValueError(f"{where} methods is {tuple(config.methods)}; expected some of {table2_config.METHODS}")

  def runs(self, methods=None) -> list[tuple[str, float, int]]:
    """``(method, sigma, seed)`` of every evaluation of ``methods`` (default: the config's), method by method."""
    return [
      (method, sigma, seed)
      for method in (self.config.methods if methods is None else methods)
      for sigma in self.sigmas
      for seed in self._seeds_of(sigma)
    ]

  def run_dir(self, method: str, sigma: float, seed: int) -> pathlib.Path:
    if sigma == 0.0:
      seed = self.seeds[0]
    return self.dir / method / f"sigma{sigma:.2f}_seed{seed}"

  def results_path(self, method: str, sigma: float, seed: int) -> pathlib.Path:
    return self.run_dir(method, sigma, seed) / evaluate_lib.EVAL_SUBDIR / "results.json"

  def eval_config(self, method: str, sigma: float, seed: int) -> ml_collections.ConfigDict:
    """Method ``method``'s eval config at ``(sigma, seed)``: Table II's 3 V + 2 U one, noisy poses.

    Two methods' configs differ only in ``eval.checkpoint_dir``.
    """
    c = self.table2.ours.eval_config("v2v2u")
    c.eval.checkpoint_dir = str(self.table2.checkpoint_dir(method))
    c.eval.require_agents = tuple(int(n) for n in self.config.require_agents)
    c.eval.num_plot_frames = 0
    c.data.pose_noise_pos_std = float(sigma)
    c.data.pose_noise_yaw_std = float(sigma)
    c.seed = int(seed)
    return c

  def recorded(self, method: str) -> dict | None:
    """``method``'s recorded results per ``(method, sigma, seed)``; None if it has no record."""
    payload = self.records.get(method, self.record_config)
    if payload is None:
      return None
    return {(method, float(e["sigma"]), int(e["seed"])): e["results"] for e in payload["evaluations"]}

  def dataset(self) -> dict:
    """The one data identity of the recorded methods (`records.same_dataset`: ValueError naming two that differ)."""
    return records_lib.same_dataset([self.records.read(m, self.record_config) for m in self.methods()])

  def run_missing(self) -> None:
    """Method by method: trains / evaluates its Table II run where unfinished, runs its missing evaluations
    and records it. A method is recorded before the next one trains, so a stop during a later training
    keeps the curves of those before it."""
    for method in self.config.methods:
      if self.recorded(method) is not None:
        print(f"[{NAME}] {method}: recorded in {self.records.path(method)}, skipped", flush=True)
        continue
      self.table2.run([method])
      self.table2.trained_checkpoint(method, NAME, self.records.path(method))
      todo = [r for r in self.runs([method]) if not self.results_path(*r).exists()]
      print(
        f"[{NAME}] {method}: {len(self.runs([method])) - len(todo)} evaluations done, {len(todo)} to run", flush=True
      )
      for _, sigma, seed in tqdm.tqdm(todo, desc=f"[{NAME}] {method}", unit="eval"):
        evaluate_lib.evaluate(self.eval_config(method, sigma, seed), self.run_dir(method, sigma, seed))
      evaluations = []
      for _, sigma, seed in self.runs([method]):
        results = json.loads(self.results_path(method, sigma, seed).read_text())
        evaluations.append({"sigma": sigma, "seed": seed, "results": {k: results[k] for k in RECORDED_RESULTS}})
      self.records.put(method, self.record_config, {"evaluations": evaluations}, self.table2.dataset())

  def methods(self) -> list[str]:
    """The Table II methods with a record, in the table's order (ours first)."""
    methods = [m for m in table2_config.METHODS if self.records.path(m).exists()]
    if "opencood_air" not in methods:
      raise ValueError(
        f"[{NAME}] the study compares every method to 'opencood_air', which has no record in "
        f"{self.records.path('opencood_air')}; run it with 'opencood_air' in config.methods"
      )
    return methods

  def rows(self) -> dict[tuple[str, float, int], dict]:
    """Every recorded method's results per ``(method, sigma, seed)``, all of one dataset (`dataset`)."""
    self.dataset()
    results = {}
    for method in self.methods():
      recorded = self.recorded(method)
      missing = set(self.runs([method])) - set(recorded)
      if missing:
        raise ValueError(f"{self.records.path(method)}: no evaluation at (method, sigma, seed) {sorted(missing)}")
      results.update({r: recorded[r] for r in self.runs([method])})
    return results

  def checks(self, results: dict[tuple[str, float, int], dict]) -> dict:
    """The study's invariants from the recorded digests; RuntimeError where one fails.

    Same noisy ``agent_to_ego`` for every method at each (sigma, seed);
    different ones for different seeds at sigma > 0; the same frames and
    labels everywhere.
    """
    poses: dict[tuple[float, int], set] = {}
    for (_, sigma, seed), r in results.items():
      poses.setdefault((sigma, seed), set()).add(r["inputs_sha256"]["agent_to_ego"])
    shared = [key for key, digests in poses.items() if len(digests) != 1]
    if shared:
      raise RuntimeError(f"[{NAME}] the methods saw different noisy poses at (sigma, seed) = {shared}")
    labels = {(tuple(r["frames"]["examples"]), r["inputs_sha256"]["gt_boxes"]) for r in results.values()}
    if len(labels) != 1:
      raise RuntimeError(f"[{NAME}] the evaluations differ in frames or labels; delete {self.dir} and run again")
    per_sigma = {}
    for (sigma, _), digests in poses.items():
      per_sigma.setdefault(sigma, set()).update(digests)
    seeds_differ = all(len(per_sigma[s]) == len(self.seeds) for s in self.sigmas if s > 0)
    return {
      "same_poses_for_every_method": True,
      "seeds_give_different_poses": seeds_differ,
      "same_frames_and_labels": True,
    }

  def summary(self, results: dict[tuple[str, float, int], dict]) -> dict:
    """Mean and sample std over seeds of every AP, per method and sigma, and the % retained at the top sigma."""
    methods = {}
    top = self.sigmas[-1]
    for method in dict.fromkeys(m for m, _, _ in results):
      curves = {}
      for mode, threshold in METRICS:
        key = f"{mode}@{threshold}"
        values = {
          sigma: [100.0 * results[(method, sigma, seed)]["ap"][mode][threshold] for seed in self._seeds_of(sigma)]
          for sigma in self.sigmas
        }
        clean = values[0.0][0]
        retained = 100.0 * float(np.mean(values[top])) / clean if clean > 0 else None
        intervals = {
          sigma: [results[(method, sigma, seed)].get("ap_ci95") for seed in self._seeds_of(sigma)]
          for sigma in self.sigmas
        }
        curves[key] = {
          "sigma": self.sigmas,
          "mean": [float(np.mean(values[s])) for s in self.sigmas],
          "std": [float(np.std(values[s], ddof=1)) if len(values[s]) > 1 else 0.0 for s in self.sigmas],
          "per_seed": [values[s] for s in self.sigmas],
          # One evaluation's 95 % interval in %, its two ends averaged over the seeds (None without intervals).
          "ci95": [
            None
            if None in intervals[s]
            else [float(np.mean([100.0 * i[mode][threshold][end] for i in intervals[s]])) for end in (0, 1)]
            for s in self.sigmas
          ],
          "retained_percent": retained,
        }
      methods[method] = {"label": paper.label(method), "curves": curves}
    return methods

  def _seeds_of(self, sigma: float) -> list[int]:
    return self.seeds[:1] if sigma == 0.0 else self.seeds

  def report(self, results: dict[tuple[str, float, int], dict]) -> study.Report:
    """pose_noise.md (a table per metric, the paper's statements), pose_noise.json and the curves."""
    checks = self.checks(results)
    methods = self.summary(results)
    first = next(iter(results.values()))
    statements = claims(methods, self.sigmas)
    data = {
      "config": self.config_name,
      "sigmas": self.sigmas,
      "seeds": self.seeds,
      "frames": first["frames"],
      "num_frames": first["num_frames"],
      "num_gt": first["num_gt"],
      "dataset": self.dataset(),
      "checks": checks,
      "methods": methods,
      "claims": statements,
      "paper": {"retained_percent_at_0.6": f"> {paper.POSE_NOISE_RETAINED_PERCENT:g}", "ours_best": True},
    }
    return study.Report(self.markdown(data), data, curves_figure(methods, self.seeds))

  def markdown(self, data: dict) -> str:
    """pose_noise.md: one table per metric (rows method, columns sigma), retention, the paper's statements."""
    frames, top = data["frames"], self.sigmas[-1]
    v_req, u_req = (list(self.config.require_agents) or [None, None])[:2]
    frame_text = (
      f"the {frames['qualifying']} of {frames['with_vehicle_ego']} test frames whose default ego has at least "
      f"{v_req} vehicles and {u_req} UAVs in range"
      if frames["require_agents"]
      else f"{frames['with_vehicle_ego']} test frames"
    )
    if frames["evaluated"] < frames["qualifying"]:
      frame_text += f", the first {frames['evaluated']} evaluated"
    same = (
      "verified from the digests of the poses each model saw"
      if len(data["methods"]) > 1
      else "nothing to compare (one method)"
    )
    lines = [
      "# Robustness to pose errors (gair_jax)",
      "",
      f"Config `{data['config']}`; synthetic preset `{self.config.ours.preset}`; every method (Table II's runs) "
      f"with 3 V + 2 U on {frame_text}: {data['num_frames']} frames, {data['num_gt']} GT boxes, the same for "
      "every evaluation. Noise N(0, σ²) on x and y (m) and on yaw (°) of every collaborator's pose the model "
      "sees (the ego's own pose and the labels stay clean), σ the same number for both as in the paper; "
      f"seeds {self.seeds} (σ = 0: one evaluation, nothing is drawn). The same draws for every method at a "
      f"given (σ, seed): {same}; seeds give different draws: "
      f"{'yes' if data['checks']['seeds_give_different_poses'] else 'NO'}. Data "
      f"{records_lib.describe_dataset(data['dataset'])}. AP in %, mean ± sample std over the seeds, VOC "
      "all-point, global sort; [low, high]: one evaluation's 95 % interval from a bootstrap over the split's "
      "scenarios (what the frames alone move an AP), its ends averaged over the seeds.",
      "",
    ]
    columns = ["method", *(f"σ = {s:g}" for s in self.sigmas), f"retained at σ = {top:g}"]
    for mode, threshold in METRICS:
      key = f"{mode}@{threshold}"
      table_rows = []
      for entry in data["methods"].values():
        curve = entry["curves"][key]
        cells = [
          (f"{m:.1f}" if s == 0.0 else f"{m:.1f} ± {d:.1f}") + ("" if ci is None else f" [{ci[0]:.1f}, {ci[1]:.1f}]")
          for s, m, d, ci in zip(self.sigmas, curve["mean"], curve["std"], curve["ci95"])
        ]
        retained = "n/a (AP 0 at σ = 0)" if curve["retained_percent"] is None else f"{curve['retained_percent']:.0f} %"
        table_rows.append([entry["label"], *cells, retained])
      lines += [f"## {tables.metric_label(mode, threshold)}", "", *tables.table(columns, table_rows), ""]
    lines += ["## The paper's statements, on ours", ""]
    lines += tables.table(
      ["statement", "metric", "ours", "paper", "holds"],
      [[c["claim"], c["metric"], c["ours"], c["paper"], "yes" if c["holds"] else "no"] for c in data["claims"]],
    )
    lines += ["", f"![AP vs pose noise]({NAME}.png)", ""]
    return "\n".join(lines)


def claims(methods: dict, sigmas: list[float]) -> list[dict]:
  """The paper's two statements checked on ours: > 90 % retained at the top sigma; above every baseline."""
  out = []
  ours = methods["opencood_air"]["curves"]
  baselines = [m for m in methods if m != "opencood_air"]
  for key in ("bev@0.7", "3d@0.7", "bev@0.5", "3d@0.5"):
    mode, threshold = key.split("@")
    metric = f"{MODE_LABELS[mode]} AP@{threshold}"
    retained = ours[key]["retained_percent"]
    out.append(
      {
        "claim": f"ours keeps over {paper.POSE_NOISE_RETAINED_PERCENT:g} % of its AP at σ = {sigmas[-1]:g}",
        "metric": metric,
        "ours": "n/a" if retained is None else f"{retained:.0f} %",
        "paper": f"> {paper.POSE_NOISE_RETAINED_PERCENT:g} % (AP@0.7)",
        "holds": retained is not None and retained > paper.POSE_NOISE_RETAINED_PERCENT,
      }
    )
    if baselines:
      beaten = {}
      for b in baselines:
        for s, mine, theirs in zip(sigmas, ours[key]["mean"], methods[b]["curves"][key]["mean"]):
          if not mine > theirs:
            beaten.setdefault(methods[b]["label"], []).append(f"{s:g}")
      out.append(
        {
          "claim": "ours above every baseline at every σ (means)",
          "metric": metric,
          "ours": "yes"
          if not beaten
          else "not above " + "; ".join(f"{label} at σ = {', '.join(at)}" for label, at in beaten.items()),
          "paper": "yes",
          "holds": not beaten,
        }
      )
  return out


def curves_figure(methods: dict, seeds: list[int]) -> Figure:
  """BEV and 3D AP@0.5 / @0.7 against sigma, one line per method, the seeds' mean ± std as a band."""
  fig = figures.figure(11, 8)
  for i, (mode, threshold) in enumerate(METRICS):
    ax = fig.add_subplot(2, 2, i + 1)
    for method, entry in methods.items():
      curve = entry["curves"][f"{mode}@{threshold}"]
      sigma, mean, std = (np.asarray(curve[k], float) for k in ("sigma", "mean", "std"))
      ours = method == "opencood_air"
      width = 2.2 if ours else 1.2
      figures.line_with_band(ax, sigma, mean, mean - std, mean + std, linewidth=width, label=entry["label"])
    title = f"{MODE_LABELS[mode]} AP@{threshold}"
    figures.ap_axes(ax, "σ (m on x, y; ° on yaw)", title, legend_fontsize=8 if i == 0 else None)
  fig.suptitle(f"AP vs pose noise (3 V + 2 U; bands: mean ± std over seeds {seeds}; ours: synthetic data)")
  fig.tight_layout()
  return fig


def run(config: ml_collections.ConfigDict, workdir) -> pathlib.Path:
  """Entry point of `python -m gair_jax.experiments pose_noise`."""
  return PoseNoise(config, workdir).run()
