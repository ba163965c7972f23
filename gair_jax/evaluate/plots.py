"""Plots: BEV scenes and detections, camera images with boxes, PR curves, BEV feature maps.

Training curves are `gair_jax.training_logs.plot_metrics`.

Command line (a BEV plot of one raw frame with its camera images, the way to
check a dataset's calibration)::

  python -m gair_jax.visualize scene RAW --split test --scenario 2021_08_20_21_10_24 \\
      --timestamp 000068 [--ego 641] --out scene.png

Buildings are drawn when the scenario's ``data_protocol.yaml`` has a
``buildings`` key (world boxes ``[x, y, z, l, w, h, yaw]``); otherwise the
plot's title says ``[buildings unknown]`` and the command prints a note.

BEV axes: every BEV plot is drawn in one agent frame (the ego's) with the
frame's x axis (forward) pointing up and its y axis pointing right, as HEAL's
``_bev_visibility.png`` and as seen from above in CARLA's left-handed world,
so the right half of a front camera image is on the right of the plot.

All figures are ``matplotlib.figure.Figure`` objects on the Agg canvas (no
pyplot state), about 100 dpi.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
from typing import Mapping, Sequence

import numpy as np
from matplotlib import patches
from matplotlib.figure import Figure

from gair_jax import geometry

DPI = 100
SCENE_FIGSIZE = (16.0, 6.2)  # inches: BEV panel on the left, camera grid on the right

# The 12 edges of a box as pairs of ``geometry.box_corners`` indices.
BOX_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4),
             (0, 4), (1, 5), (2, 6), (3, 7))

GT_COLOR = '#1a9641'
PRED_COLOR = '#d7191c'
HIDDEN_COLOR = '#9e9e9e'
OTHER_VISIBLE_COLOR = '#fdae61'
AGENT_COLORS = {0: '#2b83ba', 1: '#7b3294'}  # vehicle, UAV
AGENT_MARKERS = {0: 's', 1: '^'}
AGENT_NAMES = {0: 'vehicle', 1: 'UAV'}


# --------------------------------------------------------------------- geometry

def project_boxes(boxes_agent, cam_to_agent, intrinsic, min_depth: float = 0.1):
  """Projects box corners into a pinhole camera.

  Args:
    boxes_agent: ``(N, 7)`` boxes in the agent frame.
    cam_to_agent: ``(4, 4)`` OpenCV camera (x right, y down, z forward) -> agent
      frame, as ``geometry.camera_to_agent``.
    intrinsic: ``(3, 3)`` camera matrix of the image the pixels refer to.
    min_depth: corners closer than this along the optical axis (m) count as
      behind the camera.

  Returns:
    ``(pixels (N, 8, 2), in_front (N,) bool)``: ``(u, v)`` pixel coordinates of
    the ``geometry.box_corners`` corners, and whether all 8 corners are in
    front of the camera (the pixels of other boxes are meaningless).
  """
  boxes_agent = np.asarray(boxes_agent, dtype=np.float64).reshape(-1, 7)
  corners = geometry.box_corners(boxes_agent)  # (N, 8, 3)
  points_cam = geometry.transform_points(np.linalg.inv(cam_to_agent), corners)
  depth = points_cam[..., 2]
  homogeneous = points_cam @ np.asarray(intrinsic, dtype=np.float64).T
  pixels = homogeneous[..., :2] / np.where(depth > min_depth, depth, 1.0)[..., None]
  return pixels, np.all(depth > min_depth, axis=-1)


def boxes_in_image(pixels, in_front, image_size):
  """``(N,)`` True for boxes in front of the camera whose projection overlaps the image.

  Args:
    pixels: ``(N, 8, 2)`` from ``project_boxes``.
    in_front: ``(N,)`` from ``project_boxes``.
    image_size: ``(H, W)`` in pixels.
  """
  height, width = image_size
  lo, hi = pixels.min(axis=1), pixels.max(axis=1)
  overlaps = (hi[:, 0] >= 0) & (lo[:, 0] < width) & (hi[:, 1] >= 0) & (lo[:, 1] < height)
  return in_front & overlaps


def _bev(points):
  """Plot coordinates (horizontal, vertical) = (y, x) of ``(..., >=2)`` agent-frame points."""
  points = np.asarray(points)
  return points[..., 1], points[..., 0]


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


# ------------------------------------------------------------------ BEV drawing

def draw_bev_boxes(ax, boxes, color, label=None, scores=None, linestyle='-', linewidth=1.2):
  """Draws ``(N, 7)`` boxes (plotting frame) as rectangles with a heading tick.

  Args:
    ax: matplotlib axes in BEV coordinates (``_bev``).
    boxes: ``(N, 7)`` boxes.
    color: edge colour.
    label: legend label (given to the first box only).
    scores: optional ``(N,)`` scores written next to each box.
    linestyle: matplotlib line style.
    linewidth: line width (points).
  """
  boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
  corners = geometry.box_corners(boxes)[:, :4, :2]  # (N, 4, 2) bottom face
  for i, box in enumerate(boxes):
    h, v = _bev(corners[i])
    ax.add_patch(patches.Polygon(np.stack([h, v], -1), closed=True, fill=False, edgecolor=color,
                                 linestyle=linestyle, linewidth=linewidth, label=label if i == 0 else None))
    front = 0.5 * (corners[i, 0] + corners[i, 3])
    ax.plot([box[1], front[1]], [box[0], front[0]], color=color, linewidth=linewidth, linestyle=linestyle)
    if scores is not None:
      ax.text(box[1] + 1.0, box[0] + 1.0, f'{scores[i]:.2f}', color=color, fontsize=6, clip_on=True)


def draw_agents(ax, positions, kinds, ids=None, headings=None):
  """Draws agents as markers (square = vehicle, triangle = UAV) with their ids.

  Args:
    ax: BEV axes.
    positions: ``(N, >=2)`` agent origins in the plotting frame.
    kinds: ``(N,)`` 0 vehicle, 1 UAV.
    ids: optional ``(N,)`` agent ids written next to the markers.
    headings: optional ``(N,)`` yaw (rad) in the plotting frame, drawn as arrows.
  """
  positions = np.asarray(positions, dtype=np.float64).reshape(len(kinds), -1)
  kinds = np.asarray(kinds)
  for kind in (0, 1):
    sel = kinds == kind
    if np.any(sel):
      h, v = _bev(positions[sel])
      ax.scatter(h, v, marker=AGENT_MARKERS[kind], s=60, color=AGENT_COLORS[kind], edgecolors='k',
                 linewidths=0.6, zorder=5, label=AGENT_NAMES[kind])
  for i in range(len(kinds)):
    if headings is not None:
      ax.annotate('', xy=(positions[i, 1] + 4 * np.sin(headings[i]), positions[i, 0] + 4 * np.cos(headings[i])),
                  xytext=(positions[i, 1], positions[i, 0]),
                  arrowprops=dict(arrowstyle='->', color=AGENT_COLORS[int(kinds[i])], lw=1.2), zorder=5,
                  annotation_clip=True)
    if ids is not None:
      ax.text(positions[i, 1] + 1.5, positions[i, 0] - 3.0, str(ids[i]), fontsize=7,
              color=AGENT_COLORS[int(kinds[i])], zorder=6, clip_on=True)


def setup_bev_axes(ax, bev_range, title=''):
  """Fixes limits, aspect and labels of a BEV axes.

  Args:
    ax: axes.
    bev_range: ``(x_min, y_min, ..., x_max, y_max, ...)``: a 4- or 6-element range (m).
    title: axes title.
  """
  bev_range = list(bev_range)
  half = len(bev_range) // 2
  ax.set_xlim(bev_range[1], bev_range[half + 1])
  ax.set_ylim(bev_range[0], bev_range[half])
  ax.set_aspect('equal')
  ax.set_xlabel('y (m, right)')
  ax.set_ylabel('x (m, forward)')
  ax.grid(True, linewidth=0.3, alpha=0.5)
  if title:
    ax.set_title(title, fontsize=9)


def bev_detections_figure(pred_boxes, pred_scores, gt_boxes, bev_range, agent_positions=None,
                          agent_kinds=None, agent_ids=None, title='', size: float = 5.5):
  """Predictions vs ground truth in the ego frame.

  Args:
    pred_boxes: ``(P, 7)`` predicted boxes, ego frame.
    pred_scores: ``(P,)`` their scores.
    gt_boxes: ``(G, 7)`` ground-truth boxes, ego frame.
    bev_range: detection range ``(x_min, y_min, z_min, x_max, y_max, z_max)``.
    agent_positions: optional ``(N, >=2)`` agent origins in the ego frame.
    agent_kinds: ``(N,)`` 0 vehicle, 1 UAV (with ``agent_positions``).
    agent_ids: optional ``(N,)`` ids.
    title: figure title.
    size: figure side (inches).

  Returns:
    The figure.
  """
  fig = Figure(figsize=(size, size + 0.5), dpi=DPI)
  ax = fig.add_subplot()
  draw_bev_boxes(ax, gt_boxes, GT_COLOR, label=f'ground truth ({len(gt_boxes)})', linewidth=1.6)
  draw_bev_boxes(ax, pred_boxes, PRED_COLOR, label=f'prediction ({len(pred_boxes)})', scores=pred_scores,
                 linestyle='--')
  if agent_positions is not None and len(agent_positions):
    draw_agents(ax, agent_positions, agent_kinds, agent_ids)
  setup_bev_axes(ax, bev_range, title)
  ax.legend(loc='upper center', bbox_to_anchor=(0.5, -0.1), ncol=4, fontsize=7, frameon=False)
  fig.tight_layout()
  return fig


# --------------------------------------------------------------- camera drawing

def draw_camera_boxes(ax, image, boxes_agent, cam_to_agent, intrinsic, color=GT_COLOR, scores=None, title='',
                      image_size=None):
  """Shows a camera image with boxes drawn as projected wireframes.

  Args:
    ax: axes.
    image: ``(H, W, 3)`` uint8 image whose camera matrix is ``intrinsic``, or
      ``None`` to draw over what ``ax`` already shows (then give ``image_size``).
    boxes_agent: ``(N, 7)`` boxes in the agent frame.
    cam_to_agent: ``(4, 4)`` OpenCV camera -> agent frame.
    intrinsic: ``(3, 3)``.
    color: a colour, or a sequence of ``N`` colours.
    scores: optional ``(N,)`` scores written at the top of each box.
    title: axes title.
    image_size: ``(H, W)`` when ``image`` is ``None``.

  Returns:
    Number of boxes drawn (in front of the camera and overlapping the image).
  """
  if image is not None:
    ax.imshow(image)
    image_size = np.asarray(image).shape[:2]
  pixels, in_front = project_boxes(boxes_agent, cam_to_agent, intrinsic)
  drawn = boxes_in_image(pixels, in_front, image_size)
  colors = [color] * len(drawn) if isinstance(color, str) else list(color)
  for i in np.flatnonzero(drawn):
    for a, b in BOX_EDGES:
      ax.plot(pixels[i, [a, b], 0], pixels[i, [a, b], 1], color=colors[i], linewidth=1.0)
    if scores is not None:
      top = pixels[i, :, 1].argmin()
      ax.text(pixels[i, top, 0], pixels[i, top, 1] - 3, f'{scores[i]:.2f}', color=colors[i], fontsize=6)
  ax.set_xlim(0, image_size[1])
  ax.set_ylim(image_size[0], 0)
  ax.set_axis_off()
  if title:
    ax.set_title(title, fontsize=8)
  return int(drawn.sum())


def camera_detections_figure(image, pred_boxes_agent, pred_scores, gt_boxes_agent, cam_to_agent, intrinsic,
                             title=''):
  """A camera image with ground-truth (green) and predicted (red, with scores) wireframes.

  Args:
    image: ``(H, W, 3)`` uint8.
    pred_boxes_agent: ``(P, 7)`` predictions in the camera's agent frame.
    pred_scores: ``(P,)``.
    gt_boxes_agent: ``(G, 7)`` ground truth in the same frame.
    cam_to_agent: ``(4, 4)`` OpenCV camera -> agent frame.
    intrinsic: ``(3, 3)``.
    title: axes title.

  Returns:
    The figure.
  """
  height, width = np.asarray(image).shape[:2]
  fig = Figure(figsize=(6.0, 6.0 * height / width + 0.3), dpi=DPI)
  ax = fig.add_subplot()
  draw_camera_boxes(ax, image, gt_boxes_agent, cam_to_agent, intrinsic, color=GT_COLOR, title=title)
  draw_camera_boxes(ax, None, pred_boxes_agent, cam_to_agent, intrinsic, color=PRED_COLOR, scores=pred_scores,
                    image_size=(height, width))
  fig.tight_layout()
  return fig


# ----------------------------------------------------------------------- curves

def pr_curves_figure(curves: Mapping[str, Mapping[float, tuple]], title=''):
  """Precision-recall curves, one panel per IoU mode and one line per threshold.

  Args:
    curves: ``{mode name: {iou threshold: (recall (K,), precision (K,), ap)}}``.
    title: figure title.

  Returns:
    The figure.
  """
  fig = Figure(figsize=(4.2 * len(curves), 3.8), dpi=DPI)
  for index, (mode, per_threshold) in enumerate(curves.items()):
    ax = fig.add_subplot(1, len(curves), index + 1)
    for threshold, (recall, precision, ap) in sorted(per_threshold.items()):
      ax.plot(recall, precision, linewidth=1.5, label=f'IoU {threshold:.1f}: AP {100 * ap:.1f}')
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel('recall')
    ax.set_ylabel('precision')
    ax.set_title(mode, fontsize=9)
    ax.grid(True, linewidth=0.3, alpha=0.5)
    ax.legend(loc='lower left', fontsize=7)
  if title:
    fig.suptitle(title, fontsize=10)
  fig.tight_layout()
  return fig


def feature_map_figure(features, bev_range=None, title='', channels: int = 3):
  """A BEV feature tensor: the per-cell L2 norm over channels, then its first channels.

  Args:
    features: ``(H, W, C)`` or ``(H, W)`` feature map in the model's BEV layout
      (rows along the frame's y, columns along x, as ``models.anchors``);
      drawn with x up and y right like every BEV plot here.
    bev_range: optional ``(x_min, y_min, ..., x_max, y_max, ...)`` (m) to label
      the axes in metres; cell indices otherwise.
    title: figure title.
    channels: how many individual channels to show beside the norm.

  Returns:
    The figure.
  """
  features = np.asarray(features, dtype=np.float32)
  if features.ndim == 2:
    features = features[..., None]
  if features.ndim != 3:
    raise ValueError(f'feature_map_figure: features must be (H, W, C) or (H, W); got {features.shape}')
  features = np.swapaxes(features, 0, 1)  # rows along x, columns along y
  panels = [('L2 norm', np.linalg.norm(features, axis=-1))]
  panels += [(f'channel {c}', features[..., c]) for c in range(min(channels, features.shape[-1]))]
  if bev_range is not None:
    half = len(bev_range) // 2
    extent = (bev_range[1], bev_range[half + 1], bev_range[0], bev_range[half])
    xlabel, ylabel = 'y (m, right)', 'x (m, forward)'
  else:
    extent = (0, features.shape[1], 0, features.shape[0])
    xlabel, ylabel = 'row (y)', 'column (x)'
  fig = Figure(figsize=(3.0 * len(panels), 3.2), dpi=DPI)
  for index, (name, image) in enumerate(panels):
    ax = fig.add_subplot(1, len(panels), index + 1)
    # origin='lower' puts x_min at the bottom, so x points up.
    shown = ax.imshow(image, origin='lower', extent=extent, cmap='viridis')
    fig.colorbar(shown, ax=ax, fraction=0.046, pad=0.04).ax.tick_params(labelsize=6)
    ax.set_title(name, fontsize=8)
    ax.set_xlabel(xlabel, fontsize=7)
    ax.set_ylabel(ylabel, fontsize=7)
    ax.tick_params(labelsize=6)
  if title:
    fig.suptitle(title, fontsize=10)
  fig.tight_layout()
  return fig


def save_figure(fig, path) -> pathlib.Path:
  """Writes ``fig`` as a PNG (parents created) and returns the path."""
  path = pathlib.Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  fig.savefig(path, dpi=DPI)
  return path


# ------------------------------------------------------------------------ scene

def _frame_to_ego(frame, ego_index):
  """``(A, 4, 4)`` transforms from each agent frame into the ego's."""
  poses = np.asarray(frame['lidar_poses'], dtype=np.float64)
  return np.stack([geometry.relative_transform(pose, poses[ego_index]) for pose in poses])


def default_ego_index(agent_kinds) -> int:
  """OpenCOOD's ego: the first vehicle (agents sorted by id), else the first agent."""
  vehicles = np.flatnonzero(np.asarray(agent_kinds) == 0)
  return int(vehicles[0]) if len(vehicles) else 0


def _draw_buildings(ax, buildings_world, world_to_ego):
  """Draws building footprints ``(N, 7)`` (world boxes) as filled grey polygons."""
  boxes = geometry.transform_boxes(world_to_ego, buildings_world)
  for i, corners in enumerate(geometry.box_corners(boxes)[:, :4, :2]):
    h, v = _bev(corners)
    ax.add_patch(patches.Polygon(np.stack([h, v], -1), closed=True, facecolor='#bdbdbd',
                                 edgecolor='#757575', linewidth=0.5, zorder=0,
                                 label='building' if i == 0 else None))


def _scene_cameras(frame, ego_index, max_cameras):
  """Camera indices shown beside the BEV: the ego's, then the UAVs', then other vehicles' front cameras."""
  cam_agent = np.asarray(frame['camera_agent'])
  kinds = np.asarray(frame['agent_kinds'])
  ego_cams = [k for k in range(len(cam_agent)) if cam_agent[k] == ego_index]
  uav_cams = [k for k in range(len(cam_agent)) if cam_agent[k] != ego_index and kinds[cam_agent[k]] == 1]
  front_cams = [k for k in range(len(cam_agent))
                if cam_agent[k] != ego_index and kinds[cam_agent[k]] == 0 and frame['camera_slot'][k] == 0]
  return (ego_cams + uav_cams + front_cams)[:max_cameras]


def scene_figure(frame, ego_index=None, buildings_world=None, ground_z_world=None,
                 bev_half_range: float = 51.2, wedge_radius: float = 12.0, camera_columns: int = 3,
                 camera_rows: int = 2):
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
    ego_index: index into the agent axis; ``default_ego_index`` when None.
    buildings_world: optional ``(N, 7)`` building boxes in the world frame.
    ground_z_world: optional ``(A,)`` world height of the ground under each
      agent (for UAV footprints; NaN or None: no footprint).
    bev_half_range: the BEV shows ``[-r, r]^2`` m around the ego.
    wedge_radius: length of the vehicle camera wedges (m).
    camera_columns: camera grid columns.
    camera_rows: camera grid rows.

  Returns:
    The figure, ``SCENE_FIGSIZE`` inches at ``DPI``.
  """
  kinds = np.asarray(frame['agent_kinds'])
  ids = np.asarray(frame['agent_ids'])
  if ego_index is None:
    ego_index = default_ego_index(kinds)
  poses = np.asarray(frame['lidar_poses'], dtype=np.float64)
  to_ego = _frame_to_ego(frame, ego_index)
  world_to_ego = np.linalg.inv(geometry.pose_to_matrix(poses[ego_index]))
  boxes_world = np.asarray(frame['boxes_world'], dtype=np.float64).reshape(-1, 7)
  boxes_ego = geometry.transform_boxes(world_to_ego, boxes_world)
  visible = np.asarray(frame['box_visible'], dtype=bool).reshape(len(boxes_world), len(kinds))

  fig = Figure(figsize=SCENE_FIGSIZE, dpi=DPI)
  grid = fig.add_gridspec(camera_rows, 1 + camera_columns, width_ratios=[1.35] + [1.0] * camera_columns,
                          left=0.045, right=0.995, bottom=0.08, top=0.95, wspace=0.1, hspace=0.12)
  ax = fig.add_subplot(grid[:, 0])
  if buildings_world is not None and len(buildings_world):
    _draw_buildings(ax, np.asarray(buildings_world, dtype=np.float64), world_to_ego)

  cam_agent = np.asarray(frame['camera_agent'])
  intrinsics = np.asarray(frame['camera_intrinsics'], dtype=np.float64)
  cam_to_agent = np.asarray(frame['camera_to_agent'], dtype=np.float64)
  images = frame['camera_images']
  wedge_label = footprint_label = True
  for k, a in enumerate(cam_agent):
    cam_to_ego = to_ego[a] @ cam_to_agent[k]
    image_size = np.asarray(images[k]).shape[:2] if len(images) else (2 * intrinsics[k, 1, 2], 2 * intrinsics[k, 0, 2])
    if kinds[a] == 0:
      wedge = camera_ground_wedge(cam_to_ego, intrinsics[k], image_size[1], wedge_radius)
      ax.add_patch(patches.Polygon(np.stack(_bev(wedge), -1), closed=True, facecolor=(0.17, 0.51, 0.73, 0.08),
                                   edgecolor=(0.17, 0.51, 0.73, 0.45), linewidth=0.6, zorder=1,
                                   label='vehicle camera FOV' if wedge_label else None))
      wedge_label = False
    elif ground_z_world is not None and np.isfinite(ground_z_world[a]):
      ground_z_ego = ground_z_world[a] - poses[ego_index, 2]
      footprint = camera_ground_footprint(cam_to_ego, intrinsics[k], image_size, ground_z_ego)
      if footprint is not None:
        ax.add_patch(patches.Polygon(np.stack(_bev(footprint), -1), closed=True, facecolor=AGENT_COLORS[1],
                                     alpha=0.07, edgecolor=AGENT_COLORS[1], linewidth=0.8, linestyle=':',
                                     zorder=1, label='UAV camera footprint' if footprint_label else None))
        footprint_label = False

  seen_by_ego = visible[:, ego_index]
  seen_by_other = visible.any(axis=1) & ~seen_by_ego
  draw_bev_boxes(ax, boxes_ego[seen_by_ego], GT_COLOR, label=f'GT visible to ego ({seen_by_ego.sum()})')
  draw_bev_boxes(ax, boxes_ego[seen_by_other], OTHER_VISIBLE_COLOR,
                 label=f'GT visible to others only ({seen_by_other.sum()})')
  hidden = ~visible.any(axis=1)
  draw_bev_boxes(ax, boxes_ego[hidden], HIDDEN_COLOR, label=f'GT visible to none ({hidden.sum()})',
                 linestyle='--', linewidth=0.8)
  headings = np.arctan2(to_ego[:, 1, 0], to_ego[:, 0, 0])
  draw_agents(ax, to_ego[:, :3, 3], kinds, ids, headings)
  ax.scatter([0.0], [0.0], s=220, facecolors='none', edgecolors='k', linewidths=1.2, zorder=6, label='ego')
  setup_bev_axes(ax, (-bev_half_range, -bev_half_range, bev_half_range, bev_half_range),
                 f"{frame['scenario']} @ {frame['timestamp']}  ego {ids[ego_index]} ({AGENT_NAMES[int(kinds[ego_index])]})"
                 + ('' if buildings_world is not None else '  [buildings unknown]'))
  ax.legend(loc='lower left', fontsize=6, framealpha=0.85)

  shown = _scene_cameras(frame, ego_index, camera_rows * camera_columns) if len(images) else []
  for slot_index, k in enumerate(shown):
    a = cam_agent[k]
    cam_ax = fig.add_subplot(grid[slot_index // camera_columns, 1 + slot_index % camera_columns])
    boxes_agent = geometry.transform_boxes(np.linalg.inv(to_ego[a]), boxes_ego)
    near = np.all(np.abs(boxes_agent[:, :2]) <= bev_half_range, axis=-1)
    colors = [GT_COLOR if v else HIDDEN_COLOR for v in visible[near, a]]
    count = draw_camera_boxes(cam_ax, images[k], boxes_agent[near], cam_to_agent[k], intrinsics[k], color=colors)
    cam_ax.set_title(f"agent {ids[a]} ({AGENT_NAMES[int(kinds[a])]}) camera{frame['camera_slot'][k]}: "
                     f'{count} boxes', fontsize=8)
  return fig


def _scene_extras(ref, frame):
  """Buildings ``(N, 7)`` world boxes from ``data_protocol.yaml`` (or None) and per-agent ground heights.

  Buildings are read from the protocol's optional ``buildings`` key: a list of
  world-frame boxes ``[x, y, z, l, w, h, yaw]`` (z at the centre, yaw radians).

  The ground under a UAV is its ``lidar_pose`` z minus its yaml's
  ``uav_altitude``; vehicles get NaN (their cameras are drawn as wedges).
  """
  from data_prep import reader
  protocol_path = ref.scenario_dir / 'data_protocol.yaml'
  buildings = None
  if protocol_path.is_file():
    entries = reader.load_yaml(protocol_path).get('buildings')
    if entries is not None:
      buildings = np.asarray(entries, dtype=np.float64).reshape(-1, 7)
  ground = np.full(len(frame['agent_ids']), np.nan)
  for a, agent_dir in enumerate(ref.agent_dirs):
    if frame['agent_kinds'][a] == 1:
      data = reader.load_yaml(ref.agent_file(agent_dir, '.yaml'))
      if 'uav_altitude' in data:
        ground[a] = frame['lidar_poses'][a, 2] - float(data['uav_altitude'])
  return buildings, ground


def render_scene(raw_dir, split: str, scenario: str, timestamp: str, out_path, ego_id=None,
                 bev_half_range: float = 51.2) -> dict:
  """Reads one raw frame with ``data_prep.reader`` and writes ``scene_figure`` as a PNG.

  Args:
    raw_dir: the OPV2V-layout root (``RAW`` of docs/data_format.md §1).
    split: ``train``, ``validate`` or ``test``.
    scenario: scenario folder name.
    timestamp: six-digit timestamp (``'68'`` and ``'000068'`` both work).
    out_path: PNG path.
    ego_id: agent id of the ego; the first vehicle when None.
    bev_half_range: half side of the BEV (m).

  Returns:
    ``{'path': out_path, 'buildings': number drawn, or None when the
    scenario's data_protocol.yaml has no ``buildings`` key}``.

  Raises:
    data_prep.reader.DataError: the frame or the ego does not exist.
  """
  from data_prep import reader
  timestamp = f'{int(timestamp):06d}'
  frames = [ref for ref in reader.list_frames(raw_dir, split)
            if ref.scenario == scenario and ref.timestamp == timestamp]
  if not frames:
    raise reader.DataError(pathlib.Path(raw_dir) / split / scenario, 'timestamp',
                           f'no agent has {timestamp}.yaml')
  ref = frames[0]
  frame = reader.read_frame(ref, allow_missing_depth=True)
  ego_index = None
  if ego_id is not None:
    matches = np.flatnonzero(frame['agent_ids'] == int(ego_id))
    if not len(matches):
      raise reader.DataError(ref.scenario_dir, 'ego', f'agent {ego_id} has no {timestamp}.yaml; '
                             f"agents: {frame['agent_ids'].tolist()}")
    ego_index = int(matches[0])
  buildings, ground = _scene_extras(ref, frame)
  path = save_figure(scene_figure(frame, ego_index, buildings, ground, bev_half_range), out_path)
  return {'path': path, 'buildings': None if buildings is None else len(buildings)}


def main(argv: Sequence[str] | None = None) -> int:
  parser = argparse.ArgumentParser(prog='python -m gair_jax.visualize', description=__doc__.split('\n')[0])
  commands = parser.add_subparsers(dest='command', required=True)
  scene = commands.add_parser('scene', help='BEV + camera plot of one raw frame (calibration check)')
  scene.add_argument('raw', help='OPV2V-layout root folder')
  scene.add_argument('--split', default='test')
  scene.add_argument('--scenario', required=True)
  scene.add_argument('--timestamp', required=True)
  scene.add_argument('--ego', type=int, default=None, help='agent id of the ego (default: first vehicle)')
  scene.add_argument('--range', type=float, default=51.2, help='half side of the BEV plot (m)')
  scene.add_argument('--out', required=True, help='output PNG')
  args = parser.parse_args(argv)
  from data_prep import reader
  try:
    written = render_scene(args.raw, args.split, args.scenario, args.timestamp, args.out, args.ego, args.range)
  except reader.DataError as e:
    print(f'error: {e}', file=sys.stderr)
    return 2
  if written['buildings'] is None:
    print('buildings: data_protocol.yaml has no "buildings" key, none drawn')
  print(f"wrote {written['path']}")
  return 0


if __name__ == '__main__':
  sys.exit(main())
