"""The `opv2v_air` TFDS builder: one example per (scenario, timestamp).

Features are fixed by docs/data_format.md §2. The raw folder is TFDS's
`manual_dir` (`data_prep.build.build_dataset` passes it). Bad frames
(`reader.DataError`) are skipped and recorded in `Opv2vAir.skipped`, or
re-raised with `strict=True`; so is a frame with an agent whose camera count
differs from the one of its kind's first agent in the build. The counts per
kind go to the dataset's metadata (`CAMERAS_KEY`, `cameras_per_kind`), where
the input pipeline reads them. Examples keep the order of
`reader.list_frames` (shuffling disabled); grain shuffles at read time.
"""

from __future__ import annotations

from collections.abc import Iterator
import pathlib
from typing import Any

from etils import epath
import numpy as np
import tensorflow_datasets as tfds
import tqdm

from data_prep import reader
from data_prep.opv2v_air import frame_encoder
from data_prep.opv2v_air.depth_feature import DepthImage
from data_prep.opv2v_air.frame_encoder import depth_to_centimetres  # noqa: F401  (part of this module's API)

# Metadata key of the cameras per agent kind: `{kind name: count}` (`gair_jax.agents.NAMES`).
CAMERAS_KEY = "cameras_per_kind"

FEATURES = tfds.features.FeaturesDict(
  {
    "scenario": tfds.features.Text(),
    "timestamp": tfds.features.Text(),
    "agent_ids": tfds.features.Tensor(shape=(None,), dtype=np.int64),
    "agent_kinds": tfds.features.Tensor(shape=(None,), dtype=np.int32),
    # Raw bytes: TFDS would otherwise store float64 as float32 (tf.train.Example floats).
    "lidar_poses": tfds.features.Tensor(shape=(None, 6), dtype=np.float64, encoding=tfds.features.Encoding.BYTES),
    "ego_speeds": tfds.features.Tensor(shape=(None,), dtype=np.float32),
    "camera_agent": tfds.features.Tensor(shape=(None,), dtype=np.int32),
    "camera_slot": tfds.features.Tensor(shape=(None,), dtype=np.int32),
    "camera_intrinsics": tfds.features.Tensor(shape=(None, 3, 3), dtype=np.float32),
    "camera_to_agent": tfds.features.Tensor(shape=(None, 4, 4), dtype=np.float32),
    "camera_images": tfds.features.Sequence(tfds.features.Image(shape=(None, None, 3), dtype=np.uint8)),
    "camera_depths": tfds.features.Sequence(DepthImage(shape=(None, None, 1), dtype=np.uint16)),
    "box_ids": tfds.features.Tensor(shape=(None,), dtype=np.int64),
    "boxes_world": tfds.features.Tensor(shape=(None, 7), dtype=np.float32),
    # Two unknown dimensions: TFDS requires an explicit encoding.
    "box_visible": tfds.features.Tensor(shape=(None, None), dtype=np.bool_, encoding=tfds.features.Encoding.ZLIB),
  }
)


def to_example(frame: dict[str, Any]) -> dict[str, Any]:
  """A `reader.read_frame` dict, or one already `frame_encoder.encode`d -> the TFDS example (images as PNG bytes)."""
  if frame["camera_images"] and not isinstance(frame["camera_images"][0], bytes):
    frame = frame_encoder.encode(frame)
  return {key: frame[key] for key in FEATURES}


class Opv2vAir(tfds.core.GeneratorBasedBuilder):
  """OPV2V(-Air) cooperative ground-air frames: agents, cameras, depth, boxes."""

  VERSION = tfds.core.Version("3.0.0")
  RELEASE_NOTES = {
    "1.0.0": "Initial release (docs/data_format.md §2).",
    "2.0.0": (
      "Same features; marks the synthetic world v2 (data_prep.synth WORLD_VERSION 2: streets at any heading, "
      "occluders seen from above, tilting UAVs). Builds record their raw data in build_report.json's `raw`."
    ),
    "2.1.0": (
      "Same features; agent_kinds may be 2 (RSU); the metadata records the cameras per agent kind "
      "(cameras_per_kind); splits may include test_culvercity."
    ),
    "3.0.0": (
      "Same features; marks the synthetic world v3 (data_prep.synth WORLD_VERSION 3: more parking lots, most "
      "open ones behind hedges that hide their cars from the street; float32 shading)."
    ),
  }
  MANUAL_DOWNLOAD_INSTRUCTIONS = (
    "Point manual_dir at an OPV2V(-Air) folder RAW/{train,validate,test}/<scenario>/<agent>/, "
    "or run: python -m data_prep.build --raw RAW --data_dir TFDS_DIR"
  )

  def __init__(
    self,
    *,
    splits=None,
    strict: bool = False,
    allow_missing_depth: bool = False,
    roots: reader.Roots | None = None,
    skip_rsus: bool = False,
    workers: int = 1,
    **kwargs,
  ):
    """Args beyond TFDS's: `splits` to build (default: those present), `strict`
    (raise on a bad frame instead of skipping it), `allow_missing_depth`,
    `roots` (parallel depth / visibility trees), `skip_rsus` (leave RSUs out), `workers` (processes that read and
    encode frames; the shards do not depend on it)."""
    self._requested_splits = tuple(splits) if splits else None
    self._strict = strict
    self._options = frame_encoder.ReadOptions(allow_missing_depth, roots or reader.Roots(), skip_rsus)
    self._workers = workers
    self.cameras_per_kind: dict[str, int] = {}
    self.skipped: list[dict[str, str]] = []
    self.counts: dict[str, dict[str, int]] = {}
    super().__init__(**kwargs)

  @tfds.core.utils.classproperty
  @classmethod
  def code_path(cls) -> epath.Path:
    """This file. TFDS's own lookup needs `importlib_resources`, absent here."""
    return epath.Path(__file__)

  def _info(self) -> tfds.core.DatasetInfo:
    return tfds.core.DatasetInfo(
      builder=self,
      description=__doc__,
      features=FEATURES,
      disable_shuffling=True,
      metadata=tfds.core.MetadataDict(),
    )

  def _split_generators(self, dl_manager: tfds.download.DownloadManager):
    raw_dir = pathlib.Path(dl_manager.manual_dir)
    splits = self._requested_splits or reader.list_splits(raw_dir)
    if not splits:
      raise reader.DataError(raw_dir, "splits", f"no split folder among {reader.SPLITS}")
    return {split: self._generate_examples(reader.list_frames(raw_dir, split), split) for split in splits}

  def _generate_examples(self, frames: list[reader.FrameRef], split: str) -> Iterator[tuple[str, dict]]:
    counts = self.counts.setdefault(
      split,
      {
        "frames": len(frames),
        "examples": 0,
        "skipped": 0,
        "agents_without_visibility": 0,
        "cameras_without_depth": 0,
        "agents_without_speed": 0,
        "rsus_left_out": 0,
      },
    )
    encoded = frame_encoder.encode_frames(frames, self._options, self._workers)
    for ref, frame in tqdm.tqdm(encoded, total=len(frames), desc=f"opv2v_air {split}", unit="frame"):
      try:
        if isinstance(frame, reader.DataError):
          raise frame
        reader.check_camera_counts(frame, self.cameras_per_kind)
      except reader.DataError as e:
        if self._strict:
          raise
        counts["skipped"] += 1
        self.skipped.append(
          {
            "split": split,
            "scenario": ref.scenario,
            "timestamp": ref.timestamp,
            "file": e.file,
            "field": e.field,
            "reason": e.problem,
          }
        )
        continue
      counts["examples"] += 1
      counts["agents_without_visibility"] += len(frame["visibility_missing"])
      counts["cameras_without_depth"] += int(frame["depth_missing"].sum())
      counts["agents_without_speed"] += len(frame["speed_missing"])
      counts["rsus_left_out"] += len(frame["rsus_left_out"])
      self.info.metadata[CAMERAS_KEY] = dict(sorted(self.cameras_per_kind.items()))
      yield f"{ref.scenario}/{ref.timestamp}", {key: frame[key] for key in FEATURES}
    if not counts["examples"]:  # TFDS cannot write an empty split; say why instead.
      _raise_empty_split(split, frames, [s for s in self.skipped if s["split"] == split])


def _raise_empty_split(split: str, frames: list[reader.FrameRef], skipped: list[dict[str, str]]):
  if not skipped:
    raise reader.DataError(split, "frames", "split folder has no frames (no <agent>/<timestamp>.yaml)")
  first = skipped[0]
  hint = (
    " (plain OPV2V has no depth PNGs: build with --allow-missing-depth)" if first["field"].startswith("depth") else ""
  )
  raise reader.DataError(
    first["file"],
    first["field"],
    f"all {len(frames)} frames of split {split!r} are bad, e.g. this one: {first['reason']}{hint}",
  )
