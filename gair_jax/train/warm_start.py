"""Copying trained parameter groups between runs: stage 2's start, `train.init_workdir`'s start, the merge.

Variables are flax dicts `{'params': {group: ...}, 'batch_stats': {group: ...}}`
with the top-level groups of `docs/model_interface.md`.
"""

from __future__ import annotations

from flax import traverse_util
import numpy as np

COLLECTIONS = ("params", "batch_stats")


def copy_group(
  target: dict, source: dict, target_name: str, source_name: str, *, strict: bool, where: str
) -> tuple[dict, list[str]]:
  """Copies group `source_name` of `source` over group `target_name` of `target`.

  Both are flax variable dicts. With `strict`, every leaf of the target group
  must exist in the source with the same shape (else ValueError naming
  `where`); otherwise mismatching leaves keep the target's values and are
  reported.

  Returns:
    `(new_target, kept)`: `kept` lists `collection/path: target shape vs source
    shape` of every leaf not copied.
  """
  new_target = {c: dict(target.get(c, {})) for c in target}
  kept = []
  for collection in COLLECTIONS:
    target_group = target.get(collection, {}).get(target_name)
    if target_group is None:
      continue
    source_flat = traverse_util.flatten_dict(source.get(collection, {}).get(source_name, {}))
    new_flat = {}
    for path, value in traverse_util.flatten_dict(target_group).items():
      other = source_flat.get(path)
      if other is not None and np.shape(other) == np.shape(value):
        new_flat[path] = np.asarray(other)
        continue
      other_shape = "missing" if other is None else tuple(np.shape(other))
      message = f"{collection}/{target_name}/{'/'.join(path)}: {tuple(np.shape(value))} vs {other_shape}"
      if strict:
        raise ValueError(f"{where}: group {source_name!r} does not fit the model: {message}")
      kept.append(message)
      new_flat[path] = value
    new_target[collection][target_name] = traverse_util.unflatten_dict(new_flat)
  return new_target, kept


def _copy_shared_groups(variables: dict, source: dict, where: str) -> tuple[dict, list[str]]:
  """`variables` with every group `source` also has (by name) copied exactly; returns them and those names."""
  shared = sorted(set(variables["params"]) & set(source["params"]))
  for name in shared:
    variables, _ = copy_group(variables, source, name, name, strict=True, where=where)
  return variables, shared


def stage2_from_stage1(variables: dict, stage1_variables: dict, where: str) -> tuple[dict, dict]:
  """Stage 2's initial variables from a freshly initialised stage-2 model and stage 1.

  Every group the two share by name (`fusion`, `shrink`, `head`) is copied
  exactly; `uav_encoder` is initialised from `veh_encoder` wherever a leaf's
  shape matches; the rest (`cdsc`, `sopt`) keeps its fresh initialisation.

  Args:
    variables: the stage-2 model's initial variables.
    stage1_variables: variables of the stage-1 checkpoint.
    where: the stage-1 workdir, for error messages.

  Returns:
    `(variables, report)`; the report names the copied and fresh groups and
    lists the `uav_encoder` leaves that kept their initialisation.
  """
  groups = set(variables["params"])
  variables, shared = _copy_shared_groups(variables, stage1_variables, where)
  report = {"copied_from_stage1": shared}
  if "uav_encoder" in groups:
    if "veh_encoder" not in stage1_variables["params"]:
      raise ValueError(f"{where}: the stage-1 checkpoint has no 'veh_encoder' to initialise 'uav_encoder' from")
    variables, kept = copy_group(variables, stage1_variables, "uav_encoder", "veh_encoder", strict=False, where=where)
    report["uav_encoder_from_veh_encoder_kept_init"] = kept
  report["fresh"] = sorted(groups - set(shared) - {"uav_encoder"})
  return variables, report


def from_run(variables: dict, run_variables: dict, where: str) -> tuple[dict, dict]:
  """A fresh model's variables with every group it shares with a finished run copied from that run.

  `config.train.init_workdir`'s start (e.g. the compressor of Table IV trained on
  the merged model): groups of both, by name, are copied exactly (params and
  batch_stats); a leaf whose shape differs raises; the model's other groups
  keep their fresh initialisation, and the run's groups that the model lacks
  are left out.

  Args:
    variables: the model's initial variables.
    run_variables: variables of the finished run's checkpoint.
    where: that run's workdir, for error messages.

  Returns:
    `(variables, report)`; the report names the copied and fresh groups.
  """
  variables, shared = _copy_shared_groups(variables, run_variables, where)
  groups = set(variables["params"])
  return variables, {"copied_from_init_workdir": shared, "fresh": sorted(groups - set(shared))}


ENCODERS = ("veh_encoder", "uav_encoder")


def with_image_trunk(variables: dict, trunk: dict, where: str) -> tuple[dict, dict]:
  """Copies converted trunk weights (`gair_jax.models.convert_weights`) into every camera encoder's `image_trunk`.

  Every leaf of `trunk` (`{'params', 'batch_stats'}`, paths inside `image_trunk`) must exist in each encoder's
  trunk with the same shape (else ValueError naming `where` and `model.image_trunk`); the leaves it lacks (the
  up-merge, the depth and feature heads) keep their fresh values.

  Returns:
    `(variables, report)`: the report names the folder, the encoders and the number of leaves copied into each.
  """
  new = {c: dict(variables.get(c, {})) for c in variables}
  encoders = [g for g in ENCODERS if "image_trunk" in variables["params"].get(g, {})]
  copied = 0
  for collection in COLLECTIONS:
    source = traverse_util.flatten_dict(trunk.get(collection, {}))
    for group in encoders:
      target = traverse_util.flatten_dict(variables[collection][group]["image_trunk"])
      for path, value in source.items():
        if path not in target or np.shape(target[path]) != np.shape(value):
          shape = np.shape(target[path]) if path in target else "absent"
          raise ValueError(
            f"config field model.image_trunk_init={where!r}: {collection}/{'/'.join(path)} {np.shape(value)} does "
            f"not fit {group}'s image trunk ({shape}); is config.model.image_trunk the converted architecture?"
          )
        target[path] = np.asarray(value)
      new[collection][group] = {**variables[collection][group], "image_trunk": traverse_util.unflatten_dict(target)}
    copied += len(source)
  return new, {"image_trunk_init": where, "encoders": encoders, "leaves_per_encoder": copied}
