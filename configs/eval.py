r"""Evaluation of a trained (merged, or any stage's) model: AP tables and plots.

  python -m gair_jax.evaluate --config configs/eval.py[:tiny|:small] --workdir DIR \
      [--config.eval.split=validate] [--config.data.max_uavs=0] \
      [--config.data.pose_noise_pos_std=0.2 --config.data.pose_noise_yaw_std=0.2]

The model and its anchors come from the checkpoint (`eval.checkpoint_dir`,
default DIR); this config chooses the data, the agent combination
(`data.max_vehicles`, `data.max_uavs`; the ego is each frame's default ego,
the first vehicle in OpenCOOD's order), the pose noise and the post-processing (HEAL's values). Results go
to DIR/eval/.
"""

from __future__ import annotations

import ml_collections

from configs import common


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
  """`arg` is the variant (`full`, `small` or `tiny`); default `full`."""
  variant = arg or "full"
  c = common.base_config(variant)
  c.data.augment = False  # HEAL's test-time image transform (resize + centre crop)
  c.data.ego_kind = "vehicle"

  c.eval = ml_collections.ConfigDict()
  # Workdir of the checkpoint to evaluate; '' = the --workdir itself.
  c.eval.checkpoint_dir = ""
  c.eval.split = "test"
  # 0 = every frame of the split.
  c.eval.max_frames = 0
  c.eval.batch_size = c.data.batch_size
  # Post-processing (HEAL voxel_postprocessor): score > 0.2, x/y extent < 6 m,
  # z inside lidar_range, rotated NMS at BEV IoU 0.15.
  c.eval.score_threshold = 0.2
  c.eval.max_extent = 6.0
  c.eval.nms_threshold = 0.15
  c.eval.pre_nms_top_k = 1000
  c.eval.max_detections = 150
  # AP (OpenCOOD eval_utils): VOC all-point AP at these IoUs, BEV and 3D.
  c.eval.iou_thresholds = (0.3, 0.5, 0.7)
  # True = one score ranking over the whole split (HEAL); False = per frame (OpenCOOD's default).
  c.eval.global_sort = True
  # BEV / camera plots of the first frames.
  c.eval.num_plot_frames = 3

  if variant == "tiny":
    c.eval.pre_nms_top_k = 256
    c.eval.max_detections = 64
  return c
