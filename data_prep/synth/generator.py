"""Writes whole synthetic datasets in the OPV2V layout (docs/data_format.md §1).

One scenario = one town, its traffic, its sun, its CAVs and UAVs, rendered at
10 Hz. Every scenario has its own random stream, seeded from
``(seed, split, index)``, so splits never share a town and reruns are
byte-identical. See docs/synthetic_scenes.md.

`WORLD_VERSION` names what the world contains; every ``data_protocol.yaml``
records it, and it changes whenever the generator would draw a different world
from the same seed (so numbers from two worlds can be told apart).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import datetime
import multiprocessing
import pathlib
import time

import numpy as np
import tqdm
import yaml

from data_prep.synth import camera as camera_lib
from data_prep.synth import lidar as lidar_lib
from data_prep.synth import presets
from data_prep.synth import renderer
from data_prep.synth import summary
from data_prep.synth import town as town_lib
from data_prep.synth import traffic as traffic_lib
from data_prep.synth import visibility
from data_prep.synth import writer
from gair_jax import geometry

# 1: the axis-aligned street grid, level UAVs at a fixed 50 m. 2: streets at any heading, bends and angled
# lots, trees and carports over cars, UAVs that tilt, bob and may change altitude, a heading rule and presence.
# 3: more lots, fewer of them covered, most open ones behind hedges (cars seen from above only); float32 shading.
WORLD_VERSION = 3
SPLITS = ("train", "validate", "test")
FRAME_PERIOD_S = 0.1
FIRST_TIMESTAMP = 68
TIMESTAMP_STEP = 2
VEHICLE_LIDAR_HEIGHT = 1.85  # m above the ground
VEHICLE_LIDAR_VFOV = (-30.0, 10.0)
UAV_LIDAR_VFOV = (-90.0, -30.0)
_DECIMALS = 4  # poses are rounded before use so the stored yaml is exactly what was rendered


@dataclasses.dataclass(frozen=True)
class Agent:
  """One agent at one timestamp: world poses (6,), speed and cameras (`camera_lib.PinholeCamera`)."""

  agent_id: int
  kind: str  # 'vehicle' | 'uav'
  actor_pose: np.ndarray
  lidar_pose: np.ndarray
  speed_kmh: float
  cameras: list


def scenario_name(seed: int, global_index: int) -> str:
  """OPV2V-style ``YYYY_MM_DD_HH_MM_SS`` name, unique per (seed, index)."""
  base = datetime.datetime(2021, 1, 1) + datetime.timedelta(days=seed % 3650)
  return (base + datetime.timedelta(minutes=10 * global_index)).strftime("%Y_%m_%d_%H_%M_%S")


def timestamp_name(k: int) -> str:
  return f"{FIRST_TIMESTAMP + TIMESTAMP_STEP * k:06d}"


def generate(
  preset: str, out_dir, seed: int = 0, *, progress: bool = False, workers: int = 1, splits=SPLITS, **overrides
) -> dict:
  """Generates a dataset into ``out_dir/{train,validate,test}/<scenario>/``.

  Complete scenarios already present are kept; ``*.partial`` ones are redone.
  Each scenario draws only from its own seeded stream, so the bytes written do
  not depend on ``workers``.

  Args:
    preset: 'tiny', 'small' or 'full' (`presets.PRESETS`).
    out_dir: output root.
    seed: dataset seed; the same seed gives the same bytes.
    progress: show a tqdm bar over frames.
    workers: processes rendering scenarios side by side (1 = in this process).
    splits: the splits to write (default all); a split's scenarios keep their names and random streams,
      so its folders are those a generation of every split writes (with the same ``overrides``).
    **overrides: `presets.SynthConfig` fields to change.

  Returns:
    ``{split: {'scenarios', 'frames', 'agent_frames', 'bytes', 'seconds', 'counts', 'shares'},
    'total': {...}, 'world_version': WORLD_VERSION}``; ``seconds`` is the rendering time of the split's
    scenarios, summed over workers; ``counts`` and ``shares`` are `summary`'s (off-grid headings, objects
    seen only by vehicles / only by UAVs, UAV presence).
  """
  cfg = presets.get_config(preset, **overrides)
  unknown = sorted(set(splits) - set(SPLITS))
  if unknown:
    raise ValueError(f"data_prep/synth/generator.py: splits {unknown} are not among {SPLITS}")
  out = pathlib.Path(out_dir)
  jobs = []
  for split_index, split in enumerate(SPLITS):
    for k in range(cfg.scenarios_per_split()[split]):
      jobs.append(_Job(split_index, split, k, out / split / scenario_name(seed, len(jobs))))
  jobs = [job for job in jobs if job.split in splits]  # named and seeded above as in a whole generation
  bar = tqdm.tqdm(total=len(jobs) * cfg.timestamps, unit="frame", disable=not progress)
  seconds = {job.final: 0.0 for job in jobs}
  for job in jobs:
    if job.final.is_dir():
      _check_world_version(job.final / "data_protocol.yaml")
  todo = [job for job in jobs if not job.final.is_dir()]
  bar.update((len(jobs) - len(todo)) * cfg.timestamps)
  if workers <= 1 or len(todo) <= 1:
    for job in todo:
      seconds[job.final] = _render_job(cfg, preset, seed, job, bar)
  else:
    # spawn, not fork: the caller may hold JAX's threads, which a forked child would inherit broken.
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(min(workers, len(todo)), mp_context=context) as pool:
      futures = {pool.submit(_render_job, cfg, preset, seed, job, None): job for job in todo}
      for future in concurrent.futures.as_completed(futures):
        seconds[futures[future].final] = future.result()
        bar.update(cfg.timestamps)
  bar.close()
  totals = ("scenarios", "frames", "agent_frames", "bytes", "seconds")
  stats = {
    s: dict(scenarios=0, frames=0, agent_frames=0, bytes=0, seconds=0.0, counts=summary.empty_counts()) for s in SPLITS
  }
  for job in jobs:
    with open(job.final / "data_protocol.yaml") as f:
      protocol = yaml.load(f, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    s = stats[job.split]
    s["scenarios"] += 1
    s["frames"] += protocol["num_timestamps"]
    s["agent_frames"] += protocol["statistics"]["agent_frames"]
    s["bytes"] += writer.folder_bytes(job.final)
    s["seconds"] += seconds[job.final]
    summary.add_counts(s["counts"], protocol["statistics"])
  stats["total"] = {key: sum(stats[s][key] for s in SPLITS) for key in totals}
  stats["total"]["counts"] = summary.empty_counts()
  for split in SPLITS:
    summary.add_counts(stats["total"]["counts"], stats[split]["counts"])
  for entry in (*(stats[s] for s in SPLITS), stats["total"]):
    entry["shares"] = summary.shares(entry["counts"])
  stats["world_version"] = WORLD_VERSION
  return stats


def _check_world_version(protocol_path: pathlib.Path) -> None:
  """Raises ValueError unless a kept scenario was written by this `WORLD_VERSION` (a folder never mixes worlds)."""
  with open(protocol_path) as f:
    found = yaml.load(f, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader)).get("world_version", 1)
  if found != WORLD_VERSION:
    raise ValueError(
      f"{protocol_path}: world_version {found}, this generator writes {WORLD_VERSION}; "
      "generate into a fresh --out (complete scenarios are kept, so the folder would mix worlds)"
    )


@dataclasses.dataclass(frozen=True)
class _Job:
  """One scenario to write: its split, its index within the split and its final folder."""

  split_index: int
  split: str
  index: int
  final: pathlib.Path


def _render_job(cfg: presets.SynthConfig, preset: str, seed: int, job: _Job, bar) -> float:
  """Writes `job`'s scenario into ``<name>.partial``, renames it to ``<name>``; returns the seconds taken."""
  start = time.perf_counter()
  job.final.parent.mkdir(parents=True, exist_ok=True)
  partial = writer.begin_scenario(job.final.parent, job.final.name)
  if partial is not None:
    rng = np.random.default_rng(np.random.SeedSequence([seed, job.split_index, job.index]))
    _write_scenario(cfg, preset, seed, rng, partial, bar)
    writer.finish_scenario(partial)
  return time.perf_counter() - start


def _round_pose(pose) -> np.ndarray:
  return np.round(np.asarray(pose, dtype=np.float64), _DECIMALS) + 0.0


@dataclasses.dataclass(frozen=True)
class World:
  """One scenario's static content and motion: town, traffic, agents and sun.

  Attributes:
    uav_present: ``(num_uavs, timestamps)`` bool, whether each UAV is in each frame (`SynthConfig.uav_presence`).
  """

  cfg: presets.SynthConfig
  town: town_lib.Town
  traffic: traffic_lib.Traffic
  cav_index: np.ndarray
  uav_plans: list
  uav_present: np.ndarray
  lighting: renderer.Lighting
  static: renderer.Solids
  static_shadows: renderer.ShadowMap

  @property
  def agent_kinds(self) -> dict[int, str]:
    ids = [int(self.traffic.ids[i]) for i in self.cav_index] + [p.uav_id for p in self.uav_plans]
    kinds = ["vehicle"] * len(self.cav_index) + ["uav"] * len(self.uav_plans)
    return dict(zip(ids, kinds))

  def scene(self, t: float) -> renderer.Scene:
    """Every building, prop and vehicle at time t (s), with their shadows."""
    boxes = self.traffic.boxes_world(t)
    return renderer.Scene(
      town=self.town,
      solids=renderer.make_solids(self.static, boxes, self.traffic.colors, self.traffic.ids),
      lighting=self.lighting,
      shadows=self.static_shadows.with_boxes(boxes, self.lighting.sun_dir),
    )

  def agents(self, t: float) -> list[Agent]:
    """Poses and cameras of every agent at time t (s), CAVs first (absent UAVs included)."""
    cfg, traffic = self.cfg, self.traffic
    intrinsic = camera_lib.intrinsic_from_fov(cfg.image_width, cfg.image_height, cfg.fov_deg)
    uav_intrinsic = camera_lib.intrinsic_from_fov(cfg.image_width, cfg.image_height, cfg.uav_fov_deg)
    pos, yaw = traffic.poses(t)
    speeds = traffic.speeds(t)
    agents = []
    for i in self.cav_index:
      actor = _round_pose([pos[i, 0], pos[i, 1], 0.0, 0.0, np.rad2deg(yaw[i]), 0.0])
      lidar_pose = actor + np.array([0, 0, VEHICLE_LIDAR_HEIGHT, 0, 0, 0])
      cords = camera_lib.vehicle_camera_cords(actor, traffic.sizes[i, 2])
      agents.append(
        Agent(
          int(traffic.ids[i]),
          "vehicle",
          actor,
          lidar_pose,
          float(speeds[i] * 3.6),
          [camera_lib.PinholeCamera(_round_pose(c), intrinsic, cfg.image_width, cfg.image_height) for c in cords],
        )
      )
    pos_next, _ = traffic.poses(t + FRAME_PERIOD_S)
    for plan in self.uav_plans:
      cav = self.cav_index[plan.cav_index]
      xy = plan.position_xy(pos[cav, :2], t)
      xy_next = plan.position_xy(pos_next[cav, :2], t + FRAME_PERIOD_S)
      roll, pitch = plan.roll_pitch_deg(t)
      pose = _round_pose([xy[0], xy[1], plan.height(t), roll, plan.yaw_deg(np.rad2deg(yaw[cav]), t), pitch])
      speed = float(np.linalg.norm(xy_next - xy) / FRAME_PERIOD_S * 3.6)
      agents.append(
        Agent(
          plan.uav_id,
          "uav",
          pose,
          pose,
          speed,
          [
            camera_lib.PinholeCamera(_round_pose(c), uav_intrinsic, cfg.image_width, cfg.image_height)
            for c in camera_lib.uav_camera_cords(pose)
          ],
        )
      )
    return agents

  def present(self, agents: list[Agent], k: int) -> list[Agent]:
    """The agents of frame `k` (every CAV; the UAVs that `uav_present` keeps)."""
    here = {p.uav_id for p, on in zip(self.uav_plans, self.uav_present[:, k]) if on}
    return [a for a in agents if a.kind == "vehicle" or a.agent_id in here]

  def scene_for(self, scene: renderer.Scene, agent: Agent) -> renderer.Scene:
    """`scene` without the agent's own body (its cameras sit on its roof)."""
    keep = np.concatenate([np.ones(len(self.static.yaws), bool), self.traffic.ids != agent.agent_id])
    return dataclasses.replace(scene, solids=renderer.subset(scene.solids, keep))


def build_world(cfg: presets.SynthConfig, rng: np.random.Generator) -> World:
  """Draws a town, its traffic, CAVs, UAV plans and presence, and lighting from `rng`."""
  town = town_lib.make_town(rng, cfg.town_blocks)
  traffic = traffic_lib.make_traffic(rng, town, cfg.traffic_density)
  cav_index = traffic_lib.choose_cavs(rng, traffic, town, cfg.num_cavs, cfg.cav_radius)
  uav_plans = traffic_lib.plan_uavs(
    rng,
    cfg.num_uavs,
    cfg.num_cavs,
    cfg.uav_max_offset,
    heading=cfg.uav_heading,
    yaw_spread=cfg.uav_yaw_spread_deg,
    altitude=cfg.uav_altitude,
    altitude_spread=cfg.uav_altitude_spread,
    max_tilt_deg=cfg.uav_max_tilt_deg,
  )
  uav_present = rng.uniform(size=(cfg.num_uavs, cfg.timestamps)) < cfg.uav_presence
  lighting = renderer.random_lighting(rng)
  static = renderer.static_solids(town)
  shadows = renderer.ShadowMap.empty(-np.full(2, 80.0), town.extent + 80.0, cfg.shadow_resolution).with_boxes(
    static.boxes, lighting.sun_dir
  )
  return World(cfg, town, traffic, cav_index, uav_plans, uav_present, lighting, static, shadows)


def _write_scenario(
  cfg: presets.SynthConfig, preset: str, seed: int, rng: np.random.Generator, folder: pathlib.Path, bar
) -> None:
  world = build_world(cfg, rng)
  for aid in world.agent_kinds:
    (folder / str(aid)).mkdir()
  counts = summary.empty_counts()
  agent_frames = 0
  for k in range(cfg.timestamps):
    t = k * FRAME_PERIOD_S
    scene = world.scene(t)
    boxes = world.traffic.boxes_world(t)
    speeds = world.traffic.speeds(t)
    yaws, seen = {"vehicle": [], "uav": []}, {"vehicle": [], "uav": []}
    agents = world.present(world.agents(t), k)
    for agent in agents:
      labelled_yaws, visible_ids = _write_agent_frame(
        cfg,
        world.scene_for(scene, agent),
        world.traffic,
        boxes,
        speeds,
        agent,
        folder / str(agent.agent_id),
        timestamp_name(k),
      )
      yaws[agent.kind].append(labelled_yaws)
      seen[agent.kind].append(visible_ids)
    agent_frames += len(agents)
    summary.add_counts(counts, summary.frame_counts(yaws, seen, len(seen["uav"]), len(world.uav_plans)))
    if bar is not None:
      bar.update(1)
  protocol = dict(
    town=f"SynthTown_{seed}_{rng.integers(1 << 30)}",
    world_version=WORLD_VERSION,
    seed=int(seed),
    preset=preset,
    num_timestamps=int(cfg.timestamps),
    agents=world.agent_kinds,
    sun_direction=[round(float(v), 6) for v in world.lighting.sun_dir],
    town_extent=[round(float(v), 3) for v in world.town.extent],
    buildings=_building_boxes(world.town.buildings).round(3).tolist(),
    occluders=world.town.props.boxes.round(3).tolist(),
    roads=[_road_entry(r) for r in world.town.roads],
    settings={f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)},
    statistics=dict(agent_frames=agent_frames, **counts),
  )
  writer.write_yaml(folder / "data_protocol.yaml", protocol)


def _road_entry(road: town_lib.Road) -> dict:
  """A street's centre line for the protocol (`town_lib.Road`'s fields; heading and phase in degrees)."""
  return dict(
    origin=_floats(road.origin, 3),
    heading_deg=round(float(np.rad2deg(road.heading)), 4),
    amplitude=round(road.amplitude, 3),
    wavelength=round(road.wavelength, 3),
    phase_deg=round(float(np.rad2deg(road.phase)), 4),
    family=int(road.family),
  )


def _building_boxes(buildings) -> np.ndarray:
  """World boxes ``(N, 7)`` ``[x, y, z, l, w, h, yaw]`` of a town's buildings."""
  return np.concatenate([buildings.centers, 2 * buildings.half_sizes, buildings.yaws[:, None]], axis=1)


def _write_agent_frame(
  cfg,
  agent_scene: renderer.Scene,
  traffic,
  boxes_world: np.ndarray,
  speeds_ms: np.ndarray,
  agent: Agent,
  folder: pathlib.Path,
  ts: str,
) -> tuple[np.ndarray, set]:
  """Renders one agent's cameras and writes its images, yaml and maps for one timestamp.

  `agent_scene` is the scene without the agent itself; `boxes_world` ``(N, 7)`` and `speeds_ms` ``(N,)``
  are every vehicle's at this timestamp.

  Returns:
    the ``(M,)`` yaws (rad) of the boxes its yaml labels, in the agent's frame, and the set of the
    object ids visible to it.
  """
  others = traffic.ids != agent.agent_id
  instances = []
  meta = dict(
    agent_type=agent.kind,
    lidar_pose=_floats(agent.lidar_pose),
    true_ego_pos=_floats(agent.actor_pose),
    predicted_ego_pos=_floats(agent.actor_pose),
    ego_speed=round(agent.speed_kmh, 4),
  )
  if agent.kind == "uav":
    meta["uav_altitude"] = float(agent.lidar_pose[2])  # above the ground (z = 0)
  for i, cam in enumerate(agent.cameras):
    out = renderer.render(agent_scene, cam)
    writer.write_rgb(folder / f"{ts}_camera{i}.png", out.rgb)
    writer.write_depth_8bit(folder / f"{ts}_depth{i}.png", out.depth)
    if cfg.write_instance:
      writer.write_instance(folder / f"{ts}_instance{i}.png", out.instance)
    instances.append(out.instance)
    extrinsic = geometry.camera_to_agent(cam.cords, agent.lidar_pose)
    meta[f"camera{i}"] = dict(
      cords=_floats(cam.cords),
      intrinsic=[_floats(r) for r in cam.intrinsic],
      extrinsic=[_floats(r, 8) for r in extrinsic],
    )

  ground_dist = np.linalg.norm(boxes_world[:, :2] - agent.lidar_pose[:2], axis=1)
  listed = np.flatnonzero(others & (ground_dist < cfg.label_radius))
  meta["vehicles"] = {int(traffic.ids[j]): _vehicle_entry(boxes_world[j], speeds_ms[j]) for j in listed}
  writer.write_yaml(folder / f"{ts}.yaml", meta)

  counts = visibility.pixel_counts(instances, traffic.ids[listed])
  visible = listed[counts >= cfg.visible_min_pixels]
  to_agent = np.linalg.inv(geometry.pose_to_matrix(agent.lidar_pose))
  writer.write_grey(
    folder / f"{ts}_bev_visibility.png",
    visibility.bev_visibility_map(geometry.transform_boxes(to_agent, boxes_world[visible])),
  )
  labelled_yaws = geometry.transform_boxes(to_agent, boxes_world[listed])[:, 6]
  if cfg.write_lidar:
    vfov = VEHICLE_LIDAR_VFOV if agent.kind == "vehicle" else UAV_LIDAR_VFOV
    points = lidar_lib.scan(
      agent_scene.solids, agent.lidar_pose, cfg.lidar_channels, cfg.lidar_azimuth_steps, vfov, cfg.lidar_range
    )
    writer.write_pcd(folder / f"{ts}.pcd", points)
  return labelled_yaws, set(traffic.ids[visible].tolist())


def _vehicle_entry(box: np.ndarray, speed_ms: float) -> dict:
  """OPV2V `vehicles` entry of a world box standing on the ground."""
  return dict(
    location=_floats([box[0], box[1], 0.0]),
    center=_floats([0.0, 0.0, box[5] / 2]),
    extent=_floats(box[3:6] / 2),
    angle=_floats([0.0, np.rad2deg(box[6]), 0.0]),
    speed=round(float(speed_ms * 3.6), 4),
  )


def _floats(values, decimals: int = _DECIMALS) -> list[float]:
  return [round(float(v), decimals) + 0.0 for v in np.asarray(values).reshape(-1)]
