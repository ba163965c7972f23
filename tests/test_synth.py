"""Tests of the synthetic scene generator (`data_prep.synth`) on its written files.

Most tests read the session's `tiny_raw` dataset; the determinism / resume /
LiDAR tests generate a few very small datasets of their own.
"""

from __future__ import annotations

import pathlib

import numpy as np
import pytest
import shapely
import yaml
from PIL import Image

from data_prep import synth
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
  """Box corners projected with the stored calibration land on their own instance id, where unoccluded.

  Corners are pulled 10 % toward the box centre and kept where their pixel lies
  at least a pixel inside the box's projected outline (a distant car is only a
  few pixels wide at 160 x 120, so a 10 % pull alone can be sub-pixel).
  """
  checked = {"vehicle": 0, "uav": 0}
  hits = {"vehicle": 0, "uav": 0}
  for _, agent, ts, meta in _frames(tiny_raw):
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
      rows, cols = np.floor(v[ok]).astype(int), np.floor(u[ok]).astype(int)
      seen = np.abs(depth[rows, cols] - z[ok]) < 1.5  # depth map agrees: not hidden behind something
      expected = np.broadcast_to(ids[:, None] + 1, z.shape)[ok]
      checked[meta["agent_type"]] += int(seen.sum())
      hits[meta["agent_type"]] += int((instance[rows, cols][seen] == expected[seen]).sum())
  for kind in ("vehicle", "uav"):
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


def test_uavs_hover_at_50m_with_a_nadir_camera(tiny_raw):
  seen = 0
  for scenario, agent, ts, meta in _frames(tiny_raw):
    if meta["agent_type"] != "uav":
      continue
    seen += 1
    assert meta["uav_altitude"] == 50.0 and meta["lidar_pose"][2] == 50.0
    assert meta["lidar_pose"][3] == 0.0 and meta["lidar_pose"][5] == 0.0
    assert _cameras(meta) == [0]
    assert meta["camera0"]["cords"][5] == -90.0
    # The optical axis points straight down: the agent-frame view direction is -z.
    cam_to_agent = np.array(meta["camera0"]["extrinsic"])
    np.testing.assert_allclose(cam_to_agent[:3, 2], [0, 0, -1], atol=1e-6)
    depth = _png(agent / f"{ts}_depth0.png")
    assert 9 <= depth[depth.shape[0] // 2, depth.shape[1] // 2] <= 50
    cavs = [
      _load_yaml(scenario / str(a) / f"{ts}.yaml")["lidar_pose"][:2]
      for a, kind in _load_yaml(scenario / "data_protocol.yaml")["agents"].items()
      if kind == "vehicle"
    ]
    assert np.min(np.linalg.norm(np.array(cavs) - meta["lidar_pose"][:2], axis=1)) <= 32.0
  assert seen > 0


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
    ground = -meta["lidar_pose"][2]
    assert np.mean(np.abs(points[:, 2] - ground) < 0.01) > 0.3  # much of the sweep hits the ground
    assert points[:, 2].min() >= ground - 0.01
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


def test_bad_settings_raise():
  with pytest.raises(ValueError, match="preset"):
    synth.get_config("huge")
  with pytest.raises(ValueError, match="image_widht"):
    synth.get_config("tiny", image_widht=10)
