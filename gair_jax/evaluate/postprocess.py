"""Detection head outputs -> final boxes: decode, score filter, NMS, range filter.

HEAL / OpenCOOD's post-processing (``voxel_postprocessor.post_process``), in
``jax.numpy`` with fixed sizes so one compiled function serves every batch:

1. decode the anchor residuals (``models.anchors.decode_boxes``), score =
   sigmoid of the class logit;
2. keep boxes with score > ``score_threshold`` whose axis-aligned BEV extent is
   below ``max_extent`` in x and y and whose bottom and top lie in the z range;
3. greedy rotated NMS (BEV IoU > ``nms_threshold`` suppresses) over the
   ``top_k`` best survivors, at most ``max_detections`` kept;
4. drop kept boxes whose centre lies outside the x/y range. HEAL clips with
   all corners inside ``gt_range``; the centre rule here is the one the
   ground truth is selected by (``gair_jax.data.labels.in_range``), so a
   border box counts the same on both sides.

All boxes are ``(x, y, z, l, w, h, yaw)`` in the ego frame.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from gair_jax.evaluate import iou
from gair_jax.models import anchors as anchors_lib


@dataclasses.dataclass(frozen=True)
class PostprocessSettings:
  """Static post-processing settings (hashable, so they can be a jit static arg).

  Attributes:
    score_threshold: keep boxes with sigmoid score strictly above it.
    nms_threshold: BEV IoU above which a higher-scoring box suppresses another.
    max_extent: boxes whose axis-aligned x or y extent reaches it (m) are dropped.
    detection_range: ``(x_min, y_min, z_min, x_max, y_max, z_max)`` in the ego
      frame (m); boxes must lie inside it.
    top_k: number of best-scoring candidates that enter NMS.
    max_detections: static number of output slots per sample.
  """

  score_threshold: float
  nms_threshold: float
  max_extent: float
  detection_range: tuple[float, float, float, float, float, float]
  top_k: int
  max_detections: int


def settings_from_config(config) -> PostprocessSettings:
  """Reads ``config.eval.*`` and ``config.lidar_range`` into settings."""
  return settings_from_fields(config.eval, config.lidar_range)


def settings_from_fields(fields, lidar_range) -> PostprocessSettings:
  """Settings from a config section with ``score_threshold``, ``nms_threshold``, ``max_extent``,
  ``pre_nms_top_k`` and ``max_detections`` (``config.eval``, or training's ``config.train.eval_postprocess``)."""
  return PostprocessSettings(
    score_threshold=float(fields.score_threshold),
    nms_threshold=float(fields.nms_threshold),
    max_extent=float(fields.max_extent),
    detection_range=tuple(float(v) for v in lidar_range),
    top_k=int(fields.pre_nms_top_k),
    max_detections=int(fields.max_detections),
  )


def _bev_extents(boxes):
  """Axis-aligned x and y extents ``(..., 2)`` of rotated ``(..., 7)`` boxes."""
  cos, sin = jnp.abs(jnp.cos(boxes[..., 6])), jnp.abs(jnp.sin(boxes[..., 6]))
  length, width = boxes[..., 3], boxes[..., 4]
  return jnp.stack([length * cos + width * sin, length * sin + width * cos], axis=-1)


def _centre_in_bev_range(boxes, detection_range):
  """``(...)`` True where the box centre's x and y lie in the range, bounds included."""
  x_min, y_min, _, x_max, y_max, _ = detection_range
  return (boxes[..., 0] >= x_min) & (boxes[..., 0] <= x_max) & (boxes[..., 1] >= y_min) & (boxes[..., 1] <= y_max)


def _postprocess_sample(cls_logits, reg, dir_logits, anchors, settings):
  """One sample: ``(Hf, Wf, A)``, ``(Hf, Wf, A, 7)``, ``(Hf, Wf, A, 2)`` -> fixed-size detections."""
  boxes = anchors_lib.decode_boxes(reg, anchors, dir_logits).reshape(-1, 7)
  scores = jax.nn.sigmoid(cls_logits).reshape(-1)
  extents = _bev_extents(boxes)
  _, _, z_min, _, _, z_max = settings.detection_range
  plausible = (
    (scores > settings.score_threshold)
    & jnp.all(extents < settings.max_extent, axis=-1)
    & (boxes[:, 2] - 0.5 * boxes[:, 5] >= z_min)
    & (boxes[:, 2] + 0.5 * boxes[:, 5] <= z_max)
  )
  candidate_scores = jnp.where(plausible, scores, -jnp.inf)
  keep, valid = iou.rotated_nms(
    boxes, candidate_scores, settings.nms_threshold, max_output=settings.max_detections, top_k=settings.top_k
  )
  kept_boxes = boxes[keep]
  valid = valid & _centre_in_bev_range(kept_boxes, settings.detection_range)
  return {
    "boxes": jnp.where(valid[:, None], kept_boxes, 0.0),
    "scores": jnp.where(valid, scores[keep], 0.0),
    "mask": valid,
  }


@functools.partial(jax.jit, static_argnames=("settings",))
def postprocess(outputs, anchors, settings: PostprocessSettings):
  """Final detections of a batch of model outputs.

  Args:
    outputs: the model's output dict (``docs/model_interface.md``); uses
      ``cls_logits (B, Hf, Wf, A)``, ``reg (B, Hf, Wf, A, 7)`` and
      ``dir_logits (B, Hf, Wf, A, 2)``.
    anchors: ``(Hf, Wf, A, 7)`` anchor boxes in the ego frame
      (``models.anchors.make_anchors``).
    settings: static ``PostprocessSettings``.

  Returns:
    Dict with ``boxes (B, K, 7)`` (ego frame), ``scores (B, K)`` and
    ``mask (B, K)`` bool, ``K = settings.max_detections``; valid detections
    come first in descending score order, padding is zeros with mask False.
  """
  return jax.vmap(_postprocess_sample, in_axes=(0, 0, 0, None, None))(
    outputs["cls_logits"], outputs["reg"], outputs["dir_logits"], anchors, settings
  )
