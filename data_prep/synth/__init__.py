"""Synthetic ground-air scene generator writing the OPV2V layout (docs/synthetic_scenes.md).

`generate(preset, out_dir, seed)` builds towns with traffic, connected
vehicles and UAVs, ray-casts their cameras and writes the folders described in
docs/data_format.md §1.
"""

from data_prep.synth.generator import generate
from data_prep.synth.presets import get_config
from data_prep.synth.presets import PRESETS
from data_prep.synth.presets import SynthConfig

__all__ = ["generate", "PRESETS", "SynthConfig", "get_config"]
