"""Evaluation: decode and NMS (`postprocess`, `iou`), AP (`metrics`), tables and plots (`evaluate`, `plots`).

`python -m gair_jax.evaluate` evaluates a checkpoint on a split.
"""
