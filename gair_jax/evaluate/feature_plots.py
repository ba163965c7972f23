"""BEV feature maps as pictures: channel norms, a PCA basis shared by several maps, a grid of panels.

The paper's figure of UAV features before / after CDSC (Table V's study,
`gair_jax.experiments.ablation`) is `feature_panels_figure`. Maps are
``(H, W, C)`` in the model's BEV layout (rows along the frame's y, columns
along x, `docs/model_interface.md`); panels are drawn like every BEV plot of
`gair_jax.evaluate.plots`: x (forward) up, y right, in metres. NumPy and
matplotlib only.
"""

from __future__ import annotations

from collections.abc import Sequence

from matplotlib.figure import Figure
import numpy as np

from gair_jax.evaluate import plots

MODES = ("norm", "pca")


def channel_norm(features) -> np.ndarray:
  """``(H, W)`` L2 norm over the channels of an ``(H, W, C)`` map."""
  features = np.asarray(features, np.float32)
  if features.ndim != 3:
    raise ValueError(f"channel_norm: expected an (H, W, C) map, got shape {features.shape}")
  return np.linalg.norm(features, axis=-1)


def scaled(image, percentile: float = 99.0) -> np.ndarray:
  """``image / its percentile`` clipped to [0, 1] (an all-zero image stays zero)."""
  image = np.asarray(image, np.float32)
  top = float(np.percentile(image, percentile))
  return np.clip(image / top, 0.0, 1.0) if top > 0 else np.zeros_like(image)


def shared_pca_rgb(maps: Sequence, components: int = 3, percentile: float = 1.0) -> list[np.ndarray]:
  """Each map's cells on the first principal components of all the maps' cells together, as RGB.

  One basis (and one colour scale per component) for every map, so equal
  colours mean equal features across the panels.

  Args:
    maps: ``(H_i, W_i, C)`` maps with one channel count ``C`` (sizes may differ).
    components: how many components (3 for RGB).
    percentile: each component is mapped from its ``percentile`` to its
      ``100 - percentile`` over all cells to [0, 1] and clipped.

  Returns:
    ``(H_i, W_i, components)`` float images in [0, 1], in the order of ``maps``.
  """
  maps = [np.asarray(m, np.float64) for m in maps]
  if not maps or any(m.ndim != 3 for m in maps) or len({m.shape[-1] for m in maps}) != 1:
    raise ValueError(f"shared_pca_rgb: needs (H, W, C) maps of one channel count, got {[m.shape for m in maps]}")
  cells = np.concatenate([m.reshape(-1, m.shape[-1]) for m in maps])
  mean = cells.mean(axis=0)
  _, _, vt = np.linalg.svd(cells - mean, full_matrices=False)
  basis = vt[:components]
  # The sign of a singular vector is arbitrary: make each one's largest loading positive.
  basis *= np.sign(basis[np.arange(len(basis)), np.argmax(np.abs(basis), axis=1)])[:, None]
  projected = (cells - mean) @ basis.T
  if basis.shape[0] < components:  # fewer channels than components: the rest stays 0
    projected = np.pad(projected, ((0, 0), (0, components - basis.shape[0])))
  lo = np.percentile(projected, percentile, axis=0)
  hi = np.percentile(projected, 100.0 - percentile, axis=0)
  rgb = np.clip((projected - lo) / np.where(hi > lo, hi - lo, 1.0), 0.0, 1.0).astype(np.float32)
  out, start = [], 0
  for m in maps:
    size = m.shape[0] * m.shape[1]
    out.append(rgb[start : start + size].reshape(m.shape[0], m.shape[1], components))
    start += size
  return out


def panel_images(maps: Sequence, mode: str) -> list[np.ndarray]:
  """The pictures of one row's maps: ``'norm'`` -> scaled channel norms, ``'pca'`` -> `shared_pca_rgb`."""
  if mode == "norm":
    return [scaled(channel_norm(m)) for m in maps]
  if mode == "pca":
    return shared_pca_rgb(maps)
  raise ValueError(f"feature panels: mode must be one of {MODES}, got {mode!r}")


def feature_panels_figure(rows: Sequence[dict], bev_range, mode: str = "norm", title: str = "") -> Figure:
  """A grid of BEV feature maps: one row per frame, one column per map, all in the ego frame.

  Args:
    rows: per frame a dict with ``title`` (str), ``panels`` (a list of
      ``(name, (H, W, C) map)``, every map covering ``bev_range`` in the ego
      frame; sizes may differ), and optionally ``gt_boxes`` (``(M, 7)``, ego
      frame, drawn as outlines) and ``agents`` (``(positions (N, >=2),
      kinds (N,))``, ego frame).
    bev_range: ``(x_min, y_min, ..., x_max, y_max, ...)`` (m) the maps cover.
    mode: ``'norm'`` or ``'pca'`` (`panel_images`; the PCA basis is shared
      by the panels of a row).
    title: figure title.

  Returns:
    The figure (``len(rows)`` x most panels a row axes).
  """
  if not rows or not all(row["panels"] for row in rows):
    raise ValueError("feature_panels_figure: needs at least one row, each with at least one panel")
  bev_range = list(bev_range)
  half = len(bev_range) // 2
  extent = (bev_range[1], bev_range[half + 1], bev_range[0], bev_range[half])  # (y_min, y_max, x_min, x_max)
  columns = max(len(row["panels"]) for row in rows)
  fig = Figure(figsize=(3.1 * columns, 3.2 * len(rows) + 0.4), dpi=plots.DPI)
  for r, row in enumerate(rows):
    images = panel_images([m for _, m in row["panels"]], mode)
    for c, ((name, _), image) in enumerate(zip(row["panels"], images)):
      ax = fig.add_subplot(len(rows), columns, r * columns + c + 1)
      # Rows along x after the swap; origin='lower' puts x_min at the bottom, so x points up.
      ax.imshow(np.swapaxes(image, 0, 1), origin="lower", extent=extent, cmap="magma", vmin=0.0, vmax=1.0)
      if row.get("gt_boxes") is not None and len(row["gt_boxes"]):
        plots.draw_bev_boxes(ax, row["gt_boxes"], "#00e5ff", linewidth=0.6)
      if row.get("agents") is not None and len(row["agents"][1]):
        plots.draw_agents(ax, *row["agents"])
      plots.setup_bev_axes(ax, bev_range, title=f"{row['title']}\n{name}" if c == 0 else name)
      ax.title.set_fontsize(7)
      ax.tick_params(labelsize=6)
      ax.xaxis.label.set_fontsize(6)
      ax.yaxis.label.set_fontsize(6)
      ax.grid(False)
  scale = (
    "L2 norm over channels, each panel / its 99th percentile"
    if mode == "norm"
    else "first 3 principal components (one basis per row) as RGB"
  )
  fig.suptitle(f"{title} ({scale}; cyan: GT boxes)" if title else f"{scale}; cyan: GT boxes", fontsize=9)
  fig.tight_layout()
  return fig
