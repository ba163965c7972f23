"""Fields shared by every config (data, model, loss, train, eval).

Not a runnable config itself: `configs/stage1.py`, `configs/stage2.py` and
`configs/eval.py` start from `base_config(variant)` and override fields.
Variants: `full` (the paper's / HEAL's setup) and `tiny` (CPU tests, CI).
"""

from __future__ import annotations

import ml_collections

VARIANTS = ("full", "small", "tiny")


def base_config(variant: str = "full") -> ml_collections.ConfigDict:
  """Returns the shared config for `variant` (one of VARIANTS)."""
  if variant not in VARIANTS:
    raise ValueError(f"unknown config variant {variant!r}; expected one of {VARIANTS}")
  tiny = variant == "tiny"
  small = variant == "small"
  c = ml_collections.ConfigDict()
  c.variant = variant
  c.seed = 0

  # Ego-frame detection range [x_min, y_min, z_min, x_max, y_max, z_max] (m).
  half = 25.6 if (tiny or small) else 51.2
  c.lidar_range = [-half, -half, -3.0, half, half, 1.0]

  # ---------------------------------------------------------------- data
  c.data = ml_collections.ConfigDict()
  c.data.data_dir = "data/tiny/tfds" if tiny else ("data/small/tfds" if small else "data/full/tfds")
  c.data.comm_range = 70.0
  c.data.max_vehicles = 3
  c.data.max_uavs = 2
  c.data.max_boxes = 64 if (tiny or small) else 150
  c.data.batch_size = 2 if tiny else 4
  c.data.ego_kind = "vehicle"  # 'vehicle' | 'uav' (stage 2)
  # Image augmentation (HEAL's data_aug_conf), per agent group.
  c.data.veh_final_dim = (96, 128) if tiny else ((192, 256) if small else (384, 512))
  c.data.uav_final_dim = (96, 128) if tiny else ((192, 256) if small else (384, 512))
  c.data.resize_lim = (0.75, 0.85) if tiny else ((0.75, 0.85) if small else (0.65, 0.7))
  c.data.rot_lim = (-3.6, 3.6)
  c.data.bot_pct_lim = (0.0, 0.05)
  c.data.augment = True
  # Gaussian pose noise applied to the poses the model sees (never labels).
  c.data.pose_noise_pos_std = 0.0  # metres, on x and y
  c.data.pose_noise_yaw_std = 0.0  # degrees
  c.data.num_workers = 0
  return c
