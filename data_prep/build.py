"""Builds the `opv2v_air` TFDS dataset from an OPV2V(-Air) folder, and reads it back.

    python -m data_prep.build --raw RAW --data_dir TFDS_DIR [--splits=train,validate,test,test_culvercity]
        [--depth_root DIR] [--visibility_root DIR] [--skip_rsus] [--workers N] [--strict] [--allow-missing-depth]

Writes array_record shards to `TFDS_DIR/opv2v_air/<version>/` (no TensorFlow
needed). `--depth_root` and `--visibility_root` are trees with RAW's
`<split>/<scenario>/<agent>/` layout holding the depth PNGs and visibility maps
(OPV2V-H: HEAL's `OPV2V_Hetero` and `OPV2V/additional`; docs/data_format.md §4).
Frames with bad input are skipped, counted and listed (file + reason)
in the report printed at the end and written to
`TFDS_DIR/opv2v_air/<version>/build_report.json`; `--strict` raises instead.
The report also lists the folders of RAW that are not splits (never read) and
the cameras per agent kind, which the dataset's metadata records too.
`--workers` (default: every core) processes read and encode the frames; the
shards are the same for any count (`data_prep.opv2v_air.frame_encoder`). The report's
`raw` entry (`raw_identity`) names the synthetic world the data came from; `dataset_identity` reads
it back with the builder version, for records and caches to key on.

TFDS writes into a temporary `incomplete.*` folder and renames it when every
split is done, so an interrupted build never reads as complete and a rerun
starts over; a rerun of a complete build is a no-op that returns the saved
report. `--splits` picks the splits of a new build; to change the splits of a
finished build, use a fresh `--data_dir`.
"""

from __future__ import annotations

from collections.abc import Sequence
import hashlib
import json
import os
import pathlib
import sys
from typing import Any

from absl import app
from absl import flags
from absl import logging
import tensorflow_datasets as tfds

from data_prep import reader
from data_prep.opv2v_air import Opv2vAir

REPORT_NAME = "build_report.json"


def build_dataset(
  raw_dir,
  data_dir,
  splits: Sequence[str] | None = None,
  *,
  strict: bool = False,
  allow_missing_depth: bool = False,
  depth_root=None,
  visibility_root=None,
  skip_rsus: bool = False,
  workers: int = 1,
) -> dict[str, Any]:
  """Builds `opv2v_air` from `raw_dir` into `data_dir`; returns the build report.

  Args:
    raw_dir: OPV2V(-Air) folder with some of the splits of `reader.SPLITS` as folders.
    data_dir: TFDS data_dir; the dataset goes to `data_dir/opv2v_air/<Opv2vAir.VERSION>/`.
    splits: splits to build; default: every split folder present in `raw_dir`.
    strict: raise `reader.DataError` on the first bad frame instead of skipping it.
    allow_missing_depth: cameras without `_depth{i}.png` get all-zero depth
      (= unknown) instead of making their frame bad.
    depth_root: tree with RAW's layout holding the `_depth{i}.png` (HEAL's `OPV2V_Hetero`); None: the agent folders.
    visibility_root: the same for `_bev_visibility.png` (HEAL's `additional`); None: the agent folders.
    skip_rsus: leave RSU agents out of every frame (counted in the report) instead of reading them as
      ground agents.
    workers: processes that read and encode frames (1: this one); the output does not depend on it.

  Returns:
    `{"dataset_dir", "already_built", "version", "raw": raw_identity(...), "unknown_split_folders",
    "cameras_per_kind": {kind name: cameras}, "splits": {split: {"frames", "examples", "skipped",
    "agents_without_visibility", "cameras_without_depth", "agents_without_speed", "rsus_left_out"}},
    "skipped": [{"split", "scenario", "timestamp", "file", "field", "reason"}]}`,
    also saved as `build_report.json` in the dataset folder.
  """
  raw_dir = pathlib.Path(raw_dir)
  present = reader.list_splits(raw_dir)
  for split in splits or ():
    if split not in reader.SPLITS:
      raise reader.DataError(raw_dir / split, "splits", f"not a split of {reader.SPLITS}")
    if split not in present:
      raise reader.DataError(raw_dir / split, "splits", f"split folder missing (present: {present})")
  for root, field in ((depth_root, "depth_root"), (visibility_root, "visibility_root")):
    if root is not None and not pathlib.Path(root).is_dir():
      raise reader.DataError(root, field, "folder does not exist")
  builder = Opv2vAir(
    data_dir=str(data_dir),
    file_format="array_record",
    splits=splits,
    strict=strict,
    allow_missing_depth=allow_missing_depth,
    roots=reader.Roots(depth=depth_root, visibility=visibility_root),
    skip_rsus=skip_rsus,
    workers=workers,
  )
  report_path = pathlib.Path(builder.data_dir) / REPORT_NAME
  if builder.is_prepared():
    report = json.loads(report_path.read_text()) if report_path.exists() else {"splits": {}, "skipped": []}
    return {**report, "dataset_dir": str(builder.data_dir), "already_built": True}
  builder.download_and_prepare(
    download_config=tfds.download.DownloadConfig(
      manual_dir=str(raw_dir), download_mode=tfds.download.GenerateMode.REUSE_DATASET_IF_EXISTS
    )
  )
  report = {
    "dataset_dir": str(builder.data_dir),
    "raw_dir": str(raw_dir),
    "already_built": False,
    "version": str(builder.version),
    "raw": raw_identity(raw_dir, splits or present),
    "depth_root": None if depth_root is None else str(depth_root),
    "visibility_root": None if visibility_root is None else str(visibility_root),
    "unknown_split_folders": reader.unknown_split_folders(raw_dir),
    "cameras_per_kind": builder.cameras_per_kind,
    "splits": builder.counts,
    "skipped": builder.skipped,
  }
  report_path.write_text(json.dumps(report, indent=1))
  return report


def raw_identity(raw_dir, splits: Sequence[str]) -> dict[str, Any]:
  """What a raw folder holds, for keying: the synthetic world version(s) and a digest of its scenarios.

  Returns:
    `{"world_versions": sorted distinct `world_version` of the scenarios' `data_protocol.yaml`
    (None for a scenario without one, e.g. real OPV2V), "scenarios": count, "protocol_sha256": sha256 over
    each scenario's split, name and `data_protocol.yaml` bytes (its name only where it has none)}`.
    Two generations with the same preset, settings, seed and world version get the same digest.
  """
  digest = hashlib.sha256()
  versions, count = set(), 0
  for split in splits:
    for scenario in sorted(p for p in (pathlib.Path(raw_dir) / split).iterdir() if p.is_dir()):
      if scenario.name.startswith(".") or scenario.name.endswith(".partial"):
        continue
      count += 1
      digest.update(f"{split}/{scenario.name}\n".encode())
      protocol = scenario / "data_protocol.yaml"
      if protocol.is_file():
        data = protocol.read_bytes()
        digest.update(data)
        versions.add(reader.load_yaml(protocol).get("world_version"))
      else:
        versions.add(None)
  return {
    "world_versions": sorted(versions, key=lambda v: (v is None, v)),
    "scenarios": count,
    "protocol_sha256": digest.hexdigest(),
  }


def dataset_identity(data_dir) -> dict[str, Any]:
  """`{"version": the builder version, "raw": the build report's `raw_identity`}` of a complete build.

  Raises:
    FileNotFoundError: no complete build, or one made before the report recorded its raw data (rebuild).
  """
  builder = Opv2vAir(data_dir=str(data_dir), file_format="array_record")
  report_path = pathlib.Path(builder.data_dir) / REPORT_NAME
  if not builder.is_prepared() or not report_path.exists():
    raise FileNotFoundError(f"no complete opv2v_air {builder.version} build with a {REPORT_NAME} in {builder.data_dir}")
  report = json.loads(report_path.read_text())
  if "raw" not in report:
    raise FileNotFoundError(f"{report_path}: made before builds recorded their raw data; rebuild")
  return {"version": str(builder.version), "raw": report["raw"]}


def load_split(data_dir, split: str):
  """Random-access source of one split (`tfds.data_source`): `len()`, `[i]` -> example dict.

  Raises:
    FileNotFoundError: `data_dir` holds no complete `opv2v_air` build, or not that split.
  """
  builder = Opv2vAir(data_dir=str(data_dir), file_format="array_record")
  if not builder.is_prepared():
    raise FileNotFoundError(
      f"no complete opv2v_air dataset in {builder.data_dir} (an interrupted build leaves only "
      f"an incomplete.* folder); build it with: "
      f"python -m data_prep.build --raw RAW --data_dir {data_dir}"
    )
  if split not in builder.info.splits:
    raise FileNotFoundError(
      f"split {split!r} is not in the opv2v_air build at {builder.data_dir} "
      f"(built: {sorted(builder.info.splits)}); rebuild into a fresh --data_dir with --splits"
    )
  return tfds.data_source("opv2v_air", split=split, data_dir=str(data_dir))


def format_report(report: dict[str, Any]) -> str:
  """Human-readable summary of a build report."""
  lines = [
    f"opv2v_air at {report['dataset_dir']}" + (" (already built, nothing to do)" if report.get("already_built") else "")
  ]
  for split, c in report["splits"].items():
    lines.append(
      f"  {split}: {c['examples']} examples from {c['frames']} frames, {c['skipped']} skipped, "
      f"{c['agents_without_visibility']} agent-frames without _bev_visibility.png (all visible), "
      f"{c['cameras_without_depth']} cameras without depth, "
      f"{c.get('agents_without_speed', 0)} agent-frames without ego_speed, "
      f"{c.get('rsus_left_out', 0)} RSU agent-frames left out (--skip_rsus)"
    )
  if report.get("cameras_per_kind"):
    lines.append("  cameras per agent kind: " + ", ".join(f"{k} {v}" for k, v in report["cameras_per_kind"].items()))
  for name in report.get("unknown_split_folders", ()):
    lines.append(f"  not read: {name}/ is not a split of {reader.SPLITS}")
  for s in report["skipped"]:
    lines.append(f"  skipped {s['split']}/{s['scenario']}/{s['timestamp']}: {s['file']}: {s['field']}: {s['reason']}")
  return "\n".join(lines)


def main(argv: Sequence[str]) -> int:
  """Builds with the command's flags; returns the exit status (1: bad input)."""
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  logging.set_verbosity(logging.WARNING)  # TFDS logs every step of the build at INFO
  f = flags.FLAGS
  try:
    report = build_dataset(
      f.raw,
      f.data_dir,
      f.splits,
      strict=f.strict,
      allow_missing_depth=f["allow-missing-depth"].value,
      depth_root=f.depth_root,
      visibility_root=f.visibility_root,
      skip_rsus=f.skip_rsus,
      workers=f.workers,
    )
  except reader.DataError as e:
    print(f"error: {e}", file=sys.stderr)
    return 1
  print(format_report(report))
  return 0


def define_flags() -> None:
  """The command's flags, defined only when this module is the program."""
  flags.DEFINE_string("raw", None, f"OPV2V(-Air) folder with split folders among {reader.SPLITS}.")
  flags.DEFINE_string("data_dir", None, "TFDS data_dir to write.")
  flags.DEFINE_list("splits", None, f"Comma-separated splits of {reader.SPLITS} to build (default: all present).")
  flags.DEFINE_boolean("strict", False, "Fail on the first bad frame.")
  flags.DEFINE_boolean(
    "allow-missing-depth", False, "Zero depth (unknown) for cameras without _depth{i}.png (plain OPV2V)."
  )
  flags.DEFINE_string(
    "depth_root", None, "Tree with RAW's split/scenario/agent layout holding _depth{i}.png (OPV2V-H: OPV2V_Hetero)."
  )
  flags.DEFINE_string(
    "visibility_root", None, "Tree with RAW's layout holding _bev_visibility.png (OPV2V-H: OPV2V/additional)."
  )
  flags.DEFINE_integer(
    "workers", os.cpu_count() or 1, "Processes that read and encode frames (default: every core).", lower_bound=1
  )
  flags.DEFINE_boolean("skip_rsus", False, "Leave RSU agents out (counted) instead of reading them as ground agents.")
  flags.mark_flags_as_required(["raw", "data_dir"])


if __name__ == "__main__":
  define_flags()
  app.run(main)
