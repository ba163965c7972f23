"""Pinhole cameras: intrinsics, mounting poses (`cords`) and world rays.

`cords` are a camera's world pose ``[x, y, z, roll, yaw, pitch]`` (m, deg) in
UE4 camera axes (x forward, y right, z up), as in OPV2V. Rays are built with
`gair_jax.geometry.UE4_FROM_OPENCV`, the same matrix that
`geometry.camera_to_agent` uses, so projecting a world point with the stored
intrinsic and `camera_to_agent(cords, lidar_pose)` lands on the pixel whose
ray hit it.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from gair_jax import geometry

# OPV2V camera yaws relative to the vehicle: front, right-rear, left-rear, back.
VEHICLE_CAMERA_YAWS = (0.0, 100.0, -100.0, 180.0)
_ROOF_CLEARANCE = 0.15  # camera height above the roof (m)
_ROOF_FORWARD = 0.3  # camera offset from the roof centre along its view (m)


def intrinsic_from_fov(width: int, height: int, fov_deg: float) -> np.ndarray:
  """``(3, 3)`` pinhole matrix: fx = fy = W / (2 tan(FOV/2)), principal point at the image centre."""
  f = width / (2.0 * np.tan(np.deg2rad(fov_deg) / 2.0))
  return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


def vehicle_camera_cords(actor_pose: np.ndarray, vehicle_height: float) -> np.ndarray:
  """World `cords` ``(4, 6)`` of the four roof cameras of a vehicle.

  Args:
    actor_pose: ``(6,)`` world pose of the vehicle (ground contact point, level).
    vehicle_height: roof height above the ground (m).
  """
  x, y, z, _, yaw, _ = np.asarray(actor_pose, dtype=np.float64)
  cords = []
  for cam_yaw in VEHICLE_CAMERA_YAWS:
    heading = np.deg2rad(yaw + cam_yaw)
    cords.append(
      [
        x + _ROOF_FORWARD * np.cos(heading),
        y + _ROOF_FORWARD * np.sin(heading),
        z + vehicle_height + _ROOF_CLEARANCE,
        0.0,
        _wrap_deg(yaw + cam_yaw),
        0.0,
      ]
    )
  return np.array(cords)


UAV_CAMERA_MOUNT = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -90.0])  # nadir, image top toward the UAV's nose


def uav_camera_cords(uav_pose: np.ndarray) -> np.ndarray:
  """World `cords` ``(1, 6)`` of a UAV's camera, fixed to its body looking down (`UAV_CAMERA_MOUNT`).

  A level UAV's camera has pitch -90 and the UAV's yaw; a UAV that rolls or
  pitches tilts its camera with it, so ``camera_to_agent(cords, uav_pose)`` is
  the mount for every attitude.
  """
  world_from_cam = geometry.pose_to_matrix(uav_pose) @ geometry.pose_to_matrix(UAV_CAMERA_MOUNT)
  return matrix_to_pose(world_from_cam)[None]


def matrix_to_pose(matrix: np.ndarray) -> np.ndarray:
  """``(6,)`` pose ``[x, y, z, roll, yaw, pitch]`` (m, deg) of a ``(4, 4)`` rigid transform; inverts
  `geometry.pose_to_matrix`. At pitch +-90 (gimbal lock) roll is set to 0 and the yaw takes the whole turn."""
  m = np.asarray(matrix, dtype=np.float64)
  pitch = np.arcsin(np.clip(m[2, 0], -1.0, 1.0))
  if np.hypot(m[0, 0], m[1, 0]) < 1e-9:
    roll = 0.0
    yaw = np.arctan2(-m[0, 1], m[1, 1])
  else:
    yaw = np.arctan2(m[1, 0], m[0, 0])
    roll = np.arctan2(-m[2, 1], m[2, 2])
  return np.array([m[0, 3], m[1, 3], m[2, 3], np.rad2deg(roll), np.rad2deg(yaw), np.rad2deg(pitch)])


@functools.lru_cache(maxsize=8)
def pixel_directions(width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
  """``(H * W, 3)`` float32 OpenCV-frame ray directions ``((u - cx) / fx, (v - cy) / fy, 1)`` through pixel centres.

  Cached and read-only: every camera of a dataset shares one intrinsic.
  """
  uu, vv = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
  d = np.stack([(uu - cx) / fx, (vv - cy) / fy, np.ones_like(uu)], axis=-1).reshape(-1, 3).astype(np.float32)
  d.flags.writeable = False
  return d


@functools.lru_cache(maxsize=8)
def _ray_lengths(width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
  lengths = np.linalg.norm(pixel_directions(width, height, fx, fy, cx, cy), axis=1)
  lengths.flags.writeable = False
  return lengths


def pixel_ray_lengths(cam: PinholeCamera) -> np.ndarray:
  """``(H * W,)`` lengths of `PinholeCamera.rays`' directions (rotation keeps them; cached per intrinsic)."""
  return _ray_lengths(cam.width, cam.height, *np.asarray(cam.intrinsic).reshape(-1)[[0, 4, 2, 5]])


def _wrap_deg(a: float) -> float:
  return float((a + 180.0) % 360.0 - 180.0)


@dataclasses.dataclass(frozen=True)
class PinholeCamera:
  """A camera ready to cast rays.

  Attributes:
    cords: ``(6,)`` world pose (UE4 axes).
    intrinsic: ``(3, 3)``.
    width, height: image size in pixels.
  """

  cords: np.ndarray
  intrinsic: np.ndarray
  width: int
  height: int

  @property
  def world_from_opencv(self) -> np.ndarray:
    """``(4, 4)`` OpenCV camera (x right, y down, z forward) -> world."""
    return geometry.pose_to_matrix(self.cords) @ geometry.UE4_FROM_OPENCV

  def rays(self) -> tuple[np.ndarray, np.ndarray]:
    """Rays through pixel centres.

    Returns:
      origin ``(3,)`` and float32 directions ``(H * W, 3)`` in the world frame, row-major
      over pixels; each direction has unit OpenCV z, so a hit's ray parameter is
      its depth along the optical axis.
    """
    d_cam = pixel_directions(self.width, self.height, *np.asarray(self.intrinsic).reshape(-1)[[0, 4, 2, 5]])
    m = self.world_from_opencv
    r = m[:3, :3].astype(np.float32)
    dirs = d_cam[:, 0:1] * r[:, 0]  # (x r0 + y r1) + r2, summed in place: no (H * W, 3) temporaries
    dirs += d_cam[:, 1:2] * r[:, 1]
    dirs += r[:, 2]
    return m[:3, 3].copy(), dirs

  def project_world(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates ``(N, 2)`` and optical-axis depth ``(N,)`` of world points ``(N, 3)``."""
    m = np.linalg.inv(self.world_from_opencv)
    p = np.asarray(points, dtype=np.float64) @ m[:3, :3].T + m[:3, 3]
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
      uv = (p[:, :2] / z[:, None]) * np.diag(self.intrinsic)[:2] + self.intrinsic[:2, 2]
    return uv, z
