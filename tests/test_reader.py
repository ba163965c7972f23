"""data_prep.reader on hand-made real-OPV2V-format folders and on generated ones."""

from __future__ import annotations

import math
import shutil

import numpy as np
import opv2v_handmade as hm
import pytest
import yaml

from data_prep import reader
from gair_jax import geometry


@pytest.fixture(scope="module")
def opv2v_carla24(tmp_path_factory):
  """Real OPV2V format (no agent_type, 4 cameras) + CARLA 24-bit depth + visibility + one UAV."""
  root = tmp_path_factory.mktemp("opv2v_carla24")
  hm.write(root, depth="carla24", visibility=True, with_uav=True)
  return root


@pytest.fixture(scope="module")
def carla24_frame(opv2v_carla24):
  return reader.read_frame(reader.list_frames(opv2v_carla24, "train")[0])


def test_lists_frames_with_their_agents(opv2v_carla24):
  frames = reader.list_frames(opv2v_carla24, "train")
  assert [f.timestamp for f in frames] == list(hm.TIMESTAMPS)
  assert all(f.agent_dirs == ("641", "650", str(hm.UAV_ID)) for f in frames)
  assert reader.list_splits(opv2v_carla24) == ["train"]


def test_agents_cameras_and_extrinsics(carla24_frame):
  f = carla24_frame
  np.testing.assert_array_equal(f["agent_ids"], [641, 650, hm.UAV_ID])
  np.testing.assert_array_equal(f["agent_kinds"], [0, 0, 1])  # no agent_type = vehicle
  np.testing.assert_array_equal(f["lidar_poses"], [hm.POSES[i] for i in (641, 650, hm.UAV_ID)])
  np.testing.assert_allclose(f["ego_speeds"], [30.0, 12.5, 0.0])
  np.testing.assert_array_equal(f["camera_agent"], [0, 0, 0, 0, 1, 1, 1, 1, 2])
  np.testing.assert_array_equal(f["camera_slot"], [0, 1, 2, 3, 0, 1, 2, 3, 0])
  np.testing.assert_array_equal(f["camera_intrinsics"][5], hm.INTRINSIC)
  # Built from cords and lidar_pose, not the yaml's (identity) extrinsic.
  want = geometry.camera_to_agent(hm.camera_cords(650, 1), hm.POSES[650])
  np.testing.assert_allclose(f["camera_to_agent"][5], want, atol=1e-5)
  assert not np.allclose(f["camera_to_agent"][5], np.eye(4))
  # The UAV's nadir camera looks straight down its agent frame's -z axis.
  np.testing.assert_allclose(f["camera_to_agent"][8][:3, 2], [0, 0, -1], atol=1e-6)
  assert f["camera_images"][5].dtype == np.uint8
  np.testing.assert_array_equal(f["camera_images"][5], hm.image_rgb(650, 1))


def test_world_boxes_and_visibility(carla24_frame):
  f = carla24_frame
  np.testing.assert_array_equal(f["box_ids"], [7, 8, 641, 650])
  np.testing.assert_allclose(f["boxes_world"], [hm.BOXES_WORLD[i] for i in (7, 8, 641, 650)], atol=1e-5)
  assert f["boxes_world"][0].tolist() == pytest.approx([10.1, 5.0, 0.9, 4.4, 1.8, 1.5, math.pi / 6], abs=1e-5)
  want = [[obj in hm.VISIBLE[a] for a in (641, 650, hm.UAV_ID)] for obj in (7, 8, 641, 650)]
  np.testing.assert_array_equal(f["box_visible"], want)
  assert f["visibility_missing"] == []


def test_carla24_depth_in_metres(carla24_frame):
  depth = carla24_frame["camera_depths"][6]
  assert depth.dtype == np.float32 and depth.shape == hm.IMAGE_HW
  np.testing.assert_allclose(depth, hm.depth_metres(650, 2), atol=1e-3)
  assert not carla24_frame["depth_missing"].any()


@pytest.mark.parametrize("kind, atol", [("uint8", 0.5), ("uint16", 0.005)])
def test_grey_depth_encodings_without_visibility(tmp_path, kind, atol):
  hm.write(tmp_path, depth=kind, visibility=False)
  f = reader.read_frame(reader.list_frames(tmp_path, "train")[1])
  np.testing.assert_allclose(f["camera_depths"][3], hm.depth_metres(641, 3), atol=atol)
  assert f["box_visible"].shape == (4, 2) and f["box_visible"].all()
  assert f["visibility_missing"] == [641, 650]


def test_missing_depth_raises_unless_allowed(tmp_path):
  hm.write(tmp_path, depth=None)  # plain OPV2V: no depth PNGs
  ref = reader.list_frames(tmp_path, "train")[0]
  with pytest.raises(reader.DataError, match=r"000068_depth0\.png.*'depth0'.*missing"):
    reader.read_frame(ref)
  f = reader.read_frame(ref, allow_missing_depth=True)
  assert f["depth_missing"].all() and len(f["camera_depths"]) == 8
  assert all(d.shape == hm.IMAGE_HW and not d.any() for d in f["camera_depths"])


def _corrupt(scenario_dir, name, text=None, data=None):
  path = scenario_dir / "650" / name
  if text is not None:
    path.write_text(text)
  elif data is not None:
    path.write_bytes(data)
  else:
    path.unlink()
  return path


def _replace_yaml_line(scenario_dir, key, new_line):
  path = scenario_dir / "650" / "000068.yaml"
  lines = path.read_text().splitlines()
  start = next(i for i, l in enumerate(lines) if l.startswith(f"{key}:"))
  end = next((i for i in range(start + 1, len(lines)) if not lines[i].startswith(("-", " "))), len(lines))
  path.write_text("\n".join(lines[:start] + ([new_line] if new_line else []) + lines[end:]) + "\n")


@pytest.mark.parametrize(
  "case, file, field",
  [
    ("missing camera file", "000068_camera2.png", "camera2"),
    ("truncated png", "000068_camera1.png", "camera1"),
    ("corrupt depth png", "000068_depth0.png", "depth0"),
    ("no lidar_pose", "000068.yaml", "lidar_pose"),
    ("nan pose", "000068.yaml", "lidar_pose"),
    ("wrong-length pose", "000068.yaml", "lidar_pose"),
    ("malformed yaml", "000068.yaml", "<yaml>"),
    ("bad object extent", "000068.yaml", "vehicles.7.extent"),
  ],
)
def test_bad_input_names_file_and_field(opv2v_carla24, tmp_path, case, file, field):
  root = tmp_path / "raw"
  shutil.copytree(opv2v_carla24, root)
  scenario_dir = root / "train" / hm.SCENARIO
  if case == "missing camera file":
    _corrupt(scenario_dir, file)
  elif case == "truncated png":
    data = (scenario_dir / "650" / file).read_bytes()
    _corrupt(scenario_dir, file, data=data[: len(data) // 2])
  elif case == "corrupt depth png":
    _corrupt(scenario_dir, file, data=b"\x89PNG\r\n\x1a\n garbage")
  elif case == "no lidar_pose":
    _replace_yaml_line(scenario_dir, "lidar_pose", None)
  elif case == "nan pose":
    _replace_yaml_line(scenario_dir, "lidar_pose", "lidar_pose: [20.0, .nan, 1.8, 0.0, 90.0, 0.0]")
  elif case == "wrong-length pose":
    _replace_yaml_line(scenario_dir, "lidar_pose", "lidar_pose: [20.0, 0.0, 1.8, 0.0, 90.0]")
  elif case == "malformed yaml":
    _corrupt(scenario_dir, file, text="lidar_pose: [1, 2\nvehicles: {: ]\n")
  elif case == "bad object extent":
    path = scenario_dir / "650" / file
    text = path.read_text().replace("- 2.2\n", "- oops\n", 1)
    path.write_text(text)
  with pytest.raises(reader.DataError) as info:
    reader.read_frame(reader.list_frames(root, "train")[0])
  assert info.value.file.endswith(f"650/{file}")
  assert info.value.field == field
  assert file in str(info.value) and field in str(info.value)


def test_reads_generated_folder(tiny_raw):
  raw = tiny_raw
  splits = reader.list_splits(raw)
  assert splits
  frames = reader.list_frames(raw, splits[0])
  assert frames
  for ref in frames[:2]:
    f = reader.read_frame(ref)
    a, k, m = len(f["agent_ids"]), len(f["camera_slot"]), len(f["box_ids"])
    assert np.all(np.diff(f["agent_ids"]) > 0)
    assert set(f["camera_slot"][f["agent_kinds"][f["camera_agent"]] == 0]) <= {0, 1, 2, 3}
    assert np.all(f["camera_slot"][f["agent_kinds"][f["camera_agent"]] == 1] == 0)
    assert f["box_visible"].shape == (m, a) and f["boxes_world"].shape == (m, 7)
    assert len(f["camera_images"]) == len(f["camera_depths"]) == k
    for image, depth in zip(f["camera_images"], f["camera_depths"]):
      assert image.shape[:2] == depth.shape and np.all(np.isfinite(depth)) and depth.min() >= 0


def test_skips_unfinished_scenarios(tmp_path):
  scenario_dir = hm.write(tmp_path)
  shutil.copytree(scenario_dir, scenario_dir.with_name(hm.SCENARIO + ".partial"))
  assert {f.scenario for f in reader.list_frames(tmp_path, "train")} == {hm.SCENARIO}


def test_non_utf8_yaml_names_file(opv2v_carla24, tmp_path):
  root = tmp_path / "raw"
  shutil.copytree(opv2v_carla24, root)
  path = _corrupt(root / "train" / hm.SCENARIO, "000068.yaml", data=b"lidar_pose: [1, 2]\nname: caf\xe9\n")
  with pytest.raises(
    reader.DataError, match=r"000068\.yaml: field '<file>': not UTF-8 text \(byte 0xe9 at offset 28\)"
  ):
    reader.read_frame(reader.list_frames(root, "train")[0])
  assert path.exists()


# Values of the wrong type or range put in place of every yaml field: nothing,
# text, empty and ragged lists, mappings, bools, an integer beyond float64.
_WRONG_VALUES = (None, "text", [], {}, True, -1, 10**400, [[1.0, 2.0], [3.0]], ["x"] * 6, {"a": 1})
# Whole yaml files that break the parser's constructors or nesting, or the numbers.
_HOSTILE_YAML = (
  "lidar_pose: " + "9" * 5000,
  "lidar_pose: !!timestamp 2001-13-45",
  "lidar_pose: !!binary AAA=",
  "lidar_pose: !!python/object:os.system {}",
  "a: " + "[" * 5000 + "]" * 5000,
  "lidar_pose: &loop [1, *loop]",
  "- just\n- a list",
  "\ufeff\x00\x01",
)


def _yaml_key_paths(node, prefix=()):
  """Every mapping key path of a parsed yaml, parents before children."""
  for key, value in node.items():
    yield prefix + (key,)
    if isinstance(value, dict):
      yield from _yaml_key_paths(value, prefix + (key,))


def _byte_mutations(rng: np.random.Generator, data: bytes) -> tuple[str, bytes]:
  """One random damage of a file's bytes: flipped bytes, truncation, random bytes or a non-UTF-8 byte."""
  kind = rng.choice(["flip", "truncate", "random", "latin1"])
  out = bytearray(data)
  if kind == "flip":
    for position in rng.integers(0, len(out), size=rng.integers(1, 9)):
      out[position] = rng.integers(0, 256)
  elif kind == "truncate":
    out = out[: rng.integers(0, len(out))]
  elif kind == "random":
    out = bytearray(rng.integers(0, 256, size=rng.integers(0, 300)).astype(np.uint8).tobytes())
  else:
    out.insert(int(rng.integers(0, len(out) + 1)), 0xE9)
  return str(kind), bytes(out)


@pytest.mark.slow
def test_fuzzed_inputs_raise_only_data_error(opv2v_carla24, tmp_path):
  """Damaged bytes of every kind of file and wrong types in every yaml field give DataError or a frame."""
  root = tmp_path / "raw"
  shutil.copytree(opv2v_carla24, root)
  scenario_dir = root / "train" / hm.SCENARIO
  ref = reader.list_frames(root, "train")[0]
  failures = []

  def check(case: str, path, data: bytes, field_prefix: str | None = None) -> None:
    original = path.read_bytes()
    path.write_bytes(data)
    try:
      reader.read_frame(ref)
    except reader.DataError as e:
      if not (e.file.startswith(str(root)) and e.field and str(e).startswith(e.file)):
        failures.append(f"{case}: DataError without a file and field: {e}")
      if field_prefix is not None and (e.file != str(path) or e.field.split(".")[0] != field_prefix):
        failures.append(f"{case}: DataError names {e.file} / {e.field!r}")
    except Exception as e:  # what the test looks for
      failures.append(f"{case}: {type(e).__name__}: {e}")
    finally:
      path.write_bytes(original)

  rng = np.random.default_rng(0)
  files = sorted(p for p in scenario_dir.glob("*/000068*") if p.suffix in (".yaml", ".png"))
  assert {p.name.split("_")[-1] for p in files} >= {"000068.yaml", "camera0.png", "depth0.png", "visibility.png"}
  for number in range(300):
    path = files[rng.integers(len(files))]
    kind, data = _byte_mutations(rng, path.read_bytes())
    check(f"#{number} {kind} {path.relative_to(root)}", path, data)

  for number, text in enumerate(_HOSTILE_YAML):
    check(f"hostile yaml #{number}", scenario_dir / "650" / "000068.yaml", text.encode())

  for agent in ("650", str(hm.UAV_ID)):
    path = scenario_dir / agent / "000068.yaml"
    parsed = yaml.safe_load(path.read_text())
    for key_path in _yaml_key_paths(parsed):
      for value in _WRONG_VALUES:
        mutated = yaml.safe_load(path.read_text())
        node = mutated
        for key in key_path[:-1]:
          node = node[key]
        node[key_path[-1]] = value
        check(
          f"{agent} {'.'.join(map(str, key_path))} = {str(value)[:20]}",
          path,
          yaml.safe_dump(mutated).encode(),
          field_prefix=str(key_path[0]),
        )
  assert not failures, "\n".join(failures[:20])


@pytest.mark.slow
def test_fuzzed_parallel_trees_and_agent_kinds_raise_only_data_error(tmp_path):
  """OPV2V-H's parallel depth / visibility files damaged, and AirV2X-style yamls with wrong values in every field."""
  import realdata_handmade as rd

  trees = rd.write_opv2v_h(tmp_path / "opv2v_h")
  roots = reader.Roots(depth=trees["depth_root"], visibility=trees["visibility_root"])
  airv2x = tmp_path / "airv2x"
  rd.write_airv2x(airv2x)
  failures = []

  def check(case: str, path, data: bytes, ref, **kwargs) -> None:
    original = path.read_bytes()
    path.write_bytes(data)
    try:
      reader.read_frame(ref, **kwargs)
    except reader.DataError as e:
      if not (e.file and e.field and str(e).startswith(e.file)):
        failures.append(f"{case}: DataError without a file and field: {e}")
    except Exception as e:  # what the test looks for
      failures.append(f"{case}: {type(e).__name__}: {e}")
    finally:
      path.write_bytes(original)

  rng = np.random.default_rng(1)
  ref = reader.list_frames(trees["raw"], rd.CULVERCITY)[0]
  files = sorted(trees["depth_root"].rglob("000068_*.png")) + sorted(trees["visibility_root"].rglob("000068_*.png"))
  for number in range(120):
    path = files[rng.integers(len(files))]
    kind, data = _byte_mutations(rng, path.read_bytes())
    check(f"#{number} {kind} {path.relative_to(tmp_path)}", path, data, ref, roots=roots)

  ref = reader.list_frames(airv2x, "train")[0]
  for agent in (rd.RSU_ID, rd.DRONE_ID):
    path = airv2x / "train" / hm.SCENARIO / str(agent) / "000068.yaml"
    parsed = yaml.safe_load(path.read_text())
    for key_path in _yaml_key_paths(parsed):
      for value in _WRONG_VALUES:
        mutated = yaml.safe_load(path.read_text())
        node = mutated
        for key in key_path[:-1]:
          node = node[key]
        node[key_path[-1]] = value
        case = f"{agent} {'.'.join(map(str, key_path))} = {str(value)[:20]}"
        for skip_rsus in (False, True):
          check(case, path, yaml.safe_dump(mutated).encode(), ref, skip_rsus=skip_rsus)
  assert not failures, "\n".join(failures[:20])
