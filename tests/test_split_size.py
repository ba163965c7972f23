"""How many scenarios an interval width needs (gair_jax.evaluate.split_size)."""

from __future__ import annotations

import numpy as np
import pytest

from gair_jax.evaluate import matches
from gair_jax.evaluate import split_size


def _frames(rng, count):
  """Frames of 2-5 GT cars, about 60 % detected (jittered), a false positive in some."""
  frames = []
  for _ in range(count):
    gt = np.array(
      [[12.0 * k, rng.uniform(-3, 3), 0.0, 4.0, 2.0, 2.0, rng.uniform(-1, 1)] for k in range(rng.integers(2, 6))]
    )
    near = gt[rng.random(len(gt)) < 0.6]
    noisy = near + rng.normal(scale=[0.5, 0.5, 0.2, 0.2, 0.1, 0.1, 0.05], size=near.shape)
    far = np.array([[-60.0, 0.0, 0.0, 4.0, 2.0, 2.0, 0.0]] * int(rng.random() < 0.5)).reshape(-1, 7)
    pred = np.concatenate([noisy, far]).astype(np.float32)
    frames.append({"pred_boxes": pred, "pred_scores": rng.random(len(pred)), "gt_boxes": gt.astype(np.float32)})
  return frames


@pytest.fixture(scope="module")
def match_set():
  """48 scenarios of 2 frames each."""
  rng = np.random.default_rng(0)
  scenarios = [f"s{k:02d}" for k in range(48) for _ in range(2)]
  return matches.match_frames(_frames(rng, len(scenarios)), (0.5, 0.7), scenarios=scenarios)


def test_intervals_narrow_with_more_scenarios_and_the_fit_says_how_many(match_set):
  widths = split_size.half_widths_by_size(match_set, "bev", 0.5, (6, 12, 48), draws=6, samples=300)
  assert widths[6] > widths[12] > widths[48] > 0.0
  c, needed = split_size.fit_scenarios(widths, target=widths[48])
  assert c > 0.0
  assert 24 <= needed <= 96  # the whole split's own width asks for about its own size
  with pytest.raises(ValueError, match="sizes \\[49\\]"):
    split_size.half_widths_by_size(match_set, "bev", 0.5, (12, 49))


def test_fit_recovers_an_exact_inverse_square_root():
  c, needed = split_size.fit_scenarios({k: 0.4 / np.sqrt(k) for k in (4, 16, 64)}, target=0.05)
  assert c == pytest.approx(0.4) and needed == 64


def test_subset_weights_draw_only_the_chosen_scenarios(match_set):
  weights = split_size.subset_weights(match_set, ["s03", "s07"], 50, np.random.default_rng(1))
  chosen = np.isin(match_set.frame_scenario, ["s03", "s07"])
  assert weights.shape == (50, match_set.num_frames)
  assert not weights[:, ~chosen].any()
  np.testing.assert_array_equal(weights[:, chosen].sum(axis=1), 2 * 2)  # 2 scenarios drawn, 2 frames each
