"""Fields shared by every config: data, model (`configs/model.py`), loss, train.

Not a runnable config itself: `configs/stage1.py`, `configs/stage2.py`,
`configs/eval.py` and `configs/demo.py` start from `base_config(variant)` and
override fields. Every file has the same variants (`demo.py`: `small`, `tiny`):

  full   the paper's / HEAL's setup: +-51.2 m, 384x512 images, batch 4,
         50 epochs; needs an accelerator.
  small  the CPU runs (demo, Table II, studies): +-25.6 m, 192x256 images,
         batch 4, SMALL_EPOCHS epochs.
  tiny   tests and CI on a CPU in minutes: +-25.6 m, 96x128 images, batch 2,
         a few dozen steps.

The recipe is the paper's (docs/recipe.md): Adam 1e-3, x0.1 at 40 % and 80 %
of each training, every training of Table II the same number of epochs, an
epoch one pass over the training *frames* (`train.steps_per_epoch` = frames //
batch, `TRAIN_FRAMES`; `total_steps` gives a training's length). Each file
states the `full` values first and then, in one block per variant, what that
variant changes.
"""

from __future__ import annotations

import ml_collections

from configs import model

VARIANTS = model.VARIANTS
# Frames of the train split of each variant's synthetic preset (data_prep/synth/presets.py: train_scenarios x
# timestamps; tests/test_recipe.py checks them). On other data (a real OPV2V-Air build) set
# `--config.train.steps_per_epoch=FRAMES // BATCH`.
TRAIN_FRAMES = {"full": 20 * 40, "small": 72 * 3, "tiny": 3 * 5}
# Epochs of every training of `small` (each of ours' two stages and each baseline of Table II); the paper: 50.
# 30 is what the 2-core CPU allows (docs/recipe.md: stage 1 on 3 vehicles, 1,620 steps, 79 min on world v3) and keeps
# stage 2 at the length the validate split chose (1,600 steps then; 30 x 54 = 1,620).
SMALL_EPOCHS = 30


def postprocess_config(variant: str) -> ml_collections.ConfigDict:
  """Post-processing of detections (HEAL voxel_postprocessor): score > 0.2, x/y extent < 6 m, z inside
  lidar_range, rotated NMS at BEV IoU 0.15; `configs/eval.py`'s `eval` section and training's validation."""
  c = ml_collections.ConfigDict()
  c.score_threshold = 0.2
  c.max_extent = 6.0
  c.nms_threshold = 0.15
  c.pre_nms_top_k = 1000
  c.max_detections = 150
  if variant == "tiny":
    c.pre_nms_top_k = 256
    c.max_detections = 64
  return c


def base_config(variant: str = "full") -> ml_collections.ConfigDict:
  """Returns the shared config for `variant` (one of VARIANTS)."""
  if variant not in VARIANTS:
    raise ValueError(f"unknown config variant {variant!r}; expected one of {VARIANTS}")
  c = ml_collections.ConfigDict()
  c.variant = variant
  c.seed = 0

  # Ego-frame detection range [x_min, y_min, z_min, x_max, y_max, z_max] (m).
  c.lidar_range = [-51.2, -51.2, -3.0, 51.2, 51.2, 1.0]

  # ---------------------------------------------------------------- data
  c.data = ml_collections.ConfigDict()
  # 'tfds': the opv2v_air build under data_dir; 'synthetic': one random batch of these shapes,
  # repeated (gair_jax.data.synthetic; training only, a smoke run without any dataset).
  c.data.source = "tfds"
  c.data.data_dir = "data/full/tfds"
  c.data.comm_range = 70.0
  c.data.max_vehicles = 3
  c.data.max_uavs = 2
  c.data.max_boxes = 150
  c.data.batch_size = 4
  c.data.ego_kind = "vehicle"  # 'vehicle' | 'uav' (stage 2)
  # Image augmentation (HEAL's data_aug_conf), per agent group.
  c.data.veh_final_dim = (384, 512)
  c.data.uav_final_dim = (384, 512)
  c.data.resize_lim = (0.65, 0.7)
  c.data.rot_lim = (-3.6, 3.6)
  c.data.bot_pct_lim = (0.0, 0.05)
  c.data.augment = True
  # Training only: the ego's frame turned about its z axis by a uniform angle in +-bev_rotation_deg (degrees),
  # labels and collaborators with it (`gair_jax.data.sample.rotate_ego_frame`, BEVDet's BEV rotation); unset = off,
  # as HEAL's camera pipeline has it. The `bev_rotation_45` selection candidate sets it in stage 1.
  c.data.bev_rotation_deg = ml_collections.config_dict.placeholder(float)
  # Gaussian pose noise applied to the poses the model sees (never labels).
  c.data.pose_noise_pos_std = 0.0  # metres, on x and y
  c.data.pose_noise_yaw_std = 0.0  # degrees
  # Training samples every vehicle (or UAV, stage 2) of a frame as ego; False, and
  # always in evaluation: only the frame's default ego (`gair_jax.agents.default_ego`).
  c.data.all_egos_train = True
  # Training samples only from egos with at least (vehicles, UAVs) within comm_range, the ego counted in its
  # kind (`pipeline.require_agents`); () = every ego. The `vehicle_ego` selection candidate: (1, 1).
  c.data.train_require_agents = ()
  # z range (m) of labels in a UAV's own frame (x, y come from lidar_range).
  c.data.uav_label_z_range = (-60.0, 10.0)
  # grain: threads preparing samples, and batches prepared ahead.
  c.data.read_threads = 2
  c.data.prefetch_batches = 2

  # ---------------------------------------------------------------- model
  c.model = model.model_config(variant)
  # The camera encoders' image trunk: 'default' (sized by each encoder's `image` section, trained from scratch)
  # or 'resnet18' (torchvision's layout, 64-512 channels); image_trunk_init = a folder written by
  # `python -m gair_jax.models.convert_weights` (ImageNet weights) to start both encoders' trunks from; '' = none.
  c.model.image_trunk = "default"
  c.model.image_trunk_init = ""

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
  c.loss.confidence_weight = 1.0  # Where2comm's per-agent confidence heads (focal, like cls)
  c.loss.offset_weight = 1.0
  c.loss.offset_beta = 1.0  # metres
  c.loss.z_align_weight = 1.0
  # The dz of the t_z calibration on UAV-as-ego samples: "predicted" (the paper's: SOPT's Δz) or
  # "true" (`uav_offset_gt`'s; a selection candidate, configs/experiments/selection.py).
  c.loss.tz_delta_z = "predicted"

  # ---------------------------------------------------------------- train
  # The paper's schedule: Adam 1e-3 for 50 epochs, x0.1 at epochs 20 and 40 (40 % and 80 % of each training).
  c.train = ml_collections.ConfigDict()
  c.train.learning_rate = 1e-3
  c.train.epochs = 50
  c.train.lr_decay_epochs = (20, 40)
  # Fractions of the total steps at which to decay instead; () = use the epochs. Set in every variant, so a
  # training whose length is given in steps (tiny, a selection candidate) keeps the paper's 40 % / 80 %.
  c.train.lr_decay_fractions = (0.4, 0.8)
  c.train.lr_decay_factor = 0.1
  # Optimizer steps per epoch: one pass over the training frames; 0 = len(train samples) // global batch.
  c.train.steps_per_epoch = TRAIN_FRAMES[variant] // c.data.batch_size
  # Total steps; 0 = epochs * steps_per_epoch.
  c.train.steps = 0
  c.train.log_every = 20
  # Also log every step up to this one (stage 2: SOPT's predicted Δz, `sopt_dz`, over its first steps).
  c.train.log_every_step_until = 0
  # False: the train step is compiled with XLA's optimisation passes off (about half the compile
  # time, about twice the step time on CPU): for runs of a few steps, such as CI's tiny studies.
  c.train.xla_optimizations = True
  c.train.checkpoint_every = 1000
  # Also a checkpoint once this much wall time has passed since the last one; 0 = off.
  c.train.checkpoint_minutes = 5.0
  c.train.max_to_keep = 2
  # Top-level parameter groups whose params get zero updates (stage 2); they get no gradient either.
  c.train.frozen_modules = ()
  # Start from this finished run's variables instead of a fresh init: every parameter group the
  # model shares with it is copied, the others start fresh (gair_jax.train.warm_start.from_run;
  # Table IV's compressor on the merged model). '' = fresh; only for a run that does not resume.
  c.train.init_workdir = ""
  # Multi-host (docs/multihost.md): any of these set calls jax.distributed.initialize
  # with them; what is unset comes from the cluster (SLURM, Open MPI, ...) where JAX detects one.
  c.train.multihost = False
  c.train.coordinator_address = ""  # HOST:PORT of process 0; '' = JAX_COORDINATOR_ADDRESS or the cluster's
  c.train.num_processes = 0  # 0 = from the cluster
  c.train.process_id = -1  # -1 = from the cluster
  # A process that sends no heartbeat for this long counts as dead and ends the run.
  c.train.heartbeat_timeout_seconds = 100
  # Validation while training (gair_jax.train.validation; one process, vehicle ego): every eval_every steps
  # (and at the last step) BEV and 3D AP@0.5 / 0.7 of the first eval_frames vehicle-ego frames of eval_split,
  # to TensorBoard (validate/...) and metrics.jsonl; the best model by best_metric ('bev' or '3d', '_ap_',
  # the IoU) is kept in DIR/best/, which evaluation and the merge use unless told 'latest'. 0 = off.
  c.train.eval_every = 0
  c.train.eval_frames = 64
  c.train.eval_split = "validate"
  c.train.best_metric = "bev_ap_0.7"
  c.train.eval_postprocess = postprocess_config(variant)

  # ------------------------------------------------------------- variants
  if variant == "small":
    c.lidar_range = [-25.6, -25.6, -3.0, 25.6, 25.6, 1.0]
    c.data.data_dir = "data/small/tfds"
    c.data.max_boxes = 64
    c.data.veh_final_dim = (192, 256)
    c.data.uav_final_dim = (192, 256)
    c.data.resize_lim = (0.8, 0.9)
    c.train.epochs = SMALL_EPOCHS
  elif variant == "tiny":
    c.lidar_range = [-25.6, -25.6, -3.0, 25.6, 25.6, 1.0]
    c.data.data_dir = "data/tiny/tfds"
    c.data.max_boxes = 64
    c.data.batch_size = 2
    c.data.veh_final_dim = (96, 128)
    c.data.uav_final_dim = (96, 128)
    c.data.resize_lim = (0.8, 0.9)
    c.train.epochs = 2
    c.train.steps_per_epoch = TRAIN_FRAMES[variant] // c.data.batch_size
    c.train.log_every = 1
    c.train.checkpoint_every = 10
    # Runs of a few dozen steps (tests, CI, the tiny demo and studies): compiling costs more than running.
    c.train.xla_optimizations = False
    c.train.eval_frames = 8
  return c


def total_steps(train_config: ml_collections.ConfigDict) -> int:
  """A training's length in steps: `train.steps`, or `epochs * steps_per_epoch` when it is 0 (the recipe's rule)."""
  if not train_config.steps and not train_config.steps_per_epoch:
    raise ValueError("config.train: steps and steps_per_epoch are both 0; the length needs the dataset's size")
  return int(train_config.steps or train_config.epochs * train_config.steps_per_epoch)
