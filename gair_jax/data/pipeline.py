"""The grain input pipeline: TFDS split -> (frame, ego) samples -> batches.

    ds = make_dataset(cfg.data, cfg.data.data_dir, "train", seed=cfg.seed, train=True,
                      lidar_range=cfg.lidar_range, num_epochs=None)
    it = iterate(ds)                    # grain DatasetIterator
    batch = next(it)                    # dict of NumPy arrays, docs/data_format.md §3
    state = it.get_state(); it.set_state(state)   # resume mid-epoch

Order of operations: the (frame, ego) index (one pass over the split, images left undecoded),
the process's shard (`index[process_index::process_count]`, equal lengths when
training), a shuffle per epoch (training only), `num_epochs` repeats, the
per-sample transform with a generator grain derives from the seed, the process
and the sample's position (no global RNG state), then batching (remainder
dropped when training). Two pipelines with the same arguments give identical
batches.
"""

from __future__ import annotations

import pathlib
from typing import Any, Sequence

import grain
import numpy as np
import tensorflow_datasets as tfds

from gair_jax.data.frame import ego_candidates, parse_example
from gair_jax.data.sample import make_sample

DATASET_NAME = "opv2v_air"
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
    raise FileNotFoundError(f"no {DATASET_NAME} dataset under {pathlib.Path(data_dir).absolute()} "
                            f"(config field data.data_dir); build it with {BUILD_COMMAND}")
  try:
    return tfds.data_source(DATASET_NAME, split=split, data_dir=str(data_dir), download=False,
                            decoders={name: _KeepEncoded() for name in ENCODED_FEATURES})
  except (ValueError, KeyError) as e:
    raise FileNotFoundError(f"{dataset_dir}: split {split!r} is not in the dataset: {e}") from e


def build_index(source: Sequence[Any], ego_kind: str, all_egos: bool) -> np.ndarray:
  """`(P, 2)` int64 `(example index, ego agent index)` pairs; frames without a valid ego are skipped."""
  pairs = [(i, ego) for i in range(len(source))
           for ego in ego_candidates(source[i]["agent_ids"], source[i]["agent_kinds"], ego_kind, all_egos)]
  return np.asarray(pairs, np.int64).reshape(-1, 2)


class _SampleTransform:
  """grain random map: `(example index, ego index)` and a generator -> one §3 sample."""

  def __init__(self, source, data_config, lidar_range, augment_images: bool):
    self._source = source
    self._config = data_config
    self._lidar_range = np.asarray(lidar_range, np.float64)
    self._augment = augment_images

  def __call__(self, pair, rng: np.random.Generator) -> dict[str, np.ndarray]:
    frame = parse_example(self._source[int(pair[0])])
    return make_sample(frame, int(pair[1]), self._config, lidar_range=self._lidar_range,
                       augment_images=self._augment, rng=rng)


def _process(process_index, process_count) -> tuple[int, int]:
  if process_index is None or process_count is None:
    import jax  # pylint: disable=g-import-not-at-top  (only for the defaults)
    process_index = jax.process_index() if process_index is None else process_index
    process_count = jax.process_count() if process_count is None else process_count
  if not 0 <= process_index < process_count:
    raise ValueError(f"process_index {process_index} not in [0, process_count={process_count})")
  return int(process_index), int(process_count)


def dataset_from_source(source: Sequence[Any], data_config, *, seed: int, train: bool, lidar_range,
                        process_index: int | None = None, process_count: int | None = None,
                        num_epochs: int | None = 1, index: np.ndarray | None = None) -> grain.IterDataset:
  """Batched samples from any random-access sequence of §2 examples.

  Args:
    source: `len()` and `[i]` giving §2 example dicts (a TFDS data source or a list).
    data_config: the `data` config block (batch_size is the global batch).
    seed: shuffle and augmentation seed.
    train: shuffle, random augmentation (if `data.augment`), all egos (if
      `data.all_egos_train`), drop the last partial batch and equal shards.
      Otherwise: file order, HEAL's eval transform, the first agent of
      `data.ego_kind` as the only ego, every sample kept.
    lidar_range: `(6,)` detection range of a vehicle frame.
    process_index, process_count: this process's input shard; default JAX's.
    num_epochs: passes over the shard; None repeats forever.
    index: the `build_index` pairs of `source` for this `train` setting, when
      the caller already has them (building them reads every record).

  Returns:
    A grain IterDataset of dicts of `(B, ...)` NumPy arrays (§3); `B` is
    `data.batch_size // process_count`.
  """
  process_index, process_count = _process(process_index, process_count)
  if data_config.batch_size % process_count:
    raise ValueError(f"data.batch_size={data_config.batch_size} is not divisible by "
                     f"process_count={process_count}")
  if index is None:
    index = build_index(source, data_config.ego_kind, train and data_config.all_egos_train)
  if train:
    index = index[:len(index) // process_count * process_count]
  ds = grain.MapDataset.source(index[process_index::process_count])
  if train:
    ds = ds.shuffle(seed=seed)
  if num_epochs != 1:
    ds = ds.repeat(num_epochs)
  transform = _SampleTransform(source, data_config, lidar_range, train and data_config.augment)
  aug_seed = int(np.random.SeedSequence([seed, process_index]).generate_state(1)[0])
  ds = ds.random_map(transform, seed=aug_seed)
  per_process_batch = data_config.batch_size // process_count
  read_options = grain.ReadOptions(num_threads=data_config.read_threads,
                                   prefetch_buffer_size=data_config.prefetch_batches * per_process_batch)
  return ds.to_iter_dataset(read_options).batch(per_process_batch, drop_remainder=train)


def make_dataset(data_config, data_dir, split: str, *, seed: int, train: bool, lidar_range,
                 process_index: int | None = None, process_count: int | None = None,
                 num_epochs: int | None = 1) -> grain.IterDataset:
  """`dataset_from_source` on the `opv2v_air` TFDS split `split` under `data_dir`."""
  return dataset_from_source(open_split(data_dir, split), data_config, seed=seed, train=train,
                             lidar_range=lidar_range, process_index=process_index,
                             process_count=process_count, num_epochs=num_epochs)


def iterate(dataset: grain.IterDataset) -> grain.DatasetIterator:
  """A checkpointable iterator: `next(it)`, `it.get_state()`, `it.set_state(state)`."""
  return iter(dataset)
