"""The grain input pipeline: TFDS split -> (frame, ego) samples -> batches.

    ds = make_dataset(cfg.data, cfg.data.data_dir, "train", seed=cfg.seed, train=True,
                      lidar_range=cfg.lidar_range, num_epochs=None)
    it = iterate(ds)                    # grain DatasetIterator
    batch = next(it)                    # dict of NumPy arrays, docs/data_format.md §3
    state = it.get_state(); it.set_state(state)   # resume mid-epoch

Training order: the (frame, ego) index (one pass over the split, images left
undecoded), one shuffle per epoch of the whole index, `num_epochs` repeats and
the per-sample transform with a generator grain derives from the seed and the
sample's position in that global stream (no global RNG state). Global batch
`b` is stream positions `[b B, (b + 1) B)` (`B = data.batch_size`); process `p`
of `N` reads rows `[p B / N, (p + 1) B / N)` of every global batch, and nothing
else. So the global batches, augmentation included, do not depend on the
process count: N processes with M devices each train on the same batches as
one process with N M devices. `start_batch` skips global batches (resuming).

Evaluation order: process `p` reads `index[p::N]` in file order, every sample
kept (the last batch may be short). Two pipelines with the same arguments give
identical batches.

Camera axes: each group's is the most cameras of its agent kinds in the
dataset's metadata (`cameras_per_kind`, recorded by the build; the defaults 4
and 1 for a source without it), so the model's `C` comes from the data.
"""

from __future__ import annotations

import collections.abc
from collections.abc import Sequence
import pathlib
from typing import Any

import grain
import numpy as np
import tensorflow_datasets as tfds

from gair_jax.data.frame import agents_in_range
from gair_jax.data.frame import ego_candidates
from gair_jax.data.frame import parse_example
from gair_jax.data.sample import group_cameras
from gair_jax.data.sample import make_sample

DATASET_NAME = "opv2v_air"
# The build's metadata key of the cameras per agent kind (data_prep.opv2v_air.builder.CAMERAS_KEY).
CAMERAS_KEY = "cameras_per_kind"
# Image features kept as PNG bytes: only the cameras a sample uses are decoded,
# and TFDS's NumPy decoder cannot read uint16 PNGs without OpenCV.
ENCODED_FEATURES = ("camera_images", "camera_depths")


class _KeepEncoded(tfds.decode.Decoder):
  """TFDS decoder that returns an image feature's encoded bytes (a list for a Sequence)."""

  def decode_example(self, serialized_example):
    return serialized_example

  def decode_example_np(self, serialized_example):
    return serialized_example

  def decode_batch_example_np(self, serialized_examples):
    return list(serialized_examples)


BUILD_COMMAND = "python -m data_prep.build --raw RAW --data_dir DATA_DIR"


def open_split(data_dir, split: str):
  """Random-access `opv2v_air` split of `data_dir` with camera images and depths as PNG bytes.

  Raises:
    FileNotFoundError: no built dataset under `data_dir` (the message names the
      build command), or `split` is not one of its splits.
  """
  dataset_dir = pathlib.Path(data_dir) / DATASET_NAME
  if not any(dataset_dir.glob("*/dataset_info.json")):
    raise FileNotFoundError(
      f"no {DATASET_NAME} dataset under {pathlib.Path(data_dir).absolute()} "
      f"(config field data.data_dir); build it with {BUILD_COMMAND}"
    )
  try:
    return tfds.data_source(
      DATASET_NAME,
      split=split,
      data_dir=str(data_dir),
      download=False,
      decoders={name: _KeepEncoded() for name in ENCODED_FEATURES},
    )
  except (ValueError, KeyError) as e:
    raise FileNotFoundError(f"{dataset_dir}: split {split!r} is not in the dataset: {e}") from e


def cameras_per_kind(source) -> dict[str, int] | None:
  """`{kind name: cameras}` from a TFDS source's metadata; None for a source without it (a list, an older build)."""
  info = getattr(source, "dataset_info", None)
  metadata = getattr(info, "metadata", None) or {}
  counts = metadata.get(CAMERAS_KEY)
  return None if counts is None else {str(k): int(v) for k, v in counts.items()}


def build_index(source: Sequence[Any], ego_kind: str, all_egos: bool) -> np.ndarray:
  """`(P, 2)` int64 `(example index, ego agent index)` pairs; frames without a valid ego are skipped."""
  pairs = [
    (i, ego)
    for i in range(len(source))
    for ego in ego_candidates(source[i]["agent_ids"], source[i]["agent_kinds"], ego_kind, all_egos)
  ]
  return np.asarray(pairs, np.int64).reshape(-1, 2)


def require_agents(source: Sequence[Any], index: np.ndarray, comm_range: float, vehicles: int, uavs: int) -> np.ndarray:
  """The pairs of `index` whose ego has at least `vehicles` vehicles and `uavs` UAVs within `comm_range`.

  The ego counts in its own kind (`frame.agents_in_range`); the order of
  `index` is kept. Evaluation's `eval.require_agents`: on the frames kept, a
  team of up to that many agents is always complete.
  """
  index = np.asarray(index, np.int64).reshape(-1, 2)

  def complete(example: int, ego: int) -> bool:
    have = agents_in_range(parse_example(source[int(example)]), int(ego), comm_range)
    return have[0] >= vehicles and have[1] >= uavs

  return index[np.array([complete(*pair) for pair in index], bool).reshape(-1)]


def example_scenarios(source: Sequence[Any], examples) -> list[str]:
  """The `scenario` name of each of `examples` (indices into `source`): evaluation's resampling unit."""
  names = [source[int(i)]["scenario"] for i in np.asarray(examples, np.int64).reshape(-1)]
  return [name.decode() if isinstance(name, bytes) else str(name) for name in names]


class _SampleTransform:
  """grain random map: `(example index, ego index)` and a generator -> one §3 sample."""

  def __init__(self, source, data_config, lidar_range, augment_images: bool, cameras: dict[int, int]):
    self._source = source
    self._config = data_config
    self._lidar_range = np.asarray(lidar_range, np.float64)
    self._augment = augment_images
    self._cameras = cameras

  def __call__(self, pair, rng: np.random.Generator) -> dict[str, np.ndarray]:
    frame = parse_example(self._source[int(pair[0])])
    return make_sample(
      frame,
      int(pair[1]),
      self._config,
      lidar_range=self._lidar_range,
      augment_images=self._augment,
      rng=rng,
      cameras=self._cameras,
    )


def _process(process_index, process_count) -> tuple[int, int]:
  if process_index is None or process_count is None:
    import jax  # only for the defaults

    process_index = jax.process_index() if process_index is None else process_index
    process_count = jax.process_count() if process_count is None else process_count
  if not 0 <= process_index < process_count:
    raise ValueError(f"process_index {process_index} not in [0, process_count={process_count})")
  return int(process_index), int(process_count)


class _ProcessRows(collections.abc.Sequence):
  """Stream positions of one process's rows: its `rows` consecutive samples of every global batch.

  Item `i` is position `(i // rows) * global_batch + first_row + i % rows`; only
  whole global batches of a `stream_length`-sample stream are covered.
  """

  def __init__(self, stream_length: int, global_batch: int, first_row: int, rows: int):
    self._length = stream_length // global_batch * rows
    self._global_batch, self._first_row, self._rows = global_batch, first_row, rows

  def __len__(self) -> int:
    return self._length

  def __getitem__(self, i: int) -> int:
    i = int(i) + self._length if i < 0 else int(i)
    if not 0 <= i < self._length:
      raise IndexError(i)
    batch, row = divmod(i, self._rows)
    return batch * self._global_batch + self._first_row + row


def dataset_from_source(
  source: Sequence[Any],
  data_config,
  *,
  seed: int,
  train: bool,
  lidar_range,
  process_index: int | None = None,
  process_count: int | None = None,
  num_epochs: int | None = 1,
  index: np.ndarray | None = None,
  start_batch: int = 0,
  cameras: dict[str, int] | None = None,
) -> grain.IterDataset:
  """Batched samples from any random-access sequence of §2 examples.

  Args:
    source: `len()` and `[i]` giving §2 example dicts (a TFDS data source or a list).
    data_config: the `data` config block (batch_size is the global batch).
    seed: shuffle and augmentation seed.
    train: shuffle, random augmentation (if `data.augment`), all egos (if
      `data.all_egos_train`), whole global batches only, each process its rows
      of them (module docstring). Otherwise: file order, HEAL's eval
      transform, the first agent of `data.ego_kind` as the only ego, every
      sample kept.
    lidar_range: `(6,)` detection range of a vehicle frame.
    process_index, process_count: this process's input shard; default JAX's.
    num_epochs: passes over the data; None repeats forever.
    index: the `build_index` pairs of `source` for this `train` setting, when
      the caller already has them (building them reads every record).
    start_batch: global batches to skip (training only): a run resumed at step
      `s` starts at batch `s`.
    cameras: `{kind name: cameras}` fixing each group's camera axis
      (`sample.group_cameras`); default: the source's metadata
      (`cameras_per_kind`), else 4 per vehicle and 1 per UAV.

  Returns:
    A grain IterDataset of dicts of `(B, ...)` NumPy arrays (§3); `B` is
    `data.batch_size // process_count`.
  """
  process_index, process_count = _process(process_index, process_count)
  if data_config.batch_size % process_count:
    raise ValueError(f"data.batch_size={data_config.batch_size} is not divisible by process_count={process_count}")
  if index is None:
    index = build_index(source, data_config.ego_kind, train and data_config.all_egos_train)
  per_process_batch = data_config.batch_size // process_count
  ds = grain.MapDataset.source(index if train else index[process_index::process_count])
  if train:
    ds = ds.shuffle(seed=seed)
  if num_epochs != 1:
    ds = ds.repeat(num_epochs)
  group_axes = group_cameras(cameras_per_kind(source) if cameras is None else cameras)
  transform = _SampleTransform(source, data_config, lidar_range, train and data_config.augment, group_axes)
  # Training: one generator stream for the whole (global) data; evaluation: one per shard.
  aug_seed = int(np.random.SeedSequence([seed, 0 if train else process_index]).generate_state(1)[0])
  ds = ds.random_map(transform, seed=aug_seed)
  if train:
    rows = _ProcessRows(len(ds), data_config.batch_size, process_index * per_process_batch, per_process_batch)
    ds = ds.slice(rows)[start_batch * per_process_batch :]
  read_options = grain.ReadOptions(
    num_threads=data_config.read_threads, prefetch_buffer_size=data_config.prefetch_batches * per_process_batch
  )
  return ds.to_iter_dataset(read_options).batch(per_process_batch, drop_remainder=train)


def make_dataset(
  data_config,
  data_dir,
  split: str,
  *,
  seed: int,
  train: bool,
  lidar_range,
  process_index: int | None = None,
  process_count: int | None = None,
  num_epochs: int | None = 1,
) -> grain.IterDataset:
  """`dataset_from_source` on the `opv2v_air` TFDS split `split` under `data_dir`."""
  return dataset_from_source(
    open_split(data_dir, split),
    data_config,
    seed=seed,
    train=train,
    lidar_range=lidar_range,
    process_index=process_index,
    process_count=process_count,
    num_epochs=num_epochs,
  )


def iterate(dataset: grain.IterDataset) -> grain.DatasetIterator:
  """A checkpointable iterator: `next(it)`, `it.get_state()`, `it.set_state(state)`."""
  return iter(dataset)
