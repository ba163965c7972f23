"""Speed of gair_jax.evaluate.iou (jitted jnp) against Shapely's vectorised API, same boxes, same run.

Run: python benchmarks/bench_iou.py [--pairs 10000] [--side 500] [--repeats 5]

Times BEV and 3D IoU for ``--pairs`` elementwise pairs and a ``--side`` x
``--side`` pairwise matrix. The jnp functions are compiled and warmed up
first and each time is the best of ``--repeats`` runs (``block_until_ready``
included). The Shapely reference goes from the same float32 boxes to IoU:
corners (NumPy), ``shapely.polygons``, ``shapely.intersection``,
``shapely.area``, then the union and (3D) the z overlap in NumPy. Prints each
time, the ratio shapely / jnp, and the largest IoU difference between the two.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np
import shapely

from gair_jax import geometry
from gair_jax.evaluate import iou

_WIDTHS = (4, 12, 8, 9, 11, 12, 11)  # columns of the printed table


def random_boxes(rng, count):
  """``(count, 7)`` float32 boxes of car-like sizes in a 20 m square, so many overlap."""
  return np.stack(
    [
      rng.uniform(-10, 10, count),
      rng.uniform(-10, 10, count),
      rng.uniform(-1, 1, count),
      rng.uniform(3.5, 5.0, count),
      rng.uniform(1.6, 2.2, count),
      rng.uniform(1.4, 1.8, count),
      rng.uniform(-np.pi, np.pi, count),
    ],
    axis=1,
  ).astype(np.float32)


def shapely_iou(boxes_a, boxes_b, mode):
  """Shapely IoU of broadcastable ``(..., 7)`` box arrays (``mode`` 'bev' or '3d')."""
  boxes_a, boxes_b = np.asarray(boxes_a, np.float64), np.asarray(boxes_b, np.float64)
  poly_a = shapely.polygons(geometry.box_corners(boxes_a)[..., :4, :2])
  poly_b = shapely.polygons(geometry.box_corners(boxes_b)[..., :4, :2])
  inter = shapely.area(shapely.intersection(poly_a, poly_b))
  area_a, area_b = boxes_a[..., 3] * boxes_a[..., 4], boxes_b[..., 3] * boxes_b[..., 4]
  if mode == "bev":
    return inter / (area_a + area_b - inter)
  top = np.minimum(boxes_a[..., 2] + boxes_a[..., 5] / 2, boxes_b[..., 2] + boxes_b[..., 5] / 2)
  bottom = np.maximum(boxes_a[..., 2] - boxes_a[..., 5] / 2, boxes_b[..., 2] - boxes_b[..., 5] / 2)
  inter = inter * np.maximum(top - bottom, 0.0)
  return inter / (area_a * boxes_a[..., 5] + area_b * boxes_b[..., 5] - inter)


def best_time(fn, repeats):
  """Best wall time (s) of ``repeats`` calls of ``fn`` and its last result."""
  best, result = np.inf, None
  for _ in range(repeats):
    start = time.perf_counter()
    result = jax.block_until_ready(fn())
    best = min(best, time.perf_counter() - start)
  return best, result


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--pairs", type=int, default=10_000)
  parser.add_argument("--side", type=int, default=500)
  parser.add_argument("--repeats", type=int, default=5)
  args = parser.parse_args()

  rng = np.random.default_rng(0)
  pairs_a, pairs_b = random_boxes(rng, args.pairs), random_boxes(rng, args.pairs)
  side_a, side_b = random_boxes(rng, args.side), random_boxes(rng, args.side)
  cases = [
    ("bev", "elementwise", iou.bev_iou_elementwise, pairs_a, pairs_b),
    ("3d", "elementwise", iou.iou3d_elementwise, pairs_a, pairs_b),
    ("bev", "pairwise", iou.bev_iou, side_a, side_b),
    ("3d", "pairwise", iou.iou3d, side_a, side_b),
  ]
  print(
    f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}, "
    f"shapely {shapely.__version__}; best of {args.repeats}"
  )
  header = ("iou", "layout", "pairs", "jnp ms", "shapely ms", "shapely/jnp", "max |diff|")
  print(" ".join(f"{name:>{width}}" for name, width in zip(header, _WIDTHS)))
  for mode, layout, fn, boxes_a, boxes_b in cases:
    device_a, device_b = jax.device_put(boxes_a), jax.device_put(boxes_b)
    jax.block_until_ready(fn(device_a, device_b))  # compile and warm up
    jnp_time, jnp_result = best_time(lambda fn=fn, a=device_a, b=device_b: fn(a, b), args.repeats)
    if layout == "pairwise":
      ref_a, ref_b = boxes_a[:, None, :], boxes_b[None, :, :]
    else:
      ref_a, ref_b = boxes_a, boxes_b
    shapely_time, shapely_result = best_time(lambda a=ref_a, b=ref_b, m=mode: shapely_iou(a, b, m), args.repeats)
    num_pairs = int(np.prod(shapely_result.shape))
    diff = float(np.max(np.abs(np.asarray(jnp_result, np.float64) - shapely_result)))
    row = (
      mode,
      layout,
      num_pairs,
      f"{jnp_time * 1e3:.2f}",
      f"{shapely_time * 1e3:.2f}",
      f"{shapely_time / jnp_time:.1f}",
      f"{diff:.2e}",
    )
    print(" ".join(f"{value:>{width}}" for value, width in zip(row, _WIDTHS)))


if __name__ == "__main__":
  main()
