"""Prints the frames of an OPV2V(-Air) folder as JSON lines, boxes in the ego frame.

    python -m data_prep.inspect RAW [--split S] [--scenario NAME] [--ego AGENT_ID]

One JSON object per frame: `split`, `scenario`, `timestamp`, `ego`, `agents`
(`id`, `kind`, `pose` = world `lidar_pose`), `boxes` (`id`, `box` =
`[x, y, z, l, w, h, yaw]` in the ego agent's frame, `visible_to` = agent ids).
Without `--ego` the ego is the frame's default ego, OpenCOOD's
(`gair_jax.agents.default_ego`: the first vehicle with agent folders sorted as
strings, a leading negative (RSU) id moved to the end; frames without a
vehicle are left out). With `--ego`, frames without that agent are left out. Bad frames are reported on
stderr (exit status 1) and the rest still printed.
"""

from __future__ import annotations

from collections.abc import Sequence
import json
import sys
from typing import Any

from absl import app
from absl import flags
import numpy as np

from data_prep import reader
from gair_jax import agents
from gair_jax import geometry


def frame_summary(frame: dict[str, Any], ego_id: int, split: str) -> dict[str, Any]:
  """JSON-ready summary of a `reader.read_frame` dict with boxes in `ego_id`'s frame."""
  ids = [int(i) for i in frame["agent_ids"]]
  ego_pose = frame["lidar_poses"][ids.index(ego_id)]
  world_to_ego = geometry.relative_transform(np.zeros(6), ego_pose)
  boxes_ego = geometry.transform_boxes(world_to_ego, frame["boxes_world"])
  return {
    "split": split,
    "scenario": frame["scenario"],
    "timestamp": frame["timestamp"],
    "ego": ego_id,
    "agents": [
      {"id": i, "kind": agents.NAMES[int(k)], "pose": [float(v) for v in p]}
      for i, k, p in zip(ids, frame["agent_kinds"], frame["lidar_poses"])
    ],
    "boxes": [
      {
        "id": int(obj_id),
        "box": [round(float(v), 4) + 0.0 for v in box],
        "visible_to": [ids[a] for a in np.flatnonzero(visible)],
      }
      for obj_id, box, visible in zip(frame["box_ids"], boxes_ego, frame["box_visible"])
    ],
  }


def _default_ego_id(frame: dict[str, Any]) -> int | None:
  """Agent id of a `reader.read_frame` dict's default ego (`gair_jax.agents.default_ego`), None without a vehicle."""
  index = agents.default_ego(frame["agent_ids"], frame["agent_kinds"])
  return None if index is None else int(frame["agent_ids"][index])


def print_frames(
  raw, split: str | None = None, scenario: str | None = None, ego: int | None = None, visibility_root=None
) -> int:
  """Prints one `frame_summary` JSON line per frame of `raw`; returns the exit status (1: a bad frame).

  Args:
    raw: OPV2V(-Air) folder with split folders (`reader.SPLITS`).
    split: only this split; None: every split present.
    scenario: only this scenario folder; None: every scenario.
    ego: the ego's agent id; None: each frame's default ego.
    visibility_root: tree with RAW's layout holding the `_bev_visibility.png` (OPV2V-H's `additional`).
  """
  try:
    splits = [split] if split else reader.list_splits(raw)
    refs = [(s, ref) for s in splits for ref in reader.list_frames(raw, s) if scenario in (None, ref.scenario)]
  except reader.DataError as e:
    print(f"error: {e}", file=sys.stderr)
    return 1
  failed = False
  for frame_split, ref in refs:
    try:
      frame = reader.read_frame(ref, load_images=False, roots=reader.Roots(visibility=visibility_root))
    except reader.DataError as e:
      print(f"error: {frame_split}/{ref.scenario}/{ref.timestamp}: {e}", file=sys.stderr)
      failed = True
      continue
    frame_ego = ego if ego is not None else _default_ego_id(frame)
    if frame_ego is None or frame_ego not in frame["agent_ids"]:
      continue
    print(json.dumps(frame_summary(frame, frame_ego, frame_split)))
  return 1 if failed else 0


def main(argv: Sequence[str]) -> int:
  if len(argv) != 2:
    raise app.UsageError("usage: python -m data_prep.inspect RAW [--split S] [--scenario NAME] [--ego AGENT_ID]")
  f = flags.FLAGS
  return print_frames(argv[1], f.split, f.scenario, f.ego, f.visibility_root)


def define_flags() -> None:
  """The command's flags, defined only when this module is the program."""
  flags.DEFINE_enum("split", None, reader.SPLITS, "Only this split (default: every split present).")
  flags.DEFINE_string("scenario", None, "Only this scenario folder.")
  flags.DEFINE_integer("ego", None, "Ego agent id (default: each frame's default ego, OpenCOOD's).")
  flags.DEFINE_string("visibility_root", None, "Tree with RAW's layout holding _bev_visibility.png (OPV2V-H).")


if __name__ == "__main__":
  define_flags()
  app.run(main)
