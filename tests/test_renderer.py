"""The renderer's culled ray casting against the definition: every ray tested against every box.

`renderer.cast_camera` tests each box only against the pixels of its screen
rectangle, small boxes in one batch of (pixel, box) pairs, large ones one by
one. Neither shortcut may change a pixel: depth and the hit solid must be
exactly those of casting every ray against the ground and every box in turn.
"""

from __future__ import annotations

import numpy as np
import pytest

from data_prep.synth import generator
from data_prep.synth import presets
from data_prep.synth import renderer


def _cast_every_ray_at_every_box(cam, solids) -> tuple[np.ndarray, np.ndarray]:
  """``(H, W)`` depth and hit (solid index, -1 ground, -2 sky) by brute force, boxes in index order."""
  origin, dirs = cam.rays()
  depth = renderer.ground_hits(origin, dirs)
  hit = np.where(np.isfinite(depth), -1, -2)
  for i in range(len(solids.yaws)):
    t = renderer.intersect_box(origin, dirs, solids.centers[i], solids.half_sizes[i], solids.yaws[i])
    closer = t < depth
    depth[closer] = t[closer]
    hit[closer] = i
  return depth.reshape(cam.height, cam.width), hit.reshape(cam.height, cam.width)


@pytest.fixture(scope="module")
def tiny_world_frame():
  """The tiny preset's first training scenario at t = 1 s: its scene and agents."""
  world = generator.build_world(presets.get_config("tiny"), np.random.default_rng(7))
  scene = world.scene(1.0)
  return world, scene, world.agents(1.0)


def test_culled_casting_equals_every_ray_against_every_box(tiny_world_frame):
  world, scene, agents = tiny_world_frame
  checked = {"batched": 0, "one_by_one": 0, "uav": 0}
  for agent in agents:
    agent_scene = world.scene_for(scene, agent)
    solids = agent_scene.solids
    for cam in agent.cameras:
      _, _, depth, hit = renderer.cast_camera(cam, solids)
      want_depth, want_hit = _cast_every_ray_at_every_box(cam, solids)
      np.testing.assert_array_equal(depth, want_depth)
      np.testing.assert_array_equal(hit, want_hit)
      rects = renderer._screen_rects(cam, solids)
      area = (rects[:, 1] - rects[:, 0] + 1).clip(0) * (rects[:, 3] - rects[:, 2] + 1).clip(0)
      seen = np.unique(hit[hit >= 0])
      checked["batched"] += int(np.sum(area[seen] <= renderer._BATCH_MAX_PIXELS))
      checked["one_by_one"] += int(np.sum(area[seen] > renderer._BATCH_MAX_PIXELS))
      checked["uav"] += agent.kind == "uav"
  # Both code paths drew visible boxes, in vehicle and UAV cameras.
  assert checked["batched"] > 0 and checked["one_by_one"] > 0 and checked["uav"] > 0, checked


def test_shadow_map_sweeps_each_footprint_along_the_sun_and_batches_boxes_as_a_union():
  # The sun at 45 deg elevation in +x: a 2 m box standing on the ground shades 2 m of ground toward -x; a roof
  # from 3 m to 4 m up shades a patch 3-4 m toward -x, detached from its footprint.
  sun = np.array([np.sqrt(0.5), 0.0, np.sqrt(0.5)])
  empty = renderer.ShadowMap.empty((-20.0, -20.0), (20.0, 20.0), 0.25)
  standing = np.array([[0.0, 0.0, 1.0, 2.0, 2.0, 2.0, 0.0]])
  roof = np.array([[10.0, 10.0, 3.5, 2.0, 2.0, 1.0, 0.0]])
  shade = empty.with_boxes(standing, sun)
  assert shade.lookup(np.array([-2.9, -0.5, 0.5]), np.zeros(3)).tolist() == [True, True, True]
  assert not shade.lookup(np.array([-3.5, 1.5, 0.0]), np.array([0.0, 0.0, 1.5])).any()
  detached = empty.with_boxes(roof, sun)
  assert detached.lookup(np.array([10.0 - 3.5, 10.0 - 4.5]), np.full(2, 10.0)).tolist() == [True, True]
  assert not detached.lookup(np.array([10.0, 10.0 - 1.5]), np.full(2, 10.0)).any()  # under the roof: lit
  # Yawed boxes in one batch give the union of their maps one by one.
  rng = np.random.default_rng(0)
  boxes = np.concatenate(
    [
      rng.uniform(-15, 15, (12, 2)),
      rng.uniform(0.5, 3.0, (12, 1)),
      rng.uniform(1, 5, (12, 3)),
      rng.uniform(-3, 3, (12, 1)),
    ],
    axis=1,
  )
  one_by_one = np.zeros_like(empty.mask)
  for box in boxes:
    one_by_one |= empty.with_boxes(box[None], sun).mask
  np.testing.assert_array_equal(empty.with_boxes(boxes, sun).mask, one_by_one)
