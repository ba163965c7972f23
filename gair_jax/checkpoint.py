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

from gair_jax import models

CHECKPOINT_SUBDIR = "checkpoints"


def make_manager(workdir, max_to_keep: int = 2) -> ocp.CheckpointManager:
  """The workdir's checkpoint manager (creates `DIR/checkpoints`)."""
  directory = pathlib.Path(workdir).absolute() / CHECKPOINT_SUBDIR
  return ocp.CheckpointManager(directory, options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True))


def config_to_json(config: ml_collections.ConfigDict) -> dict:
  """The config as a JSON-able dict."""
  return json.loads(config.to_json_best_effort())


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
