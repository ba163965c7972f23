r"""`python -m gair_jax.visualize scene|predictions ...`: a raw frame, or a frame of an evaluation's saved predictions.

  python -m gair_jax.visualize scene RAW --split test --scenario 2021_08_20_21_10_24 \
      --timestamp 000068 [--ego 641] --out scene.png
  python -m gair_jax.visualize predictions DIR/eval/predictions/frame_0.npz [--range 51.2] --out frame0.png

`scene`: raw OPV2V folders are `data_prep`'s to read, and `gair_jax` imports
nothing of `data_prep`, so this command runs `python -m data_prep.visualize`
with the same arguments in a child process and exits with its status.

`predictions`: one `frame_<i>.npz` written by `python -m gair_jax.evaluate
--config.eval.save_predictions=True` (`gair_jax.evaluate.predictions`) drawn
as the evaluation's own BEV picture (`plots.bev_detections_figure`): the ego
frame with x up and y right, ground truth green, predictions red dashed with
their scores, the ego a square at the origin. The file holds no range, so the
plot spans `±--range` m (the config's `lidar_range`: 51.2 by default, 25.6 in
`tiny`). A file that is not such an npz is an error naming the file and the
field (exit status 2).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
import pathlib
import subprocess
import sys
import zipfile

import numpy as np

from gair_jax import agents
from gair_jax.evaluate import plots

FIGURE_SIDE = 5.5  # inches; the figure is FIGURE_SIDE x (FIGURE_SIDE + 0.5), as the evaluation's frame_<i>_bev.png

# Shape of every field of a predictions file: ints are fixed sizes, "N" the detections, "M" the labels.
FIELD_SHAPES = {
  "pred_boxes": ("N", 7),
  "pred_scores": ("N",),
  "gt_boxes": ("M", 7),
  "gt_seen_by_vehicle": ("M",),
  "gt_seen_by_uav": ("M",),
  "ego_pose": (6,),
  "example": (),
  "scenario": (),
}


class PredictionsFileError(ValueError):
  """A predictions file that cannot be drawn; the message names the file and the field."""

  def __init__(self, path, field: str, message: str):
    super().__init__(f"{path}: {field}: {message}")


def read_predictions(path) -> dict[str, np.ndarray]:
  """The arrays of one `frame_<i>.npz` (`gair_jax.evaluate.predictions`), checked against `FIELD_SHAPES`.

  Returns:
    ``{field: array}`` for every field of `FIELD_SHAPES`, boxes in the ego
    frame; ``scenario`` as a str.

  Raises:
    PredictionsFileError: the file is missing, is not an npz, lacks a field, or
      a field's shape differs (the detection / label counts must agree).
  """
  path = pathlib.Path(path)
  try:
    data = np.load(path, allow_pickle=False)
  except (OSError, ValueError, zipfile.BadZipFile) as e:
    raise PredictionsFileError(path, "file", f"not a readable predictions .npz ({e})") from e
  if not isinstance(data, np.lib.npyio.NpzFile):
    raise PredictionsFileError(path, "file", "a single .npy array, not a predictions .npz")
  with data:
    missing = [field for field in FIELD_SHAPES if field not in data.files]
    if missing:
      raise PredictionsFileError(
        path, missing[0], f"missing (file has {sorted(data.files)}; needs {list(FIELD_SHAPES)})"
      )
    frame = {field: data[field] for field in FIELD_SHAPES}
  sizes = {}  # "N" and "M": the sizes first seen
  for field, expected in FIELD_SHAPES.items():
    shape = frame[field].shape
    matches = len(shape) == len(expected)
    for size, want in zip(shape, expected):
      matches = matches and size == (want if isinstance(want, int) else sizes.setdefault(want, size))
    if not matches:
      raise PredictionsFileError(path, field, f"shape {shape}, expected {expected} (N detections, M labels: {sizes})")
  frame["scenario"] = str(frame["scenario"])
  return frame


def predictions_figure(frame: dict[str, np.ndarray], bev_half_range: float, title: str = ""):
  """The BEV picture of one frame of saved predictions (`read_predictions`'s dict), ego frame.

  Args:
    frame: `read_predictions`'s arrays.
    bev_half_range: half side of the plotted square (m).
    title: figure title; by default the scenario, the example and the counts
      (labels seen by a UAV and by no vehicle counted apart).

  Returns:
    The figure, ``FIGURE_SIDE x (FIGURE_SIDE + 0.5)`` inches at `plots.DPI`.
  """
  uav_only = int(np.sum(frame["gt_seen_by_uav"] & ~frame["gt_seen_by_vehicle"]))
  title = title or (
    f"{frame['scenario']} example {int(frame['example'])}: {len(frame['pred_boxes'])} predictions, "
    f"{len(frame['gt_boxes'])} GT ({uav_only} seen only by a UAV)"
  )
  r = float(bev_half_range)
  return plots.bev_detections_figure(
    frame["pred_boxes"],
    frame["pred_scores"],
    frame["gt_boxes"],
    (-r, -r, r, r),
    agent_positions=np.zeros((1, 2)),
    agent_kinds=np.array([agents.VEHICLE]),
    agent_ids=["ego"],
    title=title,
    size=FIGURE_SIDE,
  )


def render_predictions(npz_path, out_path, bev_half_range: float = 51.2) -> pathlib.Path:
  """Draws the predictions file `npz_path` into the PNG `out_path` (parents created); returns its path."""
  frame = read_predictions(npz_path)
  return plots.save_figure(predictions_figure(frame, bev_half_range), out_path)


def predictions_command(argv: Sequence[str]) -> int:
  """`predictions NPZ --out PNG [--range R]`; returns the exit status (2 for a bad file)."""
  parser = argparse.ArgumentParser(
    prog="python -m gair_jax.visualize predictions",
    description="Draw one frame_<i>.npz of `evaluate --config.eval.save_predictions=True` (ego-frame BEV).",
  )
  parser.add_argument("npz", help="DIR/eval/predictions/frame_<i>.npz")
  parser.add_argument("--out", required=True, help="Output PNG.")
  parser.add_argument("--range", type=float, default=51.2, help="Half side of the BEV plot (m; lidar_range).")
  args = parser.parse_args(argv)
  try:
    path = render_predictions(args.npz, args.out, args.range)
  except PredictionsFileError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  print(f"wrote {path}")
  return 0


def main(argv: Sequence[str]) -> int:
  """Dispatches on the subcommand: `predictions` here, anything else to `python -m data_prep.visualize`."""
  if argv and argv[0] == "predictions":
    return predictions_command(argv[1:])
  return subprocess.call([sys.executable, "-m", "data_prep.visualize", *argv])


if __name__ == "__main__":
  sys.exit(main(sys.argv[1:]))
