"""Evaluation: decode and NMS (`postprocess`, `iou`), AP (`metrics`), tables and plots (`evaluate`, `plots`).

`matches` keeps every detection's match and every label's visibility (an evaluation's `matches.npz`);
`bootstrap` turns them into scenario-bootstrap intervals and paired differences between methods
(docs/evaluation.md). `python -m gair_jax.evaluate` evaluates a checkpoint on a split.
"""
