"""Poses, rigid transforms and box geometry in OPV2V / CARLA conventions (NumPy).

Poses are ``[x, y, z, roll, yaw, pitch]`` in metres and degrees, in CARLA world
coordinates, turned into 4x4 agent->world matrices by OpenCOOD's ``x_to_world``
formula. An agent's frame is its ``lidar_pose`` frame. Boxes are
``(x, y, z, l, w, h, yaw)`` with z at the box centre, l along the box's own x
axis and yaw in radians, always in one named frame.
"""

from __future__ import annotations

import numpy as np

# Columns are the OpenCV camera axes (x right, y down, z forward) written in
# UE4 camera axes (x forward, y right, z up).
UE4_FROM_OPENCV = np.array([[0, 0, 1, 0], [1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)


def pose_to_matrix(pose) -> np.ndarray:
  """Agent->world matrices from poses.

  Args:
    pose: ``(..., 6)`` ``[x, y, z, roll, yaw, pitch]``, metres and degrees.

  Returns:
    ``(..., 4, 4)`` float64 homogeneous transforms (OpenCOOD ``x_to_world``).
  """
  pose = np.asarray(pose, dtype=np.float64)
  x, y, z = pose[..., 0], pose[..., 1], pose[..., 2]
  roll, yaw, pitch = np.deg2rad(pose[..., 3]), np.deg2rad(pose[..., 4]), np.deg2rad(pose[..., 5])
  c_r, s_r = np.cos(roll), np.sin(roll)
  c_y, s_y = np.cos(yaw), np.sin(yaw)
  c_p, s_p = np.cos(pitch), np.sin(pitch)
  m = np.zeros(pose.shape[:-1] + (4, 4))
  m[..., 0, 3], m[..., 1, 3], m[..., 2, 3], m[..., 3, 3] = x, y, z, 1.0
  m[..., 0, 0] = c_p * c_y
  m[..., 0, 1] = c_y * s_p * s_r - s_y * c_r
  m[..., 0, 2] = -c_y * s_p * c_r - s_y * s_r
  m[..., 1, 0] = s_y * c_p
  m[..., 1, 1] = s_y * s_p * s_r + c_y * c_r
  m[..., 1, 2] = -s_y * s_p * c_r + c_y * s_r
  m[..., 2, 0] = s_p
  m[..., 2, 1] = -c_p * s_r
  m[..., 2, 2] = c_p * c_r
  return m


def matrix_to_pose(matrix) -> np.ndarray:
  """Inverse of `pose_to_matrix`: ``(..., 4, 4)`` agent->world matrices to ``(..., 6)`` poses.

  Pitch comes back in ``[-90, 90]`` degrees, roll and yaw in ``(-180, 180]``;
  exact (to float rounding) for every pose whose pitch is within that range.
  """
  m = np.asarray(matrix, dtype=np.float64)
  pitch = np.arcsin(np.clip(m[..., 2, 0], -1.0, 1.0))
  roll = np.arctan2(-m[..., 2, 1], m[..., 2, 2])
  yaw = np.arctan2(m[..., 1, 0], m[..., 0, 0])
  angles = np.rad2deg(np.stack([roll, yaw, pitch], axis=-1))
  return np.concatenate([m[..., :3, 3], angles], axis=-1)


def yaw_rotation(radians: float) -> np.ndarray:
  """``(4, 4)`` rotation by `radians` about the z axis (counter-clockwise seen from above)."""
  c, s = np.cos(radians), np.sin(radians)
  turn = np.eye(4)
  turn[:2, :2] = [[c, -s], [s, c]]
  return turn


def relative_transform(pose_from, pose_to) -> np.ndarray:
  """``T_to<-from``: maps points in the ``pose_from`` frame into ``pose_to``'s (``x1_to_x2``)."""
  return np.linalg.inv(pose_to_matrix(pose_to)) @ pose_to_matrix(pose_from)


def camera_to_agent(camera_cords, agent_pose) -> np.ndarray:
  """OpenCV camera -> agent transform from a camera's world ``cords`` and the agent's pose."""
  return relative_transform(camera_cords, agent_pose) @ UE4_FROM_OPENCV


def transform_points(matrix, points) -> np.ndarray:
  """Applies ``(..., 4, 4)`` transforms to ``(..., N, 3)`` points."""
  points = np.asarray(points, dtype=np.float64)
  matrix = np.asarray(matrix, dtype=np.float64)
  return points @ np.swapaxes(matrix[..., :3, :3], -1, -2) + matrix[..., None, :3, 3]


def transform_boxes(matrix, boxes) -> np.ndarray:
  """Moves boxes from frame A to frame B given ``T_B<-A``.

  Args:
    matrix: ``(4, 4)`` transform ``T_B<-A``; roll and pitch between the frames
      are assumed small (exact for level agents such as OPV2V vehicles and UAVs).
    boxes: ``(N, 7)`` boxes in frame A.

  Returns:
    ``(N, 7)`` boxes in frame B, yaw wrapped to ``[-pi, pi)``.
  """
  boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
  matrix = np.asarray(matrix, dtype=np.float64)
  out = boxes.copy()
  out[:, :3] = transform_points(matrix, boxes[:, :3])
  out[:, 6] = wrap_angle(boxes[:, 6] + np.arctan2(matrix[1, 0], matrix[0, 0]))
  return out


# A heading this far (degrees) from every multiple of 90 deg is "off the grid" of the frame's axes: the world's
# summary counts such boxes, the evaluation scores them as the ``angled`` subset.
OFF_GRID_DEG = 10.0


def off_grid(yaw_rad) -> np.ndarray:
  """Bool array: yaws (radians, any shape) at least `OFF_GRID_DEG` from every multiple of 90 deg."""
  rem = np.mod(np.rad2deg(np.asarray(yaw_rad, dtype=np.float64)), 90.0)
  return np.minimum(rem, 90.0 - rem) >= OFF_GRID_DEG - 1e-9


def wrap_angle(angle):
  """Wraps radians into ``[-pi, pi)``."""
  return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def box_corners(boxes) -> np.ndarray:
  """Corners of ``(..., 7)`` boxes as ``(..., 8, 3)`` in the boxes' frame.

  Corners 0-3 are the bottom face counter-clockwise seen from above, starting
  at (+l/2, +w/2); corners 4-7 are the top face in the same order.
  """
  boxes = np.asarray(boxes, dtype=np.float64)
  signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64)
  local_xy = signs * 0.5 * boxes[..., None, 3:5]  # (..., 4, 2)
  c, s = np.cos(boxes[..., 6])[..., None], np.sin(boxes[..., 6])[..., None]
  x = boxes[..., None, 0] + c * local_xy[..., 0] - s * local_xy[..., 1]
  y = boxes[..., None, 1] + s * local_xy[..., 0] + c * local_xy[..., 1]
  z_lo = boxes[..., None, 2] - 0.5 * boxes[..., None, 5]
  z_hi = boxes[..., None, 2] + 0.5 * boxes[..., None, 5]
  bottom = np.stack([x, y, np.broadcast_to(z_lo, x.shape)], axis=-1)
  top = np.stack([x, y, np.broadcast_to(z_hi, x.shape)], axis=-1)
  return np.concatenate([bottom, top], axis=-2)


def object_box_world(location, center, extent, angle) -> np.ndarray:
  """World box ``(7,)`` of an OPV2V ``vehicles`` entry.

  As in OpenCOOD (``box_utils.project_world_objects``), the box centre is
  ``location + center`` added in world axes.

  Args:
    location: ``[x, y, z]`` actor location (world, metres).
    center: ``[x, y, z]`` offset of the bounding-box centre from ``location``.
    extent: half sizes ``[l/2, w/2, h/2]``.
    angle: ``[roll, yaw, pitch]`` degrees; only yaw enters the box.
  """
  centre = np.asarray(location, dtype=np.float64) + np.asarray(center, dtype=np.float64)
  ext = np.asarray(extent, dtype=np.float64)
  return np.array([*centre, *(2 * ext), wrap_angle(np.deg2rad(angle[1]))])


def bev_visibility_pixel(x, y, resolution: float = 0.39, size: int = 256):
  """Pixel (row, col) of an agent-frame point in HEAL's ``_bev_visibility.png``."""
  half = size // 2 - 1
  row = half - np.trunc(np.asarray(x) / resolution).astype(np.int64)
  col = half + np.trunc(np.asarray(y) / resolution).astype(np.int64)
  return row, col
