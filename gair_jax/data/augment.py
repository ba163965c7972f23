"""HEAL-style camera augmentation: resize, crop and rotate an image and its depth.

Pixel coordinates are continuous with the origin at the top-left corner of the
top-left pixel (the convention of pinhole intrinsics with `cx = W / 2`), so the
raw -> augmented map `p' = post_rot · p + post_trans` is exact for the warped
images. The augmentation is HEAL's `sample_augmentation` / `img_transform`:
resize by a factor, crop `final_dim` (bottom-biased by `bot_pct_lim`, random
horizontal offset), rotate by an angle about the crop's centre; evaluation uses
a fixed resize and a bottom-aligned, horizontally centred crop.
"""

from __future__ import annotations

import dataclasses
import io

import numpy as np
from PIL import Image

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)


@dataclasses.dataclass(frozen=True)
class CameraAugmentation:
  """One camera's augmentation and the pixel map it implies.

  Attributes:
    raw_hw: `(H, W)` of the raw image.
    final_hw: `(H', W')` of the augmented image.
    resize_wh: `(W_r, H_r)` integer size after resizing.
    crop_left_top: `(left, top)` of the crop in the resized image (may be < 0).
    rotate_deg: counter-clockwise rotation about the crop's centre, degrees.
  """

  raw_hw: tuple[int, int]
  final_hw: tuple[int, int]
  resize_wh: tuple[int, int]
  crop_left_top: tuple[int, int]
  rotate_deg: float

  def rotation(self) -> np.ndarray:
    """`(2, 2)` rotation of pixel offsets (HEAL's `get_rot`)."""
    t = np.deg2rad(self.rotate_deg)
    return np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]])

  def pixel_map(self) -> tuple[np.ndarray, np.ndarray]:
    """`(post_rot (3, 3), post_trans (3,))` float32: raw pixel -> augmented pixel."""
    h, w = self.raw_hw
    scale = np.diag([self.resize_wh[0] / w, self.resize_wh[1] / h])
    rot = self.rotation()
    centre = np.array([self.final_hw[1], self.final_hw[0]]) / 2.0
    post_rot = np.eye(3)
    post_rot[:2, :2] = rot @ scale
    post_trans = np.zeros(3)
    post_trans[:2] = rot @ (-np.asarray(self.crop_left_top, np.float64) - centre) + centre
    return post_rot.astype(np.float32), post_trans.astype(np.float32)


def sample_augmentation(
  raw_hw, final_hw, *, resize_lim, bot_pct_lim, rot_lim, rng: np.random.Generator | None
) -> CameraAugmentation:
  """Draws one camera's augmentation; `rng=None` gives HEAL's deterministic eval transform."""
  h, w = (int(v) for v in raw_hw)
  fh, fw = (int(v) for v in final_hw)
  if rng is None:
    resize = max(fh / h, fw / w)
    bot_pct, rotate = float(np.mean(bot_pct_lim)), 0.0
  else:
    resize = rng.uniform(*resize_lim)
    bot_pct, rotate = rng.uniform(*bot_pct_lim), rng.uniform(*rot_lim)
  new_w, new_h = int(w * resize), int(h * resize)
  top = int((1.0 - bot_pct) * new_h) - fh
  if rng is None:
    left = int(max(0, new_w - fw) / 2)
  else:
    left = int(rng.uniform(0, max(0, new_w - fw)))
  return CameraAugmentation((h, w), (fh, fw), (new_w, new_h), (left, top), float(rotate))


def decode_image(value) -> Image.Image:
  """An RGB image from PNG bytes or a `(H, W, 3)` uint8 array."""
  if isinstance(value, (bytes, bytearray, memoryview)):
    return Image.open(io.BytesIO(value)).convert("RGB")
  return Image.fromarray(np.asarray(value, np.uint8), "RGB")


def decode_depth(value) -> np.ndarray:
  """Depth `(H, W)` float32 metres (0 = no return) from PNG bytes or a `(H, W[, 1])` uint16 array in cm."""
  if isinstance(value, (bytes, bytearray, memoryview)):
    value = np.asarray(Image.open(io.BytesIO(value)))
  value = np.asarray(value)
  if value.ndim == 3:
    value = value[..., 0]
  return value.astype(np.float32) * 0.01


def augment_image(image: Image.Image, aug: CameraAugmentation) -> np.ndarray:
  """Warped, ImageNet-normalised image `(H', W', 3)` float32; pixels from outside the raw image are black."""
  resized = image.resize(aug.resize_wh, Image.BILINEAR)
  # Output pixel q maps back to resized pixel R^T (q - c) + c + crop.
  inv = aug.rotation().T
  centre = np.array([aug.final_hw[1], aug.final_hw[0]]) / 2.0
  offset = centre + np.asarray(aug.crop_left_top, np.float64) - inv @ centre
  coeffs = (inv[0, 0], inv[0, 1], offset[0], inv[1, 0], inv[1, 1], offset[1])
  warped = resized.transform((aug.final_hw[1], aug.final_hw[0]), Image.AFFINE, coeffs, Image.BILINEAR)
  pixels = np.asarray(warped, np.float32) * np.float32(1 / 255)
  return (pixels - IMAGENET_MEAN) / IMAGENET_STD


def augment_depth(depth_m: np.ndarray, aug: CameraAugmentation) -> np.ndarray:
  """Depth `(H', W')` float32 metres under the same warp, nearest neighbour, 0 outside the raw image."""
  post_rot, post_trans = aug.pixel_map()
  inv = np.linalg.inv(post_rot[:2, :2].astype(np.float64))
  fh, fw = aug.final_hw
  cols, rows = np.meshgrid(np.arange(fw) + 0.5 - post_trans[0], np.arange(fh) + 0.5 - post_trans[1])
  src_x = np.floor(inv[0, 0] * cols + inv[0, 1] * rows).astype(np.int64)
  src_y = np.floor(inv[1, 0] * cols + inv[1, 1] * rows).astype(np.int64)
  h, w = depth_m.shape
  valid = (src_x >= 0) & (src_x < w) & (src_y >= 0) & (src_y < h)
  out = np.zeros((fh, fw), np.float32)
  out[valid] = depth_m[src_y[valid], src_x[valid]]
  return out
