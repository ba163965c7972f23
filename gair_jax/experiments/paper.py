"""The paper's numbers every study prints beside ours (OpenCOOD-Air, OPV2V-Air, full resolution), in one place.

AP in %, as the paper's tables print them; `bev` is its "2D Eval.", `iou3d` / `3d` its 3D AP.
"""

from __future__ import annotations

# Table II (3 V + 2 U): the method's name, 2D / 3D AP@0.7 and parameters (M).
TABLE2 = {
  "v2xvit": dict(label="V2X-ViT", bev=15, iou3d=7, params_m=36.53),
  "cobevt": dict(label="CoBEVT", bev=33, iou3d=16, params_m=33.61),
  "where2comm": dict(label="Where2comm", bev=41, iou3d=23, params_m=31.53),
  "v2vnet": dict(label="V2VNet", bev=66, iou3d=50, params_m=37.69),
  "heal": dict(label="HEAL", bev=67, iou3d=44, params_m=15.02),
  "opencood_air": dict(label="OpenCOOD-Air (ours)", bev=71, iou3d=57, params_m=20.33),
}

# Table III: 2D (BEV) AP@0.7 with V vehicles and U UAVs, {vehicles: {uavs: AP}}.
TABLE3_BEV_AP07 = {1: {0: 10, 1: 47, 2: 63}, 2: {0: 29, 1: 59, 2: 70}, 3: {0: 39, 1: 63, 2: 71}}

# Table IV: 2D / 3D AP@0.7 per compression rate (1 = "Original").
TABLE4 = {
  1: dict(bev=71, iou3d=57),
  4: dict(bev=67, iou3d=51),
  8: dict(bev=66, iou3d=50),
  16: dict(bev=64, iou3d=45),
  64: dict(bev=42, iou3d=24),
}

# Table V (3 V + 2 U): 2D (BEV) and 3D AP at IoU 0.5 and 0.7 per cell `cdsc{0,1}_sopt{0,1}`.
TABLE5 = {
  "cdsc0_sopt0": {"bev": {"0.5": 78, "0.7": 67}, "3d": {"0.5": 71, "0.7": 44}},
  "cdsc0_sopt1": {"bev": {"0.5": 78, "0.7": 69}, "3d": {"0.5": 72, "0.7": 55}},
  "cdsc1_sopt0": {"bev": {"0.5": 83, "0.7": 71}, "3d": {"0.5": 75, "0.7": 44}},
  "cdsc1_sopt1": {"bev": {"0.5": 83, "0.7": 71}, "3d": {"0.5": 76, "0.7": 57}},
}

# The pose-noise figure has no numbers; its text: ours keeps over this % of its AP@0.7 at sigma = 0.6 and
# stays above every baseline at every sigma.
POSE_NOISE_RETAINED_PERCENT = 90.0


def label(method: str) -> str:
  """The name the paper gives a Table II method (`heal` -> `HEAL`)."""
  return TABLE2[method]["label"]
