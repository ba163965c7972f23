"""A PyTorch twin of `gair_jax.models.fusion.pyramid.PyramidFusion` (HEAL's Pyramid Fusion), for timing.

The same layers, shapes and parameter count as the Flax module, written the
way HEAL writes it (NCHW, `torch.nn` layers): ResNeXt bottleneck levels
(1x1 -> BN -> ReLU -> grouped 3x3 carrying the level's stride on its first
block -> BN -> ReLU -> 1x1 -> BN, 1x1 projection shortcut when the stride or
width changes), a 1x1 occupancy head per level, the softmax-over-agents fusion
of the features warped into the ego frame (bilinear `grid_sample` of
`affine_grid(theta)`, zero padding, align_corners=False, as `gair_jax.models.warp`),
then a kernel = stride transposed conv + BN + ReLU per level and the
concatenation. BatchNorm eps / momentum match `gair_jax.models.blocks` and
`gair_jax.models.fusion.pyramid` (PyTorch momentum = 1 - Flax momentum). All agents are valid
(the benchmark's inputs), so the BatchNorms are the plain ones.

Only `benchmarks/bench_train_step.py --twin` imports this module.
"""

from __future__ import annotations

import statistics
import time

import numpy as np
import torch
from torch import nn
import torch.nn.functional as F


class ResNeXtBottleneck(nn.Module):
  """`gair_jax.models.blocks.ResNeXtBottleneck` in NCHW: ``(M, C_in, H, W) -> (M, C, H / s, W / s)``."""

  def __init__(self, in_channels: int, features: int, stride: int, groups: int, width_per_group: int):
    super().__init__()
    width = int(features * width_per_group / 64) * groups
    self.conv1 = nn.Conv2d(in_channels, width, 1, bias=False)
    self.bn1 = nn.BatchNorm2d(width)
    self.conv2 = nn.Conv2d(width, width, 3, stride=stride, padding=1, groups=groups, bias=False)
    self.bn2 = nn.BatchNorm2d(width)
    self.conv3 = nn.Conv2d(width, features, 1, bias=False)
    self.bn3 = nn.BatchNorm2d(features)
    self.downsample = None
    if stride != 1 or in_channels != features:
      self.downsample = nn.Sequential(
        nn.Conv2d(in_channels, features, 1, stride=stride, bias=False), nn.BatchNorm2d(features)
      )

  def forward(self, x):
    y = F.relu(self.bn1(self.conv1(x)))
    y = F.relu(self.bn2(self.conv2(y)))
    y = self.bn3(self.conv3(y))
    shortcut = x if self.downsample is None else self.downsample(x)
    return F.relu(shortcut + y)


def occupancy_weights(warped_score: torch.Tensor) -> torch.Tensor:
  """`fusion.pyramid.occupancy_weights`: softmax over agents (dim 1) of the positive scores, others 0."""
  valid = warped_score > 0
  top = torch.where(valid, warped_score, torch.full_like(warped_score, -torch.inf)).amax(dim=1, keepdim=True)
  top = torch.where(torch.isfinite(top), top, torch.zeros_like(top))
  e = torch.where(valid, torch.exp(torch.where(valid, warped_score, top) - top), torch.zeros_like(warped_score))
  total = e.sum(dim=1, keepdim=True)
  return e / torch.where(total > 0, total, torch.ones_like(total))


def warp_agents(features: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
  """``features (B, N, C, H, W)`` warped by ``theta (B, N, 2, 3)`` (`warp.warp_agents` in NCHW)."""
  b, n, c, h, w = features.shape
  flat = features.reshape(b * n, c, h, w)
  grid = F.affine_grid(theta.reshape(b * n, 2, 3), [b * n, c, h, w], align_corners=False)
  warped = F.grid_sample(flat, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
  return warped.reshape(b, n, c, h, w)


class PyramidFusion(nn.Module):
  """``forward(features (B, N, C, H, W), agent_mask (B, N), theta (B, N, 2, 3))``.

  Returns ``(fused (B, sum(upsample_filters), H / s0, W / s0), occupancy)``,
  occupancy a tuple of ``(B, N, H_l, W_l)`` logits per level in agent frames.
  """

  def __init__(
    self, in_channels: int, layer_nums, strides, filters, groups: int, width_per_group: int, upsample_filters
  ):
    super().__init__()
    self.levels = nn.ModuleList()
    self.occ_heads = nn.ModuleList()
    self.deconvs = nn.ModuleList()
    total_strides = np.cumprod(strides)
    channels = in_channels
    for level, (num, stride, width) in enumerate(zip(layer_nums, strides, filters)):
      blocks = []
      for i in range(num):
        blocks.append(ResNeXtBottleneck(channels, width, stride if i == 0 else 1, groups, width_per_group))
        channels = width
      self.levels.append(nn.Sequential(*blocks))
      self.occ_heads.append(nn.Conv2d(width, 1, 1))
      up = int(total_strides[level] // total_strides[0])
      self.deconvs.append(
        nn.Sequential(
          nn.ConvTranspose2d(width, upsample_filters[level], up, stride=up, bias=False),
          nn.BatchNorm2d(upsample_filters[level], eps=1e-3, momentum=0.01),
          nn.ReLU(),
        )
      )

  def forward(self, features, agent_mask, theta):
    b, n = features.shape[:2]
    x = features.reshape((b * n,) + features.shape[2:])
    valid = agent_mask.reshape(-1).to(features.dtype)
    fused_levels, occupancy = [], []
    for level_blocks, occ_head, deconv in zip(self.levels, self.occ_heads, self.deconvs):
      x = level_blocks(x)
      occ = occ_head(x)
      hl, wl = occ.shape[2:]
      occupancy.append(occ.reshape(b, n, hl, wl))
      score = (torch.sigmoid(occ) + 1e-4) * valid[:, None, None, None]
      stacked = torch.cat([x, score], dim=1).reshape(b, n, -1, hl, wl)
      warped = warp_agents(stacked, theta)
      weights = occupancy_weights(warped[:, :, -1:])
      fused_levels.append(deconv((warped[:, :, :-1] * weights).sum(dim=1)))
    return torch.cat(fused_levels, dim=1), tuple(occupancy)


def twin_loss(fused: torch.Tensor, occupancy) -> torch.Tensor:
  """Mean square of the fused map plus that of every occupancy level (the JAX side's loss)."""
  return fused.square().mean() + sum(o.square().mean() for o in occupancy)


def parameter_count(model: nn.Module) -> int:
  """Trainable parameters (BatchNorm running statistics are buffers, not counted; Flax keeps them apart)."""
  return sum(p.numel() for p in model.parameters())


def _median_time(fn, repeats: int) -> float:
  times = []
  for _ in range(repeats):
    start = time.perf_counter()
    fn()
    times.append(time.perf_counter() - start)
  return statistics.median(times)


def run(
  pyramid: dict, features: np.ndarray, agent_mask: np.ndarray, theta: np.ndarray, steps: int, threads: int
) -> dict:
  """Times one Adam train step and one eval forward of the twin on ``threads`` CPU threads.

  Args:
    pyramid: `model.fusion` of configs/model.py (without `name`) (layer_nums, strides, filters, groups,
      width_per_group, upsample_filters).
    features: ``(B, N, C, H, W)`` float32 BEV features in the agents' frames.
    agent_mask: ``(B, N)`` bool.
    theta: ``(B, N, 2, 3)`` float32 `warp.normalized_affine` of each agent.
    steps: timed repetitions of each (after one warm-up).
    threads: `torch.set_num_threads`.

  Returns:
    Figures: parameter count, output shapes in NHWC order (to compare with Flax),
    median train-step and forward seconds.
  """
  torch.set_num_threads(threads)
  torch.manual_seed(0)
  model = PyramidFusion(features.shape[2], **pyramid)
  optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
  inputs = (torch.from_numpy(features), torch.from_numpy(agent_mask), torch.from_numpy(theta))

  def train_step():
    optimizer.zero_grad(set_to_none=True)
    loss = twin_loss(*model(*inputs))
    loss.backward()
    optimizer.step()

  def forward():
    with torch.inference_mode():
      return model(*inputs)

  model.train()
  train_step()
  step_s = _median_time(train_step, steps)
  model.eval()
  fused, occupancy = forward()
  forward_s = _median_time(forward, steps)
  return {
    "params": parameter_count(model),
    "fused_shape": [fused.shape[0], fused.shape[2], fused.shape[3], fused.shape[1]],
    "occupancy_shapes": [list(o.shape) for o in occupancy],
    "train_step_s": step_s,
    "forward_s": forward_s,
    "threads": torch.get_num_threads(),
    "version": torch.__version__,
  }
