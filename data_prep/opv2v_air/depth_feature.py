"""`DepthImage`: a uint16 PNG image feature that decodes without OpenCV.

TFDS's own `Image(dtype=np.uint16)` encodes fine from PIL images but, without
OpenCV (not installed here), refuses to decode them ("PIL does not handle
uint16 images"). This subclass only replaces the NumPy decoding with PIL's
16-bit grey reader. TFDS re-imports it by its module path when it reads the
dataset's `features.json`, so plain `tfds.data_source(...)` works wherever
`data_prep` is importable.
"""

from __future__ import annotations

import io

import numpy as np
import PIL.Image
import tensorflow_datasets as tfds


class DepthImage(tfds.features.Image):
  """Single-channel uint16 PNG image; encode from a PIL `I;16` image.

  Decodes to `(H, W, 1)` uint16.
  """

  def decode_example_np(self, example: bytes) -> np.ndarray:
    with PIL.Image.open(io.BytesIO(example)) as image:
      return np.asarray(image, dtype=np.uint16)[..., None]
