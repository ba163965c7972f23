"""Tests of the synthetic scene generator (`data_prep.synth`) on its written files.

Most tests read the session's `tiny_raw` dataset; the determinism / resume /
LiDAR tests generate a few very small datasets of their own.
"""

from __future__ import annotations

import pathlib

import numpy as np
from PIL import Image
import pytest
import shapely
import yaml

from data_prep import synth
from data_prep.synth import generator
from data_prep.synth import summary
from data_prep.synth import town as town_lib
from gair_jax import geometry

_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_MINI = dict(
  train_scenarios=1,
  validate_scenarios=1,
  test_scenarios=0,
  timestamps=2,
  image_width=64,
  image_height=48,
  num_cavs=2,
  num_uavs=1,
  write_lidar=True,
  lidar_azimuth_steps=128,
)


def _load_yaml(path: pathlib.Path) -> dict:
  with open(path) as f:
    return yaml.load(f, Loader=_LOADER)


def _png(path: pathlib.Path) -> np.ndarray:
  return np.array(Image.open(path))


def _frames(raw: pathlib.Path):
  """Yields (scenario dir, agent dir, timestamp, agent yaml) over a raw dataset."""
  for scenario in sorted(p for p in raw.glob("*/*") if p.is_dir()):
    for agent in sorted(p for p in scenario.iterdir() if p.is_dir()):
      for meta_path in sorted(agent.glob("*.yaml")):
        yield scenario, agent, meta_path.stem, _load_yaml(meta_path)


def _cameras(meta: dict) -> list[int]:
  return sorted(int(k[len("camera") :]) for k in meta if k.startswith("camera"))


def _world_to_camera(meta: dict, i: int) -> np.ndarray:
  """World -> OpenCV camera from the stored cords and lidar_pose (checks the stored extrinsic too)."""
  cam = meta[f"camera{i}"]
  cam_to_agent = geometry.camera_to_agent(cam["cords"], meta["lidar_pose"])
  np.testing.assert_allclose(np.array(cam["extrinsic"]), cam_to_agent, atol=1e-6)
  return np.linalg.inv(geometry.pose_to_matrix(meta["lidar_pose"]) @ cam_to_agent)


def _boxes(meta: dict) -> tuple[np.ndarray, np.ndarray]:
  ids = np.array(sorted(meta["vehicles"]), dtype=np.int64)
  entries = [meta["vehicles"][int(i)] for i in ids]
  boxes = np.array(
    [geometry.object_box_world(e["location"], e["center"], e["extent"], e["angle"]) for e in entries]
  ).reshape(-1, 7)
  return ids, boxes


def _project(world_to_cam: np.ndarray, intrinsic: np.ndarray, points: np.ndarray):
  p = geometry.transform_points(world_to_cam, points)
  z = p[..., 2]
  with np.errstate(divide="ignore", invalid="ignore"):
    u = intrinsic[0, 0] * p[..., 0] / z + intrinsic[0, 2]
    v = intrinsic[1, 1] * p[..., 1] / z + intrinsic[1, 2]
  return u, v, z


def _inner_margin_px(u_box, v_box, u, v) -> np.ndarray:
  """Pixels from each projected point to the edge of its box's projected outline (negative = outside).

  Args:
    u_box, v_box: ``(N, 8)`` projected corners of N boxes.
    u, v: ``(N, 8)`` projected points to measure, one row per box.
  """
  hulls = shapely.convex_hull(shapely.multipoints(np.stack([u_box, v_box], -1)))
  pts = shapely.points(np.stack([u, v], -1))
  dist = shapely.distance(shapely.boundary(hulls)[:, None], pts)
  return np.where(shapely.contains(hulls[:, None], pts), dist, -dist)


def test_calibration_projects_boxes_onto_their_instance_pixels(tiny_raw):
  """Box corners projected with the stored calibration land on their own instance id, where unoccluded,
  for vehicle cameras and for UAV cameras tilted with their UAV's roll and pitch.

  Corners are pulled 10 % toward the box centre and kept where their pixel lies
  at least a pixel inside the box's projected outline (a distant car is only a
  few pixels wide at 160 x 120, so a 10 % pull alone can be sub-pixel). A corner
  counts as unoccluded where the depth map agrees with its depth: within 1.5 m
  for vehicle cameras; UAV cameras look down on the top face, so only its four
  corners are used there, within 0.5 m (a bottom corner 1.5 m below a car's roof
  would pass a hedge's top beside the car as the car).
  """
  checked = {"vehicle": 0, "uav": 0, "tilted_uav": 0}
  hits = {"vehicle": 0, "uav": 0, "tilted_uav": 0}
  for _, agent, ts, meta in _frames(tiny_raw):
    tilted = meta["agent_type"] == "uav" and max(abs(meta["lidar_pose"][3]), abs(meta["lidar_pose"][5])) > 1.0
    ids, boxes = _boxes(meta)
    if not len(ids):
      continue
    centres = boxes[:, None, :3]
    outline = geometry.box_corners(boxes)  # (N, 8, 3)
    corners = centres + 0.9 * (outline - centres)
    for i in _cameras(meta):
      k = np.array(meta[f"camera{i}"]["intrinsic"])
      depth = _png(agent / f"{ts}_depth{i}.png").astype(np.float64)
      instance = _png(agent / f"{ts}_instance{i}.png")
      h, w = depth.shape
      world_to_cam = _world_to_camera(meta, i)
      u, v, z = _project(world_to_cam, k, corners)
      u_box, v_box, z_box = _project(world_to_cam, k, outline)
      front = np.all(z_box > 1.0, axis=1)
      ok = np.zeros_like(z, bool)
      ok[front] = (
        (u[front] >= 0)
        & (u[front] < w)
        & (v[front] >= 0)
        & (v[front] < h)
        & (_inner_margin_px(u_box[front], v_box[front], u[front], v[front]) >= 1.0)
      )
      if meta["agent_type"] == "uav":
        ok[:, :4] = False  # the bottom face
      rows, cols = np.floor(v[ok]).astype(int), np.floor(u[ok]).astype(int)
      tolerance = 0.5 if meta["agent_type"] == "uav" else 1.5
      seen = np.abs(depth[rows, cols] - z[ok]) < tolerance  # depth map agrees: not hidden behind something
      expected = np.broadcast_to(ids[:, None] + 1, z.shape)[ok]
      good = int((instance[rows, cols][seen] == expected[seen]).sum())
      checked[meta["agent_type"]] += int(seen.sum())
      hits[meta["agent_type"]] += good
      if tilted:
        checked["tilted_uav"] += int(seen.sum())
        hits["tilted_uav"] += good
  assert checked["tilted_uav"] >= 100, checked  # UAVs rolled or pitched by more than a degree
  for kind in ("vehicle", "uav", "tilted_uav"):
    assert checked[kind] >= 300, (kind, checked)
    assert hits[kind] / checked[kind] >= 0.95, (kind, hits[kind], checked[kind])


def test_layout_and_agent_keys(tiny_raw):
  cfg = synth.get_config("tiny")
  for split, count in cfg.scenarios_per_split().items():
    scenarios = sorted((tiny_raw / split).iterdir())
    assert len(scenarios) == count and all(not s.name.endswith(".partial") for s in scenarios)
    for scenario in scenarios:
      assert len(scenario.name.split("_")) == 6
      protocol = _load_yaml(scenario / "data_protocol.yaml")
      kinds = list(protocol["agents"].values())
      assert kinds.count("vehicle") == cfg.num_cavs and kinds.count("uav") == cfg.num_uavs
      stamps = sorted(p.stem for p in (scenario / str(next(iter(protocol["agents"])))).glob("*.yaml"))
      assert len(stamps) == protocol["num_timestamps"] == cfg.timestamps
      assert all(len(s) == 6 for s in stamps)
      assert np.all(np.diff([int(s) for s in stamps]) == 2)
  scenario, agent, ts, meta = next(_frames(tiny_raw))
  for key in ("agent_type", "lidar_pose", "true_ego_pos", "predicted_ego_pos", "ego_speed", "vehicles"):
    assert key in meta
  assert int(agent.name) not in meta["vehicles"]
  entry = next(iter(meta["vehicles"].values()))
  assert set(entry) == {"location", "center", "extent", "angle", "speed"}
  n_cams = 4 if meta["agent_type"] == "vehicle" else 1
  assert _cameras(meta) == list(range(n_cams))
  rgb = _png(agent / f"{ts}_camera0.png")
  assert rgb.shape == (cfg.image_height, cfg.image_width, 3) and rgb.dtype == np.uint8
  assert _png(agent / f"{ts}_depth0.png").dtype == np.uint8
  assert _png(agent / f"{ts}_instance0.png").dtype == np.uint16
  assert _png(agent / f"{ts}_bev_visibility.png").shape == (256, 256)
  k = np.array(meta["camera0"]["intrinsic"])
  fov = cfg.fov_deg if meta["agent_type"] == "vehicle" else cfg.uav_fov_deg
  np.testing.assert_allclose(k[0, 0], cfg.image_width / (2 * np.tan(np.deg2rad(fov) / 2)), rtol=1e-4)
  np.testing.assert_allclose(k[:2, 2], [cfg.image_width / 2, cfg.image_height / 2])


def test_vehicle_agents_drive_on_roads_near_each_other(tiny_raw):
  for scenario in sorted(tiny_raw.glob("*/*")):
    protocol = _load_yaml(scenario / "data_protocol.yaml")
    cavs = [a for a, kind in protocol["agents"].items() if kind == "vehicle"]
    poses = np.array([_load_yaml(scenario / str(a) / "000068.yaml")["lidar_pose"] for a in cavs])
    np.testing.assert_allclose(poses[:, 2], 1.85)
    assert np.all(np.abs(poses[:, 3]) + np.abs(poses[:, 5]) == 0)
    gaps = np.linalg.norm(poses[:, None, :2] - poses[None, :, :2], axis=-1)
    assert gaps.max() <= 55.0


@pytest.mark.slow
def test_uavs_hover_near_50m_tilting_with_a_body_fixed_down_camera(tiny_raw):
  seen = 0
  tilts = []
  for scenario, agent, ts, meta in _frames(tiny_raw):
    if meta["agent_type"] != "uav":
      continue
    seen += 1
    pose = meta["lidar_pose"]
    assert meta["uav_altitude"] == pose[2] and abs(pose[2] - 50.0) <= 0.5
    assert abs(pose[3]) <= 4.0 and abs(pose[5]) <= 4.0
    tilts.append(max(abs(pose[3]), abs(pose[5])))
    assert _cameras(meta) == [0]
    # The camera is fixed to the body looking down its -z axis, image top toward its nose, whatever the tilt.
    cam_to_agent = np.array(meta["camera0"]["extrinsic"])
    np.testing.assert_allclose(cam_to_agent[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, -1]], atol=1e-5)
    depth = _png(agent / f"{ts}_depth0.png")
    assert 9 <= depth[depth.shape[0] // 2, depth.shape[1] // 2] <= 51
    cavs = [
      _load_yaml(scenario / str(a) / f"{ts}.yaml")["lidar_pose"][:2]
      for a, kind in _load_yaml(scenario / "data_protocol.yaml")["agents"].items()
      if kind == "vehicle"
    ]
    assert np.min(np.linalg.norm(np.array(cavs) - meta["lidar_pose"][:2], axis=1)) <= 32.0
  assert seen > 0
  assert np.mean(np.array(tilts) > 1.0) >= 0.5, tilts


def test_headings_off_the_grid_in_every_agent_frame_kind(tiny_raw):
  """At least 30 % of the labelled boxes are 10 deg or more off every multiple of 90 deg in the agent frame."""
  off, total = {"vehicle": 0, "uav": 0}, {"vehicle": 0, "uav": 0}
  for _, _, _, meta in _frames(tiny_raw):
    _, boxes = _boxes(meta)
    local = geometry.transform_boxes(np.linalg.inv(geometry.pose_to_matrix(meta["lidar_pose"])), boxes)
    rem = np.mod(np.rad2deg(local[:, 6]), 90.0)
    off[meta["agent_type"]] += int(np.sum(np.minimum(rem, 90.0 - rem) >= 10.0))
    total[meta["agent_type"]] += len(boxes)
  for kind in ("vehicle", "uav"):
    assert off[kind] / total[kind] >= 0.3, (kind, off, total)


def _seen_ids(agent: pathlib.Path, ts: str, meta: dict, min_pixels: int) -> set:
  ids, _ = _boxes(meta)
  counts = np.zeros(len(ids), np.int64)
  for i in _cameras(meta):
    inst = _png(agent / f"{ts}_instance{i}.png").astype(np.int64)
    counts += np.bincount(inst.reshape(-1), minlength=int(ids.max()) + 2)[ids + 1]
  return set(ids[counts >= min_pixels].tolist())


def test_objects_hidden_from_uavs_under_occluders_and_from_vehicles_both_exist(tiny_raw):
  """Some cars that a vehicle sees are hidden from a UAV above them by a canopy or carport roof (the UAV's
  ray to the car's centre stops inside an occluder box); some cars only the UAVs see; and the generator's
  stored statistics are exactly what the files say."""
  min_pixels = synth.get_config("tiny").visible_min_pixels
  under_occluder = vehicle_only = uav_only = 0
  for scenario in sorted(tiny_raw.glob("*/*")):
    protocol = _load_yaml(scenario / "data_protocol.yaml")
    occluders = np.array(protocol["occluders"], dtype=np.float64).reshape(-1, 7)
    canopies = occluders[occluders[:, 2] - occluders[:, 5] / 2 > 2.0]  # roofs and canopies, not posts or trunks
    counts = summary.empty_counts()
    for k in range(protocol["num_timestamps"]):
      ts = generator.timestamp_name(k)
      seen = {"vehicle": [], "uav": []}
      yaws = {"vehicle": [], "uav": []}
      metas = {}
      for aid in protocol["agents"]:
        if (scenario / str(aid) / f"{ts}.yaml").exists():
          meta = metas[aid] = _load_yaml(scenario / str(aid) / f"{ts}.yaml")
          seen[meta["agent_type"]].append(_seen_ids(scenario / str(aid), ts, meta, min_pixels))
          _, boxes = _boxes(meta)
          to_agent = np.linalg.inv(geometry.pose_to_matrix(meta["lidar_pose"]))
          yaws[meta["agent_type"]].append(geometry.transform_boxes(to_agent, boxes)[:, 6])
      uavs = list(protocol["agents"].values()).count("uav")
      summary.add_counts(counts, summary.frame_counts(yaws, seen, len(seen["uav"]), uavs))
      by_vehicles, by_uavs = set().union(*seen["vehicle"]), set().union(*seen["uav"])
      vehicle_only += len(by_vehicles - by_uavs)
      uav_only += len(by_uavs - by_vehicles)
      for aid, meta in metas.items():
        if meta["agent_type"] != "uav":
          continue
        ids, boxes = _boxes(meta)
        k_mat = np.array(meta["camera0"]["intrinsic"])
        world_to_cam = _world_to_camera(meta, 0)
        u, v, z = _project(world_to_cam, k_mat, boxes[:, :3])
        depth = _png(scenario / str(aid) / f"{ts}_depth0.png").astype(np.float64)
        h, w = depth.shape
        cam_to_world = np.linalg.inv(world_to_cam)
        for j in np.flatnonzero((z > 1) & (u >= 0) & (u < w) & (v >= 0) & (v < h)):
          if int(ids[j]) not in by_vehicles or int(ids[j]) in by_uavs:
            continue
          r, c = int(v[j]), int(u[j])
          if depth[r, c] >= z[j] - 1.0:
            continue
          ray = np.array([(c + 0.5 - k_mat[0, 2]) / k_mat[0, 0], (r + 0.5 - k_mat[1, 2]) / k_mat[1, 1], 1.0])
          hit = geometry.transform_points(cam_to_world, (ray * depth[r, c])[None])[0]  # world
          footprints = shapely.polygons(geometry.box_corners(canopies)[:, :4, :2])
          in_xy = shapely.contains_xy(footprints, hit[0], hit[1])
          in_z = np.abs(hit[2] - canopies[:, 2]) <= canopies[:, 5] / 2 + 1.0  # 8-bit depth: whole metres
          under_occluder += int(np.any(in_xy & in_z))
    stored = protocol["statistics"]
    assert {key: stored[key] for key in summary.COUNT_KEYS} == counts, scenario.name
  assert under_occluder >= 5, under_occluder
  assert vehicle_only >= 20 and uav_only >= 20, (vehicle_only, uav_only)


def test_summary_shares_have_a_known_answer():
  deg = np.deg2rad
  # In the ego frame: 0, 9.9 and 180 deg are on the grid; 10, 45, -100 and 281 deg are off it.
  yaws = {"vehicle": [deg(np.array([0.0, 9.9, 10.0, 45.0])), deg(np.array([180.0, -100.0]))], "uav": [deg([281.0])]}
  seen = {"vehicle": [{1, 2}, {2, 3}], "uav": [{3, 4, 5}]}
  counts = summary.frame_counts(yaws, seen, uavs_present=1, uavs_possible=2)
  assert counts == {
    "vehicle_ego_boxes": 6,
    "vehicle_ego_off_grid": 3,
    "uav_ego_boxes": 1,
    "uav_ego_off_grid": 1,
    "seen_objects": 5,
    "vehicle_only": 2,
    "uav_only": 2,
    "uav_frames": 1,
    "uav_frames_possible": 2,
  }
  # A frame without UAVs counts its boxes but no exclusive visibility.
  alone = summary.frame_counts({"vehicle": [deg([30.0])]}, {"vehicle": [{7}], "uav": []}, 0, 2)
  total = summary.add_counts(summary.add_counts(summary.empty_counts(), counts), alone)
  assert summary.shares(total) == {
    "off_grid_share_vehicle_ego": round(4 / 7, 4),
    "off_grid_share_uav_ego": 1.0,
    "vehicle_only_share": 0.4,
    "uav_only_share": 0.4,
    "uav_presence_rate": 0.25,
  }
  assert summary.shares(summary.empty_counts())["vehicle_only_share"] is None


def test_traffic_never_overlaps_and_stays_on_streets_or_in_lots():
  """Over a few towns and a 4 s span: no two vehicles, and no vehicle and building / trunk / post, overlap;
  street vehicles stay inside their carriageway; lot vehicles inside their lot."""
  cfg = synth.get_config("tiny")
  for k in range(3):
    world = generator.build_world(cfg, np.random.default_rng(k))
    town, traffic = world.town, world.traffic
    standing = world.static.boxes[world.static.boxes[:, 2] - world.static.boxes[:, 5] / 2 < 2.4]
    assert (traffic.road < 0).any(), "no lot vehicles"
    for t in (0.0, 1.3, 3.9):
      boxes = traffic.boxes_world(t)
      polys = shapely.polygons(geometry.box_corners(np.concatenate([boxes, standing]))[:, :4, :2])
      pairs = shapely.STRtree(polys).query(polys, predicate="intersects")
      pairs = pairs[:, (pairs[0] < pairs[1]) & (pairs[0] < len(boxes))]
      assert pairs.shape[1] == 0, (k, t, pairs.T[:5])
      corners = geometry.box_corners(boxes)[:, :4, :2]
      for r, road in enumerate(town.roads):
        mine = traffic.road == r
        _, lateral = road.local(corners[mine, :, 0].ravel(), corners[mine, :, 1].ravel())
        assert np.abs(lateral).max() < town_lib.ROAD_HALF_WIDTH + 0.05, (k, t, r)
      lot_corners = corners[traffic.road < 0].reshape(-1, 2)
      inside = np.zeros(len(lot_corners), bool)
      for lot in town.lots:
        u, v = lot.to_local(lot_corners[:, 0], lot_corners[:, 1])
        inside |= (np.abs(u) <= lot.length / 2) & (np.abs(v) <= town_lib.LOT_DEPTH / 2)
      assert inside.all(), (k, t)


def test_ground_colours_are_the_same_with_and_without_the_towns_reach_cells():
  """`town.ground_albedo` tests a point only against the streets and lots that reach its cell: the colours are
  those of testing every street and lot, on the town, beyond it and far off the cell grid."""
  town = town_lib.make_town(np.random.default_rng(3), 4)
  assert town.reach_cells is not None and town.lots and town.roads
  rng = np.random.default_rng(4)
  x = np.concatenate([rng.uniform(-30, town.extent[0] + 30, 20000), rng.uniform(-900, 900, 2000)])
  y = np.concatenate([rng.uniform(-30, town.extent[1] + 30, 20000), rng.uniform(-900, 900, 2000)])
  with_cells = town_lib.ground_albedo(town, x, y)
  town.__dict__["reach_cells"] = None  # the cached property's value: no cells, every street and lot tested
  np.testing.assert_array_equal(town_lib.ground_albedo(town, x, y), with_cells)
  # The points cover every kind of ground: grass, asphalt and paint.
  assert len(np.unique(with_cells.round(2), axis=0)) > 50


def test_splits_never_share_a_scenario_or_town(tiny_raw):
  names, towns = {}, {}
  for split in ("train", "validate", "test"):
    names[split] = {p.name for p in (tiny_raw / split).iterdir()}
    towns[split] = {_load_yaml(p / "data_protocol.yaml")["town"] for p in (tiny_raw / split).iterdir()}
  for a, b in (("train", "validate"), ("train", "test"), ("validate", "test")):
    assert not names[a] & names[b]
    assert not towns[a] & towns[b]


def test_visibility_map_marks_exactly_the_objects_seen_by_the_cameras(tiny_raw):
  min_pixels = synth.get_config("tiny").visible_min_pixels
  n_visible = n_hidden = 0
  for _, agent, ts, meta in _frames(tiny_raw):
    ids, boxes = _boxes(meta)
    counts = np.zeros(len(ids), np.int64)
    for i in _cameras(meta):
      inst = _png(agent / f"{ts}_instance{i}.png").astype(np.int64)
      counts += np.bincount(inst.reshape(-1), minlength=int(ids.max()) + 2)[ids + 1]
    vis_map = _png(agent / f"{ts}_bev_visibility.png")
    to_agent = np.linalg.inv(geometry.pose_to_matrix(meta["lidar_pose"]))
    centres = geometry.transform_points(to_agent, boxes[:, :3])
    rows, cols = geometry.bev_visibility_pixel(centres[:, 0], centres[:, 1])
    inside = (rows >= 0) & (rows < 256) & (cols >= 0) & (cols < 256)
    marked = vis_map[rows[inside], cols[inside]] > 0
    np.testing.assert_array_equal(marked, counts[inside] >= min_pixels)
    n_visible += int(marked.sum())
    n_hidden += int((~marked).sum())
  assert n_visible > 100 and n_hidden > 100


def test_enough_vehicles_near_the_ego(tiny_raw):
  near = []
  for _, _, _, meta in _frames(tiny_raw):
    if meta["agent_type"] == "vehicle":
      _, boxes = _boxes(meta)
      local = geometry.transform_points(np.linalg.inv(geometry.pose_to_matrix(meta["lidar_pose"])), boxes[:, :3])
      near.append(int(np.sum(np.all(np.abs(local[:, :2]) < 25.0, axis=1))))
      assert np.all(np.abs(local[np.all(np.abs(local[:, :2]) < 25.0, axis=1), 2] + 1.0) < 0.8)
  assert np.median(near) >= 8


def test_buildings_occlude_objects_that_another_agent_sees(tiny_raw):
  """Some objects near an agent are hidden from it behind buildings; some hidden ones another agent sees."""
  building_hidden = 0
  seen_elsewhere = 0
  min_pixels = synth.get_config("tiny").visible_min_pixels
  for scenario in sorted(tiny_raw.glob("*/*")):
    per_agent = {}
    for agent in sorted(p for p in scenario.iterdir() if p.is_dir()):
      meta = _load_yaml(agent / "000068.yaml")
      ids, boxes = _boxes(meta)
      counts = np.zeros(len(ids), np.int64)
      for i in _cameras(meta):
        inst = _png(agent / f"000068_instance{i}.png").astype(np.int64)
        counts += np.bincount(inst.reshape(-1), minlength=int(ids.max()) + 2)[ids + 1]
      per_agent[agent.name] = dict(zip(ids.tolist(), counts.tolist()))
      dist = np.linalg.norm(boxes[:, :2] - np.array(meta["lidar_pose"][:2]), axis=1)
      for i in _cameras(meta):
        depth = _png(agent / f"000068_depth{i}.png").astype(np.float64)
        inst = _png(agent / f"000068_instance{i}.png")
        k = np.array(meta[f"camera{i}"]["intrinsic"])
        u, v, z = _project(_world_to_camera(meta, i), k, boxes[:, :3])
        h, w = depth.shape
        cand = (counts == 0) & (dist < 60) & (z > 1) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        for j in np.flatnonzero(cand):
          r, c = int(v[j]), int(u[j])
          building_hidden += int(inst[r, c] == 0 and depth[r, c] < z[j] - 2.0)
    for name, counts in per_agent.items():
      for oid, n in counts.items():
        if n == 0 and any(other.get(oid, 0) >= min_pixels for o, other in per_agent.items() if o != name):
          seen_elsewhere += 1
  assert building_hidden >= 20
  assert seen_elsewhere >= 20


@pytest.fixture(scope="module")
def mini_runs(tmp_path_factory):
  root = tmp_path_factory.mktemp("synth_mini")
  # "b" repeats "a" in two worker processes.
  stats = {
    name: synth.generate("tiny", root / name, seed=seed, workers=workers, **_MINI)
    for name, seed, workers in (("a", 1, 1), ("b", 1, 2), ("c", 2, 1))
  }
  return root, stats


def _tree_bytes(root: pathlib.Path) -> dict:
  return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_generation_is_deterministic_per_seed_and_worker_count(mini_runs):
  root, stats = mini_runs
  a, b, c = (_tree_bytes(root / n) for n in "abc")
  assert a == b
  assert a.keys() != c.keys() or a != c
  assert stats["a"]["train"]["frames"] == 2 and stats["a"]["validate"]["frames"] == 2
  assert stats["a"]["total"]["bytes"] == sum(len(v) for v in a.values())


def test_lidar_point_clouds(mini_runs):
  root, _ = mini_runs
  for _, agent, ts, meta in _frames(root / "a"):
    text = (agent / f"{ts}.pcd").read_text().splitlines()
    assert text[2] == "FIELDS x y z intensity" and text[10] == "DATA ascii"
    points = np.array([line.split() for line in text[11:]], dtype=np.float64)
    assert len(points) == int(text[9].split()[1]) > 1000
    world_z = geometry.transform_points(geometry.pose_to_matrix(meta["lidar_pose"]), points[:, :3])[:, 2]
    assert np.mean(np.abs(world_z) < 0.01) > 0.3  # much of the sweep hits the ground (z = 0; UAVs tilt)
    assert world_z.min() >= -0.01
    elevation = np.rad2deg(np.arctan2(points[:, 2], np.linalg.norm(points[:, :2], axis=1)))
    lo, hi = (-30, 10) if meta["agent_type"] == "vehicle" else (-90, -30)
    assert elevation.min() >= lo - 0.1 and elevation.max() <= hi + 0.1


def test_rerun_skips_complete_scenarios_and_redoes_partial_ones(mini_runs):
  root, _ = mini_runs
  target = root / "a"
  before = _tree_bytes(target)
  complete, broken = sorted(p for p in target.glob("*/*") if p.is_dir())
  stamp = (complete / "data_protocol.yaml").stat().st_mtime_ns
  partial = broken.with_name(broken.name + ".partial")
  broken.rename(partial)
  (partial / "data_protocol.yaml").unlink()  # as if interrupted before finishing
  synth.generate("tiny", target, seed=1, **_MINI)
  assert not partial.exists()
  assert (complete / "data_protocol.yaml").stat().st_mtime_ns == stamp
  assert _tree_bytes(target) == before


def test_uav_presence_drops_uav_frames_and_the_reader_keeps_the_rest(tmp_path):
  from data_prep import reader

  settings = {**_MINI, "write_lidar": False, "num_uavs": 2, "timestamps": 4, "validate_scenarios": 0}
  stats = synth.generate("tiny", tmp_path, seed=3, uav_presence=0.5, **settings)
  counts = stats["train"]["counts"]
  assert counts["uav_frames_possible"] == 8 and 0 < counts["uav_frames"] < 8, counts
  assert stats["train"]["agent_frames"] == 2 * 4 + counts["uav_frames"]
  frames = reader.list_frames(tmp_path, "train")
  assert len(frames) == 4
  assert sorted(len(f.agent_dirs) for f in frames) != [4, 4, 4, 4]
  assert all(len(f.agent_dirs) >= 2 for f in frames)


def test_rerun_refuses_a_folder_of_another_world(mini_runs, tmp_path):
  import shutil

  target = pathlib.Path(shutil.copytree(mini_runs[0] / "a", tmp_path / "old"))
  protocol = next(target.glob("*/*/data_protocol.yaml"))
  protocol.write_text(protocol.read_text().replace(f"world_version: {generator.WORLD_VERSION}", "world_version: 1"))
  with pytest.raises(ValueError, match="world_version 1"):
    synth.generate("tiny", target, seed=1, **_MINI)


def test_bad_settings_raise():
  with pytest.raises(ValueError, match="preset"):
    synth.get_config("huge")
  with pytest.raises(ValueError, match="image_widht"):
    synth.get_config("tiny", image_widht=10)
  with pytest.raises(ValueError, match="uav_heading"):
    synth.get_config("tiny", uav_heading="north")
  with pytest.raises(ValueError, match="uav_presence"):
    synth.get_config("tiny", uav_presence=1.5)


def test_generating_one_split_writes_the_folders_of_a_whole_generation(mini_runs, tmp_path):
  root, _ = mini_runs
  stats = synth.generate("tiny", tmp_path, seed=1, splits=("validate",), **_MINI)
  assert sorted(p.name for p in tmp_path.iterdir()) == ["validate"]
  assert _tree_bytes(tmp_path / "validate") == _tree_bytes(root / "a" / "validate")
  assert stats["train"]["scenarios"] == 0 and stats["validate"]["frames"] == 2
  with pytest.raises(ValueError, match="splits"):
    synth.generate("tiny", tmp_path, seed=1, splits=("val",), **_MINI)
