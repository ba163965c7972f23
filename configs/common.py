"""Fields shared by every config (data, model, loss, train, eval).

Not a runnable config itself: `configs/stage1.py`, `configs/stage2.py` and
`configs/eval.py` start from `base_config(variant)` and override fields.
Variants: `full` (the paper's / HEAL's setup) and `tiny` (CPU tests, CI).
"""

from __future__ import annotations

import ml_collections

from configs import model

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
  c.data.resize_lim = (0.8, 0.9) if (tiny or small) else (0.65, 0.7)
  c.data.rot_lim = (-3.6, 3.6)
  c.data.bot_pct_lim = (0.0, 0.05)
  c.data.augment = True
  # Gaussian pose noise applied to the poses the model sees (never labels).
  c.data.pose_noise_pos_std = 0.0  # metres, on x and y
  c.data.pose_noise_yaw_std = 0.0  # degrees
  c.data.num_workers = 0
  # Training samples every vehicle (or UAV, stage 2) of a frame as ego; False, and
  # always in evaluation: only the first (lowest id) agent of `ego_kind`.
  c.data.all_egos_train = True
  # z range (m) of labels in a UAV's own frame (x, y come from lidar_range).
  c.data.uav_label_z_range = (-60.0, 10.0)
  # grain: threads preparing samples, and batches prepared ahead.
  c.data.read_threads = 2
  c.data.prefetch_batches = 2

  # ---------------------------------------------------------------- model
  c.model = model.model_config(variant)

  # ---------------------------------------------------------------- loss
  # HEAL's point_pillar_pyramid_loss / depth loss, plus the paper's L_offset
  # and L_z_align (used only when SOPT runs, i.e. stage 2).
  c.loss = ml_collections.ConfigDict()
  c.loss.focal_alpha = 0.25
  c.loss.focal_gamma = 2.0
  c.loss.pos_cls_weight = 2.0
  c.loss.cls_weight = 1.0
  c.loss.reg_weight = 2.0
  c.loss.reg_sigma = 3.0  # smooth-L1 beta = 1 / sigma^2
  c.loss.dir_weight = 0.2
  c.loss.depth_weight = 1.0
  c.loss.depth_alpha = 0.25
  c.loss.depth_gamma = 2.0
  c.loss.occ_weight = 1.0  # HEAL's single_weight
  c.loss.occ_level_weights = (0.4, 0.2, 0.1)
  c.loss.offset_weight = 1.0
  c.loss.offset_beta = 1.0  # metres
  c.loss.z_align_weight = 1.0

  # ---------------------------------------------------------------- train
  # The paper's schedule: Adam 1e-3, x0.1 at epochs 20 and 40 of 50.
  c.train = ml_collections.ConfigDict()
  c.train.learning_rate = 1e-3
  c.train.epochs = 2 if tiny else 50
  c.train.lr_decay_epochs = (20, 40)
  # Fractions of the total steps at which to decay instead (e.g. (0.7, 0.9)); () = use the epochs.
  c.train.lr_decay_fractions = ()
  c.train.lr_decay_factor = 0.1
  # Optimizer steps per epoch; 0 = len(train split) // global batch size.
  c.train.steps_per_epoch = 0
  # Total steps; 0 = epochs * steps_per_epoch.
  c.train.steps = 0
  c.train.log_every = 1 if tiny else 20
  c.train.checkpoint_every = 10 if tiny else 1000
  # Also a checkpoint once this much wall time has passed since the last one; 0 = off.
  c.train.checkpoint_minutes = 5.0
  c.train.max_to_keep = 2
  # Top-level parameter groups whose params get zero updates (stage 2).
  c.train.frozen_modules = ()
  # Multi-host (docs/multihost.md): any of these set calls jax.distributed.initialize
  # with them; what is unset comes from the cluster (SLURM, Open MPI, ...) where JAX detects one.
  c.train.multihost = False
  c.train.coordinator_address = ""  # HOST:PORT of process 0; '' = JAX_COORDINATOR_ADDRESS or the cluster's
  c.train.num_processes = 0  # 0 = from the cluster
  c.train.process_id = -1  # -1 = from the cluster
  # A process that sends no heartbeat for this long counts as dead and ends the run.
  c.train.heartbeat_timeout_seconds = 100
  return c
