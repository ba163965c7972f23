"""Writes a tiny folder by hand in real OPV2V's own format, for reader tests.

Real OPV2V: agent yamls without `agent_type`, four cameras per vehicle, a
(deliberately wrong) yaml `extrinsic` that readers must ignore. On top of that,
optionally, HEAL-style depth PNGs (`depth='carla24'`, `'uint8'`, `'uint16'` or
None for plain OPV2V), `_bev_visibility.png` maps, and one UAV agent
(`agent_type: uav`, one nadir camera). All values are chosen so that tests can
compute expected results by hand; `SCENE` holds them.

Scene (split `train`, scenario `2021_08_16_22_26_54`, timestamps `000068`,
`000070`): vehicle agents 641 (at the origin, yaw 0) and 650 (at (20, 0), yaw
90 deg); objects 7 and 8 plus the agents themselves as seen by the other agent.
"""

from __future__ import annotations

import pathlib

import numpy as np
import PIL.Image
import yaml

SPLIT = "train"
SCENARIO = "2021_08_16_22_26_54"
TIMESTAMPS = ("000068", "000070")
IMAGE_HW = (6, 8)
UAV_ID = 9001

# Agent poses [x, y, z, roll, yaw, pitch] (m, deg).
POSES = {
  641: [0.0, 0.0, 1.8, 0.0, 0.0, 0.0],
  650: [20.0, 0.0, 1.8, 0.0, 90.0, 0.0],
  UAV_ID: [10.0, 0.0, 50.0, 0.0, 0.0, 0.0],
}
SPEEDS = {641: 30.0, 650: 12.5, UAV_ID: 0.0}
# Non-agent objects: location, center, extent (half sizes), angle [roll, yaw, pitch].
OBJECTS = {
  7: dict(location=[10.0, 5.0, 0.2], center=[0.1, 0.0, 0.7], extent=[2.2, 0.9, 0.75], angle=[0.0, 30.0, 0.0]),
  8: dict(location=[-5.0, -3.0, 0.0], center=[0.0, 0.0, 0.8], extent=[2.0, 1.0, 0.8], angle=[0.0, -90.0, 0.0]),
}
# The agents as objects in each other's `vehicles`.
AGENT_OBJECTS = {
  641: dict(location=[0.0, 0.0, 0.0], center=[0.0, 0.0, 0.75], extent=[2.4, 1.0, 0.75], angle=[0.0, 0.0, 0.0]),
  650: dict(location=[20.0, 0.0, 0.0], center=[0.0, 0.0, 0.75], extent=[2.4, 1.0, 0.75], angle=[0.0, 90.0, 0.0]),
}
# Hand-computed world boxes (x, y, z, l, w, h, yaw) = location + center, 2 * extent, yaw in rad.
BOXES_WORLD = {
  7: [10.1, 5.0, 0.9, 4.4, 1.8, 1.5, np.deg2rad(30.0)],
  8: [-5.0, -3.0, 0.8, 4.0, 2.0, 1.6, np.deg2rad(-90.0)],
  641: [0.0, 0.0, 0.75, 4.8, 2.0, 1.5, 0.0],
  650: [20.0, 0.0, 0.75, 4.8, 2.0, 1.5, np.deg2rad(90.0)],
}
# Which agent sees which object in its `_bev_visibility.png`.
VISIBLE = {641: {7, 650}, 650: {7, 8, 641}, UAV_ID: {7, 8, 641, 650}}


def depth_metres(agent_id: int, slot: int) -> np.ndarray:
  """The true depth `(H, W)` written for a camera, metres in [1, 200)."""
  h, w = IMAGE_HW
  base = 1.0 + 3.7 * slot + 0.01 * (agent_id % 100)
  return (base + np.arange(h * w, dtype=np.float64).reshape(h, w) * 4.13) % 199 + 1.0


def image_rgb(agent_id: int, slot: int) -> np.ndarray:
  """The camera image `(H, W, 3)` uint8 written for a camera."""
  h, w = IMAGE_HW
  values = np.arange(h * w * 3).reshape(h, w, 3) * 7 + agent_id + 31 * slot
  return (values % 256).astype(np.uint8)


def encode_depth(depth_m: np.ndarray, kind: str) -> PIL.Image.Image:
  """Depth in metres as a PNG image in one of the on-disk encodings."""
  if kind == "uint8":
    return PIL.Image.fromarray(np.clip(np.round(depth_m), 0, 255).astype(np.uint8))
  if kind == "uint16":
    return PIL.Image.fromarray(np.round(depth_m * 100).astype(np.uint16))
  if kind == "carla24":
    units = np.round(depth_m / 1000.0 * (256**3 - 1)).astype(np.int64)
    rgb = np.stack([units % 256, (units // 256) % 256, units // 65536], axis=-1)
    return PIL.Image.fromarray(rgb.astype(np.uint8))
  raise ValueError(kind)


def _visibility_png(agent_id: int) -> PIL.Image.Image:
  """256x256 map, nonzero at the pixel of each visible object's centre."""
  vis = np.zeros((256, 256), np.uint8)
  world_to_agent = np.linalg.inv(_pose_matrix(POSES[agent_id]))
  for obj_id in VISIBLE[agent_id]:
    x, y, _ = world_to_agent[:3, :3] @ np.array(BOXES_WORLD[obj_id][:3]) + world_to_agent[:3, 3]
    vis[127 - int(x / 0.39), 127 + int(y / 0.39)] = 255
  return PIL.Image.fromarray(vis)


def _pose_matrix(pose) -> np.ndarray:
  """Agent->world matrix for the level poses used here (roll = pitch = 0)."""
  x, y, z, _, yaw, _ = pose
  c, s = np.cos(np.deg2rad(yaw)), np.sin(np.deg2rad(yaw))
  return np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, z], [0, 0, 0, 1.0]])


def camera_cords(agent_id: int, slot: int) -> list[float]:
  """World pose of a camera: vehicles look front/right-rear/left-rear/back, the UAV down."""
  x, y, z, _, yaw, _ = POSES[agent_id]
  if agent_id == UAV_ID:
    return [x, y, z, 0.0, yaw, -90.0]
  return [x + 0.5, y, z + 0.1, 0.0, yaw + (0.0, 100.0, -100.0, 180.0)[slot], 0.0]


class _NoAliasDumper(yaml.SafeDumper):
  """Writes repeated lists in full, as OPV2V's yamls do (no `&id001` anchors)."""

  def ignore_aliases(self, data):
    return True


INTRINSIC = [[4.0, 0.0, 4.0], [0.0, 4.0, 3.0], [0.0, 0.0, 1.0]]


def agent_yaml(agent_id: int) -> dict:
  """The yaml dict of one agent, as OPV2V (or OPV2V-Air for the UAV) writes it."""
  slots = [0] if agent_id == UAV_ID else [0, 1, 2, 3]
  data = {
    "lidar_pose": POSES[agent_id],
    "true_ego_pos": POSES[agent_id],
    "predicted_ego_pos": POSES[agent_id],
    "ego_speed": SPEEDS[agent_id],
    "plan_trajectory": [[1.0, 2.0, 3.0]],
  }
  for slot in slots:
    data[f"camera{slot}"] = {
      "cords": camera_cords(agent_id, slot),
      "intrinsic": INTRINSIC,
      "extrinsic": np.eye(4).tolist(),
    }  # wrong on purpose: must be ignored
  vehicles = dict(OBJECTS)
  vehicles.update({k: v for k, v in AGENT_OBJECTS.items() if k != agent_id})
  data["vehicles"] = vehicles
  if agent_id == UAV_ID:
    data["agent_type"] = "uav"
    data["uav_altitude"] = 50.0
  return data


def write(
  root, *, depth: str | None = "carla24", visibility: bool = True, with_uav: bool = False, split: str = SPLIT
) -> pathlib.Path:
  """Writes `root/<split>/<SCENARIO>/<agent>/<ts>*` and returns the scenario folder."""
  scenario_dir = pathlib.Path(root) / split / SCENARIO
  agents = [641, 650] + ([UAV_ID] if with_uav else [])
  scenario_dir.mkdir(parents=True, exist_ok=True)
  (scenario_dir / "data_protocol.yaml").write_text(yaml.safe_dump({"town": "Town05"}))
  for agent_id in agents:
    agent_dir = scenario_dir / str(agent_id)
    agent_dir.mkdir(exist_ok=True)
    data = agent_yaml(agent_id)
    slots = [int(k[len("camera") :]) for k in data if k.startswith("camera")]
    for ts in TIMESTAMPS:
      (agent_dir / f"{ts}.yaml").write_text(yaml.dump(data, Dumper=_NoAliasDumper))
      for slot in slots:
        PIL.Image.fromarray(image_rgb(agent_id, slot)).save(agent_dir / f"{ts}_camera{slot}.png")
        if depth is not None:
          encode_depth(depth_metres(agent_id, slot), depth).save(agent_dir / f"{ts}_depth{slot}.png")
      if visibility:
        _visibility_png(agent_id).save(agent_dir / f"{ts}_bev_visibility.png")
  return scenario_dir
