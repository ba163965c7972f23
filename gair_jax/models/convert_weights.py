r"""ImageNet weights for the image trunk, from a PyTorch state_dict file, without PyTorch.

  python -m gair_jax.models.convert_weights --arch resnet18 --torch resnet18-f37072fd.pth --out DIR

reads a `torch.save`d state_dict (the zip format of torch >= 1.6; e.g.
torchvision's `resnet18` ImageNet file) with a small unpickler that rebuilds
each tensor as a NumPy array (`read_state_dict`: `torch._utils._rebuild_tensor_v2`
-> `np.lib.stride_tricks.as_strided` over the stored bytes), maps it into
`ImageTrunk(arch='resnet18')`'s layout (`resnet18_variables`: OIHW conv
kernels to HWIO, BatchNorm weight / bias / running mean / running var to
`bn/` scale / bias / mean / var; `fc` and `num_batches_tracked` dropped) and writes
`DIR/image_trunk.npz` (`params/...` and `batch_stats/...` keys). A run with
`--config.model.image_trunk=resnet18 --config.model.image_trunk_init=DIR`
starts both camera encoders' trunks from it (`load_trunk_variables`); the
up-merge and the depth / feature heads start fresh.
"""

from __future__ import annotations

import pathlib
import pickle
import zipfile

from absl import app
from absl import flags
from flax import traverse_util
import numpy as np

TRUNK_FILE = "image_trunk.npz"
ARCHS = ("resnet18",)
RESNET18_BLOCKS = (2, 2, 2, 2)

# torch storage class name -> NumPy dtype of its elements.
_STORAGE_DTYPES = {
  "FloatStorage": np.float32,
  "DoubleStorage": np.float64,
  "HalfStorage": np.float16,
  "BFloat16Storage": None,  # no NumPy dtype: refused with a message
  "LongStorage": np.int64,
  "IntStorage": np.int32,
  "ShortStorage": np.int16,
  "CharStorage": np.int8,
  "ByteStorage": np.uint8,
  "BoolStorage": np.bool_,
}


class _Storage:
  """A storage class of the pickle (`torch.FloatStorage`, ...): its element dtype."""

  def __init__(self, name: str):
    self.name = name
    self.dtype = _STORAGE_DTYPES[name]


def _rebuild_tensor_v2(storage, offset, size, stride, requires_grad=False, hooks=None, metadata=None):
  """`torch._utils._rebuild_tensor_v2` as NumPy: a copy of the strided view of the storage's elements."""
  del requires_grad, hooks, metadata
  itemsize = storage.itemsize
  view = np.lib.stride_tricks.as_strided(
    storage[offset:], shape=tuple(size), strides=tuple(s * itemsize for s in stride), writeable=False
  )
  return np.array(view)


def _rebuild_parameter(data, requires_grad=False, hooks=None):
  del requires_grad, hooks
  return data


class _StateDict(dict):
  """The state_dict's `OrderedDict`: a dict that also takes the `_metadata` attribute torch pickles with it."""


class _Unpickler(pickle.Unpickler):
  """Unpickles a state_dict's `data.pkl`, reading each storage from the zip's `data/<key>` record."""

  _GLOBALS = {
    ("collections", "OrderedDict"): _StateDict,
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor_v2,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
  }

  def __init__(self, file, archive: zipfile.ZipFile, prefix: str, path):
    super().__init__(file)
    self._archive, self._prefix, self._path = archive, prefix, path

  def find_class(self, module, name):
    if (module, name) in self._GLOBALS:
      return self._GLOBALS[(module, name)]
    if module == "torch" and name in _STORAGE_DTYPES:
      return _Storage(name)
    raise pickle.UnpicklingError(f"{self._path}: unexpected object {module}.{name} in the state_dict")

  def persistent_load(self, pid):
    kind, storage, key, _location, numel = pid
    if kind != "storage" or not isinstance(storage, _Storage):
      raise pickle.UnpicklingError(f"{self._path}: unexpected persistent record {pid[:2]}")
    if storage.dtype is None:
      raise ValueError(f"{self._path}: {storage.name} tensors have no NumPy type; save the state_dict as float32")
    data = self._archive.read(f"{self._prefix}data/{key}")
    return np.frombuffer(data, dtype=storage.dtype, count=int(numel))


def read_state_dict(path) -> dict[str, np.ndarray]:
  """`{name: array}` of a `torch.save`d state_dict (zip format), read without PyTorch.

  Raises:
    ValueError: naming the file, for a legacy (non-zip) file or an unsupported tensor type.
  """
  path = pathlib.Path(path)
  if not zipfile.is_zipfile(path):
    raise ValueError(f"{path}: not a zip-format torch file (saved by torch < 1.6?); re-save it with torch.save")
  with zipfile.ZipFile(path) as archive:
    pickles = [n for n in archive.namelist() if n.endswith("data.pkl")]
    if len(pickles) != 1:
      raise ValueError(f"{path}: expected one data.pkl in the zip, found {pickles}")
    prefix = pickles[0][: -len("data.pkl")]
    with archive.open(pickles[0]) as file:
      state = _Unpickler(file, archive, prefix, path).load()
  if not isinstance(state, dict):
    raise ValueError(f"{path}: holds a {type(state).__name__}, not a state_dict (save model.state_dict())")
  return dict(state)


def _conv(state, name):
  return {"kernel": np.transpose(state[f"{name}.weight"], (2, 3, 1, 0))}  # OIHW -> HWIO


def _bn(state, name):
  """`(params, batch_stats)` of `blocks.MaskedBatchNorm` (its inner `bn`) from torch's BatchNorm2d entries."""
  params = {"scale": state[f"{name}.weight"], "bias": state[f"{name}.bias"]}
  stats = {"mean": state[f"{name}.running_mean"], "var": state[f"{name}.running_var"]}
  return {"bn": params}, {"bn": stats}


def resnet18_variables(state: dict[str, np.ndarray]) -> dict:
  """`{'params', 'batch_stats'}` of `ImageTrunk(arch='resnet18')`'s ResNet part from a torchvision state_dict.

  Raises:
    KeyError: naming the missing torchvision entry.
  """
  params, stats = {"conv1": _conv(state, "conv1")}, {}
  params["bn1"], stats["bn1"] = _bn(state, "bn1")
  for layer, num in enumerate(RESNET18_BLOCKS, start=1):
    for i in range(num):
      torch_name, name = f"layer{layer}.{i}", f"layer{layer}_block{i}"
      block_params, block_stats = {}, {}
      for conv_name, bn_name in (("conv1", "bn1"), ("conv2", "bn2")):
        block_params[conv_name] = _conv(state, f"{torch_name}.{conv_name}")
        block_params[bn_name], block_stats[bn_name] = _bn(state, f"{torch_name}.{bn_name}")
      if f"{torch_name}.downsample.0.weight" in state:
        block_params["down_conv"] = _conv(state, f"{torch_name}.downsample.0")
        block_params["down_bn"], block_stats["down_bn"] = _bn(state, f"{torch_name}.downsample.1")
      params[name], stats[name] = block_params, block_stats
  return {"params": params, "batch_stats": stats}


def write_trunk(out_dir, variables: dict) -> pathlib.Path:
  """Writes `out_dir/image_trunk.npz` (flattened `params/...`, `batch_stats/...` float32); returns its path."""
  out = pathlib.Path(out_dir) / TRUNK_FILE
  out.parent.mkdir(parents=True, exist_ok=True)
  flat = traverse_util.flatten_dict(variables, sep="/")
  np.savez(out, **{k: np.asarray(v, np.float32) for k, v in flat.items()})
  return out


def load_trunk_variables(folder) -> dict:
  """The `{'params', 'batch_stats'}` tree `write_trunk` wrote in `folder`.

  Raises:
    FileNotFoundError: naming the file and the command that writes it.
  """
  path = pathlib.Path(folder) / TRUNK_FILE
  if not path.exists():
    raise FileNotFoundError(
      f"config field model.image_trunk_init: no {path}; write it with "
      "python -m gair_jax.models.convert_weights --arch resnet18 --torch FILE.pth --out DIR"
    )
  with np.load(path) as data:
    return traverse_util.unflatten_dict({k: data[k] for k in data.files}, sep="/")


def main(argv) -> None:
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  variables = resnet18_variables(read_state_dict(flags.FLAGS.torch))
  out = write_trunk(flags.FLAGS.out, variables)
  count = sum(v.size for v in traverse_util.flatten_dict(variables["params"]).values())
  print(f"{flags.FLAGS.arch}: {count:,d} parameters written to {out}")


def define_flags() -> None:
  """The command's flags, defined only when this module is the program."""
  flags.DEFINE_enum("arch", "resnet18", ARCHS, "Architecture of the state_dict (torchvision's layout).")
  flags.DEFINE_string("torch", None, "The torch.save'd state_dict file (.pth).", required=True)
  flags.DEFINE_string("out", None, "Output folder (gets image_trunk.npz).", required=True)


if __name__ == "__main__":
  define_flags()
  app.run(main)
