"""One model sample (docs/data_format.md §3, without the batch axis) from a frame and an ego.

Vehicles (with RSUs) and UAVs are separate groups (`veh`, `uav`) padded to `data.max_vehicles`
and `data.max_uavs`; slot 0 of the ego's group is the ego. Everything is NumPy.

Each group's camera axis is the most cameras of any agent kind in it, from the
dataset's metadata (`group_cameras`); an agent with fewer (an RSU with 4 among
6-camera vehicles) has its last slots filled with `parked` cameras: blank
images, no depth, and a pose 1e6 m above the agent so that no frustum point
falls in any BEV grid.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from gair_jax import agents
from gair_jax import geometry
from gair_jax.data import augment
from gair_jax.data import labels
from gair_jax.data.frame import Frame
from gair_jax.data.frame import select_agents

# OPV2V-Air's cameras per agent, for datasets whose metadata has no camera counts.
VEHICLE_CAMERAS = 4
UAV_CAMERAS = 1
# Height (m, agent frame) of a parked camera slot: above every BEV grid's z range.
_PARKED_HEIGHT = 1.0e6
# (prefix, agent kind, default cameras per agent, data-config field of the final image size)
GROUPS = (
  (agents.GROUPS[agents.VEHICLE], agents.VEHICLE, VEHICLE_CAMERAS, "veh_final_dim"),
  (agents.GROUPS[agents.UAV], agents.UAV, UAV_CAMERAS, "uav_final_dim"),
)


def group_cameras(cameras_per_kind=None) -> dict[int, int]:
  """Camera-axis size of each group: the most cameras of the kinds in it.

  Args:
    cameras_per_kind: `{kind name: cameras}` (`agents.NAMES`), as a build's
      metadata records them; None or a group without any kind in it: the
      defaults (`VEHICLE_CAMERAS`, `UAV_CAMERAS`).

  Returns:
    `{agents.VEHICLE: Cv, agents.UAV: Cu}`.

  Raises:
    ValueError: an unknown kind name or a negative count.
  """
  cameras = {kind: None for _, kind, _, _ in GROUPS}
  for name, count in (cameras_per_kind or {}).items():
    if name not in agents.KINDS or int(count) < 0:
      raise ValueError(
        f"cameras_per_kind: {name!r}: {count!r}; expected kinds of {sorted(agents.KINDS)} -> counts >= 0"
      )
    group = agents.GROUP_OF[agents.KINDS[name]]
    cameras[group] = max(cameras[group] or 0, int(count))
  return {kind: default if cameras[kind] is None else cameras[kind] for _, kind, default, _ in GROUPS}


def _parked_camera_to_agent() -> np.ndarray:
  """`(4, 4)` pose of an unused camera slot: identity rotation, `_PARKED_HEIGHT` above the agent."""
  pose = np.eye(4, dtype=np.float32)
  pose[2, 3] = _PARKED_HEIGHT
  return pose


def _noisy_poses(poses, pos_std: float, yaw_std: float, rng: np.random.Generator) -> np.ndarray:
  """`(N, 6)` poses with Gaussian noise on x, y (metres) and yaw (degrees)."""
  noisy = np.array(poses, np.float64)
  if pos_std > 0 or yaw_std > 0:
    draw = rng.normal(size=(noisy.shape[0], 3)) * np.array([pos_std, pos_std, yaw_std])
    noisy[:, [0, 1, 4]] += draw
  return noisy


def rotate_ego_frame(frame: Frame, ego_index: int, radians: float) -> Frame:
  """`frame` with the ego's own frame turned by `radians` about its z axis (BEVDet's BEV rotation augmentation).

  The ego's pose becomes `T_ego · Rz(-radians)` and its cameras' camera->agent
  transforms `Rz(radians) · C`, so every camera keeps its world pose and images:
  the ego's lifted BEV, its labels, the collaborators' agent->ego transforms and
  the UAV offsets, all derived from these poses, come out turned by `radians`,
  and the range filter applies in the turned frame. Exact for cameras: nothing
  is resampled.
  """
  turn = geometry.yaw_rotation(radians)
  poses = np.array(frame.lidar_poses, np.float64)
  poses[ego_index] = geometry.matrix_to_pose(geometry.pose_to_matrix(poses[ego_index]) @ np.linalg.inv(turn))
  cam_to_agent = np.array(frame.camera_to_agent, np.float32)
  cams = np.flatnonzero(frame.camera_agent == ego_index)
  cam_to_agent[cams] = (turn @ cam_to_agent[cams].astype(np.float64)).astype(np.float32)
  return dataclasses.replace(frame, lidar_poses=poses, camera_to_agent=cam_to_agent)


def _camera_block(frame: Frame, cams, final_hw, config, rng):
  """Images, depths, intrinsics, extrinsics and pixel maps of one agent's cameras."""
  images, depths, post_rots, post_trans = [], [], [], []
  for cam in cams:
    image = augment.decode_image(frame.camera_images[cam])
    depth = augment.decode_depth(frame.camera_depths[cam])
    raw_hw = (image.height, image.width)
    if depth.shape != raw_hw:
      raise ValueError(
        f"{frame.name}: field 'camera_depths'[{cam}] has shape {depth.shape}, but its image has {raw_hw}"
      )
    aug = augment.sample_augmentation(
      raw_hw, final_hw, resize_lim=config.resize_lim, bot_pct_lim=config.bot_pct_lim, rot_lim=config.rot_lim, rng=rng
    )
    images.append(augment.augment_image(image, aug))
    depths.append(augment.augment_depth(depth, aug))
    rot, trans = aug.pixel_map()
    post_rots.append(rot)
    post_trans.append(trans)
  return (
    np.stack(images),
    np.stack(depths),
    frame.camera_intrinsics[cams],
    frame.camera_to_agent[cams],
    np.stack(post_rots),
    np.stack(post_trans),
  )


def _group(
  frame: Frame,
  prefix: str,
  kind: int,
  num_cams: int,
  final_hw,
  indices,
  max_agents: int,
  ego_index: int,
  team_ids,
  config,
  lidar_range,
  aug_rng,
  noise_rng,
) -> dict[str, np.ndarray]:
  """The `{prefix}_*` fields of one agent group, padded to `max_agents`; `team_ids` are never labelled."""
  fh, fw = (int(v) for v in final_hw)
  n, m = max_agents, config.max_boxes
  out = {
    f"{prefix}_mask": np.zeros((n,), bool),
    f"{prefix}_ids": np.full((n,), -1, np.int32),
    f"{prefix}_images": np.zeros((n, num_cams, fh, fw, 3), np.float32),
    f"{prefix}_depth": np.zeros((n, num_cams, fh, fw), np.float32),
    f"{prefix}_intrinsics": np.zeros((n, num_cams, 3, 3), np.float32),
    f"{prefix}_cam_to_agent": np.zeros((n, num_cams, 4, 4), np.float32),
    f"{prefix}_post_rot": np.zeros((n, num_cams, 3, 3), np.float32),
    f"{prefix}_post_trans": np.zeros((n, num_cams, 3), np.float32),
    f"{prefix}_agent_to_ego": np.zeros((n, 4, 4), np.float32),
    f"{prefix}_pose": np.zeros((n, 6), np.float32),
    f"{prefix}_gt_boxes": np.zeros((n, m, 7), np.float32),
    f"{prefix}_gt_mask": np.zeros((n, m), bool),
  }
  ego_pose = frame.lidar_poses[ego_index]
  noisy = _noisy_poses(frame.lidar_poses[indices], config.pose_noise_pos_std, config.pose_noise_yaw_std, noise_rng)
  limits = labels.range_limits(lidar_range, kind, config.uav_label_z_range)
  for slot, agent in enumerate(indices):
    cams = frame.cameras_of(agent, num_cams)
    if len(cams):
      block = _camera_block(frame, cams, (fh, fw), config, aug_rng)
      for field, value in zip(("images", "depth", "intrinsics", "cam_to_agent", "post_rot", "post_trans"), block):
        out[f"{prefix}_{field}"][slot, : len(cams)] = value
    out[f"{prefix}_intrinsics"][slot, len(cams) :] = np.eye(3)
    out[f"{prefix}_cam_to_agent"][slot, len(cams) :] = _parked_camera_to_agent()
    out[f"{prefix}_post_rot"][slot, len(cams) :] = np.eye(3)
    out[f"{prefix}_mask"][slot] = True
    out[f"{prefix}_ids"][slot] = frame.agent_ids[agent]
    out[f"{prefix}_pose"][slot] = frame.lidar_poses[agent]
    seen_pose = ego_pose if agent == ego_index else noisy[slot]
    out[f"{prefix}_agent_to_ego"][slot] = geometry.relative_transform(seen_pose, ego_pose)
    boxes, mask, _ = labels.boxes_in_frame(frame, agent, [agent], team_ids, limits, m)
    out[f"{prefix}_gt_boxes"][slot] = boxes
    out[f"{prefix}_gt_mask"][slot] = mask
  return out


def make_sample(
  frame: Frame,
  ego_index: int,
  config,
  *,
  lidar_range,
  augment_images: bool,
  rng: np.random.Generator,
  cameras: dict[int, int] | None = None,
) -> dict[str, Any]:
  """Builds the §3 sample of `frame` seen from agent `ego_index`.

  Args:
    frame: the scenario timestamp.
    ego_index: agent index of the ego.
    config: the `data` config block.
    lidar_range: `(6,)` detection range in a vehicle's frame.
    augment_images: random camera augmentation (training) and, if `data.bev_rotation_deg` is set, the ego's
      frame turned by a uniform angle within it (`rotate_ego_frame`); else HEAL's eval transform.
    rng: the sample's generator; augmentation and pose noise use independent children.
    cameras: camera-axis size of each group (`group_cameras`); None: the defaults.

  Returns:
    Dict of NumPy arrays keyed by the §3 field names.
  """
  # Child generators seeded from draws, not `rng.spawn` (whose counter lives in
  # the generator's seed sequence, which grain reuses across samples).
  aug_rng, noise_rng = (np.random.default_rng(s) for s in rng.integers(0, 2**63, size=2))
  max_turn = config.get("bev_rotation_deg")
  if augment_images and max_turn:
    # A third draw, after the other two: samples without the rotation keep their augmentation and noise.
    turn_deg = np.random.default_rng(rng.integers(0, 2**63)).uniform(-max_turn, max_turn)
    frame = rotate_ego_frame(frame, ego_index, np.deg2rad(turn_deg))
  vehicles, uavs = select_agents(
    frame, ego_index, comm_range=config.comm_range, max_vehicles=config.max_vehicles, max_uavs=config.max_uavs
  )
  sample_agents = np.concatenate([vehicles, uavs])
  ego_kind = int(frame.agent_kinds[ego_index])
  limits = labels.range_limits(lidar_range, ego_kind, config.uav_label_z_range)
  # HEAL's rule (docs/data_format.md §3): no agent of the frame's team is ever labelled, whether or not it is
  # one of this sample's agents (OPV2V's yaml `vehicles` lists leave out every CAV of the scenario).
  team_ids = labels.team_ids(frame)
  gt_boxes, gt_mask, gt_ids = labels.boxes_in_frame(frame, ego_index, sample_agents, team_ids, limits, config.max_boxes)
  sample = {
    "ego_kind": np.int32(ego_kind),
    "ego_pose": frame.lidar_poses[ego_index].astype(np.float32),
    "gt_boxes": gt_boxes,
    "gt_mask": gt_mask,
    "gt_ids": gt_ids,
    # Who sees each label: evaluation's AP by visibility (vehicle-seen vs UAV-only objects).
    "gt_seen_by_vehicle": labels.seen_by(frame, gt_ids, vehicles),
    "gt_seen_by_uav": labels.seen_by(frame, gt_ids, uavs),
  }
  cameras = group_cameras() if cameras is None else cameras
  for (prefix, kind, _, dim_field), indices, max_agents in zip(
    GROUPS, (vehicles, uavs), (config.max_vehicles, config.max_uavs)
  ):
    sample.update(
      _group(
        frame,
        prefix,
        kind,
        cameras[kind],
        config[dim_field],
        indices,
        max_agents,
        ego_index,
        team_ids,
        config,
        lidar_range,
        aug_rng if augment_images else None,
        noise_rng,
      )
    )
  reference = ego_index if ego_kind == agents.VEHICLE else agents.default_ego(frame.agent_ids, frame.agent_kinds)
  offsets = np.zeros((config.max_uavs, 3), np.float32)
  for slot, agent in enumerate(uavs):
    offsets[slot] = geometry.relative_transform(frame.lidar_poses[agent], frame.lidar_poses[reference])[:3, 3]
  sample["uav_offset_gt"] = offsets
  return sample
