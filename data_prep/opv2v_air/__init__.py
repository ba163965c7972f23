"""TFDS builder `opv2v_air` (array_record shards); see docs/data_format.md §2.

Build with `python -m data_prep.build --raw RAW --data_dir TFDS_DIR`.
"""

from data_prep.opv2v_air.builder import FEATURES
from data_prep.opv2v_air.builder import Opv2vAir
from data_prep.opv2v_air.builder import to_example

__all__ = ["FEATURES", "Opv2vAir", "to_example"]
