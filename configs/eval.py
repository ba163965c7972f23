r"""Evaluation of a trained (merged, or any stage's) model: AP tables and plots.

  python -m gair_jax.evaluate --config configs/eval.py[:tiny|:small] --workdir DIR \
      [--config.eval.split=validate] [--config.data.max_uavs=0] \
      [--config.data.pose_noise_pos_std=0.2 --config.data.pose_noise_yaw_std=0.2 --config.seed=1] \
      [--config.eval.require_agents='(3, 2)' --config.eval.senders='(1, 2)']

The model and its anchors come from the checkpoint (`eval.checkpoint_dir`,
default DIR); this config chooses the data, the agent combination
(`data.max_vehicles`, `data.max_uavs`; the ego is each frame's default ego,
the first vehicle in OpenCOOD's order), which frames (`eval.require_agents`) and which agents send
features (`eval.senders`), the pose noise (seeded by `seed`) and the post-processing (HEAL's values).
Results go to DIR/eval/.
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
  # 'best': the run's best model by its validation while training (DIR/best, gair_jax.checkpoint.model_dir)
  # where it kept one, else its latest checkpoint; 'latest': the latest checkpoint.
  c.eval.checkpoint = "best"
  c.eval.split = "test"
  # 0 = every frame of the split.
  c.eval.max_frames = 0
  # (V, U): evaluate only the frames whose default ego has at least V vehicles (itself counted) and U UAVs
  # within data.comm_range, applied before max_frames; () = every frame. With (V, U) = (data.max_vehicles,
  # data.max_uavs) every sample has all its slots filled (Table III: (3, 2)). Recorded in results.json 'frames'.
  c.eval.require_agents = ()
  # (v, u): only the first v vehicle slots (the ego first) and the first u UAV slots (nearest first) send
  # features; the other agents stay in the sample masked out, so the labels (boxes visible to any agent of
  # the sample) and the batch shapes, i.e. one compile, stay the same for every team. v = 0 keeps the ego
  # vehicle's frame with UAV features only. () = every agent of the sample sends (data.max_vehicles / max_uavs).
  c.eval.senders = ()
  c.eval.batch_size = c.data.batch_size
  # Post-processing (HEAL's; common.postprocess_config): score_threshold, max_extent, nms_threshold,
  # pre_nms_top_k, max_detections.
  c.eval.update(common.postprocess_config(variant))
  # AP (OpenCOOD eval_utils): VOC all-point AP at these IoUs, BEV and 3D.
  c.eval.iou_thresholds = (0.3, 0.5, 0.7)
  # True = one score ranking over the whole split (HEAL); False = per frame (OpenCOOD's default).
  c.eval.global_sort = True
  # 95 % intervals of every AP: resamples of the split's scenarios (with replacement; the frames of a drawn
  # scenario all go in), 0 = no intervals. They need eval.global_sort (gair_jax/evaluate/bootstrap.py).
  c.eval.bootstrap_samples = 1000
  # Seeds the resamples (not config.seed, the pose noise's): evaluations of the same frames with the same seed
  # draw the same resamples, so their paired differences (gair_jax.evaluate.bootstrap.paired_difference) hold.
  c.eval.bootstrap_seed = 0
  # The IoU of every detection/label pair of the first frames, recomputed with Shapely polygons: a difference
  # above 1e-4 stops the evaluation (gair_jax/evaluate/shapely_check.py; results.json 'shapely_check'). 0 = off.
  c.eval.shapely_check_frames = 3
  # True: every frame's detections, labels and ego pose to DIR/eval/predictions/frame_<i>.npz (OpenCOOD's
  # --save_npy; gair_jax/evaluate/predictions.py, docs/evaluation.md).
  c.eval.save_predictions = False
  # BEV / camera plots of the first frames.
  c.eval.num_plot_frames = 3
  # False: the detector is compiled with XLA's optimisation passes off (`train.xla_optimizations`):
  # for evaluations of a few frames, where compiling is most of the time.
  c.eval.xla_optimizations = True
  # A fusion that selects what it sends (Where2comm) sends the cells whose smoothed confidence exceeds this,
  # instead of the threshold it was trained with (None: the trained one). The bandwidth study's knob.
  c.eval.send_threshold = ml_collections.config_dict.placeholder(float)

  if variant == "tiny":
    c.eval.xla_optimizations = False
  return c
