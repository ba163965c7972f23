"""The public datasets' layouts: OPV2V-H (parallel depth / visibility trees, test_culvercity, no ego_speed)
and AirV2X-Perception style agents (6 vehicle cameras, an RSU, a drone), built, then read by the pipeline."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import opv2v_handmade as hm
import PIL.Image
import pytest
import realdata_handmade as rd

from configs.common import base_config
from data_prep import build
from data_prep import reader
from gair_jax import agents
from gair_jax.data import pipeline


def _data_config():
  cfg = base_config("tiny").data
  cfg.veh_final_dim = (40, 56)
  cfg.uav_final_dim = (40, 56)
  cfg.max_boxes = 8
  cfg.read_threads = 0
  cfg.batch_size = 2
  return cfg


def _first_batch(data_dir, split: str) -> dict[str, np.ndarray]:
  ds = pipeline.make_dataset(
    _data_config(), data_dir, split, seed=0, train=False, lidar_range=base_config("tiny").lidar_range
  )
  return next(pipeline.iterate(ds))


def _assert_ego_boxes(batch, row: int = 0) -> None:
  """Row `row`'s labels are objects 7 and 8 in ego 641's frame, to 1e-3."""
  mask = batch["gt_mask"][row]
  got = dict(zip(batch["gt_ids"][row][mask].tolist(), batch["gt_boxes"][row][mask]))
  assert sorted(got) == [7, 8]
  for obj_id, want in rd.EGO_BOXES.items():
    np.testing.assert_allclose(got[obj_id], want, atol=1e-3, err_msg=str(obj_id))


@pytest.fixture(scope="module")
def opv2v_h(tmp_path_factory):
  root = tmp_path_factory.mktemp("opv2v_h")
  trees = rd.write_opv2v_h(root)
  report = build.build_dataset(
    trees["raw"], root / "tfds", depth_root=trees["depth_root"], visibility_root=trees["visibility_root"]
  )
  return root, trees, report


def test_opv2v_h_builds_with_nothing_skipped(opv2v_h):
  root, trees, report = opv2v_h
  assert report["splits"] == {
    rd.CULVERCITY: {
      "frames": 2,
      "examples": 2,
      "skipped": 0,
      "agents_without_visibility": 0,
      "cameras_without_depth": 0,
      "agents_without_speed": 4,
      "rsus_left_out": 0,
    }
  }
  assert report["skipped"] == [] and report["unknown_split_folders"] == ["additional"]
  assert report["cameras_per_kind"] == {"vehicle": 4}
  assert "not read: additional/" in build.format_report(report)
  example = build.load_split(root / "tfds", rd.CULVERCITY)[0]
  assert np.isnan(example["ego_speeds"]).all()
  # The 512 x 512 maps, resampled, give opv2v_handmade's visibility.
  box_ids, agent_ids = example["box_ids"].tolist(), example["agent_ids"].tolist()
  want = [[obj in hm.VISIBLE[a] for a in agent_ids] for obj in box_ids]
  np.testing.assert_array_equal(example["box_visible"], want)
  # Depth from the parallel tree (8-bit metres), stored in centimetres.
  np.testing.assert_array_equal(
    example["camera_depths"][5][..., 0], np.clip(np.round(hm.depth_metres(650, 1)), 0, 255) * 100
  )


def test_opv2v_h_reads_back_into_a_batch_with_the_ego_frame_boxes(opv2v_h):
  root, _, _ = opv2v_h
  batch = _first_batch(root / "tfds", rd.CULVERCITY)
  assert batch["veh_ids"][0].tolist() == [641, 650, -1]
  assert batch["veh_images"].shape[2] == 4 and batch["uav_images"].shape[2] == 1  # no UAV kind: the default 1
  _assert_ego_boxes(batch)


def test_opv2v_h_without_its_parallel_trees_reads_nothing_of_them(tmp_path):
  trees = rd.write_opv2v_h(tmp_path)
  ref = reader.list_frames(trees["raw"], rd.CULVERCITY)[0]
  with pytest.raises(reader.DataError, match=r"OPV2V/test_culvercity/.*/641/000068_depth0\.png"):
    reader.read_frame(ref)
  frame = reader.read_frame(ref, allow_missing_depth=True)
  assert frame["visibility_missing"] == [641, 650] and frame["depth_missing"].all()
  (trees["depth_root"] / rd.CULVERCITY / hm.SCENARIO / "650" / "000068_depth2.png").unlink()
  with pytest.raises(reader.DataError) as info:
    reader.read_frame(ref, roots=reader.Roots(depth=trees["depth_root"]))
  assert info.value.file.endswith("OPV2V_Hetero/test_culvercity/" + hm.SCENARIO + "/650/000068_depth2.png")
  assert info.value.field == "depth2"


def test_unknown_split_names_are_refused(opv2v_h, tmp_path):
  _, trees, _ = opv2v_h
  with pytest.raises(reader.DataError, match="not a split of"):
    build.build_dataset(trees["raw"], tmp_path / "tfds", splits=["additional"])
  with pytest.raises(reader.DataError, match="visibility_root.*does not exist"):
    build.build_dataset(trees["raw"], tmp_path / "tfds", visibility_root=tmp_path / "nowhere")


@pytest.fixture(scope="module")
def airv2x(tmp_path_factory):
  root = tmp_path_factory.mktemp("airv2x")
  rd.write_airv2x(root / "raw")
  return root, build.build_dataset(root / "raw", root / "tfds")


def test_airv2x_agents_build_with_their_kinds_and_camera_counts(airv2x):
  root, report = airv2x
  assert report["splits"]["train"]["examples"] == 2 and report["skipped"] == []
  assert report["cameras_per_kind"] == {"vehicle": 6, "rsu": 4, "uav": 1}
  metadata = json.loads((pathlib.Path(report["dataset_dir"]) / "metadata.json").read_text())
  assert metadata[pipeline.CAMERAS_KEY] == report["cameras_per_kind"]
  example = build.load_split(root / "tfds", "train")[0]
  assert example["agent_ids"].tolist() == [641, rd.RSU_ID, rd.DRONE_ID]
  assert example["agent_kinds"].tolist() == [agents.VEHICLE, agents.RSU, agents.UAV]
  assert np.bincount(example["camera_agent"]).tolist() == [6, 4, 1]


def test_airv2x_batch_puts_the_rsu_in_the_vehicle_group_with_parked_cameras(airv2x):
  root, _ = airv2x
  batch = _first_batch(root / "tfds", "train")
  assert batch["veh_ids"][0].tolist() == [641, rd.RSU_ID, -1]
  assert batch["uav_ids"][0].tolist() == [rd.DRONE_ID, -1]
  assert batch["veh_images"].shape[2] == 6 and batch["uav_images"].shape[2] == 1
  rsu_cams = batch["veh_cam_to_agent"][0, 1]
  assert (rsu_cams[:4, 2, 3] < 100).all() and (rsu_cams[4:, 2, 3] == 1.0e6).all()  # 2 parked slots
  assert not batch["veh_images"][0, 1, 4:].any() and not batch["veh_depth"][0, 1, 4:].any()
  assert batch["veh_images"][0, 1, :4].any()
  _assert_ego_boxes(batch)


def test_skip_rsus_leaves_them_out_and_counts_them(tmp_path):
  rd.write_airv2x(tmp_path / "raw")
  report = build.build_dataset(tmp_path / "raw", tmp_path / "tfds", skip_rsus=True)
  assert report["splits"]["train"]["rsus_left_out"] == 2
  assert report["cameras_per_kind"] == {"vehicle": 6, "uav": 1}
  assert "2 RSU agent-frames left out" in build.format_report(report)
  assert build.load_split(tmp_path / "tfds", "train")[0]["agent_ids"].tolist() == [641, rd.DRONE_ID]


def test_a_frame_with_another_camera_count_is_a_build_error_naming_the_file(tmp_path):
  rd.write_airv2x(tmp_path / "raw", vehicle_cameras_at_second_timestamp=5)
  bad = tmp_path / "raw" / "train" / hm.SCENARIO / "641" / f"{hm.TIMESTAMPS[1]}.yaml"
  with pytest.raises(reader.DataError, match="a vehicle with 5 cameras.*have 6") as info:
    build.build_dataset(tmp_path / "raw", tmp_path / "strict", strict=True)
  assert info.value.file == str(bad)
  report = build.build_dataset(tmp_path / "raw", tmp_path / "lenient")
  assert report["splits"]["train"]["skipped"] == 1 and report["skipped"][0]["file"] == str(bad)


def test_agent_kinds_from_agent_type_and_negative_ids(tmp_path):
  scenario_dir = hm.write(tmp_path, depth="uint8")
  (scenario_dir / "650").rename(scenario_dir / "-650")
  frame = reader.read_frame(reader.list_frames(tmp_path, "train")[0])
  assert frame["agent_ids"].tolist() == [-650, 641]
  assert frame["agent_kinds"].tolist() == [agents.RSU, agents.VEHICLE]  # OpenCOOD's RSU: a negative id
  assert agents.default_ego(frame["agent_ids"], frame["agent_kinds"]) == 1
  path = scenario_dir / "641" / "000068.yaml"
  path.write_text(path.read_text() + "agent_type: blimp\n")
  with pytest.raises(reader.DataError, match="agent_type.*blimp") as info:
    reader.read_frame(reader.list_frames(tmp_path, "train")[0])
  assert info.value.file == str(path)


@pytest.mark.parametrize("size", [(256, 256), (512, 512), (100, 300)])
def test_visibility_of_any_size_is_resampled_to_the_label_grid(tmp_path, size):
  h, w = size
  vis = np.zeros(size, np.uint8)
  vis[: h // 2, w // 2 :] = 255  # agent-frame x > 0, y > 0 quadrant
  path = tmp_path / "v.png"
  PIL.Image.fromarray(vis).save(path)
  got = reader.read_visibility(path)
  want = np.zeros((256, 256), bool)
  want[:128, 128:] = True
  np.testing.assert_array_equal(got, want)


def test_two_workers_write_the_same_shards_as_one(tmp_path):
  hm.write(tmp_path / "raw", split="train", with_uav=True)
  hm.write(tmp_path / "raw", split="validate", with_uav=True)
  bad = tmp_path / "raw" / "validate" / hm.SCENARIO / "650" / "000070_camera1.png"
  bad.write_bytes(bad.read_bytes()[:40])
  reports = [build.build_dataset(tmp_path / "raw", tmp_path / f"w{n}", workers=n) for n in (1, 2)]
  assert reports[0]["splits"] == reports[1]["splits"] and reports[0]["skipped"] == reports[1]["skipped"]
  assert reports[1]["skipped"][0]["field"] == "camera1"  # a worker's DataError, with its file and field
  shards = [sorted(pathlib.Path(r["dataset_dir"]).glob("*.array_record*")) for r in reports]
  assert [p.name for p in shards[0]] == [p.name for p in shards[1]] and shards[0]
  for one, two in zip(*shards):
    assert one.read_bytes() == two.read_bytes(), one.name


def test_encoded_bytes_are_those_tfds_writes_from_pil_images(tmp_path):
  from data_prep.opv2v_air import builder
  from data_prep.opv2v_air import frame_encoder

  hm.write(tmp_path, depth="uint16", with_uav=True)
  frame = reader.read_frame(reader.list_frames(tmp_path, "train")[0])
  ours = builder.FEATURES.encode_example(builder.to_example(frame))
  pil = {
    **builder.to_example(frame),
    "camera_images": [PIL.Image.fromarray(i) for i in frame["camera_images"]],
    "camera_depths": [PIL.Image.fromarray(frame_encoder.depth_to_centimetres(d)) for d in frame["camera_depths"]],
  }
  theirs = builder.FEATURES.encode_example(pil)
  assert ours["camera_images"] == theirs["camera_images"] and ours["camera_depths"] == theirs["camera_depths"]


def test_parked_camera_points_fall_above_every_bev_grid(airv2x):
  from gair_jax.models import lift_splat

  root, _ = airv2x
  batch = _first_batch(root / "tfds", "train")
  frustum = lift_splat.frustum((40, 56), 8, np.linspace(1.0, 60.0, 4))
  fields = ("veh_intrinsics", "veh_cam_to_agent", "veh_post_rot", "veh_post_trans")
  parked = [batch[f][0, 1, 4:] for f in fields]
  points = np.asarray(lift_splat.frustum_to_agent(frustum, *parked, np.ones((2,), bool)))
  assert np.isfinite(points).all() and (points[..., 2] > 1.0e5).all()


def test_airv2x_source_converts_builds_and_gives_the_ego_frame_boxes(tmp_path):
  from data_prep import convert

  rd.write_airv2x_source(tmp_path / "src")
  summary = convert.convert_airv2x(tmp_path / "src", tmp_path / "raw")
  assert summary["frames"] == 2 and summary["agent_frames"] == {"drone": 2, "rsu": 2, "vehicle": 2}
  assert summary["classes"] == {0: 2, 1: 4, 2: 2} and summary["classes_kept"] == [1, 2, 3, 4, 5, 6]
  # The converted folder reads as the hand-written AirV2X-style one.
  rd.write_airv2x(tmp_path / "direct")
  [converted], [direct] = (reader.list_frames(tmp_path / d, "train")[:1] for d in ("raw", "direct"))
  got, want = reader.read_frame(converted), reader.read_frame(direct)
  for key in ("agent_ids", "agent_kinds", "box_ids", "camera_agent", "camera_slot"):
    np.testing.assert_array_equal(got[key], want[key], err_msg=key)
  for key in ("lidar_poses", "boxes_world", "camera_to_agent", "camera_intrinsics"):
    np.testing.assert_allclose(got[key], want[key], atol=1e-5, err_msg=key)
  report = build.build_dataset(tmp_path / "raw", tmp_path / "tfds")
  assert report["skipped"] == [] and report["cameras_per_kind"] == {"rsu": 4, "uav": 1, "vehicle": 6}
  _assert_ego_boxes(_first_batch(tmp_path / "tfds", "train"))


def test_airv2x_bad_pickles_name_file_and_field(tmp_path):
  import pickle

  from data_prep import convert

  sequence = rd.write_airv2x_source(tmp_path / "src")
  metadata = sequence / "timestamp_000068" / "agent_000700" / "metadata.pkl"
  good = metadata.read_bytes()
  metadata.write_bytes(good[: len(good) // 2])
  with pytest.raises(reader.DataError, match="corrupt pickle") as info:
    convert.convert_airv2x(tmp_path / "src", tmp_path / "raw")
  assert (info.value.file, info.value.field) == (str(metadata), "<pickle>")
  metadata.write_bytes(pickle.dumps({"agent_type": pathlib.Path("x")}))  # a global outside the allowed ones
  with pytest.raises(reader.DataError, match="refusing to load"):
    convert.convert_airv2x(tmp_path / "src", tmp_path / "raw")
  data = pickle.loads(good)
  data["agent_type"] = "blimp"
  metadata.write_bytes(pickle.dumps(data))
  with pytest.raises(reader.DataError) as info:
    convert.convert_airv2x(tmp_path / "src", tmp_path / "raw")
  assert (info.value.file, info.value.field) == (str(metadata), "agent_type")
  del data["agent_type"], data["front_camera"]
  metadata.write_bytes(pickle.dumps({**data, "agent_type": "rsu"}))
  with pytest.raises(reader.DataError) as info:
    convert.convert_airv2x(tmp_path / "src", tmp_path / "raw")
  assert info.value.field == "front_camera"


@pytest.mark.slow
def test_parked_slots_leave_the_rsu_bev_unchanged(airv2x):
  """Eval-mode encoder: the RSU's BEV from its 4 cameras equals that from 4 + 2 parked slots."""
  import jax
  import jax.numpy as jnp

  from configs.model import model_config
  from gair_jax.models import camera_encoder

  cfg = model_config("tiny")
  root, _ = airv2x
  batch = _first_batch(root / "tfds", "train")
  names = ("images", "intrinsics", "cam_to_agent", "post_rot", "post_trans")
  parked = [jnp.asarray(batch[f"veh_{f}"][:1, 1:2]) for f in names]  # (1, 1, 6, ...): the RSU
  real = [f[:, :, :4] for f in parked]
  mask = jnp.ones((1, 1), bool)
  encoder = camera_encoder.CameraEncoder(cfg.veh_encoder)
  variables = encoder.init(jax.random.PRNGKey(0), *real, mask, train=False)
  bev_real, _ = encoder.apply(variables, *real, mask, train=False)
  bev_parked, _ = encoder.apply(variables, *parked, mask, train=False)
  assert float(jnp.abs(bev_real).max()) > 0
  np.testing.assert_allclose(np.asarray(bev_parked), np.asarray(bev_real), rtol=1e-5, atol=1e-6)
