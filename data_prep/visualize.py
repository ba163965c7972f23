r"""A BEV plot of one raw frame beside its camera images: the way to check a dataset's calibration.

  python -m data_prep.visualize scene RAW --split test --scenario 2021_08_20_21_10_24 \
      --timestamp 000068 [--ego 641] [--range 51.2] --out scene.png

(`python -m gair_jax.visualize scene ...` runs the same command.) The ego is
`--ego`, else the frame's default ego (`gair_jax.agents.default_ego`, the first
vehicle in OpenCOOD's order).

Buildings are drawn when the scenario's `data_protocol.yaml` has a
`buildings` key (world boxes `[x, y, z, l, w, h, yaw]`); otherwise the
plot's title says `[buildings unknown]` and the command prints a note.
The BEV follows the axes of `gair_jax.evaluate.plots`: the ego's x axis up,
its y axis to the right.
"""

from __future__ import annotations

import pathlib
import sys

from absl import app
from absl import flags
from matplotlib import patches
from matplotlib.figure import Figure
import numpy as np

from data_prep import reader
from gair_jax import agents
from gair_jax import geometry
from gair_jax.evaluate import plots

SCENE_FIGSIZE = (16.0, 6.2)  # inches: BEV panel on the left, camera grid on the right
HIDDEN_COLOR = "#9e9e9e"
OTHER_VISIBLE_COLOR = "#fdae61"


def camera_ground_wedge(cam_to_frame, intrinsic, image_width: float, radius: float, samples: int = 9):
  """Horizontal field of view of a camera as a BEV wedge polygon.

  Args:
    cam_to_frame: ``(4, 4)`` OpenCV camera -> plotting frame.
    intrinsic: ``(3, 3)`` camera matrix.
    image_width: image width in pixels (the FOV spans ``u in [0, W]``).
    radius: wedge length (m).
    samples: rays along the image's centre row.

  Returns:
    ``(samples + 1, 2)`` polygon ``(x, y)`` in the plotting frame: the camera
    position, then the ends of rays through the centre row, left to right.
  """
  cy = intrinsic[1, 2]
  pixels = np.stack([np.linspace(0.0, image_width, samples), np.full(samples, cy), np.ones(samples)], -1)
  rays_cam = pixels @ np.linalg.inv(intrinsic).T
  rays = rays_cam @ cam_to_frame[:3, :3].T
  rays_xy = rays[:, :2] / np.maximum(np.linalg.norm(rays[:, :2], axis=-1, keepdims=True), 1e-9)
  origin = cam_to_frame[:2, 3]
  return np.concatenate([origin[None], origin + radius * rays_xy], axis=0)


def camera_ground_footprint(cam_to_frame, intrinsic, image_size, ground_z: float):
  """Where the image corners' rays meet the plane ``z = ground_z`` (the nadir footprint).

  Args:
    cam_to_frame: ``(4, 4)`` OpenCV camera -> plotting frame.
    intrinsic: ``(3, 3)`` camera matrix.
    image_size: ``(H, W)`` in pixels.
    ground_z: height of the ground in the plotting frame (m).

  Returns:
    ``(4, 2)`` ``(x, y)`` polygon, or ``None`` when a corner ray misses the ground.
  """
  height, width = image_size
  pixels = np.array([[0, 0, 1], [width, 0, 1], [width, height, 1], [0, height, 1]], dtype=np.float64)
  rays = (pixels @ np.linalg.inv(intrinsic).T) @ cam_to_frame[:3, :3].T
  origin = cam_to_frame[:3, 3]
  if np.any(rays[:, 2] >= -1e-9) or origin[2] <= ground_z:
    return None
  t = (ground_z - origin[2]) / rays[:, 2]
  return origin[None, :2] + t[:, None] * rays[:, :2]


def _frame_to_ego(frame, ego_index):
  """``(A, 4, 4)`` transforms from each agent frame into the ego's."""
  poses = np.asarray(frame["lidar_poses"], dtype=np.float64)
  return np.stack([geometry.relative_transform(pose, poses[ego_index]) for pose in poses])


def _draw_buildings(ax, buildings_world, world_to_ego):
  """Draws building footprints ``(N, 7)`` (world boxes) as filled grey polygons."""
  boxes = geometry.transform_boxes(world_to_ego, buildings_world)
  for i, corners in enumerate(geometry.box_corners(boxes)[:, :4, :2]):
    h, v = plots.plot_coordinates(corners)
    ax.add_patch(
      patches.Polygon(
        np.stack([h, v], -1),
        closed=True,
        facecolor="#bdbdbd",
        edgecolor="#757575",
        linewidth=0.5,
        zorder=0,
        label="building" if i == 0 else None,
      )
    )


def _scene_cameras(frame, ego_index, max_cameras):
  """Camera indices shown beside the BEV: the ego's, then the UAVs', then other vehicles' front cameras."""
  cam_agent = np.asarray(frame["camera_agent"])
  kinds = np.asarray(frame["agent_kinds"])
  ego_cams = [k for k in range(len(cam_agent)) if cam_agent[k] == ego_index]
  uav_cams = [k for k in range(len(cam_agent)) if cam_agent[k] != ego_index and kinds[cam_agent[k]] == agents.UAV]
  front_cams = [
    k
    for k in range(len(cam_agent))
    if cam_agent[k] != ego_index and kinds[cam_agent[k]] == agents.VEHICLE and frame["camera_slot"][k] == 0
  ]
  return (ego_cams + uav_cams + front_cams)[:max_cameras]


def scene_figure(
  frame,
  ego_index=None,
  buildings_world=None,
  ground_z_world=None,
  bev_half_range: float = 51.2,
  wedge_radius: float = 12.0,
  camera_columns: int = 3,
  camera_rows: int = 2,
):
  """BEV of one raw frame in the ego frame, beside camera images with projected GT.

  BEV: buildings (if given), GT boxes coloured by visibility (green: visible to
  the ego, orange: visible only to another agent, grey dashed: visible to
  none), agents (squares = vehicles, triangles = UAVs, arrows = heading),
  vehicle cameras' horizontal FOV wedges and UAV cameras' ground footprints.
  Cameras: the ego's, then the UAVs', then other vehicles' front cameras, with
  every GT box in front of the camera and within ``bev_half_range`` of its
  agent drawn as a wireframe (green: visible to that agent, grey: not).

  Args:
    frame: a ``data_prep.reader.read_frame`` dict (docs/data_format.md §2 names).
    ego_index: index into the agent axis; None: the default ego (``gair_jax.agents.default_ego``),
      or the first agent in OpenCOOD's order when the frame has no vehicle.
    buildings_world: optional ``(N, 7)`` building boxes in the world frame.
    ground_z_world: optional ``(A,)`` world height of the ground under each
      agent (for UAV footprints; NaN or None: no footprint).
    bev_half_range: the BEV shows ``[-r, r]^2`` m around the ego.
    wedge_radius: length of the vehicle camera wedges (m).
    camera_columns: camera grid columns.
    camera_rows: camera grid rows.

  Returns:
    The figure, ``SCENE_FIGSIZE`` inches at ``plots.DPI``.
  """
  kinds = np.asarray(frame["agent_kinds"])
  ids = np.asarray(frame["agent_ids"])
  if ego_index is None:
    ego_index = agents.default_ego(ids, kinds)
  if ego_index is None:
    ego_index = int(agents.opencood_order(ids)[0])
  poses = np.asarray(frame["lidar_poses"], dtype=np.float64)
  to_ego = _frame_to_ego(frame, ego_index)
  world_to_ego = np.linalg.inv(geometry.pose_to_matrix(poses[ego_index]))
  boxes_world = np.asarray(frame["boxes_world"], dtype=np.float64).reshape(-1, 7)
  boxes_ego = geometry.transform_boxes(world_to_ego, boxes_world)
  visible = np.asarray(frame["box_visible"], dtype=bool).reshape(len(boxes_world), len(kinds))

  fig = Figure(figsize=SCENE_FIGSIZE, dpi=plots.DPI)
  grid = fig.add_gridspec(
    camera_rows,
    1 + camera_columns,
    width_ratios=[1.35] + [1.0] * camera_columns,
    left=0.045,
    right=0.995,
    bottom=0.08,
    top=0.95,
    wspace=0.1,
    hspace=0.12,
  )
  ax = fig.add_subplot(grid[:, 0])
  if buildings_world is not None and len(buildings_world):
    _draw_buildings(ax, np.asarray(buildings_world, dtype=np.float64), world_to_ego)

  cam_agent = np.asarray(frame["camera_agent"])
  intrinsics = np.asarray(frame["camera_intrinsics"], dtype=np.float64)
  cam_to_agent = np.asarray(frame["camera_to_agent"], dtype=np.float64)
  images = frame["camera_images"]
  wedge_label = footprint_label = True
  for k, a in enumerate(cam_agent):
    cam_to_ego = to_ego[a] @ cam_to_agent[k]
    image_size = np.asarray(images[k]).shape[:2] if len(images) else (2 * intrinsics[k, 1, 2], 2 * intrinsics[k, 0, 2])
    if kinds[a] == agents.VEHICLE:
      wedge = camera_ground_wedge(cam_to_ego, intrinsics[k], image_size[1], wedge_radius)
      ax.add_patch(
        patches.Polygon(
          np.stack(plots.plot_coordinates(wedge), -1),
          closed=True,
          facecolor=(0.17, 0.51, 0.73, 0.08),
          edgecolor=(0.17, 0.51, 0.73, 0.45),
          linewidth=0.6,
          zorder=1,
          label="vehicle camera FOV" if wedge_label else None,
        )
      )
      wedge_label = False
    elif ground_z_world is not None and np.isfinite(ground_z_world[a]):
      ground_z_ego = ground_z_world[a] - poses[ego_index, 2]
      footprint = camera_ground_footprint(cam_to_ego, intrinsics[k], image_size, ground_z_ego)
      if footprint is not None:
        uav_color = plots.AGENT_COLORS[agents.UAV]
        ax.add_patch(
          patches.Polygon(
            np.stack(plots.plot_coordinates(footprint), -1),
            closed=True,
            facecolor=uav_color,
            alpha=0.07,
            edgecolor=uav_color,
            linewidth=0.8,
            linestyle=":",
            zorder=1,
            label="UAV camera footprint" if footprint_label else None,
          )
        )
        footprint_label = False

  seen_by_ego = visible[:, ego_index]
  seen_by_other = visible.any(axis=1) & ~seen_by_ego
  plots.draw_bev_boxes(ax, boxes_ego[seen_by_ego], plots.GT_COLOR, label=f"GT visible to ego ({seen_by_ego.sum()})")
  plots.draw_bev_boxes(
    ax, boxes_ego[seen_by_other], OTHER_VISIBLE_COLOR, label=f"GT visible to others only ({seen_by_other.sum()})"
  )
  hidden = ~visible.any(axis=1)
  plots.draw_bev_boxes(
    ax, boxes_ego[hidden], HIDDEN_COLOR, label=f"GT visible to none ({hidden.sum()})", linestyle="--", linewidth=0.8
  )
  headings = np.arctan2(to_ego[:, 1, 0], to_ego[:, 0, 0])
  plots.draw_agents(ax, to_ego[:, :3, 3], kinds, ids, headings)
  ax.scatter([0.0], [0.0], s=220, facecolors="none", edgecolors="k", linewidths=1.2, zorder=6, label="ego")
  title = (
    f"{frame['scenario']} @ {frame['timestamp']}  ego {ids[ego_index]} "
    f"({plots.AGENT_LABELS[int(kinds[ego_index])]})" + ("" if buildings_world is not None else "  [buildings unknown]")
  )
  plots.setup_bev_axes(ax, (-bev_half_range, -bev_half_range, bev_half_range, bev_half_range), title)
  ax.legend(loc="lower left", fontsize=6, framealpha=0.85)

  shown = _scene_cameras(frame, ego_index, camera_rows * camera_columns) if len(images) else []
  for slot_index, k in enumerate(shown):
    a = cam_agent[k]
    cam_ax = fig.add_subplot(grid[slot_index // camera_columns, 1 + slot_index % camera_columns])
    boxes_agent = geometry.transform_boxes(np.linalg.inv(to_ego[a]), boxes_ego)
    near = np.all(np.abs(boxes_agent[:, :2]) <= bev_half_range, axis=-1)
    colors = [plots.GT_COLOR if v else HIDDEN_COLOR for v in visible[near, a]]
    count = plots.draw_camera_boxes(cam_ax, images[k], boxes_agent[near], cam_to_agent[k], intrinsics[k], color=colors)
    cam_ax.set_title(
      f"agent {ids[a]} ({plots.AGENT_LABELS[int(kinds[a])]}) camera{frame['camera_slot'][k]}: {count} boxes", fontsize=8
    )
  return fig


def _scene_extras(ref, frame):
  """Buildings ``(N, 7)`` world boxes from ``data_protocol.yaml`` (or None) and per-agent ground heights.

  Buildings are read from the protocol's optional ``buildings`` key: a list of
  world-frame boxes ``[x, y, z, l, w, h, yaw]`` (z at the centre, yaw radians).

  The ground under a UAV is its ``lidar_pose`` z minus its yaml's
  ``uav_altitude``; vehicles get NaN (their cameras are drawn as wedges).
  """
  protocol_path = ref.scenario_dir / "data_protocol.yaml"
  buildings = None
  if protocol_path.is_file():
    entries = reader.load_yaml(protocol_path).get("buildings")
    if entries is not None:
      buildings = np.asarray(entries, dtype=np.float64).reshape(-1, 7)
  ground = np.full(len(frame["agent_ids"]), np.nan)
  for a, agent_dir in enumerate(ref.agent_dirs):
    if frame["agent_kinds"][a] == agents.UAV:
      data = reader.load_yaml(ref.agent_file(agent_dir, ".yaml"))
      if "uav_altitude" in data:
        ground[a] = frame["lidar_poses"][a, 2] - float(data["uav_altitude"])
  return buildings, ground


def render_scene(
  raw_dir, split: str, scenario: str, timestamp: str, out_path, ego_id=None, bev_half_range: float = 51.2
) -> dict:
  """Reads one raw frame with ``data_prep.reader`` and writes ``scene_figure`` as a PNG.

  Args:
    raw_dir: the OPV2V-layout root (``RAW`` of docs/data_format.md §1).
    split: ``train``, ``validate`` or ``test``.
    scenario: scenario folder name.
    timestamp: six-digit timestamp (``'68'`` and ``'000068'`` both work).
    out_path: PNG path.
    ego_id: agent id of the ego; the frame's default ego when None.
    bev_half_range: half side of the BEV (m).

  Returns:
    ``{'path': out_path, 'buildings': number drawn, or None when the
    scenario's data_protocol.yaml has no ``buildings`` key}``.

  Raises:
    data_prep.reader.DataError: the frame or the ego does not exist.
  """
  timestamp = f"{int(timestamp):06d}"
  frames = [
    ref for ref in reader.list_frames(raw_dir, split) if ref.scenario == scenario and ref.timestamp == timestamp
  ]
  if not frames:
    raise reader.DataError(pathlib.Path(raw_dir) / split / scenario, "timestamp", f"no agent has {timestamp}.yaml")
  ref = frames[0]
  frame = reader.read_frame(ref, allow_missing_depth=True)
  ego_index = None
  if ego_id is not None:
    matches = np.flatnonzero(frame["agent_ids"] == int(ego_id))
    if not len(matches):
      raise reader.DataError(
        ref.scenario_dir, "ego", f"agent {ego_id} has no {timestamp}.yaml; agents: {frame['agent_ids'].tolist()}"
      )
    ego_index = int(matches[0])
  buildings, ground = _scene_extras(ref, frame)
  path = plots.save_figure(scene_figure(frame, ego_index, buildings, ground, bev_half_range), out_path)
  return {"path": path, "buildings": None if buildings is None else len(buildings)}


def main(argv) -> None:
  if len(argv) != 3 or argv[1] != "scene":
    raise app.UsageError("usage: python -m data_prep.visualize scene RAW --scenario S --timestamp T --out PNG")
  f = flags.FLAGS
  try:
    written = render_scene(argv[2], f.split, f.scenario, f.timestamp, f.out, f.ego, f.range)
  except reader.DataError as e:
    print(f"error: {e}", file=sys.stderr)
    sys.exit(2)
  if written["buildings"] is None:
    print('buildings: data_protocol.yaml has no "buildings" key, none drawn')
  print(f"wrote {written['path']}")


def define_flags() -> None:
  """The command's flags, defined only when this module is the program."""
  flags.DEFINE_string("split", "test", "Split folder of RAW.")
  flags.DEFINE_string("scenario", None, "Scenario folder name.")
  flags.DEFINE_string("timestamp", None, "Timestamp of the frame ('68' or '000068').")
  flags.DEFINE_integer("ego", None, "Agent id of the ego (default: the frame's default ego).")
  flags.DEFINE_float("range", 51.2, "Half side of the BEV plot (m).")
  flags.DEFINE_string("out", None, "Output PNG.")
  flags.mark_flags_as_required(["scenario", "timestamp", "out"])


if __name__ == "__main__":
  define_flags()
  app.run(main)
