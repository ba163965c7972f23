"""The two kinds of agents, and which agent of a frame is the ego by default.

Every agent is a ground vehicle or a UAV. The kind is stored as an integer
(`VEHICLE`, `UAV`) in TFDS examples and batches (`agent_kinds`, `ego_kind`),
named `'vehicle'` / `'uav'` in configs (`data.ego_kind`) and agent yamls
(`agent_type`), and each kind's fields of a model batch carry its group
prefix (`veh_*`, `uav_*`, docs/data_format.md §3).

The default ego is OpenCOOD's, so that evaluation on real OPV2V(-Air) uses
the ego of the published numbers: OpenCOOD lists a scenario's agent folders
with `sorted(os.listdir(...))` (ids sorted as strings, so '1043' comes before
'986'), moves a leading negative id (an RSU) to the end, and takes the first
agent; here the first agent of the wanted kind in that order.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

VEHICLE = 0
UAV = 1
# Kind of each name used in configs and agent yamls.
KINDS = {"vehicle": VEHICLE, "uav": UAV}
NAMES = {kind: name for name, kind in KINDS.items()}
# Batch-field prefix of each kind, vehicles first (the order of the model's agent axis).
GROUPS = {VEHICLE: "veh", UAV: "uav"}


def kind_of(name: str, field: str) -> int:
  """The kind named `name`; ValueError naming the config field `field` for another name."""
  if name not in KINDS:
    raise ValueError(f"{field} is {name!r}; expected one of {sorted(KINDS)}")
  return KINDS[name]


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
    agent_kinds: `(A,)` their kinds (`VEHICLE` or `UAV`).
    kind: the kind wanted.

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
