"""Spinning LiDAR simulation by ray casting the same scene as the cameras.

A 64-channel sensor: channels spread evenly over a vertical field of view
(vehicles [-30, 10] deg, UAVs [-90, -30] deg, as configured), azimuth steps
over 360 deg. Points are returned in the sensor (agent `lidar_pose`) frame.
"""

from __future__ import annotations

import numpy as np

from data_prep.synth import renderer
from gair_jax import geometry


def scan(
  solids: renderer.Solids,
  lidar_pose: np.ndarray,
  channels: int,
  azimuth_steps: int,
  vfov_deg: tuple[float, float],
  max_range: float,
) -> np.ndarray:
  """One LiDAR sweep.

  Args:
    solids: boxes in the world frame (the agent itself excluded).
    lidar_pose: ``(6,)`` world pose of the sensor.
    channels: number of laser rows.
    azimuth_steps: rays per row over 360 deg.
    vfov_deg: (lowest, highest) elevation in degrees.
    max_range: metres; farther hits are dropped.

  Returns:
    ``(P, 4)`` float32 ``x, y, z, intensity`` in the sensor frame.
  """
  to_world = geometry.pose_to_matrix(lidar_pose)
  elevation = np.deg2rad(np.linspace(vfov_deg[0], vfov_deg[1], channels))
  azimuth = 2 * np.pi * np.arange(azimuth_steps) / azimuth_steps
  el, az = np.meshgrid(elevation, azimuth, indexing="ij")  # (channels, azimuth_steps)
  d_local = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
  dirs = d_local @ to_world[:3, :3].T
  origin = to_world[:3, 3]
  rng_buf = renderer.ground_hits(origin, dirs.reshape(-1, 3)).reshape(el.shape)
  intensity = np.where(np.isfinite(rng_buf), 0.3, 0.0)

  # Each box only meets the azimuth columns its corners span, seen from the sensor.
  corners = geometry.box_corners(solids.boxes)[..., :2] - origin[:2]  # (N, 8, 2)
  centre = solids.centers[:, :2] - origin[:2]
  dist = np.linalg.norm(centre, axis=1)
  radius = np.linalg.norm(solids.half_sizes[:, :2], axis=1)
  sensor_yaw = np.arctan2(to_world[1, 0], to_world[0, 0])
  for i in np.flatnonzero(dist - radius < max_range):
    if dist[i] <= radius[i]:
      cols = np.arange(azimuth_steps)
    else:
      centre_az = np.arctan2(centre[i, 1], centre[i, 0])
      rel = geometry.wrap_angle(np.arctan2(corners[i, :, 1], corners[i, :, 0]) - centre_az)
      lo = centre_az + rel.min() - sensor_yaw
      hi = centre_az + rel.max() - sensor_yaw
      step = 2 * np.pi / azimuth_steps
      cols = np.arange(int(np.floor(lo / step)), int(np.ceil(hi / step)) + 1) % azimuth_steps
    sub = dirs[:, cols].reshape(-1, 3)
    t = renderer.intersect_box(origin, sub, solids.centers[i], solids.half_sizes[i], solids.yaws[i]).reshape(
      channels, len(cols)
    )
    current = rng_buf[:, cols]
    closer = t < current
    rng_buf[:, cols] = np.where(closer, t, current)
    intensity[:, cols] = np.where(closer, 0.8 if solids.is_vehicle[i] else 0.5, intensity[:, cols])
  keep = rng_buf < max_range
  points = d_local[keep] * rng_buf[keep, None]
  return np.concatenate([points, intensity[keep, None]], axis=1).astype(np.float32)
