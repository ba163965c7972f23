"""The generator's per-split summary of what the world contains: headings off the grid, who sees what.

Counts are gathered per scenario while it is written (`frame_counts`, stored
in its ``data_protocol.yaml`` under ``statistics``), summed per split and
turned into shares by `shares`:

* ``off_grid_share_vehicle_ego`` / ``off_grid_share_uav_ego``: of the boxes a
  vehicle (UAV) agent's yaml labels, the share whose yaw in that agent's frame
  is at least `geometry.OFF_GRID_DEG` from every multiple of 90 deg (`geometry.off_grid`);
* ``vehicle_only_share`` / ``uav_only_share``: of the objects seen (visible,
  `visibility`) by at least one agent in a frame that has both vehicles and
  UAVs, the share seen by vehicles only / by UAVs only;
* ``uav_presence_rate``: UAV agent frames written over UAV agent frames possible.
"""

from __future__ import annotations

import numpy as np

from gair_jax import geometry

COUNT_KEYS = (
  "vehicle_ego_boxes",
  "vehicle_ego_off_grid",
  "uav_ego_boxes",
  "uav_ego_off_grid",
  "seen_objects",
  "vehicle_only",
  "uav_only",
  "uav_frames",
  "uav_frames_possible",
)


def empty_counts() -> dict[str, int]:
  return {key: 0 for key in COUNT_KEYS}


def add_counts(total: dict[str, int], more: dict[str, int]) -> dict[str, int]:
  """``total`` with ``more`` added key by key (in place; returned)."""
  for key in COUNT_KEYS:
    total[key] += int(more.get(key, 0))
  return total


def frame_counts(
  labelled_yaws: dict[str, list[np.ndarray]], seen: dict[str, list[set]], uavs_present: int, uavs_possible: int
) -> dict[str, int]:
  """Counts of one frame.

  Args:
    labelled_yaws: ``{'vehicle': [...], 'uav': [...]}``, per agent of that kind
      the ``(M,)`` yaws (rad) of its labelled boxes in its own frame.
    seen: ``{'vehicle': [...], 'uav': [...]}``, per agent the set of object ids visible to it.
    uavs_present, uavs_possible: UAV agents written in this frame / in the scenario.
  """
  counts = empty_counts()
  for kind in ("vehicle", "uav"):
    yaws = np.concatenate([np.asarray(y, dtype=np.float64).reshape(-1) for y in labelled_yaws.get(kind, [])] or [[]])
    counts[f"{kind}_ego_boxes"] = int(yaws.size)
    counts[f"{kind}_ego_off_grid"] = int(geometry.off_grid(yaws).sum())
  by_vehicles = set().union(*seen.get("vehicle", []))
  by_uavs = set().union(*seen.get("uav", []))
  if seen.get("vehicle") and seen.get("uav"):
    counts["seen_objects"] = len(by_vehicles | by_uavs)
    counts["vehicle_only"] = len(by_vehicles - by_uavs)
    counts["uav_only"] = len(by_uavs - by_vehicles)
  counts["uav_frames"] = int(uavs_present)
  counts["uav_frames_possible"] = int(uavs_possible)
  return counts


def shares(counts: dict[str, int]) -> dict[str, float | None]:
  """The summary's shares from summed counts (None where the denominator is 0), rounded to 4 decimals."""

  def ratio(num: str, den: str):
    return round(counts[num] / counts[den], 4) if counts[den] else None

  return {
    "off_grid_share_vehicle_ego": ratio("vehicle_ego_off_grid", "vehicle_ego_boxes"),
    "off_grid_share_uav_ego": ratio("uav_ego_off_grid", "uav_ego_boxes"),
    "vehicle_only_share": ratio("vehicle_only", "seen_objects"),
    "uav_only_share": ratio("uav_only", "seen_objects"),
    "uav_presence_rate": ratio("uav_frames", "uav_frames_possible"),
  }
