"""The kinds of agents, the model group each belongs to, and which agent of a frame is the ego by default.

Three kinds, stored as integers in TFDS examples (`agent_kinds`): `VEHICLE`,
`UAV` and `RSU` (a roadside unit). The model sees two groups, ground and air:
an RSU goes through the vehicle group (`GROUP_OF`), with its own cameras and
pose, and is never an ego (OpenCOOD moves RSUs to the end of its agent list).
Batches carry the group kind (`ego_kind`, 0 vehicle, 1 UAV) and each group's
fields its prefix (`veh_*`, `uav_*`, docs/data_format.md §3).

Names: `KINDS` maps the names of agent yamls (`agent_type`) and configs
(`data.ego_kind`) to kinds; `drone` is AirV2X-Perception's name for a UAV,
`rsu` its and OpenCOOD's for an RSU (OpenCOOD also marks RSUs by a negative
agent id, `reader` reads those as RSUs). `NAMES` gives each kind its one
canonical name (that of TFDS metadata and reports).

The default ego is OpenCOOD's, so that evaluation on real OPV2V(-Air) uses
the ego of the published numbers: OpenCOOD lists a scenario's agent folders
with `sorted(os.listdir(...))` (ids sorted as strings, so '1043' comes before
'986'), moves a leading negative id (an RSU) to the end, and takes the first
agent; here the first agent of the wanted kind in that order.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

VEHICLE = 0
UAV = 1
RSU = 2
# Canonical name of each kind.
NAMES = {VEHICLE: "vehicle", UAV: "uav", RSU: "rsu"}
# Kind of each name accepted in agent yamls and configs (canonical names plus AirV2X-Perception's `drone`).
KINDS = {**{name: kind for kind, name in NAMES.items()}, "drone": UAV}
# The model group each kind goes through: RSUs are ground agents of the vehicle group.
GROUP_OF = {VEHICLE: VEHICLE, UAV: UAV, RSU: VEHICLE}
# Batch-field prefix of each group, vehicles first (the order of the model's agent axis).
GROUPS = {VEHICLE: "veh", UAV: "uav"}


def kind_of(name: str, field: str) -> int:
  """The ego-capable kind (`VEHICLE` or `UAV`) named `name`; ValueError naming the config field `field` otherwise."""
  egos = sorted(n for n, k in KINDS.items() if k in GROUPS)
  if name not in KINDS or KINDS[name] not in GROUPS:
    raise ValueError(f"{field} is {name!r}; expected one of {egos}")
  return KINDS[name]


def group_kinds(agent_kinds: Sequence[int]) -> np.ndarray:
  """`(A,)` int32: the group (`VEHICLE` or `UAV`) of each kind in `agent_kinds`."""
  lookup = np.array([GROUP_OF[k] for k in sorted(GROUP_OF)], np.int32)
  return lookup[np.asarray(agent_kinds, np.int64)]


def opencood_order(agent_ids: Sequence[int]) -> np.ndarray:
  """Indices into `agent_ids` in OpenCOOD's folder order (see the module docstring).

  Args:
    agent_ids: `(A,)` integer agent ids of one frame, in any order.

  Returns:
    `(A,)` int64 indices: ids sorted as strings, a leading negative id moved last.
  """
  names = [str(int(i)) for i in agent_ids]
  order = sorted(range(len(names)), key=lambda a: names[a])
  if order and int(names[order[0]]) < 0:
    order = order[1:] + order[:1]
  return np.asarray(order, np.int64)


def agents_of_kind(agent_ids: Sequence[int], agent_kinds: Sequence[int], kind: int) -> np.ndarray:
  """Indices of the agents of `kind`, in OpenCOOD's order: the first is the default ego.

  Args:
    agent_ids: `(A,)` agent ids of one frame.
    agent_kinds: `(A,)` their kinds (`VEHICLE`, `UAV` or `RSU`).
    kind: the kind wanted (exactly: `VEHICLE` does not match RSUs).

  Returns:
    `(E,)` int64 indices into the agent axis (empty when no agent is of `kind`).
  """
  order = opencood_order(agent_ids)
  return order[np.asarray(agent_kinds)[order] == kind]


def default_ego(agent_ids: Sequence[int], agent_kinds: Sequence[int], kind: int = VEHICLE) -> int | None:
  """Index of the frame's default ego, the first agent of `kind` in OpenCOOD's order; None if there is none.

  OpenCOOD's ego is a vehicle; stage 2's UAV egos use `kind=UAV`.
  """
  candidates = agents_of_kind(agent_ids, agent_kinds, kind)
  return int(candidates[0]) if len(candidates) else None
