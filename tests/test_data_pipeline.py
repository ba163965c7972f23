"""Tests of the grain input pipeline (gair_jax/data) on hand-made §2 examples and on `tiny_tfds`."""

from __future__ import annotations

import numpy as np
import pytest

from configs.common import base_config
from gair_jax import agents
from gair_jax import geometry
from gair_jax.data import augment
from gair_jax.data import dataset_from_source
from gair_jax.data import iterate
from gair_jax.data import make_dataset
from gair_jax.data import synthetic
from gair_jax.data.frame import parse_example

RAW_HW = (60, 80)
LIDAR_RANGE = (-25.6, -25.6, -3.0, 25.6, 25.6, 1.0)
EGO_POSE = np.array([100.0, 50.0, 1.9, 0.0, 30.0, 0.0])
# id -> (kind, pose). 12 is 80 m from the ego, outside the 70 m comm range.
AGENTS = {
  10: (0, EGO_POSE),
  11: (0, np.array([120.0, 50.0, 1.9, 0.0, 0.0, 0.0])),
  12: (0, np.array([100.0, 130.0, 1.9, 0.0, -90.0, 0.0])),
  20: (1, np.array([110.0, 60.0, 50.0, 0.0, 90.0, 0.0])),
  21: (1, np.array([95.0, 45.0, 50.0, 0.0, 0.0, 0.0])),
}
# Object id -> (centre in the ego frame, ids of the agents that see it).
OBJECTS = {
  100: ((5.0, 2.0, -1.0), (10,)),  # in range, seen by the ego
  101: ((-6.0, 3.0, -1.0), ()),  # in range, seen by nobody
  102: ((12.0, -8.0, -1.0), (20,)),  # in range, seen by UAV 20 only
  103: ((40.0, 0.0, -1.0), (10, 11)),  # outside the x range
  104: ((3.0, 3.0, 4.0), (10,)),  # outside the z range
  105: ((0.0, 20.0, -1.0), (12,)),  # seen only by agent 12, not in the sample
}


def data_config(**overrides):
  cfg = base_config("tiny").data
  cfg.veh_final_dim = (40, 56)
  cfg.uav_final_dim = (32, 32)
  cfg.max_boxes = 8
  cfg.read_threads = 0
  for key, value in overrides.items():
    cfg[key] = value
  return cfg


def make_example(agent_ids=(10, 11, 12, 20, 21), shift=(0.0, 0.0), name="2021_08_20_21_10_24"):
  """A §2 example over `agent_ids` of AGENTS, every pose and box moved by `shift` (world x, y)."""
  rng = np.random.default_rng(sum(agent_ids) + int(shift[0]))
  offset = np.array([shift[0], shift[1], 0, 0, 0, 0])
  poses = np.stack([AGENTS[i][1] + offset for i in agent_ids])
  kinds = np.array([AGENTS[i][0] for i in agent_ids], np.int32)
  intrinsic = np.array([[40.0, 0, 40.0], [0, 40.0, 30.0], [0, 0, 1]], np.float32)
  cam_agent, cam_slot, cam_to_agent = [], [], []
  for a, pose in enumerate(poses):
    yaws, pitch = ((0, 100, -100, 180), 0.0) if kinds[a] == 0 else ((0,), -90.0)
    for slot, yaw in enumerate(yaws):
      cords = pose + np.array([0.5, 0, 0.2, 0, yaw, pitch])
      cam_agent.append(a)
      cam_slot.append(slot)
      cam_to_agent.append(geometry.camera_to_agent(cords, pose))
  k = len(cam_agent)
  ego_to_world = geometry.pose_to_matrix(EGO_POSE + offset)
  box_ids = [i for i in OBJECTS] + [i for i in agent_ids if kinds[list(agent_ids).index(i)] == 0]
  boxes, visible = [], []
  for centre, seen_by in OBJECTS.values():
    world = geometry.transform_boxes(ego_to_world, [[*centre, 4.0, 2.0, 1.5, 0.1]])[0]
    boxes.append(world)
    visible.append([i in seen_by for i in agent_ids])
  for i in box_ids[len(OBJECTS) :]:  # each vehicle agent's own box, seen by everyone
    pose = AGENTS[i][1] + offset
    boxes.append([pose[0], pose[1], 0.75, 4.0, 2.0, 1.5, np.deg2rad(pose[4])])
    visible.append([True] * len(agent_ids))
  return {
    "scenario": name,
    "timestamp": f"{int(shift[0]):06d}",
    "agent_ids": np.array(agent_ids, np.int64),
    "agent_kinds": kinds,
    "lidar_poses": poses,
    "ego_speeds": np.zeros(len(agent_ids), np.float32),
    "camera_agent": np.array(cam_agent, np.int32),
    "camera_slot": np.array(cam_slot, np.int32),
    "camera_intrinsics": np.repeat(intrinsic[None], k, 0),
    "camera_to_agent": np.array(cam_to_agent, np.float32),
    "camera_images": [rng.integers(0, 256, RAW_HW + (3,), dtype=np.uint8) for _ in range(k)],
    "camera_depths": [rng.integers(0, 5000, RAW_HW + (1,), dtype=np.uint16) for _ in range(k)],
    "box_ids": np.array(box_ids, np.int64),
    "boxes_world": np.array(boxes, np.float32),
    "box_visible": np.array(visible, bool),
  }


# Frame 2 has no vehicle (skipped); in frame 3 the ego has no collaborator.
SOURCE = [make_example(), make_example(shift=(1000.0, 0.0)), make_example((20, 21)), make_example((11,))]


def first_batch(cfg, source=SOURCE, train=False, **kwargs):
  ds = dataset_from_source(
    source, cfg, seed=0, train=train, lidar_range=LIDAR_RANGE, process_index=0, process_count=1, **kwargs
  )
  return next(iterate(ds))


@pytest.fixture(scope="module")
def eval_batch():
  return first_batch(data_config())


def expected_fields(b, v, u, m, veh_hw, uav_hw):
  fields = {
    "ego_kind": ((b,), np.int32),
    "ego_pose": ((b, 6), np.float32),
    "gt_boxes": ((b, m, 7), np.float32),
    "gt_mask": ((b, m), bool),
    "gt_ids": ((b, m), np.int32),
    "gt_seen_by_vehicle": ((b, m), bool),
    "gt_seen_by_uav": ((b, m), bool),
    "uav_offset_gt": ((b, u, 3), np.float32),
  }
  for g, n, c, (h, w) in (("veh", v, 4, veh_hw), ("uav", u, 1, uav_hw)):
    fields.update(
      {
        f"{g}_mask": ((b, n), bool),
        f"{g}_ids": ((b, n), np.int32),
        f"{g}_images": ((b, n, c, h, w, 3), np.float32),
        f"{g}_depth": ((b, n, c, h, w), np.float32),
        f"{g}_intrinsics": ((b, n, c, 3, 3), np.float32),
        f"{g}_cam_to_agent": ((b, n, c, 4, 4), np.float32),
        f"{g}_post_rot": ((b, n, c, 3, 3), np.float32),
        f"{g}_post_trans": ((b, n, c, 3), np.float32),
        f"{g}_agent_to_ego": ((b, n, 4, 4), np.float32),
        f"{g}_pose": ((b, n, 6), np.float32),
        f"{g}_gt_boxes": ((b, n, m, 7), np.float32),
        f"{g}_gt_mask": ((b, n, m), bool),
      }
    )
  return fields


def test_fields_shapes_dtypes_and_masks(eval_batch):
  fields = expected_fields(2, 3, 2, 8, (40, 56), (32, 32))
  assert set(eval_batch) == set(fields)
  for key, (shape, dtype) in fields.items():
    assert eval_batch[key].shape == shape and eval_batch[key].dtype == dtype, key
  np.testing.assert_array_equal(eval_batch["veh_ids"][0], [10, 11, -1])  # 12 is out of comm range
  np.testing.assert_array_equal(eval_batch["veh_mask"][0], [True, True, False])
  np.testing.assert_array_equal(eval_batch["uav_ids"][0], [21, 20])  # nearest first
  assert not eval_batch["veh_images"][0, 2].any() and not eval_batch["veh_pose"][0, 2].any()
  np.testing.assert_allclose(eval_batch["veh_agent_to_ego"][0, 0], np.eye(4), atol=1e-6)
  np.testing.assert_allclose(eval_batch["ego_pose"][1], EGO_POSE + [1000, 0, 0, 0, 0, 0])
  # Depth comes back in metres, 0 = unknown; images are ImageNet-normalised.
  assert 0 < eval_batch["veh_depth"][0, 0].max() < 50.01
  assert eval_batch["veh_images"][0, :2].min() < -1.5 and eval_batch["veh_images"][0, :2].max() > 2.0


def test_skipped_frame_and_lonely_ego():
  ds = dataset_from_source(
    SOURCE, data_config(), seed=0, train=False, lidar_range=LIDAR_RANGE, process_index=0, process_count=1
  )
  batches = list(iterate(ds))
  ego_ids = np.concatenate([b["veh_ids"][:, 0] for b in batches])
  np.testing.assert_array_equal(ego_ids, [10, 10, 11])  # the UAV-only frame is skipped
  last = batches[-1]
  np.testing.assert_array_equal(last["veh_mask"][0], [True, False, False])
  assert not last["uav_mask"].any()


def test_range_and_visibility_filtering(eval_batch):
  ids = eval_batch["gt_ids"][0][eval_batch["gt_mask"][0]]
  assert sorted(ids) == [100, 102]  # agents' own boxes, 101 (unseen), 103/104 (range), 105 (absent agent)
  centres = eval_batch["gt_boxes"][0][eval_batch["gt_mask"][0], :3]
  np.testing.assert_allclose(centres[np.argsort(ids)], [OBJECTS[100][0], OBJECTS[102][0]], atol=1e-3)
  assert not eval_batch["gt_boxes"][0][~eval_batch["gt_mask"][0]].any()
  assert (eval_batch["gt_ids"][0][~eval_batch["gt_mask"][0]] == -1).all()
  # Who sees each label: 100 the ego vehicle, 102 UAV 20 only; padding nobody.
  seen = {
    int(i): (bool(v), bool(u))
    for i, v, u in zip(*(eval_batch[k][0] for k in ("gt_ids", "gt_seen_by_vehicle", "gt_seen_by_uav")))
  }
  assert seen == {100: (True, False), 102: (False, True), -1: (False, False)}

  # Single view, in each agent's own frame and range: the ego sees 100; vehicle 11 sees 103 (outside
  # the ego's range, inside its own); UAV 20 sees 102 (UAV z range).
  def own_box(obj, agent):
    world = geometry.transform_boxes(geometry.pose_to_matrix(EGO_POSE), [[*OBJECTS[obj][0], 4, 2, 1.5, 0.1]])
    return geometry.transform_boxes(np.linalg.inv(geometry.pose_to_matrix(AGENTS[agent][1])), world)

  for g, slot, obj, agent in (("veh", 0, 100, 10), ("veh", 1, 103, 11), ("uav", 1, 102, 20)):
    single = eval_batch[f"{g}_gt_boxes"][0, slot][eval_batch[f"{g}_gt_mask"][0, slot]]
    np.testing.assert_allclose(single, own_box(obj, agent), atol=1e-3)
  assert not eval_batch["uav_gt_mask"][0, 0].any()  # UAV 21 sees nothing


def test_no_agent_of_the_team_is_labelled_even_outside_the_sample():
  # HEAL's rule: vehicle 11 is in range and seen by everyone, but it is one of the team's agents, so no sample
  # labels it: not the vehicle-ego sample that leaves it out (max_vehicles = 1), nor the UAV-as-ego samples of
  # stage 2 (no vehicle in the sample; 10 and 11 would otherwise be boxes under the UAV).
  example = make_example((10, 11, 20, 21))
  ego_only = first_batch(data_config(max_vehicles=1, batch_size=1), source=[example])
  assert ego_only["veh_ids"][0].tolist() == [10]
  assert sorted(ego_only["gt_ids"][0][ego_only["gt_mask"][0]]) == [100, 102]
  uav_ego = first_batch(data_config(ego_kind="uav", max_vehicles=0, max_uavs=1, batch_size=1), source=[example])
  assert uav_ego["uav_ids"][0].tolist() == [20]
  assert sorted(uav_ego["gt_ids"][0][uav_ego["gt_mask"][0]]) == [102]
  assert uav_ego["uav_gt_mask"][0, 0].sum() == 1  # its single-view labels: 102 alone as well


def test_max_boxes_keeps_nearest_and_warns():
  with pytest.warns(UserWarning, match="max_boxes"):
    batch = first_batch(data_config(max_boxes=1, batch_size=1), source=[make_example((10, 20))])
  assert batch["gt_ids"][0].tolist() == [100]  # 102 is farther from the ego


def test_pose_noise_changes_collaborator_poses_only(eval_batch):
  noisy = first_batch(data_config(pose_noise_pos_std=0.5, pose_noise_yaw_std=2.0))
  for g in ("veh", "uav"):
    clean_poses = eval_batch[f"{g}_pose"][0].astype(np.float64)
    for slot in range(2):
      exact = geometry.relative_transform(clean_poses[slot], EGO_POSE)
      np.testing.assert_allclose(eval_batch[f"{g}_agent_to_ego"][0, slot], exact, atol=1e-4)
      if g == "veh" and slot == 0:
        np.testing.assert_allclose(noisy["veh_agent_to_ego"][0, 0], np.eye(4), atol=1e-6)
      else:
        assert np.abs(noisy[f"{g}_agent_to_ego"][0, slot] - exact).max() > 1e-3
  for key in eval_batch:
    if not key.endswith("agent_to_ego"):
      np.testing.assert_array_equal(noisy[key], eval_batch[key], err_msg=key)


def test_uav_offset_matches_hand_computation(eval_batch):
  def offset(uav, ref):
    (x, y, z), yaw = (AGENTS[uav][1][:3] - AGENTS[ref][1][:3]), np.deg2rad(AGENTS[ref][1][4])
    return [np.cos(yaw) * x + np.sin(yaw) * y, -np.sin(yaw) * x + np.cos(yaw) * y, z]

  np.testing.assert_allclose(eval_batch["uav_offset_gt"][0], [offset(21, 10), offset(20, 10)], atol=1e-4)
  # Stage 2: each UAV is the ego, V = 0, U = 1, Δp from the frame's first vehicle (10).
  batch = first_batch(
    data_config(ego_kind="uav", max_vehicles=0, max_uavs=1, batch_size=2), source=SOURCE[:1], train=True
  )
  assert batch["veh_images"].shape[1] == 0 and (batch["ego_kind"] == 1).all()
  by_ego = {
    int(i): (o, ids[m].tolist())
    for i, o, ids, m in zip(batch["uav_ids"][:, 0], batch["uav_offset_gt"][:, 0], batch["gt_ids"], batch["gt_mask"])
  }
  assert sorted(by_ego) == [20, 21]
  # The team's vehicles are never objects, not even outside the sample (HEAL's rule): 10 and 11 stay unlabelled.
  for uav, labels in ((20, [102]), (21, [])):
    np.testing.assert_allclose(by_ego[uav][0], offset(uav, 10), atol=1e-4)
    assert sorted(by_ego[uav][1]) == labels


def test_post_rot_post_trans_map_raw_pixels_exactly():
  intrinsic = np.array([[80.0, 0, 80.0], [0, 80.0, 60.0], [0, 0, 1]])
  point_cam = np.array([1.3, 0.4, 10.0])  # OpenCV camera frame, metres
  raw_px = (intrinsic @ point_cam / point_cam[2])[:2]
  image = np.zeros((120, 160, 3), np.uint8)
  depth = np.zeros((120, 160, 1), np.uint16)
  col, row = np.floor(raw_px).astype(int)
  image[row - 1 : row + 2, col - 1 : col + 2] = 255  # 3x3 spot centred on the point's pixel
  depth[row - 3 : row + 4, col - 3 : col + 4] = 1234
  spot_centre = np.array([col + 0.5, row + 0.5])
  rngs = [np.random.default_rng(s) for s in range(4)] + [None]
  for rng in rngs:
    aug = augment.sample_augmentation(
      (120, 160), (96, 128), resize_lim=(0.7, 0.9), bot_pct_lim=(0.0, 0.05), rot_lim=(-10.0, 10.0), rng=rng
    )
    post_rot, post_trans = aug.pixel_map()
    pixels = augment.augment_image(augment.decode_image(image), aug) * augment.IMAGENET_STD + augment.IMAGENET_MEAN
    weight = pixels.mean(-1)
    rows, cols = np.mgrid[0:96, 0:128] + 0.5
    centroid = np.array([(weight * cols).sum(), (weight * rows).sum()]) / weight.sum()
    expected = (post_rot @ np.array([*spot_centre, 1.0]) + post_trans)[:2]
    np.testing.assert_allclose(centroid, expected, atol=0.2)
    # The point projected with K, post_rot, post_trans lands in the 12.34 m depth patch.
    projected = post_rot @ (intrinsic @ point_cam / point_cam[2]) + post_trans
    warped_depth = augment.augment_depth(augment.decode_depth(depth), aug)
    assert warped_depth[int(projected[1]), int(projected[0])] == pytest.approx(12.34)
    assert warped_depth.max() == pytest.approx(12.34) and warped_depth.min() == 0.0


def test_same_seed_same_batches_and_different_seed_differs():
  def batches(seed):
    ds = dataset_from_source(
      SOURCE,
      data_config(pose_noise_pos_std=0.2),
      seed=seed,
      train=True,
      lidar_range=LIDAR_RANGE,
      process_index=0,
      process_count=1,
    )
    return list(iterate(ds))

  first, second, other = batches(1), batches(1), batches(2)
  assert len(first) == 3  # 7 (frame, ego) pairs, remainder dropped
  for a, b in zip(first, second):
    for key in a:
      np.testing.assert_array_equal(a[key], b[key], err_msg=key)
  assert any(not np.array_equal(a["veh_images"], c["veh_images"]) for a, c in zip(first, other))


def test_matrix_to_pose_inverts_pose_to_matrix():
  rng = np.random.default_rng(0)
  poses = np.concatenate(
    [rng.uniform(-100, 100, (64, 3)), rng.uniform(-179, 179, (64, 2)), rng.uniform(-89, 89, (64, 1))], axis=1
  )
  back = geometry.matrix_to_pose(geometry.pose_to_matrix(poses))
  np.testing.assert_allclose(back, poses, atol=1e-9)


def _train_batches(**overrides):
  ds = dataset_from_source(
    SOURCE, data_config(**overrides), seed=3, train=True, lidar_range=LIDAR_RANGE, process_index=0, process_count=1
  )
  return list(iterate(ds))


def test_bev_rotation_turns_the_ego_frame_its_labels_and_collaborators_and_nothing_else():
  plain, turned = _train_batches(), _train_batches(bev_rotation_deg=45.0)
  angles, turned_labels = [], 0
  for a, b in zip(plain, turned):
    for i in range(a["veh_ids"].shape[0]):
      # The turn, read from the ego's first camera: a rotation about z within +-45 deg, the same for all its cameras.
      turn = b["veh_cam_to_agent"][i, 0, 0].astype(np.float64) @ np.linalg.inv(a["veh_cam_to_agent"][i, 0, 0])
      angle = np.arctan2(turn[1, 0], turn[0, 0])
      np.testing.assert_allclose(turn, geometry.yaw_rotation(angle), atol=1e-5)
      assert abs(np.rad2deg(angle)) <= 45.0
      angles.append(angle)
      np.testing.assert_allclose(b["veh_cam_to_agent"][i, 0], turn @ a["veh_cam_to_agent"][i, 0], atol=1e-4)
      np.testing.assert_allclose(b["veh_cam_to_agent"][i, 1:], a["veh_cam_to_agent"][i, 1:], atol=1e-6)
      for g in ("veh", "uav"):  # collaborators: agent->ego turned; the ego itself stays the identity
        present = a[f"{g}_mask"][i]
        expected = turn @ a[f"{g}_agent_to_ego"][i]
        if g == "veh":
          expected[0] = np.eye(4)
        np.testing.assert_allclose(b[f"{g}_agent_to_ego"][i][present], expected[present], atol=1e-4)
      np.testing.assert_allclose(b["uav_offset_gt"][i], a["uav_offset_gt"][i] @ turn[:3, :3].T, atol=1e-4)
      # Labels in the turned frame: the same objects turned, those still in range; none outside it.
      labels_a = dict(zip(a["gt_ids"][i][a["gt_mask"][i]], a["gt_boxes"][i][a["gt_mask"][i]]))
      labels_b = dict(zip(b["gt_ids"][i][b["gt_mask"][i]], b["gt_boxes"][i][b["gt_mask"][i]]))
      assert set(labels_b) <= set(labels_a)
      turned_labels += len(labels_b)
      for obj, box in labels_b.items():
        expected = geometry.transform_boxes(turn, labels_a[obj][None])[0]
        np.testing.assert_allclose(box, expected, atol=1e-4)
        assert (np.abs(box[:2]) <= 25.6).all()
      # The images, depths and everything else of the sample are untouched.
      for key in ("veh_images", "uav_images", "veh_depth", "veh_post_rot", "uav_cam_to_agent", "gt_seen_by_uav"):
        np.testing.assert_array_equal(a[key][i], b[key][i], err_msg=key)
  assert np.ptp(angles) > 0.1 and turned_labels > 0
  # Evaluation never turns.
  evaluated = first_batch(data_config(bev_rotation_deg=45.0))
  for key, value in first_batch(data_config()).items():
    np.testing.assert_array_equal(evaluated[key], value, err_msg=key)


def test_iterator_state_restores_mid_epoch():
  def pipeline():
    return dataset_from_source(
      SOURCE,
      data_config(batch_size=1),
      seed=3,
      train=True,
      lidar_range=LIDAR_RANGE,
      process_index=0,
      process_count=1,
      num_epochs=None,
    )

  it = iterate(pipeline())
  for _ in range(5):  # into the second epoch of 7 samples
    next(it)
  state = it.get_state()
  expected = [next(it) for _ in range(3)]
  restored = iterate(pipeline())
  restored.set_state(state)
  for want in expected:
    got = next(restored)
    for key in want:
      np.testing.assert_array_equal(got[key], want[key], err_msg=key)


def test_processes_read_their_rows_of_the_single_process_batches():
  """2 processes' batches, joined row-wise, are the 1-process batches, augmentation included."""

  def batches(process_index, process_count, start_batch=0):
    ds = dataset_from_source(
      SOURCE,
      data_config(batch_size=4, pose_noise_pos_std=0.2),
      seed=0,
      train=True,
      lidar_range=LIDAR_RANGE,
      process_index=process_index,
      process_count=process_count,
      num_epochs=2,
      start_batch=start_batch,
    )
    return list(iterate(ds))

  one, shards = batches(0, 1), [batches(p, 2) for p in range(2)]
  assert len(one) == len(shards[0]) == len(shards[1]) == 3  # 2 epochs of 7 pairs: 3 whole batches of 4
  assert all(len(b["ego_pose"]) == 2 for shard in shards for b in shard)
  for step, want in enumerate(one):
    for key, value in want.items():
      joined = np.concatenate([shards[0][step][key], shards[1][step][key]])
      np.testing.assert_array_equal(joined, value, err_msg=f"batch {step} {key}")
  assert not np.array_equal(shards[0][0]["ego_pose"], shards[1][0]["ego_pose"])
  resumed = batches(1, 2, start_batch=2)
  assert len(resumed) == 1
  for key, value in shards[1][2].items():
    np.testing.assert_array_equal(resumed[0][key], value, err_msg=key)


def test_bad_example_names_the_field():
  example = make_example()
  example["lidar_poses"] = example["lidar_poses"][:, :3]
  with pytest.raises(ValueError, match="2021_08_20_21_10_24/000000.*lidar_poses"):
    parse_example(example)
  example = make_example()
  example["camera_agent"] = np.zeros_like(example["camera_agent"])
  with pytest.raises(ValueError, match="camera_agent"):
    first_batch(data_config(batch_size=1), source=[example])


def test_tiny_tfds_batches(tiny_tfds):
  cfg = base_config("tiny")
  ds = make_dataset(
    cfg.data, tiny_tfds, "train", seed=0, train=True, lidar_range=cfg.lidar_range, process_index=0, process_count=1
  )
  batch = next(iterate(ds))
  fields = expected_fields(
    cfg.data.batch_size,
    cfg.data.max_vehicles,
    cfg.data.max_uavs,
    cfg.data.max_boxes,
    cfg.data.veh_final_dim,
    cfg.data.uav_final_dim,
  )
  for key, (shape, dtype) in fields.items():
    assert batch[key].shape == shape and batch[key].dtype == dtype, key
  assert batch["veh_mask"][:, 0].all() and (batch["veh_depth"] >= 0).all()
  assert batch["veh_depth"].max() > 0 and np.isfinite(batch["veh_images"]).all()


def test_synthetic_batch_has_the_pipeline_fields_and_consistent_frames():
  cfg = base_config("tiny")
  batch = synthetic.synthetic_batch(cfg, 2, num_uavs=1)
  fields = expected_fields(
    2, cfg.data.max_vehicles, 1, cfg.data.max_boxes, cfg.data.veh_final_dim, cfg.data.uav_final_dim
  )
  assert set(batch) == set(fields)
  for key, (shape, dtype) in fields.items():
    assert batch[key].shape == shape and batch[key].dtype == dtype, key
  np.testing.assert_allclose(batch["veh_agent_to_ego"][:, 0], np.broadcast_to(np.eye(4), (2, 4, 4)), atol=1e-6)
  # Every agent's boxes are the ego's boxes seen from that agent; the UAV's offset is its position.
  ego_boxes = batch["gt_boxes"][0][batch["gt_mask"][0]]
  for g in ("veh", "uav"):
    for slot in range(batch[f"{g}_mask"].shape[1]):
      back = geometry.transform_boxes(batch[f"{g}_agent_to_ego"][0, slot], batch[f"{g}_gt_boxes"][0, slot])
      np.testing.assert_allclose(back[batch["gt_mask"][0], :6], ego_boxes[:, :6], atol=1e-3)
  np.testing.assert_allclose(batch["uav_offset_gt"][0, 0], batch["uav_agent_to_ego"][0, 0, :3, 3], atol=1e-5)

  # Stage 2's samples: a UAV ego and no vehicle slot.
  cfg.data.ego_kind, cfg.data.max_vehicles, cfg.data.max_uavs = "uav", 0, 1
  stage2 = synthetic.synthetic_batch(cfg)
  assert stage2["veh_images"].shape[1] == 0 and (stage2["ego_kind"] == agents.UAV).all()
  np.testing.assert_allclose(stage2["uav_agent_to_ego"][:, 0], np.broadcast_to(np.eye(4), (2, 4, 4)), atol=1e-6)
  assert 45.0 < stage2["uav_offset_gt"][0, 0, 2] < 50.0  # above its reference vehicle
  with pytest.raises(ValueError, match="data.ego_kind"):
    synthetic.synthetic_batch(cfg, num_uavs=0)
