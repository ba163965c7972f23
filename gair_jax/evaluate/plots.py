"""Plots: BEV boxes and detections, camera images with boxes, PR curves, BEV feature maps.

Training curves are `gair_jax.train.training_logs.plot_metrics`; the raw-scene
plot built from these pieces is `data_prep.visualize`.

BEV axes: every BEV plot is drawn in one agent frame (the ego's) with the
frame's x axis (forward) pointing up and its y axis pointing right, as HEAL's
``_bev_visibility.png`` and as seen from above in CARLA's left-handed world,
so the right half of a front camera image is on the right of the plot.

All figures are ``matplotlib.figure.Figure`` objects on the Agg canvas (no
pyplot state), about 100 dpi.
"""

from __future__ import annotations

from collections.abc import Mapping
import pathlib

from matplotlib import patches
from matplotlib.figure import Figure
import numpy as np

from gair_jax import agents
from gair_jax import geometry

DPI = 100

# The 12 edges of a box as pairs of ``geometry.box_corners`` indices.
BOX_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7))

GT_COLOR = "#1a9641"
PRED_COLOR = "#d7191c"
AGENT_COLORS = {agents.VEHICLE: "#2b83ba", agents.UAV: "#7b3294"}
AGENT_MARKERS = {agents.VEHICLE: "s", agents.UAV: "^"}
AGENT_LABELS = {agents.VEHICLE: "vehicle", agents.UAV: "UAV"}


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


def plot_coordinates(points):
  """Plot coordinates (horizontal, vertical) = (y, x) of ``(..., >=2)`` agent-frame points."""
  points = np.asarray(points)
  return points[..., 1], points[..., 0]


# ------------------------------------------------------------------ BEV drawing


def draw_bev_boxes(ax, boxes, color, label=None, scores=None, linestyle="-", linewidth=1.2):
  """Draws ``(N, 7)`` boxes (plotting frame) as rectangles with a heading tick.

  Args:
    ax: matplotlib axes in BEV coordinates (``plot_coordinates``).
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
    h, v = plot_coordinates(corners[i])
    ax.add_patch(
      patches.Polygon(
        np.stack([h, v], -1),
        closed=True,
        fill=False,
        edgecolor=color,
        linestyle=linestyle,
        linewidth=linewidth,
        label=label if i == 0 else None,
      )
    )
    front = 0.5 * (corners[i, 0] + corners[i, 3])
    ax.plot([box[1], front[1]], [box[0], front[0]], color=color, linewidth=linewidth, linestyle=linestyle)
    if scores is not None:
      ax.text(box[1] + 1.0, box[0] + 1.0, f"{scores[i]:.2f}", color=color, fontsize=6, clip_on=True)


def draw_agents(ax, positions, kinds, ids=None, headings=None):
  """Draws agents as markers (square = vehicle, triangle = UAV) with their ids.

  Args:
    ax: BEV axes.
    positions: ``(N, >=2)`` agent origins in the plotting frame.
    kinds: ``(N,)`` ``agents.VEHICLE`` or ``agents.UAV``.
    ids: optional ``(N,)`` agent ids written next to the markers.
    headings: optional ``(N,)`` yaw (rad) in the plotting frame, drawn as arrows.
  """
  positions = np.asarray(positions, dtype=np.float64).reshape(len(kinds), -1)
  kinds = np.asarray(kinds)
  for kind in AGENT_LABELS:
    sel = kinds == kind
    if np.any(sel):
      h, v = plot_coordinates(positions[sel])
      ax.scatter(
        h,
        v,
        marker=AGENT_MARKERS[kind],
        s=60,
        color=AGENT_COLORS[kind],
        edgecolors="k",
        linewidths=0.6,
        zorder=5,
        label=AGENT_LABELS[kind],
      )
  for i in range(len(kinds)):
    if headings is not None:
      ax.annotate(
        "",
        xy=(positions[i, 1] + 4 * np.sin(headings[i]), positions[i, 0] + 4 * np.cos(headings[i])),
        xytext=(positions[i, 1], positions[i, 0]),
        arrowprops=dict(arrowstyle="->", color=AGENT_COLORS[int(kinds[i])], lw=1.2),
        zorder=5,
        annotation_clip=True,
      )
    if ids is not None:
      ax.text(
        positions[i, 1] + 1.5,
        positions[i, 0] - 3.0,
        str(ids[i]),
        fontsize=7,
        color=AGENT_COLORS[int(kinds[i])],
        zorder=6,
        clip_on=True,
      )


def setup_bev_axes(ax, bev_range, title=""):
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
  ax.set_aspect("equal")
  ax.set_xlabel("y (m, right)")
  ax.set_ylabel("x (m, forward)")
  ax.grid(True, linewidth=0.3, alpha=0.5)
  if title:
    ax.set_title(title, fontsize=9)


def bev_detections_figure(
  pred_boxes,
  pred_scores,
  gt_boxes,
  bev_range,
  agent_positions=None,
  agent_kinds=None,
  agent_ids=None,
  title="",
  size: float = 5.5,
):
  """Predictions vs ground truth in the ego frame.

  Args:
    pred_boxes: ``(P, 7)`` predicted boxes, ego frame.
    pred_scores: ``(P,)`` their scores.
    gt_boxes: ``(G, 7)`` ground-truth boxes, ego frame.
    bev_range: detection range ``(x_min, y_min, z_min, x_max, y_max, z_max)``.
    agent_positions: optional ``(N, >=2)`` agent origins in the ego frame.
    agent_kinds: ``(N,)`` ``agents.VEHICLE`` or ``agents.UAV`` (with ``agent_positions``).
    agent_ids: optional ``(N,)`` ids.
    title: figure title.
    size: figure side (inches).

  Returns:
    The figure.
  """
  fig = Figure(figsize=(size, size + 0.5), dpi=DPI)
  ax = fig.add_subplot()
  draw_bev_boxes(ax, gt_boxes, GT_COLOR, label=f"ground truth ({len(gt_boxes)})", linewidth=1.6)
  draw_bev_boxes(
    ax, pred_boxes, PRED_COLOR, label=f"prediction ({len(pred_boxes)})", scores=pred_scores, linestyle="--"
  )
  if agent_positions is not None and len(agent_positions):
    draw_agents(ax, agent_positions, agent_kinds, agent_ids)
  setup_bev_axes(ax, bev_range, title)
  ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=4, fontsize=7, frameon=False)
  fig.tight_layout()
  return fig


# --------------------------------------------------------------- camera drawing


def draw_camera_boxes(
  ax, image, boxes_agent, cam_to_agent, intrinsic, color=GT_COLOR, scores=None, title="", image_size=None
):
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
      ax.text(pixels[i, top, 0], pixels[i, top, 1] - 3, f"{scores[i]:.2f}", color=colors[i], fontsize=6)
  ax.set_xlim(0, image_size[1])
  ax.set_ylim(image_size[0], 0)
  ax.set_axis_off()
  if title:
    ax.set_title(title, fontsize=8)
  return int(drawn.sum())


def camera_detections_figure(image, pred_boxes_agent, pred_scores, gt_boxes_agent, cam_to_agent, intrinsic, title=""):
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
  draw_camera_boxes(
    ax,
    None,
    pred_boxes_agent,
    cam_to_agent,
    intrinsic,
    color=PRED_COLOR,
    scores=pred_scores,
    image_size=(height, width),
  )
  fig.tight_layout()
  return fig


# ----------------------------------------------------------------------- curves


def pr_curves_figure(curves: Mapping[str, Mapping[float, tuple]], title=""):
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
      ax.plot(recall, precision, linewidth=1.5, label=f"IoU {threshold:.1f}: AP {100 * ap:.1f}")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_title(mode, fontsize=9)
    ax.grid(True, linewidth=0.3, alpha=0.5)
    ax.legend(loc="lower left", fontsize=7)
  if title:
    fig.suptitle(title, fontsize=10)
  fig.tight_layout()
  return fig


def feature_map_figure(features, bev_range=None, title="", channels: int = 3):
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
    raise ValueError(f"feature_map_figure: features must be (H, W, C) or (H, W); got {features.shape}")
  features = np.swapaxes(features, 0, 1)  # rows along x, columns along y
  panels = [("L2 norm", np.linalg.norm(features, axis=-1))]
  panels += [(f"channel {c}", features[..., c]) for c in range(min(channels, features.shape[-1]))]
  if bev_range is not None:
    half = len(bev_range) // 2
    extent = (bev_range[1], bev_range[half + 1], bev_range[0], bev_range[half])
    xlabel, ylabel = "y (m, right)", "x (m, forward)"
  else:
    extent = (0, features.shape[1], 0, features.shape[0])
    xlabel, ylabel = "row (y)", "column (x)"
  fig = Figure(figsize=(3.0 * len(panels), 3.2), dpi=DPI)
  for index, (name, image) in enumerate(panels):
    ax = fig.add_subplot(1, len(panels), index + 1)
    # origin='lower' puts x_min at the bottom, so x points up.
    shown = ax.imshow(image, origin="lower", extent=extent, cmap="viridis")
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
