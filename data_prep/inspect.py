"""Prints the frames of an OPV2V(-Air) folder as JSON lines, boxes in the ego frame.

    python -m data_prep.inspect RAW [--split S] [--scenario NAME] [--ego AGENT_ID]

One JSON object per frame: `split`, `scenario`, `timestamp`, `ego`, `agents`
(`id`, `kind`, `pose` = world `lidar_pose`), `boxes` (`id`, `box` =
`[x, y, z, l, w, h, yaw]` in the ego agent's frame, `visible_to` = agent ids).
Without `--ego` the ego is OpenCOOD's: the first agent folder in string-sorted
order, with a leading negative (RSU) id moved to the end, skipping UAVs
(frames without a vehicle are left out). With `--ego`, frames without that
agent are left out. Bad frames are reported on
stderr (exit status 1) and the rest still printed.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any, Sequence

import numpy as np

from data_prep import reader
from gair_jax import geometry

_KIND_NAMES = {v: k for k, v in reader.AGENT_KINDS.items()}


def opencood_ego(agent_ids: Sequence[int], agent_kinds: Sequence[int]) -> int | None:
  """The agent OpenCOOD makes ego: first vehicle in its folder order, or None.

  OpenCOOD sorts the cav folder names as strings and moves the first one to
  the end if its id is negative (an RSU), then takes the first cav.
  """
  order = sorted(str(i) for i in agent_ids)
  if order and int(order[0]) < 0:
    order = order[1:] + order[:1]
  kind_of = dict(zip((int(i) for i in agent_ids), agent_kinds))
  return next((int(i) for i in order if kind_of[int(i)] == reader.AGENT_KINDS["vehicle"]), None)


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
      "agents": [{"id": i, "kind": _KIND_NAMES[int(k)], "pose": [float(v) for v in p]}
                 for i, k, p in zip(ids, frame["agent_kinds"], frame["lidar_poses"])],
      "boxes": [{"id": int(obj_id), "box": [round(float(v), 4) + 0.0 for v in box],
                 "visible_to": [ids[a] for a in np.flatnonzero(visible)]}
                for obj_id, box, visible in zip(frame["box_ids"], boxes_ego, frame["box_visible"])],
  }


def main(argv: Sequence[str] | None = None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("raw", help="OPV2V(-Air) folder with train/validate/test")
  parser.add_argument("--split", choices=reader.SPLITS, help="default: every split present")
  parser.add_argument("--scenario", help="only this scenario folder")
  parser.add_argument("--ego", type=int, help="ego agent id (default: OpenCOOD's choice)")
  args = parser.parse_args(argv)
  try:
    splits = [args.split] if args.split else reader.list_splits(args.raw)
    refs = [(split, ref) for split in splits for ref in reader.list_frames(args.raw, split)
            if args.scenario in (None, ref.scenario)]
  except reader.DataError as e:
    print(f"error: {e}", file=sys.stderr)
    return 1
  failed = False
  for split, ref in refs:
    try:
      frame = reader.read_frame(ref, load_images=False)
    except reader.DataError as e:
      print(f"error: {split}/{ref.scenario}/{ref.timestamp}: {e}", file=sys.stderr)
      failed = True
      continue
    ego = args.ego if args.ego is not None else opencood_ego(frame["agent_ids"], frame["agent_kinds"])
    if ego is None or ego not in frame["agent_ids"]:
      continue
    print(json.dumps(frame_summary(frame, ego, split)))
  return 1 if failed else 0


if __name__ == "__main__":
  sys.exit(main())
