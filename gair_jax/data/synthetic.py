"""Model batches of random content and valid geometry, made without any dataset on disk.

`synthetic_batch(config, batch_size)` has every field, shape and dtype of a
pipeline batch (docs/data_format.md §3) for `config.data` and
`config.lidar_range`: random images and depths, cameras placed as OPV2V's
(`geometry.camera_to_agent` of their world `cords`), agents at fixed poses
around the ego, and a few ground-truth boxes on the ground in every agent's
frame. Tests, benchmarks and `gair_jax.param_count` build their batches with it,
and training with `data.source = 'synthetic'` repeats one of them
(`synthetic_dataset`, maxtext's `dataset_type=synthetic`): a smoke run that
needs no dataset. These are random tensors, not the rendered scenes of
`data_prep.synth`.
"""

from __future__ import annotations

import grain
import ml_collections
import numpy as np

from gair_jax import agents
from gair_jax import geometry
from gair_jax.data import sample

# Agent ids of slot 0 of each kind (as data_prep.synth numbers them).
_FIRST_ID = {agents.VEHICLE: 100, agents.UAV: 9000}
# Camera yaws of a vehicle (OPV2V's front, right, left, back), and the UAV's nadir pitch.
_VEHICLE_CAMERA_YAWS = (0.0, 100.0, -100.0, 180.0)
_UAV_CAMERA_PITCH = -90.0
_BOX_SIZE = (4.2, 1.8, 1.5)  # l, w, h (m), standing on the ground (world z = 0)
_BOXES_PER_SAMPLE = 8
# Depths (m) are drawn in [0.5, 1.5] x this scale: vehicles see ~30 m, a nadir UAV ~50 m.
_DEPTH_SCALE = {agents.VEHICLE: 30.0, agents.UAV: 50.0}


def _agent_poses(kind: int, count: int) -> np.ndarray:
  """`(count, 6)` world poses `[x, y, z, roll, yaw, pitch]` (m, deg): vehicles on the ground, UAVs at 50 m."""
  s = np.arange(count, dtype=np.float64)[:, None]
  if kind == agents.VEHICLE:
    return np.concatenate([8.0 * s, -4.0 * s, np.full_like(s, 1.9), 0.0 * s, 30.0 * s, 0.0 * s], axis=1)
  return np.concatenate([5.0 + 6.0 * s, 3.0 - 5.0 * s, np.full_like(s, 50.0), 0.0 * s, 45.0 * s, 0.0 * s], axis=1)


def _camera_cords(kind: int, agent_pose) -> list[list[float]]:
  """World `cords` of an agent's cameras, slot order."""
  if kind == agents.VEHICLE:
    return [list(np.add(agent_pose, [0.5, 0.0, 0.2, 0.0, yaw, 0.0])) for yaw in _VEHICLE_CAMERA_YAWS]
  return [list(np.add(agent_pose, [0.0, 0.0, -0.2, 0.0, 0.0, _UAV_CAMERA_PITCH]))]


def synthetic_batch(
  config: ml_collections.ConfigDict,
  batch_size: int | None = None,
  *,
  num_vehicles: int | None = None,
  num_uavs: int | None = None,
  seed: int = 0,
) -> dict:
  """A batch of docs/data_format.md §3 with random content and valid geometry.

  Args:
    config: a config with `data` (sizes, `ego_kind`, `max_boxes`, image sizes)
      and `lidar_range`.
    batch_size: `B`; default `data.batch_size`.
    num_vehicles: vehicle slots `V`; default `data.max_vehicles`.
    num_uavs: UAV slots `U`; default `data.max_uavs`.
    seed: seed of the random images, depths and boxes.

  Returns:
    Dict of NumPy arrays keyed by the §3 fields. The ego (slot 0 of its kind's
    group, `data.ego_kind`) is at its frame's origin; every slot is a valid
    agent; `gt_*` holds `8` boxes in the ego frame, `{g}_gt_*` the same boxes
    in each agent's frame (masked outside its x, y range); every box is seen
    by each agent kind that has a slot (`gt_seen_by_vehicle`, `gt_seen_by_uav`).

  Raises:
    ValueError: the ego's group has no slot.
  """
  data = config.data
  b = data.batch_size if batch_size is None else batch_size
  counts = {
    agents.VEHICLE: data.max_vehicles if num_vehicles is None else num_vehicles,
    agents.UAV: data.max_uavs if num_uavs is None else num_uavs,
  }
  ego_kind = agents.kind_of(data.ego_kind, "data.ego_kind")
  if counts[ego_kind] < 1:
    raise ValueError(
      f"synthetic_batch: a {data.ego_kind} ego (data.ego_kind) needs at least one {agents.NAMES[ego_kind]} slot"
    )
  poses = {kind: _agent_poses(kind, count) for kind, count in counts.items()}
  ego_pose = poses[ego_kind][0]
  rng = np.random.default_rng(seed)
  m, half = data.max_boxes, float(config.lidar_range[3])

  # Boxes on the ground around the ego, in the world and in the ego frame.
  boxes_world = np.zeros((b, m, 7))
  boxes_world[:, :, :2] = ego_pose[:2] + rng.uniform(-0.8 * half, 0.8 * half, (b, m, 2))
  boxes_world[:, :, 2] = 0.5 * _BOX_SIZE[2]
  boxes_world[:, :, 3:6] = _BOX_SIZE
  boxes_world[:, :, 6] = rng.uniform(-np.pi, np.pi, (b, m))
  gt_mask = np.zeros((b, m), bool)
  gt_mask[:, :_BOXES_PER_SAMPLE] = True

  def boxes_in(pose):
    world_to_agent = np.linalg.inv(geometry.pose_to_matrix(pose))
    return np.stack([geometry.transform_boxes(world_to_agent, boxes) for boxes in boxes_world]).astype(np.float32)

  batch = {
    "ego_kind": np.full((b,), ego_kind, np.int32),
    "ego_pose": np.broadcast_to(ego_pose, (b, 6)).astype(np.float32),
    "gt_boxes": boxes_in(ego_pose),
    "gt_mask": gt_mask,
    "gt_ids": np.where(gt_mask, np.arange(m), -1).astype(np.int32),
    "gt_seen_by_vehicle": gt_mask & (counts[agents.VEHICLE] > 0),
    "gt_seen_by_uav": gt_mask & (counts[agents.UAV] > 0),
  }
  for prefix, kind, num_cams, dim_field in sample.GROUPS:
    n, (h, w) = counts[kind], data[dim_field]
    intrinsic = np.array([[w / 2.0, 0.0, w / 2.0], [0.0, w / 2.0, h / 2.0], [0.0, 0.0, 1.0]], np.float32)
    cam_to_agent = np.zeros((n, num_cams, 4, 4), np.float32)
    agent_boxes = np.zeros((b, n, m, 7), np.float32)
    for slot, pose in enumerate(poses[kind]):
      cam_to_agent[slot] = [geometry.camera_to_agent(cords, pose) for cords in _camera_cords(kind, pose)]
      agent_boxes[:, slot] = boxes_in(pose)
    in_view = np.all(np.abs(agent_boxes[..., :2]) <= half, axis=-1)
    batch.update(
      {
        f"{prefix}_mask": np.ones((b, n), bool),
        f"{prefix}_ids": np.broadcast_to(np.arange(n, dtype=np.int32) + _FIRST_ID[kind], (b, n)).copy(),
        f"{prefix}_images": rng.normal(size=(b, n, num_cams, h, w, 3)).astype(np.float32),
        f"{prefix}_depth": (rng.uniform(0.5, 1.5, (b, n, num_cams, h, w)) * _DEPTH_SCALE[kind]).astype(np.float32),
        f"{prefix}_intrinsics": np.broadcast_to(intrinsic, (b, n, num_cams, 3, 3)).copy(),
        f"{prefix}_cam_to_agent": np.broadcast_to(cam_to_agent, (b, n, num_cams, 4, 4)).copy(),
        f"{prefix}_post_rot": np.broadcast_to(np.eye(3, dtype=np.float32), (b, n, num_cams, 3, 3)).copy(),
        f"{prefix}_post_trans": np.zeros((b, n, num_cams, 3), np.float32),
        f"{prefix}_agent_to_ego": np.broadcast_to(
          np.array([geometry.relative_transform(p, ego_pose) for p in poses[kind]]).reshape(n, 4, 4), (b, n, 4, 4)
        ).astype(np.float32),
        f"{prefix}_pose": np.broadcast_to(poses[kind], (b, n, 6)).astype(np.float32),
        f"{prefix}_gt_boxes": agent_boxes,
        f"{prefix}_gt_mask": gt_mask[:, None] & in_view,
      }
    )
  # Δp of each UAV from the reference vehicle: the ego, or vehicle slot 0's pose for a UAV ego.
  reference = ego_pose if ego_kind == agents.VEHICLE else _agent_poses(agents.VEHICLE, 1)[0]
  offsets = [geometry.relative_transform(p, reference)[:3, 3] for p in poses[agents.UAV]]
  batch["uav_offset_gt"] = np.broadcast_to(np.reshape(offsets, (-1, 3)), (b, counts[agents.UAV], 3)).astype(np.float32)
  return batch


def synthetic_dataset(config: ml_collections.ConfigDict, process_count: int = 1) -> grain.IterDataset:
  """One `synthetic_batch` of this process's `data.batch_size / process_count` samples, repeated forever."""
  batch = synthetic_batch(config, config.data.batch_size // process_count, seed=config.seed)
  return grain.MapDataset.source([batch]).repeat(None).to_iter_dataset(grain.ReadOptions(num_threads=0))
