"""Lift-Splat-Shoot geometry: depth bins, frustum, camera->agent points, BEV splat.

Pure jnp functions (jittable). Conventions:
- Pixels are OpenCV's: ``u`` along image columns, ``v`` along rows, pixel
  ``i`` centred at coordinate ``i``; cameras are OpenCV (x right, y down,
  z forward), so a pixel ``(u, v)`` at depth ``d`` is ``d * K^-1 [u, v, 1]``.
- The frustum samples the augmented image at the feature stride ``s``: feature
  cell ``(i, j)`` is the pixel ``(u, v) = (s*j + s//2, s*i + s//2)``, the same
  pixel at which `depth_bin_targets` reads the depth image.
- BEV grids are ``(Y, X)`` with rows = agent-frame y and cols = x (HEAL's
  ``final[b, :, z, y, x]``); cell ``(r, c)`` covers
  ``x in [x_min + c*dx, x_min + (c+1)*dx)`` and the same for y.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np


def grid_shape(bound: Sequence[float]) -> int:
  """Number of cells of a ``[min, max, step]`` bound."""
  lo, hi, step = bound
  return int(round((hi - lo) / step))


def lid_depth_bins(ddiscr: Sequence[float]) -> np.ndarray:
  """Lower edges of the LID depth bins, ``(D,)`` metres.

  ``ddiscr = [d_min, d_max, D]``; ``d_k = d_min + delta * k (k + 1) / 2`` with
  ``delta = 2 (d_max - d_min) / (D (D + 1))``, so ``d_D = d_max``.
  """
  d_min, d_max, num = float(ddiscr[0]), float(ddiscr[1]), int(ddiscr[2])
  delta = 2.0 * (d_max - d_min) / (num * (num + 1))
  k = np.arange(num, dtype=np.float64)
  return (d_min + delta * k * (k + 1) / 2).astype(np.float32)


def lid_bin_index(depth_m: jax.Array, ddiscr: Sequence[float]) -> jax.Array:
  """LID bin of each depth (int32, same shape); ``-1`` where depth <= 0 (unknown).

  Depths are clamped to ``[d_min, d_max]`` first (HEAL clamps to ``d_max``).
  """
  d_min, d_max, num = float(ddiscr[0]), float(ddiscr[1]), int(ddiscr[2])
  delta = 2.0 * (d_max - d_min) / (num * (num + 1))
  d = jnp.clip(depth_m, d_min, d_max)
  index = jnp.floor(-0.5 + 0.5 * jnp.sqrt(1.0 + 8.0 * (d - d_min) / delta))
  index = jnp.clip(index, 0, num - 1).astype(jnp.int32)
  return jnp.where(depth_m > 0, index, -1)


def frustum(image_hw: Sequence[int], stride: int, depths: np.ndarray) -> np.ndarray:
  """Frustum points ``(Hd, Wd, D, 3)`` of ``(u, v, depth)`` in augmented-image pixels."""
  h, w = image_hw
  if h % stride or w % stride:
    raise ValueError(f"image size {tuple(image_hw)} is not a multiple of the feature stride {stride}")
  us = stride * np.arange(w // stride) + stride // 2
  vs = stride * np.arange(h // stride) + stride // 2
  v, u, d = np.meshgrid(vs, us, depths, indexing="ij")
  return np.stack([u, v, d], axis=-1).astype(np.float32)


def frustum_to_agent(frustum_uvd, intrinsics, cam_to_agent, post_rot, post_trans, valid):
  """Agent-frame points of every frustum point of every camera.

  Args:
    frustum_uvd: ``(Hd, Wd, D, 3)`` from `frustum`.
    intrinsics: ``(..., 3, 3)`` of the raw image.
    cam_to_agent: ``(..., 4, 4)`` OpenCV camera -> agent frame.
    post_rot, post_trans: ``(..., 3, 3)``, ``(..., 3)``: raw pixel -> augmented pixel.
    valid: ``(...)`` bool; invalid (padded) cameras get identity matrices so
      no NaN arises, and their points are dropped by `splat`.

  Returns:
    ``(..., Hd, Wd, D, 3)`` points in the agent frame (metres).
  """
  eye = jnp.eye(3, dtype=jnp.float32)
  v3 = valid[..., None, None]
  intrinsics = jnp.where(v3, intrinsics, eye)
  post_rot = jnp.where(v3, post_rot, eye)
  lead = (slice(None),) * valid.ndim + (None, None, None)
  pts = frustum_uvd - post_trans[lead]
  pts = jnp.einsum("...ij,...hwdj->...hwdi", jnp.linalg.inv(post_rot), pts)
  pts = jnp.concatenate([pts[..., :2] * pts[..., 2:3], pts[..., 2:3]], axis=-1)
  combine = cam_to_agent[..., :3, :3] @ jnp.linalg.inv(intrinsics)
  return jnp.einsum("...ij,...hwdj->...hwdi", combine, pts) + cam_to_agent[lead + (slice(0, 3), 3)]


def splat(values, points, valid, xbound, ybound, zbound):
  """Sum-pools lifted features into each agent's BEV grid.

  Args:
    values: ``(B, N, K, Hd, Wd, D, C)`` lifted features (depth prob x feature).
    points: ``(B, N, K, Hd, Wd, D, 3)`` their agent-frame positions.
    valid: ``(B, N, K)`` bool, camera present (agent present).
    xbound, ybound, zbound: ``[min, max, step]`` of the grid (metres).

  Returns:
    ``(B, N, Y, X, Z * C)`` BEV features; z slices are concatenated along
    channels (HEAL's collapse). Points outside the grid or of invalid cameras
    contribute nothing.
  """
  b, n = values.shape[:2]
  c = values.shape[-1]
  nx, ny, nz = grid_shape(xbound), grid_shape(ybound), grid_shape(zbound)
  ix = jnp.floor((points[..., 0] - xbound[0]) / xbound[2]).astype(jnp.int32)
  iy = jnp.floor((points[..., 1] - ybound[0]) / ybound[2]).astype(jnp.int32)
  iz = jnp.floor((points[..., 2] - zbound[0]) / zbound[2]).astype(jnp.int32)
  inside = (
    (ix >= 0)
    & (ix < nx)
    & (iy >= 0)
    & (iy < ny)
    & (iz >= 0)
    & (iz < nz)
    & valid[..., None, None, None]
    & jnp.all(jnp.isfinite(points), axis=-1)
  )
  agent = jnp.arange(b * n, dtype=jnp.int32).reshape(b, n, 1, 1, 1, 1)
  num_cells = b * n * nz * ny * nx
  flat = ((agent * nz + iz) * ny + iy) * nx + ix
  flat = jnp.where(inside, flat, num_cells)
  bev = jnp.zeros((num_cells, c), values.dtype).at[flat.reshape(-1)].add(values.reshape(-1, c), mode="drop")
  bev = bev.reshape(b, n, nz, ny, nx, c)
  return jnp.moveaxis(bev, 2, -2).reshape(b, n, ny, nx, nz * c)
