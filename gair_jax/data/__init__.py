"""Input pipeline: TFDS `opv2v_air` examples -> padded, augmented model batches (NumPy).

See `pipeline.py` for the public entry points and docs/data_format.md §3 for the batch fields;
`synthetic.py` makes batches of the same fields with no dataset (`data.source = 'synthetic'`).
"""

from gair_jax.data.pipeline import dataset_from_source
from gair_jax.data.pipeline import iterate
from gair_jax.data.pipeline import make_dataset
from gair_jax.data.pipeline import open_split

__all__ = ["dataset_from_source", "iterate", "make_dataset", "open_split"]
