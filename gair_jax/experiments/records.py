"""Finished methods' numbers, kept apart from the workdir so a study can be finished across machines.

A study that trains many methods (Table II: six trainings of about two hours
each on a 2-core CPU) outlives the workdir that holds its checkpoints when the
work is spread over several sessions or machines. A *record* is what the study
needs of one finished method, written when the method is done: its table row
(Table II) or its evaluations (the pose-noise study). With the record in
place the study neither trains nor evaluates that method again, even where its
checkpoint is gone, and writes its table from the records.

Layout: ``DIR/STUDY/METHOD.json``, each file written atomically:

  study, method    what it is the record of
  config           the experiment config it was made with (as a dict, paths
                   and unset (None) options left out), and its ``config_sha256``
  recorded         git commit (``dirty`` when the tree had changes), UTC date,
                   host (platform, CPU count, JAX backend)
  payload          the study's numbers

A record made under another config is never used: `Records.get` raises
naming the file and the first field that differs. The default directory of
the `small` experiments is `results/` at the repository's root (a relative
`records_dir` is resolved from there, wherever the command runs), so finished
methods are committed with the code; `tiny` keeps its records in the workdir.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import pathlib
import platform
import subprocess

import jax
import ml_collections

from gair_jax import demo as demo_lib

# Experiment-config fields a record does not depend on: which methods one command runs,
# where records live, and where an already-built dataset lies.
_UNRECORDED = (("methods",), ("records_dir",), ("ours", "data_dir"))
# The repository's root: the folder holding the `gair_jax` package (and `results/`, `configs/`).
REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]


def directory(config: ml_collections.ConfigDict, workdir) -> pathlib.Path:
  """Where ``config``'s records live: ``config.records_dir`` (a relative path from `REPO_ROOT`, not from the
  working directory), or ``WORKDIR/records`` when it is empty."""
  if not config.get("records_dir"):
    return pathlib.Path(workdir) / "records"
  return REPO_ROOT / config.records_dir  # an absolute records_dir stays as it is


def _without_unset(node):
  """A config dict without its None leaves: an option left unset shaped no result, so adding one to the
  configs later (as `eval.send_threshold`) keeps the records made before it."""
  if not isinstance(node, dict):
    return node
  return {k: _without_unset(v) for k, v in node.items() if v is not None}


def recorded_config(config: ml_collections.ConfigDict, keys=None) -> dict:
  """``config`` as the plain dict a record is made under: only ``keys`` (default: all), paths and unset
  (None) options left out."""
  data = _without_unset(json.loads(config.to_json_best_effort(sort_keys=True)))
  if keys is not None:
    data = {k: data[k] for k in keys if k in data}
  for path in _UNRECORDED:
    parent = data
    for key in path[:-1]:
      parent = parent.get(key, {})
    parent.pop(path[-1], None)
  return data


def config_sha256(data: dict) -> str:
  """The sha256 of a recorded config (its JSON, keys sorted)."""
  return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def _first_difference(recorded, current, where: str = "config") -> str | None:
  """The dotted name of the first field where two configs differ, with both values; None if equal."""
  if isinstance(recorded, dict) and isinstance(current, dict):
    for key in sorted(set(recorded) | set(current)):
      if key not in recorded or key not in current:
        return f"{where}.{key} is only in the {'record' if key in recorded else 'current config'}"
      found = _first_difference(recorded[key], current[key], f"{where}.{key}")
      if found:
        return found
    return None
  return None if recorded == current else f"{where} is {recorded!r} in the record, {current!r} now"


def provenance() -> dict:
  """The git commit of the code (``dirty`` when its tree had changes), the UTC date and the host."""

  def git(*args: str) -> str | None:
    try:
      return subprocess.run(("git", *args), cwd=REPO_ROOT, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
      return None

  status = git("status", "--porcelain", "--untracked-files=no")
  return {
    "commit": git("rev-parse", "HEAD"),
    "dirty": bool(status) if status is not None else None,
    "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    "host": {"platform": platform.platform(), "cpus": os.cpu_count(), "jax_backend": jax.default_backend()},
  }


class Records:
  """The records of one study in one directory: ``get`` the finished ones, ``put`` a new one."""

  def __init__(self, root, study: str):
    self.dir = pathlib.Path(root) / study
    self.study = study

  def path(self, method: str) -> pathlib.Path:
    return self.dir / f"{method}.json"

  def get(self, method: str, config: dict) -> dict | None:
    """The payload of ``method``'s record made under ``config``; None if there is none.

    Raises ValueError naming the file and the first differing field when the
    record was made under another config.
    """
    path = self.path(method)
    if not path.exists():
      return None
    try:
      record = json.loads(path.read_text())
      made_under, payload = record["config"], record["payload"]
    except (json.JSONDecodeError, KeyError) as err:
      raise ValueError(f"{path}: not a {self.study} record ({err!r}); delete it to run {method} again") from err
    if record.get("config_sha256") != config_sha256(made_under) or made_under != config:
      difference = _first_difference(made_under, config) or "config_sha256 does not match its config"
      raise ValueError(
        f"{path}: recorded under another experiment config ({difference}); delete the file to run {method} "
        "again under today's config, or run the config it was made with"
      )
    return payload

  def put(self, method: str, config: dict, payload) -> pathlib.Path:
    """Writes ``method``'s record (atomically: a temporary file renamed); returns its path."""
    record = {
      "study": self.study,
      "method": method,
      "config_sha256": config_sha256(config),
      "config": config,
      "recorded": provenance(),
      "payload": payload,
    }
    path = self.path(method)
    demo_lib.write_json(path, record)
    return path
