"""The torch-free `.pth` reader, the ResNet-18 mapping into the image trunk, and (with torch) equal features."""

from __future__ import annotations

import collections
import io
import pickle
import sys
import types
import zipfile

import chex
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from configs import stage1 as stage1_config_lib
from gair_jax.models import camera_encoder
from gair_jax.models import convert_weights
from gair_jax.train import warm_start


class _FakeStorage:
  """The bytes of one tensor storage, as the fixture writes them."""

  def __init__(self, key: str, array: np.ndarray):
    self.key, self.array = key, array


def _write_pth(path, tensors: dict, monkeypatch) -> None:
  """Writes `tensors` ({name: (flat float32/int64 storage, offset, size, stride)}) as torch.save's zip would."""
  torch = types.ModuleType("torch")
  utils = types.ModuleType("torch._utils")

  def _rebuild_tensor_v2(*args):  # only its name is pickled
    raise AssertionError(args)

  _rebuild_tensor_v2.__module__, _rebuild_tensor_v2.__qualname__ = "torch._utils", "_rebuild_tensor_v2"
  utils._rebuild_tensor_v2 = _rebuild_tensor_v2
  storage_types = {}
  for name in ("FloatStorage", "LongStorage"):
    storage_types[name] = type(name, (), {"__module__": "torch"})
    setattr(torch, name, storage_types[name])
  torch._utils = utils
  monkeypatch.setitem(sys.modules, "torch", torch)
  monkeypatch.setitem(sys.modules, "torch._utils", utils)

  class Tensor:
    def __init__(self, storage, offset, size, stride):
      self.args = (storage, offset, size, stride, False, collections.OrderedDict())

    def __reduce__(self):
      return _rebuild_tensor_v2, self.args

  class Pickler(pickle.Pickler):
    def persistent_id(self, obj):
      if isinstance(obj, _FakeStorage):
        kind = "LongStorage" if obj.array.dtype == np.int64 else "FloatStorage"
        return ("storage", storage_types[kind], obj.key, "cpu", obj.array.size)
      return None

  storages, state = {}, collections.OrderedDict()
  for i, (name, (flat, offset, size, stride)) in enumerate(tensors.items()):
    storages[str(i)] = _FakeStorage(str(i), flat)
    state[name] = Tensor(storages[str(i)], offset, size, stride)
  state._metadata = {"": {"version": 1}}  # as `Module.state_dict()` sets it: pickled as the OrderedDict's state
  buffer = io.BytesIO()
  Pickler(buffer, protocol=2).dump(state)
  with zipfile.ZipFile(path, "w") as archive:
    archive.writestr("resnet/data.pkl", buffer.getvalue())
    archive.writestr("resnet/version", "3\n")
    for key, storage in storages.items():
      archive.writestr(f"resnet/data/{key}", storage.array.tobytes())


def test_reader_rebuilds_strided_offset_and_integer_tensors(tmp_path, monkeypatch):
  flat = np.arange(30, dtype=np.float32)
  path = tmp_path / "tiny.pth"
  _write_pth(
    path,
    {
      "weight": (flat, 0, (2, 3), (3, 1)),
      "transposed": (flat, 0, (3, 2), (1, 3)),
      "offset": (flat, 6, (4,), (2,)),
      "num_batches_tracked": (np.array([7], np.int64), 0, (), ()),
    },
    monkeypatch,
  )
  monkeypatch.delitem(sys.modules, "torch")  # the reader needs no torch
  state = convert_weights.read_state_dict(path)
  np.testing.assert_array_equal(state["weight"], flat[:6].reshape(2, 3))
  np.testing.assert_array_equal(state["transposed"], flat[:6].reshape(2, 3).T)
  np.testing.assert_array_equal(state["offset"], flat[6:14:2])
  assert state["num_batches_tracked"].dtype == np.int64 and int(state["num_batches_tracked"]) == 7
  with pytest.raises(ValueError, match="not a zip-format"):
    (tmp_path / "legacy.pth").write_bytes(b"\x80\x02legacy")
    convert_weights.read_state_dict(tmp_path / "legacy.pth")


def _torchvision_resnet18_shapes() -> dict[str, tuple[int, ...]]:
  """Shapes of torchvision's resnet18 state_dict entries up to layer4 (what the mapping reads)."""
  shapes = {"conv1.weight": (64, 3, 7, 7)}
  bn = lambda name, c: {f"{name}.{k}": (c,) for k in ("weight", "bias", "running_mean", "running_var")}  # noqa: E731
  shapes.update(bn("bn1", 64))
  width_in = 64
  for layer, width in enumerate((64, 128, 256, 512), start=1):
    for i in range(2):
      prefix, cin = f"layer{layer}.{i}", width_in if i == 0 else width
      shapes[f"{prefix}.conv1.weight"] = (width, cin, 3, 3)
      shapes[f"{prefix}.conv2.weight"] = (width, width, 3, 3)
      shapes.update(bn(f"{prefix}.bn1", width))
      shapes.update(bn(f"{prefix}.bn2", width))
      if i == 0 and layer > 1:
        shapes[f"{prefix}.downsample.0.weight"] = (width, cin, 1, 1)
        shapes.update(bn(f"{prefix}.downsample.1", width))
    width_in = width
  return shapes


def _trunk(variant="tiny"):
  config = stage1_config_lib.get_config(variant)
  encoder = config.model.veh_encoder
  trunk_config = ml_collections.ConfigDict(dict(encoder.image, num_depth_bins=int(encoder.ddiscr[2])))
  return camera_encoder.ImageTrunk(trunk_config, "resnet18")


def test_mapped_resnet18_fits_the_trunk_and_warm_starts_both_encoders():
  rng = np.random.default_rng(0)
  state = {k: rng.standard_normal(s).astype(np.float32) for k, s in _torchvision_resnet18_shapes().items()}
  state["fc.weight"] = np.zeros((1000, 512), np.float32)  # dropped
  converted = convert_weights.resnet18_variables(state)
  trunk = _trunk()
  images = jnp.zeros((1, 64, 64, 3))
  shapes = jax.eval_shape(lambda x: trunk.init(jax.random.key(0), x, jnp.ones(1, bool), False), images)
  for collection in ("params", "batch_stats"):
    fresh = {k: shapes[collection][k] for k in converted[collection]}
    chex.assert_trees_all_equal_shapes(fresh, converted[collection])
  np.testing.assert_array_equal(converted["params"]["conv1"]["kernel"], state["conv1.weight"].transpose(2, 3, 1, 0))
  np.testing.assert_array_equal(
    converted["batch_stats"]["layer2_block0"]["down_bn"]["bn"]["var"], state["layer2.0.downsample.1.running_var"]
  )

  fresh_trunk = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), shapes)
  variables = {c: {g: {"image_trunk": fresh_trunk[c], "other": {}} for g in warm_start.ENCODERS} for c in fresh_trunk}
  started, report = warm_start.with_image_trunk(variables, converted, "DIR")
  assert report["encoders"] == list(warm_start.ENCODERS)
  for group in warm_start.ENCODERS:
    chex.assert_trees_all_equal(
      started["params"][group]["image_trunk"]["layer4_block1"], converted["params"]["layer4_block1"]
    )
    assert not started["params"][group]["image_trunk"]["depth_head"]["kernel"].any()  # not in the file: stays fresh
  with pytest.raises(ValueError, match=r"model\.image_trunk_init='DIR'.*model\.image_trunk"):
    bad = {**converted, "params": {**converted["params"], "conv1": {"kernel": np.zeros((3, 3, 3, 8), np.float32)}}}
    warm_start.with_image_trunk(variables, bad, "DIR")


def test_written_trunk_reads_back(tmp_path):
  variables = {"params": {"conv1": {"kernel": np.ones((7, 7, 3, 64), np.float32)}}, "batch_stats": {}}
  variables["batch_stats"]["bn1"] = {"bn": {"mean": np.zeros(64, np.float32)}}
  convert_weights.write_trunk(tmp_path, variables)
  chex.assert_trees_all_equal(convert_weights.load_trunk_variables(tmp_path), variables)
  with pytest.raises(FileNotFoundError, match="convert_weights --arch resnet18"):
    convert_weights.load_trunk_variables(tmp_path / "missing")


def test_converted_torchvision_resnet18_gives_the_same_features(tmp_path):
  torch = pytest.importorskip("torch")  # the bench extra; never installed in CI
  torchvision = pytest.importorskip("torchvision")
  torch.manual_seed(0)
  model = torchvision.models.resnet18(weights=None).eval()
  with torch.no_grad():  # non-trivial BatchNorm statistics
    for module in model.modules():
      if isinstance(module, torch.nn.BatchNorm2d):
        module.running_mean.uniform_(-0.5, 0.5)
        module.running_var.uniform_(0.5, 2.0)
  torch.save(model.state_dict(), tmp_path / "resnet18.pth")
  converted = convert_weights.resnet18_variables(convert_weights.read_state_dict(tmp_path / "resnet18.pth"))

  images = np.random.default_rng(0).standard_normal((2, 96, 128, 3)).astype(np.float32)
  with torch.no_grad():
    x = torch.from_numpy(images.transpose(0, 3, 1, 2))
    x = model.maxpool(model.relu(model.bn1(model.conv1(x))))
    want = model.layer4(model.layer3(model.layer2(model.layer1(x)))).numpy().transpose(0, 2, 3, 1)

  trunk = _trunk()
  valid = jnp.ones(2, bool)
  variables = trunk.init(jax.random.key(0), images, valid, False)
  variables = {c: {**variables[c], **converted[c]} for c in ("params", "batch_stats")}
  _, state = trunk.apply(variables, images, valid, False, capture_intermediates=True)
  got = np.asarray(state["intermediates"]["layer4_block1"]["__call__"][0])
  np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4 * np.abs(want).max())


def test_model_builds_with_the_resnet18_trunk_of_torchvisions_size():
  from gair_jax import models
  from gair_jax.data import synthetic

  config = stage1_config_lib.get_config("tiny")
  config.model.image_trunk = "resnet18"
  model = models.build_model(config.model)
  batch = synthetic.synthetic_batch(config, 1)
  shapes = jax.eval_shape(lambda b: model.init({"params": jax.random.key(0)}, b, train=False), batch)
  trunk = shapes["params"]["veh_encoder"]["image_trunk"]
  resnet = [trunk[k] for k in trunk if k == "conv1" or k == "bn1" or k.startswith("layer")]
  # torchvision's resnet18 has 11,689,512 parameters, 513,000 of them in the classifier (fc).
  assert sum(leaf.size for leaf in jax.tree.leaves(resnet)) == 11_689_512 - 513_000
