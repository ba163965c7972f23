"""Writes tiny folders by hand in the layouts of the public datasets, for reader and build tests.

- `write_opv2v_h`: OPV2V-H as HEAL lays it out: `OPV2V/<split>/...` with the
  cameras and yamls (no `ego_speed`), the depth PNGs (8-bit metres) in the
  parallel `OPV2V_Hetero/<split>/...` tree and 512 x 512 visibility maps in
  `OPV2V/additional/<split>/...`; split `test_culvercity`. The scene is
  `opv2v_handmade`'s (vehicles 641 and 650, objects 7 and 8).
- `write_airv2x`: an AirV2X-Perception style scenario in this project's yaml
  layout: vehicle 641 with 6 cameras, an RSU (`agent_type: rsu`, 4 cameras)
  and a drone (`agent_type: drone`, 1 camera looking down), objects 7 and 8.

`EGO_BOXES` are the expected labels in the frame of ego 641 (at the origin,
yaw 0, lidar 1.8 m up): the world boxes of `opv2v_handmade.BOXES_WORLD` with
z lowered by 1.8 m.
"""

from __future__ import annotations

import pathlib

import numpy as np
import opv2v_handmade as hm
import PIL.Image
import yaml

CULVERCITY = "test_culvercity"
RSU_ID = 700
DRONE_ID = 9001
AIRV2X_POSES = {
  641: hm.POSES[641],
  RSU_ID: [15.0, 10.0, 4.0, 0.0, 45.0, 0.0],
  DRONE_ID: [10.0, 0.0, 60.0, 0.0, 0.0, 0.0],
}
AIRV2X_CAMERAS = {641: 6, RSU_ID: 4, DRONE_ID: 1}
AIRV2X_TYPES = {641: "vehicle", RSU_ID: "rsu", DRONE_ID: "drone"}
EGO_BOXES = {i: np.array(hm.BOXES_WORLD[i]) - np.array([0, 0, 1.8, 0, 0, 0, 0]) for i in (7, 8)}


def _dump(path: pathlib.Path, data: dict) -> None:
  path.write_text(yaml.dump(data, Dumper=hm._NoAliasDumper))


def _visibility_512(agent_id: int) -> PIL.Image.Image:
  """`opv2v_handmade`'s 256 x 256 map drawn at 512 x 512: each pixel a 2 x 2 block."""
  small = np.asarray(hm._visibility_png(agent_id))
  return PIL.Image.fromarray(np.kron(small, np.ones((2, 2), np.uint8)))


def write_opv2v_h(root) -> dict[str, pathlib.Path]:
  """Writes the OPV2V-H trees under `root`; returns `{"raw", "depth_root", "visibility_root"}`."""
  root = pathlib.Path(root)
  raw, depth_root = root / "OPV2V", root / "OPV2V_Hetero"
  visibility_root = raw / "additional"
  scenario_dir = hm.write(raw, depth=None, visibility=False, split=CULVERCITY)
  for agent_id in (641, 650):
    for ts in hm.TIMESTAMPS:
      data = hm.agent_yaml(agent_id)
      del data["ego_speed"]
      _dump(scenario_dir / str(agent_id) / f"{ts}.yaml", data)
      depth_dir = depth_root / CULVERCITY / hm.SCENARIO / str(agent_id)
      depth_dir.mkdir(parents=True, exist_ok=True)
      for slot in range(4):
        hm.encode_depth(hm.depth_metres(agent_id, slot), "uint8").save(depth_dir / f"{ts}_depth{slot}.png")
      vis_dir = visibility_root / CULVERCITY / hm.SCENARIO / str(agent_id)
      vis_dir.mkdir(parents=True, exist_ok=True)
      _visibility_512(agent_id).save(vis_dir / f"{ts}_bev_visibility.png")
  return {"raw": raw, "depth_root": depth_root, "visibility_root": visibility_root}


def airv2x_camera_cords(agent_id: int, slot: int) -> list[float]:
  """World pose of a camera: the vehicle's six look around, the RSU's four tilt down, the drone's looks down."""
  x, y, z, _, yaw, _ = AIRV2X_POSES[agent_id]
  if agent_id == DRONE_ID:
    return [x, y, z, 0.0, yaw, -90.0]
  if agent_id == RSU_ID:
    return [x, y, z, 0.0, yaw + 90.0 * slot, -20.0]
  return [x + 0.5, y, z + 0.1, 0.0, yaw + 60.0 * slot, 0.0]


def airv2x_yaml(agent_id: int, cameras: int | None = None) -> dict:
  """The yaml of one AirV2X-style agent, with `cameras` cameras (default its kind's)."""
  data = {
    "agent_type": AIRV2X_TYPES[agent_id],
    "lidar_pose": AIRV2X_POSES[agent_id],
    "ego_speed": 0.0 if agent_id != 641 else 30.0,
    "vehicles": {**hm.OBJECTS, **({} if agent_id == 641 else {641: hm.AGENT_OBJECTS[641]})},
  }
  for slot in range(AIRV2X_CAMERAS[agent_id] if cameras is None else cameras):
    data[f"camera{slot}"] = {"cords": airv2x_camera_cords(agent_id, slot), "intrinsic": hm.INTRINSIC}
  return data


def write_airv2x(root, *, vehicle_cameras_at_second_timestamp: int | None = None) -> pathlib.Path:
  """Writes `root/train/<SCENARIO>/{641,700,9001}/` at both timestamps; returns the scenario folder.

  `vehicle_cameras_at_second_timestamp` gives vehicle 641 that many cameras
  at `hm.TIMESTAMPS[1]` (a frame whose camera count differs).
  """
  scenario_dir = pathlib.Path(root) / "train" / hm.SCENARIO
  for agent_id in AIRV2X_POSES:
    agent_dir = scenario_dir / str(agent_id)
    agent_dir.mkdir(parents=True, exist_ok=True)
    for t, ts in enumerate(hm.TIMESTAMPS):
      cameras = vehicle_cameras_at_second_timestamp if (t == 1 and agent_id == 641) else None
      data = airv2x_yaml(agent_id, cameras)
      _dump(agent_dir / f"{ts}.yaml", data)
      for slot in range(sum(k.startswith("camera") for k in data)):
        PIL.Image.fromarray(hm.image_rgb(agent_id, slot)).save(agent_dir / f"{ts}_camera{slot}.png")
        hm.encode_depth(hm.depth_metres(agent_id, slot), "uint8").save(agent_dir / f"{ts}_depth{slot}.png")
      PIL.Image.fromarray(np.full((256, 256), 255, np.uint8)).save(agent_dir / f"{ts}_bev_visibility.png")
  return scenario_dir


# AirV2X-Perception's own layout (data_prep.convert): the scene of `write_airv2x`, one pedestrian-like
# object of class 0 that AirV2X drops, agent bodies 1 m below their lidars.
AIRV2X_CLASS = {7: 1, 8: 2, 641: 1, 55: 0}
_LIDAR_ABOVE_BODY = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]


def _airv2x_object(obj_id: int) -> dict:
  if obj_id == 55:
    obj = dict(location=[3.0, 3.0, 0.0], center=[0.0, 0.0, 0.9], extent=[0.3, 0.3, 0.9], angle=[0.0, 0.0, 0.0])
  else:
    obj = {**hm.OBJECTS, 641: hm.AGENT_OBJECTS[641]}[obj_id]
  return {
    "class": AIRV2X_CLASS[obj_id],
    "location": [*obj["location"], *obj["angle"]],
    "center": np.asarray(obj["center"]),
    "extent": obj["extent"],
  }


def write_airv2x_source(src) -> pathlib.Path:
  """Writes `src/<SCENARIO>/timestamp_<t>/{objects.pkl, agent_<id>/...}`; returns the sequence folder."""
  import pickle

  from data_prep import convert

  sequence = pathlib.Path(src) / hm.SCENARIO
  for ts in hm.TIMESTAMPS:
    ts_dir = sequence / f"timestamp_{ts}"
    ts_dir.mkdir(parents=True, exist_ok=True)
    (ts_dir / "objects.pkl").write_bytes(pickle.dumps({i: _airv2x_object(i) for i in AIRV2X_CLASS}))
    for agent_id, kind in AIRV2X_TYPES.items():
      agent_dir = ts_dir / f"agent_{agent_id:06d}"
      agent_dir.mkdir(exist_ok=True)
      body = np.array(AIRV2X_POSES[agent_id]) - np.array(_LIDAR_ABOVE_BODY)
      metadata = {
        "agent_type": kind,
        "odometry": {"ego_pos": body.tolist()},
        "lidar": {"lidar_pose": _LIDAR_ABOVE_BODY},
      }
      for slot, name in enumerate(convert.AIRV2X_CAMERAS[kind]):
        cords = np.array(airv2x_camera_cords(agent_id, slot)) - body
        metadata[f"{name}_camera"] = {"cords": cords.tolist(), "intrinsic": np.array(hm.INTRINSIC)}
        PIL.Image.fromarray(hm.image_rgb(agent_id, slot)).save(agent_dir / f"{name}_camera.png")
        hm.encode_depth(hm.depth_metres(agent_id, slot), "uint8").save(agent_dir / f"{name}_depth.png")
      (agent_dir / "metadata.pkl").write_bytes(pickle.dumps(metadata))
  return sequence
