r"""Evaluates a checkpoint on a split: BEV and 3D AP tables, PR curves and BEV plots.

  python -m gair_jax.evaluate --config configs/eval.py[:tiny] --workdir DIR \
      [--config.eval.checkpoint_dir=OTHER_WORKDIR] [--config.data.max_uavs=0] \
      [--config.eval.require_agents='(3, 2)' --config.eval.senders='(1, 1)'] ...

Runs the model of `eval.checkpoint_dir` (default DIR; a merged model or any
stage's checkpoint; with `eval.checkpoint = 'best'`, the default, the run's best
model by its validation while training where it kept one, `DIR/best`) on `eval.split` with the config's agent combination (ego =
each frame's default ego, the first vehicle in OpenCOOD's order as
`gair_jax.agents.default_ego` picks it; collaborators within
`data.comm_range`, at most `data.max_vehicles` / `data.max_uavs`) and pose
noise, post-processes (`gair_jax.evaluate.postprocess`) and computes AP at
`eval.iou_thresholds` with `gair_jax.evaluate.metrics` for BEV (2D) and 3D IoU:
of all labels, of the labels seen by a vehicle of the team and of those
seen only by its UAVs, and of the labels along the ego's axes and of those at
an angle to them (`gair_jax.evaluate.matches.SUBSETS`), each with a 95 %
interval from `eval.bootstrap_samples` resamples of the split's scenarios
(`gair_jax.evaluate.bootstrap`; docs/evaluation.md).

Two options fix the frames and boxes while the team changes (Table III):
`eval.require_agents = (V, U)` keeps only the frames whose ego has at least V
vehicles (itself counted) and U UAVs within `data.comm_range`
(`select_frames`); `eval.senders = (v, u)` lets only the first v vehicle and u
UAV slots of each sample send features (`mask_senders`), the other agents
staying in the batch, masked out: they still define the labels (boxes visible
to any agent of the sample) and the batch shapes, so one compile serves every
team. `v = 0` keeps the ego vehicle's frame but none of its features.

Writes into DIR/eval/: `results.json` (all numbers as fractions in [0, 1],
plus the agent combination, noise, split, frame count and checkpoint step),
`results.md` (the tables, in percent; `shapely_check`: the jnp IoU of every pair of the
first `eval.shapely_check_frames` frames against Shapely's, an error past 1e-4,
`gair_jax.evaluate.shapely_check`), `matches.npz` (every detection's match
and every label's visibility, `gair_jax.evaluate.matches.MatchSet`: what a
later paired comparison with another method needs), with `eval.save_predictions`
`predictions/frame_<i>.npz` (each frame's boxes and scores in the ego frame, its
labels and the ego pose: `gair_jax.evaluate.predictions`), `pr_curves.png` and, for the first
`eval.num_plot_frames` frames, `frame_<i>_bev.png` (predictions with scores vs
ground truth, agents drawn) and `frame_<i>_camera.png` (the ego's front camera
with both box sets projected).
"""

from __future__ import annotations

import functools
import hashlib
import json
import pathlib
import shutil
import sys
from typing import Any
import warnings

from absl import app
from absl import flags
from absl import logging
import jax
import ml_collections
from ml_collections import config_flags
import numpy as np
import tqdm

from gair_jax import agents
from gair_jax import checkpoint
from gair_jax import geometry
from gair_jax import models
from gair_jax import xla_options
from gair_jax.data import augment
from gair_jax.data import pipeline
from gair_jax.evaluate import bootstrap
from gair_jax.evaluate import matches
from gair_jax.evaluate import plots
from gair_jax.evaluate import postprocess
from gair_jax.evaluate import predictions
from gair_jax.evaluate import shapely_check

EVAL_SUBDIR = "eval"
# Model output of a fusion that sends part of each map (Where2comm): ``(B,)`` values one collaborator sends.
SENT_VALUES = "sent_values"
MODE_NAMES = {"bev": "BEV (2D)", "3d": "3D"}
# results.md's tables of label subsets: the results.json record -> its heading; each subset's row label.
SUBSET_TABLES = {"visibility": "By who sees the object", "heading": "By heading in the ego frame"}
SUBSET_LABELS = {
  "vehicle_seen": "seen by a vehicle",
  "uav_only": "seen only by a UAV",
  "aligned": f"within {geometry.OFF_GRID_DEG:g}° of the ego's axes",
  "angled": f"{geometry.OFF_GRID_DEG:g}° or more off the axes",
}
TRAIN_COMMANDS = (
  "python -m gair_jax.train --config configs/stage1.py --workdir DIR (a stage-1 model), or for "
  "the merged ground-air model also configs/stage2.py and "
  "python -m gair_jax.merge --stage1 S1 --stage2 S2 --out DIR"
)


def _load_checkpoint(checkpoint_dir):
  """``(run config, variables, step)`` of a workdir; FileNotFoundError naming the training command."""
  try:
    variables, run_config, step = checkpoint.load_variables(checkpoint_dir)
  except FileNotFoundError as e:
    raise FileNotFoundError(
      f"{e}: no model to evaluate in {checkpoint_dir}. Train one with {TRAIN_COMMANDS}, "
      "or point --config.eval.checkpoint_dir at a workdir that has one."
    ) from e
  if "model" not in run_config:
    raise ValueError(f"{checkpoint_dir}: the checkpoint config has no model section")
  return run_config, variables, int(step)


def _check_matches_training(config, run_config, checkpoint_dir) -> None:
  """Warns where the eval config's range or image sizes differ from those the model was trained with."""
  fields = [("lidar_range", config.lidar_range, run_config.get("lidar_range"))]
  fields += [
    (f"data.{name}", config.data[name], run_config.get("data", {}).get(name))
    for name in ("veh_final_dim", "uav_final_dim")
  ]
  for name, value, trained in fields:
    if trained is not None and tuple(value) != tuple(trained):
      warnings.warn(
        f"config field {name} is {tuple(value)}, but the model in {checkpoint_dir} was trained with {tuple(trained)}",
        stacklevel=3,
      )


def model_at_send_threshold(model_config, threshold: float | None, checkpoint_dir) -> ml_collections.ConfigDict:
  """The checkpoint's model config with its fusion's send ``threshold`` replaced (`eval.send_threshold`).

  Raises ValueError, naming the field and the checkpoint, for a fusion that sends whole maps.
  """
  if threshold is None:
    return model_config
  fusion = model_config.fusion
  if "threshold" not in fusion:
    raise ValueError(
      f"config field eval.send_threshold is {threshold}, but the model in {checkpoint_dir} (fusion "
      f"{fusion.name!r}) sends whole maps; only a fusion with a 'threshold' (where2comm) selects what it sends"
    )
  model_config = ml_collections.ConfigDict(model_config.to_dict())
  model_config.fusion.threshold = float(threshold)
  return model_config


@functools.lru_cache(maxsize=4)
def _detector(model_config_json: str, settings: postprocess.PostprocessSettings, xla_optimizations: bool = True):
  """Jitted ``(variables, batch) -> detections`` of a model config (cached, so repeated runs share compiles).

  Without `xla_optimizations` it is compiled with `xla_options.RUN_ONCE_COMPILER_OPTIONS`.
  """
  model_config = checkpoint.config_from_json(json.loads(model_config_json))
  model = models.build_model(model_config)
  anchors = models.anchors.make_anchors(model_config)

  @functools.partial(jax.jit, compiler_options=xla_options.compiler_options(xla_optimizations))
  def detect(variables, batch):
    outputs = model.apply(variables, batch, train=False)
    detections = postprocess.postprocess(outputs, anchors, settings)
    if SENT_VALUES in outputs:
      detections[SENT_VALUES] = outputs[SENT_VALUES]
    return detections

  return detect


def detector_for(model_config, settings: postprocess.PostprocessSettings, xla_optimizations: bool = True):
  """The cached jitted detector of `model_config` (training's validation and `evaluate` share its compile)."""
  return _detector(json.dumps(checkpoint.config_to_json(model_config), sort_keys=True), settings, xla_optimizations)


def detected_frame(detections: dict[str, np.ndarray], batch: dict[str, np.ndarray], i: int) -> dict[str, np.ndarray]:
  """Sample ``i``'s kept detections (``pred_boxes (N, 7)``, ``pred_scores (N,)``), labels (``gt_boxes (M, 7)``)
  and label visibility (`matches.VISIBILITY_FIELDS`, ``(M,)``), boxes in the ego frame."""
  keep = detections["mask"][i]
  labels = batch["gt_mask"][i]
  return {
    "pred_boxes": detections["boxes"][i][keep],
    "pred_scores": detections["scores"][i][keep],
    "gt_boxes": batch["gt_boxes"][i][labels],
    **{field: batch[field][i][labels] for field in matches.VISIBILITY_FIELDS},
  }


def select_frames(config: ml_collections.ConfigDict, source) -> tuple[np.ndarray, dict[str, Any]]:
  """The ``(example, ego)`` pairs to evaluate, in file order, and how they were chosen.

  Every frame's default ego (a vehicle, `gair_jax.agents.default_ego`); with
  ``eval.require_agents = (V, U)`` only the frames whose ego has at least V
  vehicles (itself counted) and U UAVs within ``data.comm_range``; then the
  first ``eval.max_frames`` (0 = all).

  Returns:
    ``(index (F, 2) int64, record)``; the record (``results['frames']``) holds
    the counts ``in_split``, ``with_vehicle_ego``, ``qualifying`` (after the
    agent requirement), ``evaluated``, the ``require_agents`` used (``[]`` for
    none) and the evaluated ``examples`` (indices into the split).

  Raises:
    ValueError: ``eval.require_agents`` is not ``()`` or two counts >= 0, or
      no frame is left.
  """
  index = pipeline.build_index(source, "vehicle", False)
  with_ego = len(index)
  require = tuple(int(n) for n in config.eval.require_agents)
  if require and (len(require) != 2 or min(require) < 0):
    raise ValueError(
      f"config field eval.require_agents is {tuple(config.eval.require_agents)}; expected () or "
      "(vehicles, uavs), counts >= 0, the ego counted among the vehicles"
    )
  if require:
    index = pipeline.require_agents(source, index, float(config.data.comm_range), *require)
  qualifying = len(index)
  if int(config.eval.max_frames):
    index = index[: int(config.eval.max_frames)]
  if not len(index):
    reason = (
      f"with at least {require[0]} vehicles and {require[1]} UAVs within data.comm_range="
      f"{config.data.comm_range} m of the ego (config field eval.require_agents)"
      if require and with_ego
      else "with a vehicle ego"
    )
    raise ValueError(f"split {config.eval.split!r} of {config.data.data_dir} has no frame {reason}")
  record = {
    "in_split": len(source),
    "with_vehicle_ego": with_ego,
    "require_agents": list(require),
    "qualifying": qualifying,
    "evaluated": len(index),
    "examples": [int(i) for i in index[:, 0]],
  }
  return index, record


def senders(config: ml_collections.ConfigDict) -> tuple[int, int]:
  """``(vehicles, uavs)`` whose features the model gets: ``eval.senders``, or every slot when it is ``()``.

  Raises:
    ValueError: naming ``eval.senders``, for counts outside ``[0, data.max_*]``
      or no sender at all.
  """
  slots = (int(config.data.max_vehicles), int(config.data.max_uavs))
  chosen = tuple(int(n) for n in config.eval.senders) or slots
  if len(chosen) != 2 or not all(0 <= n <= m for n, m in zip(chosen, slots)) or sum(chosen) == 0:
    raise ValueError(
      f"config field eval.senders is {tuple(config.eval.senders)}; expected () or (vehicles, uavs) with "
      f"0 <= vehicles <= data.max_vehicles={slots[0]}, 0 <= uavs <= data.max_uavs={slots[1]} and one sender at least"
    )
  return chosen


def mask_senders(batch: dict[str, np.ndarray], vehicles: int, uavs: int) -> dict[str, np.ndarray]:
  """``batch`` with only the first ``vehicles`` vehicle and ``uavs`` UAV slots sending features.

  The other slots stay: their mask turns False and their images zero, so the
  fusion ignores them (a masked slot is a removed one), while the labels they
  helped select and the batch shapes stay. With ``vehicles = 0`` slot 0 is
  still the ego's frame (its identity ``agent_to_ego``, into which the fusion
  warps), without its features.
  """
  out = dict(batch)
  for group, count in (("veh", vehicles), ("uav", uavs)):
    if batch[f"{group}_mask"].shape[1] <= count:
      continue
    mask = np.array(batch[f"{group}_mask"])
    mask[:, count:] = False
    images = np.array(batch[f"{group}_images"])
    images[:, count:] = 0.0
    out[f"{group}_mask"], out[f"{group}_images"] = mask, images
  return out


def eval_dataset(config: ml_collections.ConfigDict, source, index: np.ndarray):
  """``(batch size, grain dataset)`` of the ``index`` samples as `evaluate` reads them (before `mask_senders`).

  No augmentation and no shuffle, so ``config.seed`` only seeds the pose
  noise: each sample's generator comes from the seed and the sample's position
  in ``index`` (`gair_jax.data.pipeline`), whatever model is evaluated.
  """
  data_config = config.data.copy_and_resolve_references()
  data_config.batch_size = int(config.eval.batch_size)
  data_config.ego_kind = "vehicle"
  dataset = pipeline.dataset_from_source(
    source,
    data_config,
    seed=config.seed,
    train=False,
    lidar_range=config.lidar_range,
    process_index=0,
    process_count=1,
    index=index,
  )
  return data_config.batch_size, dataset


def _update_digests(digests: dict, batch: dict[str, np.ndarray]) -> None:
  """Feeds a batch's ``{g}_agent_to_ego`` (noisy, as the model sees them) and labels into ``digests``."""
  for group in agents.GROUPS.values():
    digests["agent_to_ego"].update(np.ascontiguousarray(batch[f"{group}_agent_to_ego"], np.float32).tobytes())
  boxes = np.where(batch["gt_mask"][..., None], batch["gt_boxes"], 0.0)
  digests["gt_boxes"].update(np.ascontiguousarray(boxes, np.float32).tobytes())


def pad_batch(batch: dict[str, np.ndarray], batch_size: int) -> tuple[dict[str, np.ndarray], int]:
  """Pads a short last batch to ``batch_size`` by repeating its last sample; returns it and the real count."""
  count = len(batch["gt_mask"])
  if count == batch_size:
    return batch, count
  padded = {k: np.concatenate([v, np.repeat(v[-1:], batch_size - count, axis=0)]) for k, v in batch.items()}
  return padded, count


def _camera_view(batch, index: int):
  """The ego's front camera of sample ``index``: ``(uint8 image, intrinsic, cam_to_ego)``, or None.

  The batch image is the eval-transformed one, so its camera matrix is the raw
  intrinsic followed by the pixel map ``post_rot, post_trans``.
  """
  group = agents.GROUPS[int(batch["ego_kind"][index])]
  if batch[f"{group}_images"].shape[1] == 0 or not batch[f"{group}_mask"][index, 0]:
    return None
  image = batch[f"{group}_images"][index, 0, 0] * augment.IMAGENET_STD + augment.IMAGENET_MEAN
  pixel_map = np.eye(3)
  pixel_map[:2, :2] = batch[f"{group}_post_rot"][index, 0, 0, :2, :2]
  pixel_map[:2, 2] = batch[f"{group}_post_trans"][index, 0, 0, :2]
  intrinsic = pixel_map @ batch[f"{group}_intrinsics"][index, 0, 0]
  return (
    np.clip(image * 255.0, 0, 255).astype(np.uint8),
    intrinsic,
    batch[f"{group}_cam_to_agent"][index, 0, 0].astype(np.float64),
  )


def agents_in_ego(batch, index: int):
  """Clean positions ``(N, 3)`` in the ego frame, kinds ``(N,)`` and ids ``(N,)`` of a sample's agents."""
  ego_pose = batch["ego_pose"][index]
  positions, kinds, ids = [], [], []
  for kind, group in agents.GROUPS.items():
    for slot in np.flatnonzero(batch[f"{group}_mask"][index]):
      positions.append(geometry.relative_transform(batch[f"{group}_pose"][index, slot], ego_pose)[:3, 3])
      kinds.append(kind)
      ids.append(int(batch[f"{group}_ids"][index, slot]))
  return np.reshape(positions, (-1, 3)), np.asarray(kinds, np.int32), np.asarray(ids)


def _plot_frame(eval_dir, number, frame, view, agents, bev_range) -> list[str]:
  """Writes the BEV and camera plots of one frame; returns their file names."""
  title = f"frame {number}: {len(frame['pred_boxes'])} predictions, {len(frame['gt_boxes'])} GT"
  bev = plots.bev_detections_figure(
    frame["pred_boxes"], frame["pred_scores"], frame["gt_boxes"], bev_range, *agents, title=title
  )
  names = [plots.save_figure(bev, eval_dir / f"frame_{number}_bev.png").name]
  if view is not None:
    image, intrinsic, cam_to_ego = view
    camera = plots.camera_detections_figure(
      image,
      frame["pred_boxes"],
      frame["pred_scores"],
      frame["gt_boxes"],
      cam_to_ego,
      intrinsic,
      title=f"frame {number}: ego front camera",
    )
    names.append(plots.save_figure(camera, eval_dir / f"frame_{number}_camera.png").name)
  return names


def check_bootstrap(config: ml_collections.ConfigDict) -> int:
  """``eval.bootstrap_samples``, checked: >= 0, and 0 unless the ranking is global (``eval.global_sort``)."""
  samples = int(config.eval.get("bootstrap_samples", 0))
  if samples < 0:
    raise ValueError(f"config field eval.bootstrap_samples is {samples}; expected 0 (no intervals) or more")
  if samples and not config.eval.global_sort:
    raise ValueError(
      f"config field eval.bootstrap_samples is {samples}, but eval.global_sort is False: a scenario resample "
      "of a per-frame ranking depends on the order of the drawn frames; set eval.bootstrap_samples=0 or "
      "eval.global_sort=True"
    )
  return samples


def subsets_record(match_set: matches.MatchSet, subsets, thresholds, sort: str) -> dict[str, Any]:
  """``results['visibility']`` or ``results['heading']`` without intervals: labels and AP of each subset.

  ``{'num_gt': {subset: count}, 'ap': {subset: {mode: {str(threshold): AP}}}}`` for ``subsets``
  (`gair_jax.evaluate.matches.VISIBILITY_SUBSETS` or ``HEADING_SUBSETS``); AP is None for a subset without labels.
  """
  num_gt = {s: int(match_set.num_gt_per_frame(s).sum()) for s in subsets}
  return {
    "num_gt": num_gt,
    "ap": {
      s: {
        mode: {str(t): float(match_set.curve(mode, t, s, sort).ap) if num_gt[s] else None for t in thresholds}
        for mode in MODE_NAMES
      }
      for s in subsets
    },
  }


def _senders_note(results: dict[str, Any]) -> str:
  """What `format_table` adds for `eval.senders` and `eval.require_agents` (nothing when unused)."""
  team, frames = results["agents"], results.get("frames", {})
  note = ""
  if team.get("senders", [team["max_vehicles"], team["max_uavs"]]) != [team["max_vehicles"], team["max_uavs"]]:
    vehicles, uavs = team["senders"]
    note += f", of which {vehicles} vehicles + {uavs} UAVs send features"
  if frames.get("require_agents"):
    vehicles, uavs = frames["require_agents"]
    note += (
      f"; frames whose ego has >= {vehicles} vehicles + {uavs} UAVs within {team['comm_range_m']} m: "
      f"{frames['qualifying']} of {frames['with_vehicle_ego']}"
    )
  return note


def _percent(value: float) -> str:
  return f"{100.0 * value:.2f}"


def _ap_cells(ap: dict[str, float], intervals: dict[str, list[float]] | None, thresholds) -> str:
  """One table row's AP cells, in percent, each with its interval when there is one."""
  cells = []
  for t in thresholds:
    if ap[str(t)] is None:
      cells.append("–")
      continue
    cell = _percent(ap[str(t)])
    if intervals is not None:
      low, high = intervals[str(t)]
      cell += f" [{_percent(low)}, {_percent(high)}]"
    cells.append(cell)
  return " | ".join(cells)


def _intervals_note(results: dict[str, Any]) -> str:
  boot = results.get("bootstrap", {})
  if not boot.get("samples"):
    return "No intervals (eval.bootstrap_samples = 0)."
  note = (
    f"[low, high]: {100 * boot['confidence']:.0f} % interval from {boot['samples']} resamples of the "
    f"split's {boot['num_scenarios']} scenario(s) (seed {boot['seed']})."
  )
  if boot["num_scenarios"] < 2:
    note += " With one scenario there is nothing to resample: the intervals have zero width and say nothing."
  return note


def communication(sent_values: list[float], send_threshold: float) -> dict[str, float]:
  """What one collaborator sends per frame, from a fusion's per-frame ``sent_values`` (float32 bytes = 4 x values)
  at its ``send_threshold``."""
  values = float(np.mean(sent_values))
  return {
    "values_per_agent": values,
    "bytes_per_agent_float32": 4.0 * values,
    "frames": len(sent_values),
    "send_threshold": send_threshold,
  }


def format_table(results: dict[str, Any]) -> str:
  """The AP table of ``results`` as markdown (percent)."""
  thresholds = results["iou_thresholds"]
  team, noise = results["agents"], results["pose_noise"]
  lines = [
    f"Split `{results['split']}`, {results['num_frames']} frames, {results['num_gt']} GT boxes, "
    f"{results['num_detections']} detections; checkpoint step {results['checkpoint']['step']}; "
    f"agents: up to {team['max_vehicles']} vehicles + {team['max_uavs']} UAVs (ego: first vehicle)"
    + _senders_note(results)
    + "; "
    f"pose noise σp = {noise['pos_std_m']} m, σr = {noise['yaw_std_deg']}°; "
    f"{results['sort']} sort.",
    "",
    "| IoU | " + " | ".join(f"AP@{t}" for t in thresholds) + " |",
    "|---|" + "---|" * len(thresholds),
  ]
  intervals = results.get("ap_ci95")
  for mode, name in MODE_NAMES.items():
    lines.append(f"| {name} | " + _ap_cells(results["ap"][mode], intervals and intervals[mode], thresholds) + " |")
  for record, title in SUBSET_TABLES.items():
    if record not in results:
      continue
    part = results[record]
    lines += [
      "",
      f"{title} (a detection matched to a label of the other group is left out):",
      "",
      "| labels | GT | IoU | " + " | ".join(f"AP@{t}" for t in thresholds) + " |",
      "|---|---|---|" + "---|" * len(thresholds),
    ]
    for subset in part["num_gt"]:
      for mode, name in MODE_NAMES.items():
        bounds = (part.get("ap_ci95", {}).get(subset) or {}).get(mode)
        row = _ap_cells(part["ap"][subset][mode], bounds, thresholds)
        lines.append(f"| {SUBSET_LABELS[subset]} | {part['num_gt'][subset]} | {name} | {row} |")
  lines += ["", _intervals_note(results)]
  if "communication" in results:
    sent = results["communication"]
    lines += ["", f"Each collaborator sent {sent['bytes_per_agent_float32']:,.0f} bytes a frame (float32, mean)."]
  return "\n".join(lines) + "\n"


def evaluate(config: ml_collections.ConfigDict, workdir) -> dict[str, Any]:
  """Runs the evaluation described in the module docstring.

  Args:
    config: an eval config (`configs/eval.py`).
    workdir: output folder (results go to ``workdir/eval/``) and the default
      checkpoint folder.

  Returns:
    The ``results.json`` dict: ``ap`` = ``{'bev' | '3d': {str(threshold): AP}}``
    (fractions); with ``eval.bootstrap_samples`` > 0 ``ap_ci95`` (the same
    keys, ``[low, high]``) and ``bootstrap`` (samples, seed, unit, scenario
    count, confidence; ``{'samples': 0}`` without); ``visibility`` and
    ``heading`` (`subsets_record`: ``num_gt`` and ``ap`` of the ``vehicle_seen``
    and ``uav_only`` labels, of the ``aligned`` and ``angled`` ones, and their
    ``ap_ci95``); ``matches`` (the file name of
    the saved `gair_jax.evaluate.matches.MatchSet`); ``split``, ``num_frames``, ``num_gt``, ``num_detections``,
    ``agents`` (with the ``senders``), ``frames`` (`select_frames`' record),
    ``pose_noise``, ``seed`` (the noise's), ``inputs_sha256`` (digests of the
    ``agent_to_ego`` the model saw and of the labels: equal digests, equal
    inputs), ``sort``, ``checkpoint`` (``dir``, ``step``), ``postprocess``
    settings and ``plots`` (file names under ``eval/``); with a fusion that
    sends part of each map (``sent_values`` in its outputs: Where2comm),
    ``communication`` (`communication`: the mean over frames of what one
    present collaborator sends).

  Raises:
    FileNotFoundError: no checkpoint or no dataset, naming the command that
      makes it.
    ValueError: no frame to evaluate, or a bad ``eval.require_agents`` /
      ``eval.senders`` / ``eval.bootstrap_samples``.
    RuntimeError: in a multi-process (multi-host) JAX run; evaluation runs
      in one process.
  """
  if jax.process_count() > 1:
    raise RuntimeError(
      f"evaluation runs in one process, but this is process {jax.process_index()} of {jax.process_count()} "
      "(jax.distributed is initialized). Evaluate the multi-host run's checkpoint on one machine: "
      "python -m gair_jax.evaluate --config configs/eval.py --workdir DIR "
      "--config.eval.checkpoint_dir=TRAIN_WORKDIR (docs/multihost.md)"
    )
  if config.data.source != "tfds":
    raise ValueError(
      f"config.data.source is {config.data.source!r}; evaluation reads the TFDS split of data.data_dir ('tfds')"
    )
  workdir = pathlib.Path(workdir)
  checkpoint_choice = str(config.eval.get("checkpoint", "best"))
  checkpoint_dir = checkpoint.model_dir(config.eval.checkpoint_dir or workdir, checkpoint_choice)
  run_config, variables, step = _load_checkpoint(checkpoint_dir)
  _check_matches_training(config, run_config, checkpoint_dir)
  source = pipeline.open_split(config.data.data_dir, config.eval.split)
  team = senders(config)
  bootstrap_samples = check_bootstrap(config)
  index, frame_record = select_frames(config, source)
  eval_dir = workdir / EVAL_SUBDIR
  eval_dir.mkdir(parents=True, exist_ok=True)
  settings = postprocess.settings_from_config(config)
  model_config = model_at_send_threshold(run_config.model, config.eval.get("send_threshold"), checkpoint_dir)
  detect = detector_for(model_config, settings, bool(config.eval.get("xla_optimizations", True)))

  batch_size, dataset = eval_dataset(config, source, index)
  max_frames = len(index)
  variables = jax.device_put(variables)
  frames, plot_files, sent_values = [], [], []
  scenarios = pipeline.example_scenarios(source, index[:, 0])
  save_predictions = bool(config.eval.get("save_predictions", False))
  if save_predictions:  # a folder of an earlier evaluation may hold more frames
    shutil.rmtree(eval_dir / predictions.PREDICTIONS_SUBDIR, ignore_errors=True)
  # What the model saw and what it was scored on: equal digests = the same poses / boxes.
  digests = {"agent_to_ego": hashlib.sha256(), "gt_boxes": hashlib.sha256()}
  progress = tqdm.tqdm(total=max_frames, desc=f"eval {config.eval.split}", unit="frame", file=sys.stdout)
  for batch in dataset:
    _update_digests(digests, batch)
    batch = mask_senders(batch, *team)
    padded, count = pad_batch(batch, batch_size)
    detections = jax.device_get(detect(variables, jax.device_put(padded)))
    for i in range(min(count, max_frames - len(frames))):
      frame = detected_frame(detections, batch, i)
      if save_predictions:
        number = len(frames)
        predictions.save_frame(eval_dir, number, frame, batch["ego_pose"][i], index[number, 0], scenarios[number])
      if len(frames) < config.eval.num_plot_frames:
        plot_files += _plot_frame(
          eval_dir, len(frames), frame, _camera_view(batch, i), agents_in_ego(batch, i), config.lidar_range
        )
      frames.append(frame)
      if SENT_VALUES in detections:
        sent_values.append(float(detections[SENT_VALUES][i]))
    progress.update(min(count, progress.total - progress.n))
    if len(frames) >= max_frames:
      break
  progress.close()

  sort = "global" if config.eval.global_sort else "per_frame"
  thresholds = tuple(float(t) for t in config.eval.iou_thresholds)
  examples = index[: len(frames), 0]
  match_set = matches.match_frames(frames, thresholds, tuple(MODE_NAMES), scenarios[: len(frames)], examples)
  match_set.save(eval_dir / matches.MATCHES_FILE)
  iou_check = shapely_check.check_frames(frames, int(config.eval.get("shapely_check_frames", 0)))
  curves = {mode: {t: match_set.curve(mode, t, "all", sort) for t in thresholds} for mode in MODE_NAMES}
  results = {
    "ap": {mode: {str(t): float(c.ap) for t, c in per_mode.items()} for mode, per_mode in curves.items()},
    "iou_thresholds": list(thresholds),
    "visibility": subsets_record(match_set, matches.VISIBILITY_SUBSETS, thresholds, sort),
    "heading": subsets_record(match_set, matches.HEADING_SUBSETS, thresholds, sort),
    "bootstrap": {"samples": bootstrap_samples},
    "split": config.eval.split,
    "data_dir": str(config.data.data_dir),
    "num_frames": len(frames),
    "num_gt": int(sum(len(f["gt_boxes"]) for f in frames)),
    "num_detections": int(sum(len(f["pred_boxes"]) for f in frames)),
    "agents": {
      "max_vehicles": int(config.data.max_vehicles),
      "max_uavs": int(config.data.max_uavs),
      "comm_range_m": float(config.data.comm_range),
      "ego": "first vehicle",
      "senders": list(team),
    },
    "frames": frame_record,
    "pose_noise": {
      "pos_std_m": float(config.data.pose_noise_pos_std),
      "yaw_std_deg": float(config.data.pose_noise_yaw_std),
    },
    # Seeds the pose noise only (no augmentation in evaluation).
    "seed": int(config.seed),
    "inputs_sha256": {name: digest.hexdigest() for name, digest in digests.items()},
    "sort": sort,
    "checkpoint": {"dir": str(checkpoint_dir.absolute()), "step": step, "choice": checkpoint_choice},
    "postprocess": {
      "score_threshold": settings.score_threshold,
      "nms_threshold": settings.nms_threshold,
      "max_extent_m": settings.max_extent,
      "range": list(settings.detection_range),
      "pre_nms_top_k": settings.top_k,
      "max_detections": settings.max_detections,
    },
  }
  pr_figure = plots.pr_curves_figure(
    {
      MODE_NAMES[mode]: {t: (c.recall, c.precision, c.ap) for t, c in per_mode.items()}
      for mode, per_mode in curves.items()
    },
    title=f"{config.eval.split}: {len(frames)} frames, {results['num_gt']} GT boxes",
  )
  plot_files.append(plots.save_figure(pr_figure, eval_dir / "pr_curves.png").name)
  if bootstrap_samples:
    seed = int(config.eval.get("bootstrap_seed", 0))
    intervals = bootstrap.intervals_record(
      bootstrap.ap_intervals(match_set, matches.SUBSETS, samples=bootstrap_samples, seed=seed)
    )
    results["ap_ci95"] = intervals.pop("all")
    for record, subsets in (("visibility", matches.VISIBILITY_SUBSETS), ("heading", matches.HEADING_SUBSETS)):
      results[record]["ap_ci95"] = {s: intervals[s] if results[record]["num_gt"][s] else None for s in subsets}
    results["bootstrap"] = {
      "samples": bootstrap_samples,
      "seed": seed,
      "unit": "scenario",
      "num_scenarios": len(np.unique(match_set.frame_scenario)),
      "confidence": bootstrap.CONFIDENCE,
      "interval": "percentile",
    }
  results["matches"] = matches.MATCHES_FILE
  results["shapely_check"] = iou_check
  if save_predictions:
    results["predictions"] = {"dir": predictions.PREDICTIONS_SUBDIR, "frames": len(frames)}
  if sent_values:
    results["communication"] = communication(sent_values, float(model_config.fusion.threshold))
  results["plots"] = plot_files
  (eval_dir / "results.json").write_text(json.dumps(results, indent=1))
  (eval_dir / "results.md").write_text(format_table(results))
  return results


def main(argv) -> None:
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  logging.set_verbosity(logging.WARNING)  # orbax / TFDS info lines would bury the table
  try:
    results = evaluate(flags.FLAGS.config, flags.FLAGS.workdir)
  except FileNotFoundError as error:
    print(f"error: {error}", file=sys.stderr)
    sys.exit(2)
  print(format_table(results))
  print(
    f"wrote {pathlib.Path(flags.FLAGS.workdir) / EVAL_SUBDIR}/results.json, results.md and "
    f"{len(results['plots'])} plots"
  )


def define_flags() -> None:
  """The command's flags; only `python -m gair_jax.evaluate` defines them, so importing this module defines none."""
  config_flags.DEFINE_config_file(
    "config",
    None,
    "Eval config file: configs/eval.py with a variant after a colon (full, small, tiny; e.g. configs/eval.py:tiny); "
    "override any field with --config.FIELD=VALUE (--config.eval.split=validate).",
    lock_config=True,
  )
  flags.DEFINE_string("workdir", None, "Output folder (results in DIR/eval/) and the default checkpoint folder.")
  flags.mark_flags_as_required(["config", "workdir"])
