"""`gair_jax.evaluate.feature_plots`: channel norms, the shared PCA basis, the panel grid."""

from __future__ import annotations

import numpy as np
import pytest

from gair_jax.evaluate import feature_plots
from gair_jax.evaluate import plots


def _map(h, w, c, seed=0):
  return np.random.default_rng(seed).normal(size=(h, w, c)).astype(np.float32)


def test_channel_norm_and_scaling():
  features = np.zeros((4, 5, 3), np.float32)
  features[1, 2] = [3.0, 4.0, 0.0]
  norm = feature_plots.channel_norm(features)
  assert norm.shape == (4, 5) and norm[1, 2] == pytest.approx(5.0) and norm.sum() == pytest.approx(5.0)
  image = feature_plots.scaled(np.arange(100, dtype=np.float32))
  assert image.min() == 0.0 and image.max() == 1.0
  assert not feature_plots.scaled(np.zeros((3, 3))).any()
  with pytest.raises(ValueError, match=r"\(H, W, C\)"):
    feature_plots.channel_norm(np.zeros((4, 5)))


def test_shared_pca_uses_one_basis_for_every_map():
  a, b = _map(8, 8, 6, seed=1), _map(4, 4, 6, seed=2)
  images = feature_plots.shared_pca_rgb([a, b, a])
  assert [i.shape for i in images] == [(8, 8, 3), (4, 4, 3), (8, 8, 3)]
  assert all(0.0 <= i.min() and i.max() <= 1.0 for i in images)
  np.testing.assert_array_equal(images[0], images[2])  # the same features get the same colours
  # The first component follows the direction of largest variance: a map varying along one
  # channel only is coloured by that channel.
  ramp = np.zeros((5, 5, 4), np.float32)
  ramp[..., 2] = np.arange(25, dtype=np.float32).reshape(5, 5)
  red = feature_plots.shared_pca_rgb([ramp], percentile=0.0)[0][..., 0]
  np.testing.assert_allclose(red, ramp[..., 2] / 24.0, atol=1e-6)
  with pytest.raises(ValueError, match="one channel count"):
    feature_plots.shared_pca_rgb([_map(4, 4, 3), _map(4, 4, 5)])


def test_feature_panels_figure_grid(tmp_path):
  boxes = np.array([[5.0, -3.0, -1.0, 4.0, 1.8, 1.5, 0.3]])
  agents = (np.array([[0.0, 0.0, 0.0], [10.0, 5.0, 50.0]]), np.array([0, 1]))
  rows = [
    {
      "title": f"frame {i}",
      "panels": [("veh", _map(32, 32, 8, i)), ("uav raw", _map(16, 16, 8, i + 5)), ("cdsc", _map(32, 32, 8, i + 9))],
      "gt_boxes": boxes,
      "agents": agents,
    }
    for i in range(2)
  ]
  for mode in feature_plots.MODES:
    fig = feature_plots.feature_panels_figure(rows, (-25.6, -25.6, 25.6, 25.6), mode=mode, title="t")
    images = [ax for ax in fig.axes if ax.images]
    assert len(images) == 6
    assert images[0].images[0].get_extent() == [-25.6, 25.6, -25.6, 25.6]
    path = plots.save_figure(fig, tmp_path / f"{mode}.png")
    assert path.stat().st_size > 1000
  with pytest.raises(ValueError, match="mode"):
    feature_plots.feature_panels_figure(rows, (-25.6, -25.6, 25.6, 25.6), mode="rgb")
