"""One TFDS example (a scenario timestamp) as validated NumPy arrays, and agent selection.

The example layout is docs/data_format.md §2. Agents are sorted by integer id,
kinds mixed; `agent_kinds` holds `gair_jax.agents.VEHICLE`, `UAV` or `RSU`
(an RSU joins the vehicle group, `agents.GROUP_OF`, and is never an ego).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import dataclasses
from typing import Any

import numpy as np

from gair_jax import agents


@dataclasses.dataclass(frozen=True)
class Frame:
  """A scenario timestamp with `A` agents, `K` cameras and `M` objects.

  Camera images and depths stay as the source gave them (PNG bytes or NumPy
  arrays) so that only the cameras a sample uses are decoded.
  """

  name: str  # "<scenario>/<timestamp>", used in error messages
  agent_ids: np.ndarray  # (A,) int64
  agent_kinds: np.ndarray  # (A,) int32, agents.VEHICLE, UAV or RSU
  lidar_poses: np.ndarray  # (A, 6) float64, world pose of each agent frame
  camera_agent: np.ndarray  # (K,) int32, index into the agent axis
  camera_slot: np.ndarray  # (K,) int32
  camera_intrinsics: np.ndarray  # (K, 3, 3) float32, of the raw image
  camera_to_agent: np.ndarray  # (K, 4, 4) float32, OpenCV camera -> agent frame
  camera_images: Sequence[Any]  # K entries: PNG bytes or (H, W, 3) uint8
  camera_depths: Sequence[Any]  # K entries: PNG bytes or (H, W[, 1]) uint16 centimetres
  box_ids: np.ndarray  # (M,) int64
  boxes_world: np.ndarray  # (M, 7) float64, world frame
  box_visible: np.ndarray  # (M, A) bool

  def cameras_of(self, agent_index: int, max_cameras: int) -> np.ndarray:
    """Camera indices `(C,)` of one agent, ordered by camera slot; `C <= max_cameras` (its group's camera axis).

    Raises:
      ValueError: the agent has more than `max_cameras` cameras.
    """
    cams = np.flatnonzero(self.camera_agent == agent_index)
    if cams.size > max_cameras:
      raise ValueError(
        f"{self.name}: field 'camera_agent' gives agent {int(self.agent_ids[agent_index])} "
        f"{cams.size} cameras, more than its group's {max_cameras} (the dataset metadata's cameras_per_kind)"
      )
    return cams[np.argsort(self.camera_slot[cams], kind="stable")]


def _text(value) -> str:
  return value.decode() if isinstance(value, bytes) else str(value)


def _array(example: Mapping[str, Any], name: str, field: str, dtype, shape) -> np.ndarray:
  """`example[field]` as `dtype`, checked against `shape` (None = any size)."""
  if field not in example:
    raise ValueError(f"{name}: missing field {field!r}")
  value = np.asarray(example[field])
  if value.size == 0 and len(shape) > 1:
    value = value.reshape((0,) + tuple(s if s is not None else 0 for s in shape[1:]))
  if value.ndim != len(shape) or any(s is not None and s != v for s, v in zip(shape, value.shape)):
    raise ValueError(f"{name}: field {field!r} has shape {value.shape}, expected {shape}")
  return value.astype(dtype, copy=False)


def parse_example(example: Mapping[str, Any]) -> Frame:
  """Validates a §2 example and returns it as a `Frame`.

  Raises:
    ValueError: naming the example and the field, for a missing field or a
      shape that disagrees with the other fields.
  """
  name = f"{_text(example.get('scenario', '?'))}/{_text(example.get('timestamp', '?'))}"
  agent_ids = _array(example, name, "agent_ids", np.int64, (None,))
  a = agent_ids.shape[0]
  agent_kinds = _array(example, name, "agent_kinds", np.int32, (a,))
  if not np.isin(agent_kinds, list(agents.NAMES)).all():
    raise ValueError(
      f"{name}: field 'agent_kinds' has values {np.unique(agent_kinds)}, expected one of {agents.NAMES} (kind: name)"
    )
  camera_agent = _array(example, name, "camera_agent", np.int32, (None,))
  k = camera_agent.shape[0]
  if k and (camera_agent.min() < 0 or camera_agent.max() >= a):
    raise ValueError(f"{name}: field 'camera_agent' indexes outside the {a} agents")
  box_ids = _array(example, name, "box_ids", np.int64, (None,))
  m = box_ids.shape[0]
  images, depths = example.get("camera_images"), example.get("camera_depths")
  for field, seq in (("camera_images", images), ("camera_depths", depths)):
    if seq is None or len(seq) != k:
      raise ValueError(
        f"{name}: field {field!r} has {0 if seq is None else len(seq)} entries, expected {k} (one per camera)"
      )
  return Frame(
    name=name,
    agent_ids=agent_ids,
    agent_kinds=agent_kinds,
    lidar_poses=_array(example, name, "lidar_poses", np.float64, (a, 6)),
    camera_agent=camera_agent,
    camera_slot=_array(example, name, "camera_slot", np.int32, (k,)),
    camera_intrinsics=_array(example, name, "camera_intrinsics", np.float32, (k, 3, 3)),
    camera_to_agent=_array(example, name, "camera_to_agent", np.float32, (k, 4, 4)),
    camera_images=images,
    camera_depths=depths,
    box_ids=box_ids,
    boxes_world=_array(example, name, "boxes_world", np.float64, (m, 7)),
    box_visible=_array(example, name, "box_visible", bool, (m, a)),
  )


def ego_candidates(agent_ids, agent_kinds, ego_kind: str, all_egos: bool) -> np.ndarray:
  """Agent indices that serve as ego in this frame.

  Args:
    agent_ids: `(A,)` ids of the frame's agents.
    agent_kinds: `(A,)` their kinds.
    ego_kind: 'vehicle' or 'uav' (`data.ego_kind`).
    all_egos: every agent of that kind, else only the frame's default ego
      (`agents.default_ego`, OpenCOOD's).

  Returns:
    `(E,)` int64 agent indices in OpenCOOD's order. Empty when the frame has
    no agent of the kind, or, for UAV egos, no vehicle to measure the UAV's
    offset from.
  """
  kind = agents.kind_of(ego_kind, "data.ego_kind")
  if agents.default_ego(agent_ids, agent_kinds) is None:
    return np.zeros((0,), np.int64)
  egos = agents.agents_of_kind(agent_ids, agent_kinds, kind)
  return egos if all_egos else egos[:1]


def select_agents(
  frame: Frame, ego_index: int, *, comm_range: float, max_vehicles: int, max_uavs: int
) -> tuple[np.ndarray, np.ndarray]:
  """The sample's agents: the ego and collaborators within `comm_range`.

  Groups are `agents.GROUP_OF` (RSUs in the vehicle group). The ego takes slot 0 of its group; the other agents
  whose 2-D distance to the
  ego is at most `comm_range` follow, nearest first (ties by id), until the
  group's maximum is reached.

  Returns:
    `(vehicle_indices, uav_indices)`, int64 agent indices, at most
    `max_vehicles` and `max_uavs` long.
  """
  groups_of_agents = agents.group_kinds(frame.agent_kinds)
  ego_kind = int(groups_of_agents[ego_index])
  limits = {agents.VEHICLE: max_vehicles, agents.UAV: max_uavs}
  if limits[ego_kind] < 1:
    raise ValueError(f"{frame.name}: a {agents.NAMES[ego_kind]} ego needs data.max_{agents.NAMES[ego_kind]}s >= 1")
  distance = np.linalg.norm(frame.lidar_poses[:, :2] - frame.lidar_poses[ego_index, :2], axis=-1)
  order = np.lexsort((frame.agent_ids, distance))
  nearby = [i for i in order if i != ego_index and distance[i] <= comm_range]
  groups = []
  for kind, limit in limits.items():
    members = [ego_index] if kind == ego_kind else []
    members += [i for i in nearby if groups_of_agents[i] == kind]
    groups.append(np.asarray(members[:limit], np.int64))
  return groups[0], groups[1]


def agents_in_range(frame: Frame, ego_index: int, comm_range: float) -> tuple[int, int]:
  """`(vehicles, uavs)` within `comm_range` (2-D) of agent `ego_index`, the ego counted in its kind.

  The agents `select_agents` could pick with no maximum: a sample of this ego
  with `max_vehicles <= vehicles` and `max_uavs <= uavs` fills every slot.
  """
  count = len(frame.agent_ids)
  vehicles, uavs = select_agents(frame, ego_index, comm_range=comm_range, max_vehicles=count, max_uavs=count)
  return len(vehicles), len(uavs)
