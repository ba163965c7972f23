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
  dataset          the identity of the data it was made from (`dataset_identity`)
  recorded         git commit (``dirty`` when the tree had changes), UTC date,
                   host (platform, CPU count, JAX backend)
  payload          the study's numbers (Table II: its match sets too, `pack_matches`)

A record made under another config is never used: `Records.get` raises
naming the file and the first field that differs. The config includes
``ours.eval.bootstrap_samples`` / ``bootstrap_seed``: a record's intervals
were made with them, so records of other resamples never share a table. A record
without ``dataset`` (made before records carried it, on the world-v1 data and
without intervals) is refused, naming the file to delete and re-run; and
`same_dataset` refuses to put records of two data identities in one table.
The default directory of
the `small` experiments is `results/` at the repository's root (a relative
`records_dir` is resolved from there, wherever the command runs), so finished
methods are committed with the code; `tiny` keeps its records in the workdir.
"""

from __future__ import annotations

import base64
from collections.abc import Sequence
import dataclasses
import datetime
import hashlib
import io
import json
import os
import pathlib
import platform
import subprocess
from typing import Any

import jax
import ml_collections

from data_prep import build
from gair_jax import checkpoint
from gair_jax import demo as demo_lib
from gair_jax.evaluate import matches as matches_lib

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


def recorded_config(config: ml_collections.ConfigDict, keys=None) -> dict:
  """``config`` as the plain dict a record is made under: only ``keys`` (default: all), paths and unset
  (None) options left out."""
  data = checkpoint.without_unset(json.loads(config.to_json_best_effort(sort_keys=True)))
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
    "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    "host": {"platform": platform.platform(), "cpus": os.cpu_count(), "jax_backend": jax.default_backend()},
  }


def dataset_identity(data_dir) -> dict:
  """The identity of the ``opv2v_air`` build in ``data_dir`` that records are keyed on.

  The one place a record, study or table reads it: `data_prep.build.dataset_identity`, the TFDS builder version
  (2.0.0 and later: world v2) and the build report's digest of the raw data (world versions, scenario count, a
  sha256 over every scenario's protocol), so another world, preset, seed or split gives another identity.

  Raises:
    FileNotFoundError: ``data_dir`` holds no complete build, or one older than the build report's raw-data digest.
  """
  return build.dataset_identity(data_dir)


def describe_dataset(identity: dict) -> str:
  """A dataset identity as errors and reports print it (its JSON, keys sorted)."""
  return json.dumps(identity, sort_keys=True)


def pack_matches(match_set: matches_lib.MatchSet) -> str:
  """A `MatchSet` as a record keeps it: its compressed ``.npz`` (`MatchSet.save`), base64 text."""
  buffer = io.BytesIO()
  match_set.save(buffer)
  return base64.b64encode(buffer.getvalue()).decode("ascii")


def unpack_matches(text: str, where: str) -> matches_lib.MatchSet:
  """The `MatchSet` of `pack_matches`' text; ``where`` (the record and field) names it in errors."""
  return matches_lib.read_matches(io.BytesIO(base64.b64decode(text)), where)


@dataclasses.dataclass(frozen=True)
class Record:
  """One finished method's record, as read back: its file, the identity of its data, its payload."""

  path: pathlib.Path
  dataset: dict
  payload: Any


def same_dataset(records: Sequence[Record]) -> dict | None:
  """The one data identity of ``records`` (None for none); ValueError naming two records of different data.

  A table is written from records of one dataset only: numbers of two worlds never share a table.
  """
  first = records[0] if records else None
  for record in records[1:]:
    if record.dataset != first.dataset:
      raise ValueError(
        f"records of two different datasets in one table: {first.path} was made from "
        f"{describe_dataset(first.dataset)}, {record.path} from {describe_dataset(record.dataset)}; delete the "
        "records of the data no longer used and run their methods again"
      )
  return None if first is None else first.dataset


class Records:
  """The records of one study in one directory: ``get`` the finished ones, ``put`` a new one."""

  def __init__(self, root, study: str):
    self.dir = pathlib.Path(root) / study
    self.study = study

  def path(self, method: str) -> pathlib.Path:
    return self.dir / f"{method}.json"

  def read(self, method: str, config: dict, dataset: dict | None = None) -> Record | None:
    """``method``'s record made under ``config`` (and from ``dataset``, when given); None if there is none.

    Raises:
      ValueError: naming the file, when it is no record, was made before
        records carried their dataset identity (the world-v1 data, no
        intervals), under another config (the first differing field), or
        from another dataset than ``dataset`` (both identities).
    """
    path = self.path(method)
    if not path.exists():
      return None
    rerun = f"delete the file to run {method} again"
    try:
      record = json.loads(path.read_text())
      made_under, payload = record["config"], record["payload"]
    except (json.JSONDecodeError, KeyError) as err:
      raise ValueError(f"{path}: not a {self.study} record ({err!r}); {rerun}") from err
    if "dataset" not in record:
      raise ValueError(
        f"{path}: made before records carried the identity of their data (field dataset) and their match sets "
        f"and intervals, i.e. on the old (world-v1) data; {rerun} on today's data and code"
      )
    if record.get("config_sha256") != config_sha256(made_under) or made_under != config:
      difference = _first_difference(made_under, config) or "config_sha256 does not match its config"
      raise ValueError(
        f"{path}: recorded under another experiment config ({difference}); {rerun} under today's config, or run "
        "the config it was made with"
      )
    if dataset is not None and record["dataset"] != dataset:
      raise ValueError(
        f"{path}: made from dataset {describe_dataset(record['dataset'])}, but the data now is "
        f"{describe_dataset(dataset)}; {rerun} on today's data, or point config.ours.data_dir at the data it was "
        "made from"
      )
    return Record(path, record["dataset"], payload)

  def get(self, method: str, config: dict, dataset: dict | None = None):
    """The payload of ``method``'s record (`read`); None if there is none."""
    record = self.read(method, config, dataset)
    return None if record is None else record.payload

  def put(self, method: str, config: dict, payload, dataset: dict) -> pathlib.Path:
    """Writes ``method``'s record made from ``dataset`` (`dataset_identity`), atomically (a temporary file
    renamed); returns its path."""
    record = {
      "study": self.study,
      "method": method,
      "config_sha256": config_sha256(config),
      "config": config,
      "dataset": dataset,
      "recorded": provenance(),
      "payload": payload,
    }
    path = self.path(method)
    demo_lib.write_json(path, record)
    return path
