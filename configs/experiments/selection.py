r"""Model selection on the validate split: which stage-2 settings the main job keeps.

  python -m gair_jax.experiments selection --workdir runs/experiments [--config configs/experiments/selection.py[:tiny]]

Every candidate is ours' stage 2 (`configs/demo.py` through Table II's `ours`
block) with a few fields changed, trained from ours' stage-1 checkpoint,
merged and evaluated with 3 V + 2 U on the `validate` split; `default` is ours'
own stage 2 unchanged (never retrained). The candidate with the highest
`CRITERION` is the one the main job's defaults should be; the test split is
never read here.

Issue 30 §4's candidates ask where ours loses: the stage-2 sample composition
(`vehicle_ego`: vehicle-ego samples with the team's UAVs, the UAV map warped
into the vehicle's frame and fused with the frozen vehicle path, labels in the
vehicle frame, against UAV-as-ego samples), CDSC's start (`cdsc_identity`), the
t_z calibration's Δz (`tz_true_dz`: the true Δz against SOPT's) and what
stage 2 freezes (`frozen_fusion_only`: `shrink` and `head` train too); and
where worlds v2 and v3 showed ours loses most, angled cars, the BEV grid
(`bev_grid_04`, its own stage 1) and a rotation augmentation (`bev_rotation_45`). World v3's first round chose how anchors
meet labels (OpenPCDet's nearest-BEV IoU, now `small`'s default) and refuted
more anchor yaws (docs/experiments/selection.md). The budget is fixed before any run (`BUDGET`): each trains ours'
stage-2 length (the recipe's epochs) from ours' stage 1, with ours' batch and
schedule; a candidate with its own stage 1 trains it for ours' stage-1 length.
Added to round 2 before its own-stage-1 candidates ran: `bev_rotation_45`
(BEVDet's BEV rotation in stage 1), the cheaper test of the same question; after
it lost, `train_scenarios_288` (4x the training scenes at ours' steps).
"""

from __future__ import annotations

import ml_collections

from configs.experiments import table2 as table2_config

# What a candidate is judged by, fixed before any run: the mean of BEV and 3D AP at IoU 0.5 and 0.7
# (the four numbers every table of the README reports), 3 V + 2 U on the validate split.
CRITERION = (("bev", "0.5"), ("bev", "0.7"), ("3d", "0.5"), ("3d", "0.7"))
DEFAULT = "default"  # ours' own stage 2 (WORKDIR/stage2), as configs/stage2.py has it
# A candidate's changes with this key set train their own stage 1 (ours' stage-1 config, length and data with the
# candidate's `model` changes) in WORKDIR/selection/NAME/stage1, and its stage 2 from it: for model fields that
# stage 1's modules depend on (the anchors shape the head).
OWN_STAGE1 = "own_stage1"
# Fields of such a candidate's own stage-1 config alone (nested like it; its stage 2 and evaluation keep ours'):
# for training-only settings of stage 1, such as an augmentation.
STAGE1_ONLY = "stage1_only"
# Fields of the synthetic preset (`data_prep/synth/presets.py`) of a candidate's training data, nested under this key;
# only `TRAIN_WORLD_FIELDS`. Both its trainings (its own stage 1 and its stage 2) read a train split generated with
# them from ours' preset and seed (WORKDIR/selection/NAME/{raw,tfds}); it is scored on ours' validate split. A
# scenario's random stream depends only on the seed, its split and its index, so that train split holds ours' train
# scenarios, byte for byte, and more.
TRAIN_WORLD = "train_world"
TRAIN_WORLD_FIELDS = ("train_scenarios",)
# Every §4 candidate's budget, fixed before any run: ours' stage-2 length (its epochs over the training frames,
# configs/demo.py's `stage2_steps`), batch and schedule; a candidate with its own stage 1 trains it for ours' stage-1
# length (`stage1_steps`). No candidate changes a length.
BUDGET = "ours' stage-2 steps, batch and schedule"

# Issue 30 §4: one config switch each, every one from ours' stage 1 (the same checkpoint).
SWITCHES = {
  # Vehicle-ego samples with the team (3 V + 1-2 U; egos without a UAV in range are left out) instead of
  # UAV-as-ego ones: the UAV maps are warped into the ego vehicle's frame and fused with the frozen vehicle
  # path; labels in the vehicle frame (no t_z calibration there: `losses.calibration_delta_z` is 0 for a
  # vehicle ego).
  "vehicle_ego": {
    "data": {"ego_kind": "vehicle", "max_vehicles": 3, "max_uavs": 2, "train_require_agents": (1, 1)},
    "train": {"frozen_modules": ("veh_encoder", "fusion", "shrink", "head")},
  },
  # CDSC as a residual whose output projection starts at zero (the identity) instead of a random start.
  "cdsc_identity": {"model": {"cdsc": {"start": "identity"}}},
  # The t_z calibration with the true Δz (48.15 m on this data) instead of SOPT's prediction.
  "tz_true_dz": {"loss": {"tz_delta_z": "true"}},
  # Only `fusion` frozen: `shrink` and `head` train in stage 2 too (and the merge takes them from it).
  "frozen_fusion_only": {"train": {"frozen_modules": ("fusion",)}},
}
# Candidates with their own stage 1 (ours' length), for model fields the stage-1 modules depend on. World v3's first
# round also scored `anchor_yaws_4` (anchors at 0/45/90/135 deg: it lost, -4.9 [-7.3, -2.8]) and
# `anchor_matching_nearest` (`model.targets.matching = "nearest_bev"`: it won and is `small`'s default now);
# docs/experiments/selection.md keeps both rows. With nearest-BEV matching a 45 deg anchor meets labels as the
# 90 deg one does, so more anchor yaws are no candidate.
STAGE1_SWITCHES = {
  # The same lever without a larger model: BEVDet's BEV rotation augmentation in stage 1 (the ego's frame turned
  # by a uniform +-45 deg, labels and collaborators with it, `data.bev_rotation_deg`). 60 % of the labels lie on
  # the street grid's headings; +-45 deg turns each of them to any heading, so every car is also seen angled, at
  # no cost per step. Stage 2 keeps ours' samples (its UAVs already head freely).
  "bev_rotation_45": {OWN_STAGE1: True, STAGE1_ONLY: {"data": {"bev_rotation_deg": 45.0}}},
  # Ours' stage 1 fits angled cars' headings on its training frames (6.6 deg at step 719) but not on validate
  # (19-25 deg), and neither seeing every heading (`bev_rotation_45`) nor more anchors changed that: 4x the training
  # scenarios (288 x 3 = 864 frames instead of 216) at ours' steps, so 7.5 epochs instead of 30 over more scenes;
  # its own stage 1 and its stage 2 both train on them. It costs ours' steps plus about 8 min of generating and
  # building.
  "train_scenarios_288": {OWN_STAGE1: True, TRAIN_WORLD: {"train_scenarios": 288}},
  # With nearest-BEV matching, stage 1's angled cars get positives, yet on validate their boxes are off by a median
  # 19-25 deg of yaw and score 0.13 (aligned: 1 deg, 0.23; docs/experiments/selection.md): the vehicle and UAV
  # splat grids at HEAL's 0.4 m instead of `small`'s 0.8 m (the head's cells too), so that a car covers about
  # 10 x 4 cells and the lifted camera features can carry its heading. About 4x the cells in the BEV backbone
  # and the fusion.
  "bev_grid_04": {
    OWN_STAGE1: True,
    "model": {
      "veh_encoder": {"xbound": (-25.6, 25.6, 0.4), "ybound": (-25.6, 25.6, 0.4)},
      "uav_encoder": {"xbound": (-25.6, 25.6, 0.4), "ybound": (-25.6, 25.6, 0.4)},
    },
  },
}


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
  """`arg` is the variant: `small` (default) or `tiny` (CI: two switches at ours' 2 steps)."""
  variant = arg or "small"
  c = ml_collections.ConfigDict()
  c.variant = variant
  c.ours = table2_config.get_config(variant).ours
  c.split = "validate"
  # Candidate name -> the fields of ours' stage-2 config it changes (nested like the config);
  # DEFAULT changes nothing. Issue 30 §4's switches, each at ours' own stage-2 length (the recipe's epochs):
  # the step-count candidates of the earlier recipe went with it (docs/experiments/selection.md keeps them).
  c.candidates = {DEFAULT: {}, **SWITCHES, **STAGE1_SWITCHES}
  if variant == "tiny":
    # CI's plumbing: the two switches that change the samples or the start (`cdsc_identity` reuses ours' compiled
    # train step); `tz_true_dz` and `frozen_fusion_only` (a train step each to compile) are left to
    # tests/test_selection_switches.py.
    c.candidates = {DEFAULT: {}, **{name: SWITCHES[name] for name in ("vehicle_ego", "cdsc_identity")}}
  return c
