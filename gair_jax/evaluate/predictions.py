"""Per-frame predictions written out by an evaluation (`eval.save_predictions`; OpenCOOD's `--save_npy`).

`DIR/eval/predictions/frame_<i>.npz`, one file per evaluated frame `i` (the
order of `results.json`'s `frames.examples`), with, all boxes
`(x, y, z, l, w, h, yaw)` in the ego frame (metres, radians, z at the centre):

- `pred_boxes (N, 7)` float32 and `pred_scores (N,)` float32: the kept
  detections after post-processing, by descending score;
- `gt_boxes (M, 7)` float32: the labels the frame is scored on, with
  `gt_seen_by_vehicle (M,)` and `gt_seen_by_uav (M,)` bool (who sees each);
- `ego_pose (6,)` float32: the ego's world pose `[x, y, z, roll, yaw, pitch]`
  (m, degrees; `gair_jax.geometry`), to take the boxes to the world frame;
- `example ()` int64: the frame's index in the split, `scenario ()` str: its
  scenario folder.

`load_frame(path)` reads one back as a dict of arrays.
"""

from __future__ import annotations

import pathlib

import numpy as np

PREDICTIONS_SUBDIR = "predictions"
FIELDS = ("pred_boxes", "pred_scores", "gt_boxes", "gt_seen_by_vehicle", "gt_seen_by_uav", "ego_pose")


def frame_path(eval_dir, number: int) -> pathlib.Path:
  """`eval_dir/predictions/frame_<number>.npz`."""
  return pathlib.Path(eval_dir) / PREDICTIONS_SUBDIR / f"frame_{number}.npz"


def save_frame(eval_dir, number: int, frame: dict, ego_pose: np.ndarray, example: int, scenario: str) -> pathlib.Path:
  """Writes frame `number` (`evaluate.detected_frame`'s dict and the ego's world pose); returns the path."""
  path = frame_path(eval_dir, number)
  path.parent.mkdir(parents=True, exist_ok=True)
  arrays = {name: np.asarray(frame[name]) for name in FIELDS if name != "ego_pose"}
  for name in ("pred_boxes", "pred_scores", "gt_boxes"):
    arrays[name] = arrays[name].astype(np.float32)
  np.savez(
    path,
    **arrays,
    ego_pose=np.asarray(ego_pose, np.float32).reshape(6),
    example=np.int64(example),
    scenario=np.str_(scenario),
  )
  return path


def load_frame(path) -> dict[str, np.ndarray]:
  """The arrays of one `frame_<i>.npz` (module docstring); `scenario` as a str."""
  with np.load(path) as data:
    frame = {name: data[name] for name in data.files}
  frame["scenario"] = str(frame["scenario"])
  return frame
