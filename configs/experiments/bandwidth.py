r"""Where2comm's bandwidth: its Table II model tested at several send thresholds, AP against the bytes it sends.

  python -m gair_jax.experiments bandwidth --workdir runs/experiments [--config configs/experiments/bandwidth.py[:tiny]]

The Table II config (`configs/experiments/table2.py`; Where2comm, the one method that selects what it
sends, is trained through `Table2` where it is missing, so a workdir where `table2` ran trains nothing; the
other methods' recorded rows are the whole-map reference points) plus the sweep: the thresholds on the smoothed
confidence above which a collaborator sends a cell (`eval.send_threshold`), each evaluated with 3 V + 2 U
on the Table II test frames. One trained model: the threshold is a test-time setting, as Where2comm's
bandwidth-accuracy curves vary it.
"""

from __future__ import annotations

import ml_collections

from configs.experiments import table2 as table2_config


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
  """`arg` is the variant: `small` (default) or `tiny` (CI: two thresholds, Table II's 2 frames)."""
  variant = arg or "small"
  c = table2_config.get_config(variant)
  # Send thresholds on the Gaussian-smoothed max-over-anchors confidence (at most about 0.98, the kernel's
  # sum). 0.01 is HEAL's, the one Table II's model was trained and tested with. The `small` model sends
  # nothing above 0.2 (a first sweep, 0.01-0.7), so the grid is dense below it; 0.5 is the ego-only end.
  c.thresholds = (0.01, 0.02, 0.03, 0.05, 0.07, 0.1, 0.15, 0.2, 0.5)
  if variant == "tiny":
    c.thresholds = (0.01, 0.5)
  return c
