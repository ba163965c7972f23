"""Ground-truth boxes of a sample: into a frame, range and visibility filtering, padding.

Boxes are `(x, y, z, l, w, h, yaw)`, z at the box centre. A box is in range when
its centre's x, y and z lie within `[min, max]` of the frame's range (OpenCOOD's
`mask_boxes_outside_range` on the centre). Vehicle frames use `lidar_range`; UAV
frames use its x and y bounds with `data.uav_label_z_range`, since the ground lies
about one flight altitude below a UAV's frame.
"""

from __future__ import annotations

import warnings

import numpy as np

from gair_jax import agents
from gair_jax import geometry
from gair_jax.data.frame import Frame


def range_limits(lidar_range, agent_kind: int, uav_z_range) -> np.ndarray:
  """`(6,)` `[x_min, y_min, z_min, x_max, y_max, z_max]` of an agent kind's own frame."""
  limits = np.asarray(lidar_range, np.float64).copy()
  if limits.shape != (6,):
    raise ValueError(f"lidar_range has shape {limits.shape}, expected (6,)")
  if agent_kind == agents.UAV:
    limits[2], limits[5] = uav_z_range
  return limits


def in_range(boxes, limits) -> np.ndarray:
  """`(N,)` bool: centre of each `(N, 7)` box within `limits` `(6,)`, bounds included."""
  centres = np.asarray(boxes)[:, :3]
  return ((centres >= limits[:3]) & (centres <= limits[3:])).all(axis=-1)


def pad_boxes(boxes, ids, max_boxes: int, where: str):
  """Pads `(N, 7)` boxes and `(N,)` ids to `max_boxes`.

  If `N > max_boxes`, keeps the `max_boxes` boxes nearest to the frame origin
  (2-D) and warns.

  Returns:
    `(boxes (max_boxes, 7) float32, mask (max_boxes,) bool, ids (max_boxes,) int32)`,
    padding zeros, False and -1.
  """
  boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
  ids = np.asarray(ids, np.int64)
  if boxes.shape[0] > max_boxes:
    warnings.warn(
      f"{where}: {boxes.shape[0]} boxes exceed data.max_boxes={max_boxes}; keeping the nearest", stacklevel=2
    )
    keep = np.sort(np.argsort(np.linalg.norm(boxes[:, :2], axis=-1), kind="stable")[:max_boxes])
    boxes, ids = boxes[keep], ids[keep]
  n = boxes.shape[0]
  out_boxes = np.zeros((max_boxes, 7), np.float32)
  out_boxes[:n] = boxes
  mask = np.zeros((max_boxes,), bool)
  mask[:n] = True
  out_ids = np.full((max_boxes,), -1, np.int32)
  out_ids[:n] = ids
  return out_boxes, mask, out_ids


def team_ids(frame: Frame) -> np.ndarray:
  """`(A,)` int64 ids of every agent of the frame (CAVs and UAVs): the objects no sample labels.

  HEAL builds camera labels from each agent's yaml `vehicles` (OPV2V leaves every CAV of the scenario
  out of them, OpenCOOD issue #141) filtered by that agent's `bev_visibility` map
  (`generate_object_center_camera` -> `generate_visible_object_center`); labelling none of the team,
  not only the sample's agents, is the same rule on data whose objects include the agents.
  """
  return np.asarray(frame.agent_ids, np.int64)


def boxes_in_frame(frame: Frame, frame_agent: int, observers, excluded_ids, limits, max_boxes: int):
  """Labels in the frame of agent `frame_agent`, padded to `max_boxes`.

  Args:
    frame: the scenario timestamp.
    frame_agent: agent index whose frame the boxes are written in.
    observers: agent indices; a box is kept if visible to at least one of them.
    excluded_ids: object ids never labelled (`team_ids`: every agent of the frame).
    limits: `(6,)` range in that agent's frame.
    max_boxes: padded length.

  Returns:
    As `pad_boxes`: boxes in the agent's frame, mask and object ids.
  """
  world_to_agent = np.linalg.inv(geometry.pose_to_matrix(frame.lidar_poses[frame_agent]))
  boxes = geometry.transform_boxes(world_to_agent, frame.boxes_world)
  keep = (
    in_range(boxes, limits)
    & frame.box_visible[:, np.asarray(observers, np.int64)].any(axis=-1)
    & ~np.isin(frame.box_ids, np.asarray(excluded_ids, np.int64))
  )
  where = f"{frame.name} (agent {int(frame.agent_ids[frame_agent])})"
  return pad_boxes(boxes[keep], frame.box_ids[keep], max_boxes, where)


def seen_by(frame: Frame, box_ids, observers) -> np.ndarray:
  """`(M,)` bool: each object of `box_ids` (`-1` padding: False) is visible to at least one agent index of `observers`.

  The frame's `box_visible` (each agent's `_bev_visibility.png` at the box centre, docs/data_format.md §2).
  """
  box_ids = np.asarray(box_ids, np.int64).reshape(-1)
  observers = np.asarray(observers, np.int64).reshape(-1)
  out = np.zeros(box_ids.shape, bool)
  labelled = np.flatnonzero(box_ids >= 0)
  if not labelled.size or not observers.size:
    return out
  rows = np.argmax(frame.box_ids[None, :] == box_ids[labelled, None], axis=1)
  out[labelled] = frame.box_visible[rows][:, observers].any(axis=-1)
  return out
