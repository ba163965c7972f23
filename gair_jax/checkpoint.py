"""Orbax checkpoints of training runs and of the merged, deployable model.

A workdir holds `DIR/checkpoints/<step>/` written by an orbax
`CheckpointManager` (atomic: orbax writes a temporary folder and renames it).
Items of one step:

- `variables`: `{'params', 'batch_stats'}`, the model's flax variables;
- `opt`: `{'opt_state', 'step'}` (training runs only);
- `config`: the run's config as JSON.

The data position of a training run is its step (`gair_jax.data` starts a
resumed run at global batch `step`), so a checkpoint holds nothing that
depends on the process count: a run on N processes resumes on any other
number with the same global batch. Checkpoints of older runs also hold a
`data` item (a grain iterator state); restoring ignores it.

A run trained with validation (`train.eval_every`) also keeps its best
model, by the criterion `train.best_metric` on the validate subset, as a
model-only checkpoint in `DIR/best/checkpoints/<step>/` with `DIR/best/best.json`
(step, criterion, value and every validation score). `model_dir(DIR, 'best')`
names that folder where it holds a checkpoint and DIR otherwise, so evaluation,
the merge and stage 2's start take the best model of a validated run and the
latest of any other; `model_dir(DIR, 'latest')` is DIR.

`load_model(workdir)` rebuilds the model of any of them (stage 1, stage 2 or
`gair_jax.train.merge`'s output) for evaluation. Training, evaluation, the
merge and the studies all read and write checkpoints through this module.
"""

from __future__ import annotations

import json
import pathlib

import jax
import ml_collections
import orbax.checkpoint as ocp

from gair_jax import files
from gair_jax import models

CHECKPOINT_SUBDIR = "checkpoints"
BEST_SUBDIR = "best"
BEST_RECORD = "best.json"
CHECKPOINT_CHOICES = ("best", "latest")


def make_manager(workdir, max_to_keep: int = 2) -> ocp.CheckpointManager:
  """The workdir's checkpoint manager (creates `DIR/checkpoints`)."""
  directory = pathlib.Path(workdir).absolute() / CHECKPOINT_SUBDIR
  return ocp.CheckpointManager(directory, options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True))


def config_to_json(config: ml_collections.ConfigDict) -> dict:
  """The config as a JSON-able dict."""
  return json.loads(config.to_json_best_effort())


def without_unset(node):
  """A config dict (`config_to_json`'s) without its None leaves: an option left unset shaped no run, so adding
  one to the configs later (as `eval.send_threshold`, `model.targets.matching`) keeps the records and
  checkpoints made before it comparable."""
  if not isinstance(node, dict):
    return node
  return {k: without_unset(v) for k, v in node.items() if v is not None}


def config_from_json(data: dict) -> ml_collections.ConfigDict:
  """Inverse of `config_to_json`; lists come back as tuples (configs use tuples)."""

  def to_tuples(value):
    if isinstance(value, dict):
      return {k: to_tuples(v) for k, v in value.items()}
    if isinstance(value, list):
      return tuple(to_tuples(v) for v in value)
    return value

  return ml_collections.ConfigDict(to_tuples(data))


# The model options added after the first checkpoints were written, at the values that rebuild those
# runs' models (every one off). A new model option whose absence must mean something joins here.
LATER_MODEL_OPTIONS = {
  "use_cdsc": True,
  "compression_ratio": 1,
  "compression_stride": 1,
  "compressor_at_ratio_1": False,
  "image_trunk": "default",
}


def with_model_defaults(config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
  """A checkpoint's config with the model options it predates (`LATER_MODEL_OPTIONS`) added.

  An older run's model then rebuilds unchanged; fields the checkpoint has are never touched.
  """
  data = config_to_json(config)
  model = data.setdefault("model", {})
  for name, value in LATER_MODEL_OPTIONS.items():
    model.setdefault(name, value)
  return config_from_json(data)


def save_train_state(manager: ocp.CheckpointManager, state: dict, config: ml_collections.ConfigDict) -> None:
  """Saves a training step (`state['step']` names it) and waits until it is committed."""
  step = int(jax.device_get(state["step"]))
  manager.save(
    step,
    args=ocp.args.Composite(
      variables=ocp.args.StandardSave({"params": state["params"], "batch_stats": state["batch_stats"]}),
      opt=ocp.args.StandardSave({"opt_state": state["opt_state"], "step": state["step"]}),
      config=ocp.args.JsonSave(config_to_json(config)),
    ),
  )
  manager.wait_until_finished()


def restore_train_state(manager: ocp.CheckpointManager, abstract_state: dict) -> dict:
  """Restores the latest step as the train state described by `abstract_state`.

  Args:
    manager: the workdir's manager.
    abstract_state: `jax.ShapeDtypeStruct`s (with shardings) of
      `{'params', 'batch_stats', 'opt_state', 'step'}`.
  """
  a = abstract_state
  restored = manager.restore(
    manager.latest_step(),
    args=ocp.args.Composite(
      variables=ocp.args.StandardRestore({"params": a["params"], "batch_stats": a["batch_stats"]}),
      opt=ocp.args.StandardRestore({"opt_state": a["opt_state"], "step": a["step"]}),
    ),
  )
  return {**restored["variables"], **restored["opt"]}


def saved_config(manager: ocp.CheckpointManager) -> ml_collections.ConfigDict:
  """The config saved with the manager's latest step (as written, without model defaults filled in)."""
  restored = manager.restore(manager.latest_step(), args=ocp.args.Composite(config=ocp.args.JsonRestore()))
  return config_from_json(restored["config"])


def save_variables(out_dir, step: int, variables: dict, config: ml_collections.ConfigDict) -> None:
  """Writes a model-only checkpoint (`variables` + `config`) at `out_dir`."""
  manager = make_manager(out_dir, max_to_keep=1)
  manager.save(
    step,
    args=ocp.args.Composite(
      variables=ocp.args.StandardSave(variables), config=ocp.args.JsonSave(config_to_json(config))
    ),
  )
  manager.wait_until_finished()
  manager.close()


def load_variables(workdir) -> tuple[dict, ml_collections.ConfigDict, int]:
  """`(variables, config, step)` of the latest checkpoint of a workdir.

  Raises:
    FileNotFoundError: naming the workdir, when it holds no checkpoint.
  """
  directory = pathlib.Path(workdir).absolute() / CHECKPOINT_SUBDIR
  if not directory.is_dir():
    raise FileNotFoundError(f"no checkpoint folder {directory}")
  manager = ocp.CheckpointManager(directory)
  step = manager.latest_step()
  if step is None:
    raise FileNotFoundError(f"{directory} holds no finished checkpoint")
  restored = manager.restore(
    step, args=ocp.args.Composite(variables=ocp.args.StandardRestore(), config=ocp.args.JsonRestore())
  )
  manager.close()
  variables = jax.device_get(restored["variables"])
  variables.setdefault("batch_stats", {})
  return variables, with_model_defaults(config_from_json(restored["config"])), step


def load_model(workdir):
  """`(model, variables, config)` of a stage-1, stage-2 or merged workdir.

  `model.apply(variables, batch, train=False)` runs it; the batch's group sizes
  decide which paths run (`docs/model_interface.md`).
  """
  variables, config, _ = load_variables(workdir)
  return models.build_model(config.model), variables, config


def has_checkpoint(workdir) -> bool:
  """Whether `workdir/checkpoints` holds a finished step."""
  directory = pathlib.Path(workdir).absolute() / CHECKPOINT_SUBDIR
  return directory.is_dir() and ocp.CheckpointManager(directory).latest_step() is not None


def model_dir(workdir, which: str = "best") -> pathlib.Path:
  """The folder whose checkpoint is the run's model: `DIR/best` for `'best'` where it has one, else DIR.

  Raises:
    ValueError: `which` is not one of CHECKPOINT_CHOICES.
  """
  if which not in CHECKPOINT_CHOICES:
    raise ValueError(f"checkpoint choice {which!r}; expected one of {CHECKPOINT_CHOICES}")
  best = pathlib.Path(workdir) / BEST_SUBDIR
  return best if which == "best" and has_checkpoint(best) else pathlib.Path(workdir)


def best_record(workdir) -> dict | None:
  """`DIR/best/best.json` (what `save_best` wrote last), or None when the run has kept no best model."""
  path = pathlib.Path(workdir) / BEST_SUBDIR / BEST_RECORD
  return json.loads(path.read_text()) if path.exists() else None


def save_best(workdir, state: dict, config: ml_collections.ConfigDict, record: dict) -> None:
  """Replaces the best model of `workdir` by the variables of `state`; `record` goes to `best.json` after it.

  The step is `state['step']`; a step already saved (a resumed run validating
  it again) keeps its files and only rewrites the record.
  """
  step = int(jax.device_get(state["step"]))
  directory = pathlib.Path(workdir).absolute() / BEST_SUBDIR
  manager = make_manager(directory, max_to_keep=1)
  if step not in manager.all_steps():
    manager.save(
      step,
      args=ocp.args.Composite(
        variables=ocp.args.StandardSave({"params": state["params"], "batch_stats": state["batch_stats"]}),
        config=ocp.args.JsonSave(config_to_json(config)),
      ),
    )
    manager.wait_until_finished()
  manager.close()
  files.write_json_atomic(directory / BEST_RECORD, {**record, "step": step})
