"""Validation while training: AP on a fixed subset of the validate split, and the best model kept.

With `train.eval_every = N > 0` the training loop scores the current model
every N steps and at its last step on the first `train.eval_frames` frames of
`train.eval_split` whose default ego is a vehicle (the frames `gair_jax.evaluate`
would take first, without augmentation, pose noise as `data.pose_noise_*`),
post-processed with `train.eval_postprocess` (HEAL's settings), and computes
BEV and 3D AP at IoU 0.5 and 0.7 with one global score ranking
(`gair_jax.evaluate.matches`). The scores go to TensorBoard and `metrics.jsonl`
as `validate/bev_ap_0.5`, ...; whenever `train.best_metric` beats the best so
far (strictly: a tie keeps the earlier step), the variables go to `DIR/best/`
(`gair_jax.checkpoint.save_best`).

The detector is `gair_jax.evaluate.evaluate.detector_for`'s, the program that
`python -m gair_jax.evaluate` compiles for the same model and settings, so a
process that validates and evaluates compiles it once. Validation reads
nothing of the training data's position or random state: a resumed run
validates exactly as an uninterrupted one. It runs in one process, on runs
whose ego is a vehicle (stage 1 and the runs built on it); stage 2's model is
scored after the merge.
"""

from __future__ import annotations

import jax
import ml_collections

from gair_jax.data import pipeline
from gair_jax.evaluate import evaluate
from gair_jax.evaluate import matches
from gair_jax.evaluate import postprocess

THRESHOLDS = (0.5, 0.7)
MODES = ("bev", "3d")
METRICS = tuple(f"{mode}_ap_{t}" for mode in MODES for t in THRESHOLDS)
# Prefix of the validation scores in TensorBoard and metrics.jsonl.
PREFIX = "validate"


def check_config(config: ml_collections.ConfigDict) -> None:
  """Raises ValueError, naming the field, where `train.eval_every` is set for a run that cannot be validated."""
  train = config.train
  if int(train.eval_every) < 0:
    raise ValueError(f"config field train.eval_every is {train.eval_every}; expected 0 (off) or a step count")
  if not int(train.eval_every):
    return
  if train.best_metric not in METRICS:
    raise ValueError(f"config field train.best_metric is {train.best_metric!r}; expected one of {METRICS}")
  if int(train.eval_frames) < 1:
    raise ValueError(f"config field train.eval_frames is {train.eval_frames}; expected at least 1 frame")
  if config.data.source != "tfds":
    raise ValueError(
      f"config field train.eval_every is {train.eval_every}, but data.source is {config.data.source!r}: "
      "validation reads the TFDS split data.data_dir holds; set train.eval_every=0"
    )
  if config.data.ego_kind != "vehicle":
    raise ValueError(
      f"config field train.eval_every is {train.eval_every}, but data.ego_kind is {config.data.ego_kind!r}: "
      "validation scores vehicle-ego detection (stage 1); score a stage-2 run after the merge "
      "(python -m gair_jax.evaluate), or set train.eval_every=0"
    )
  if jax.process_count() > 1:
    raise ValueError(
      f"config field train.eval_every is {train.eval_every} in a {jax.process_count()}-process run; validation "
      "runs in one process: set train.eval_every=0 and evaluate the checkpoints afterwards (docs/multihost.md)"
    )


def criterion(config: ml_collections.ConfigDict) -> dict:
  """What the best model is chosen by: the metric, the split and the frame count (`best.json`'s `criterion`)."""
  return {
    "metric": str(config.train.best_metric),
    "split": str(config.train.eval_split),
    "frames": int(config.train.eval_frames),
  }


class Validator:
  """Scores variables on the validation subset: `validator(variables) -> {metric: AP}` (METRICS, fractions)."""

  def __init__(self, config: ml_collections.ConfigDict, sharding: jax.sharding.Sharding):
    """Opens the split and picks the frames.

    Args:
      config: the training config (`check_config` passed).
      sharding: where the batches go (the train state's replicated sharding).

    Raises:
      FileNotFoundError: the split is missing; ValueError: it has no vehicle-ego frame.
    """
    train = config.train
    self.source = pipeline.open_split(config.data.data_dir, train.eval_split)
    self.index = pipeline.build_index(self.source, "vehicle", False)[: int(train.eval_frames)]
    if not len(self.index):
      raise ValueError(
        f"config field train.eval_split: split {train.eval_split!r} of {config.data.data_dir} has no frame "
        "with a vehicle ego to validate on"
      )
    self.examples = self.index[:, 0]
    self.scenarios = pipeline.example_scenarios(self.source, self.examples)
    data_config = config.data.copy_and_resolve_references()
    data_config.ego_kind = "vehicle"
    self.batch_size = int(data_config.batch_size)
    self.dataset = pipeline.dataset_from_source(
      self.source,
      data_config,
      seed=config.seed,
      train=False,
      lidar_range=config.lidar_range,
      process_index=0,
      process_count=1,
      index=self.index,
    )
    settings = postprocess.settings_from_fields(train.eval_postprocess, config.lidar_range)
    self.detect = evaluate.detector_for(config.model, settings, bool(train.get("xla_optimizations", True)))
    self.sharding = sharding

  def __call__(self, variables: dict) -> dict[str, float]:
    """AP of `variables` (`{'params', 'batch_stats'}`) at METRICS on the subset."""
    frames = []
    for batch in self.dataset:
      padded, count = evaluate.pad_batch(batch, self.batch_size)
      detections = jax.device_get(self.detect(variables, jax.device_put(padded, self.sharding)))
      frames += [evaluate.detected_frame(detections, batch, i) for i in range(count)]
    match_set = matches.match_frames(frames[: len(self.index)], THRESHOLDS, MODES, self.scenarios, self.examples)
    return {f"{mode}_ap_{t}": float(match_set.curve(mode, t, "all", "global").ap) for mode in MODES for t in THRESHOLDS}


def is_better(scores: dict[str, float], best: dict | None, wanted: dict) -> bool:
  """Whether `scores` beat the `best.json` record `best` on `wanted` (`criterion`); any score beats no record
  and a record of another criterion."""
  if best is None or best.get("criterion") != wanted:
    return True
  return scores[wanted["metric"]] > best["value"]


def best_record(scores: dict[str, float], wanted: dict) -> dict:
  """The `best.json` record of a new best model (`checkpoint.save_best` adds the step)."""
  return {"criterion": wanted, "value": scores[wanted["metric"]], "scores": dict(scores)}
