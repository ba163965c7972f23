"""data_prep.build: the opv2v_air TFDS build, its read-back, bad frames and interrupted builds."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import textwrap

import numpy as np
import opv2v_handmade as hm
import pytest

from data_prep import build
from data_prep import reader
from data_prep.opv2v_air import builder as opv2v_air_builder

REPO = pathlib.Path(__file__).resolve().parents[1]
_ARRAY_FIELDS = (
  "agent_ids",
  "agent_kinds",
  "lidar_poses",
  "ego_speeds",
  "camera_agent",
  "camera_slot",
  "camera_intrinsics",
  "camera_to_agent",
  "box_ids",
  "boxes_world",
  "box_visible",
)


def _write_raw(root) -> pathlib.Path:
  """train: 2 good frames (with a UAV); validate: the same scene with frame 000070 corrupt."""
  hm.write(root, with_uav=True, split="train")
  bad = hm.write(root, with_uav=True, split="validate") / "650" / "000070_camera1.png"
  bad.write_bytes(bad.read_bytes()[:40])
  return bad


@pytest.fixture(scope="module")
def built(tmp_path_factory):
  root = tmp_path_factory.mktemp("build")
  bad_file = _write_raw(root / "raw")
  report = build.build_dataset(root / "raw", root / "tfds")
  return root, report, bad_file


def _assert_example_matches_frame(example, frame):
  assert example["scenario"].decode() == frame["scenario"]
  assert example["timestamp"].decode() == frame["timestamp"]
  for key in _ARRAY_FIELDS:
    got = np.asarray(example[key])
    assert got.dtype == frame[key].dtype, key
    np.testing.assert_array_equal(got, frame[key], err_msg=key)
  assert len(example["camera_images"]) == len(frame["camera_images"])
  for got, want in zip(example["camera_images"], frame["camera_images"]):
    assert got.dtype == np.uint8
    np.testing.assert_array_equal(got, want)
  for got, want in zip(example["camera_depths"], frame["camera_depths"]):
    assert got.dtype == np.uint16 and got.shape == want.shape + (1,)
    np.testing.assert_array_equal(got[..., 0], opv2v_air_builder.depth_to_centimetres(want))


def test_read_back_matches_reader(built):
  root, report, _ = built
  source = build.load_split(root / "tfds", "train")
  frames = reader.list_frames(root / "raw", "train")
  assert len(source) == len(frames) == 2
  for i, ref in enumerate(frames):
    _assert_example_matches_frame(source[i], reader.read_frame(ref))
  assert report["splits"]["train"] == {
    "frames": 2,
    "examples": 2,
    "skipped": 0,
    "agents_without_visibility": 0,
    "cameras_without_depth": 0,
    "agents_without_speed": 0,
    "rsus_left_out": 0,
  }


def test_depth_centimetres_round_trip(built):
  root, _, _ = built
  depth_cm = build.load_split(root / "tfds", "train")[0]["camera_depths"][8][..., 0]  # the UAV camera
  np.testing.assert_allclose(depth_cm / 100.0, hm.depth_metres(hm.UAV_ID, 0), atol=0.006)
  np.testing.assert_array_equal(
    opv2v_air_builder.depth_to_centimetres(np.array([0.0, 1.234, 655.35, 700.0, np.inf])), [0, 123, 65535, 0, 0]
  )


def test_bad_frame_is_skipped_and_reported(built, capsys):
  root, report, bad_file = built
  assert report["splits"]["validate"]["examples"] == 1
  assert report["splits"]["validate"]["skipped"] == 1
  [skipped] = report["skipped"]
  assert skipped["file"] == str(bad_file) and skipped["field"] == "camera1"
  assert (skipped["split"], skipped["timestamp"]) == ("validate", "000070")
  assert "truncated" in skipped["reason"]
  saved = json.loads((pathlib.Path(report["dataset_dir"]) / build.REPORT_NAME).read_text())
  assert saved["skipped"] == report["skipped"]
  assert len(build.load_split(root / "tfds", "validate")) == 1
  assert str(bad_file) in build.format_report(report)


def test_rerun_of_complete_build_is_noop(built):
  root, report, _ = built
  shard = next(pathlib.Path(report["dataset_dir"]).glob("*train.array_record*"))
  mtime = shard.stat().st_mtime_ns
  again = build.build_dataset(root / "raw", root / "tfds")
  assert again["already_built"] and again["splits"] == report["splits"]
  assert shard.stat().st_mtime_ns == mtime


def test_strict_raises_and_leaves_nothing_readable(tmp_path):
  _write_raw(tmp_path / "raw")
  with pytest.raises(reader.DataError, match="000070_camera1.png"):
    build.build_dataset(tmp_path / "raw", tmp_path / "tfds", strict=True)
  with pytest.raises(FileNotFoundError, match=r"python -m data_prep\.build") as info:
    build.load_split(tmp_path / "tfds", "train")
  assert str(tmp_path / "tfds") in str(info.value)
  report = build.build_dataset(tmp_path / "raw", tmp_path / "tfds", splits=["train"])
  assert report["splits"]["train"]["examples"] == 2 and not report["already_built"]
  with pytest.raises(FileNotFoundError, match="'validate' is not in"):
    build.load_split(tmp_path / "tfds", "validate")


def _run_python(code: str) -> subprocess.CompletedProcess:
  env = {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{REPO / 'tests'}"}
  return subprocess.run(
    [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, env=env, cwd=REPO, timeout=300
  )


def test_crash_mid_build_then_rebuild_without_tensorflow(tmp_path):
  raw, data_dir = tmp_path / "raw", tmp_path / "tfds"
  hm.write(raw, with_uav=True)
  # A process killed while generating (no cleanup runs): the second frame kills it.
  crashed = _run_python(f"""
      import os
      from data_prep import build, reader
      read_frame, calls = reader.read_frame, []
      def crash_on_second(ref, **kw):
        calls.append(ref)
        if len(calls) == 2:
          os._exit(3)
        return read_frame(ref, **kw)
      reader.read_frame = crash_on_second
      build.build_dataset({str(raw)!r}, {str(data_dir)!r})
  """)
  assert crashed.returncode == 3, crashed.stderr
  with pytest.raises(FileNotFoundError, match="no complete opv2v_air"):
    build.load_split(data_dir, "train")
  rebuilt = _run_python(f"""
      import json, sys
      from absl import flags
      from data_prep import build
      build.define_flags()
      flags.FLAGS(["build", "--raw", {str(raw)!r}, "--data_dir", {str(data_dir)!r}])
      assert build.main(["build"]) == 0
      source = build.load_split({str(data_dir)!r}, "train")
      examples = [source[i] for i in range(len(source))]
      print(json.dumps({{"n": len(examples), "tensorflow": "tensorflow" in sys.modules}}))
  """)
  assert rebuilt.returncode == 0, rebuilt.stderr
  assert "2 examples from 2 frames" in rebuilt.stdout
  assert json.loads(rebuilt.stdout.strip().splitlines()[-1]) == {"n": 2, "tensorflow": False}


def test_generated_dataset_reads_back(tiny_raw, tiny_tfds):
  raw, data_dir = tiny_raw, tiny_tfds
  split = reader.list_splits(raw)[0]
  source = build.load_split(data_dir, split)
  frames = reader.list_frames(raw, split)
  assert len(source) == len(frames)
  _assert_example_matches_frame(source[0], reader.read_frame(frames[0]))


def test_plain_opv2v_without_depth_needs_allow_missing_depth(tmp_path):
  hm.write(tmp_path / "raw", depth=None, visibility=False)
  with pytest.raises(reader.DataError, match="--allow-missing-depth") as info:
    build.build_dataset(tmp_path / "raw", tmp_path / "tfds")
  assert info.value.file.endswith("641/000068_depth0.png") and info.value.field == "depth0"
  report = build.build_dataset(tmp_path / "raw", tmp_path / "tfds", allow_missing_depth=True)
  assert report["splits"]["train"] == {
    "frames": 2,
    "examples": 2,
    "skipped": 0,
    "agents_without_visibility": 4,
    "cameras_without_depth": 16,
    "agents_without_speed": 0,
    "rsus_left_out": 0,
  }
  example = build.load_split(tmp_path / "tfds", "train")[1]
  assert all(not d.any() for d in example["camera_depths"]) and example["box_visible"].all()


def test_build_records_the_synthetic_world_it_was_made_from(tiny_raw, tiny_tfds):
  from data_prep import synth
  from data_prep.synth import generator

  identity = build.dataset_identity(tiny_tfds)
  assert identity["version"] == str(opv2v_air_builder.Opv2vAir.VERSION)
  assert identity["raw"] == build.raw_identity(tiny_raw, ["train", "validate", "test"])
  assert identity["raw"]["world_versions"] == [generator.WORLD_VERSION]
  assert identity["raw"]["scenarios"] == sum(synth.get_config("tiny").scenarios_per_split().values())
