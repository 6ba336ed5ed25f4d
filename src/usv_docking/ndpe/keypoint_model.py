"""The keypoint network: a fisheye frame in, one heatmap and a sub-cell offset per dock keypoint out.

A small fully convolutional encoder with a feature-pyramid decoder back to
stride 4 (CenterNet-style heads)::

    image (1, H, W)  H x W = 400 x 424 (the 848 x 800 frame at half size)
      stem   conv s2 16, conv s2 32                   stride 4   C1
      stage  conv s2 64, conv 64                      stride 8   C2
      stage  conv s2 96, conv 96                      stride 16  C3
      stage  conv s2 128, conv 128, conv 128 (dil 2)  stride 32  C4
      top-down: P3 = lat(C3) + up(C4), P2 = lat(C2) + up(P3), P1 = lat(C1) + up(P2)
      heads on P1:  heat (K channels, logits), offset (2K channels, cells)

Every convolution is 3x3 + batch norm + ReLU (folded by ``torch.jit.freeze`` at
rollout). The heat target is a Gaussian bump per visible keypoint; the loss is
CenterNet's penalty-reduced focal loss plus an L1 on the offsets at the true
cells. :func:`decode` turns the outputs into keypoint pixels and peak scores.

torch only; no rospy, nothing from the simulator.
"""

from __future__ import annotations

from typing import Tuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

__all__ = ["KeypointNet", "STRIDE", "INPUT_MEAN", "INPUT_STD", "heat_targets", "keypoint_loss", "decode"]

#: Output stride of the heads relative to the network's input.
STRIDE = 4
#: Input normalisation: (v / 255 - INPUT_MEAN) / INPUT_STD (stored in every checkpoint's ``input``).
INPUT_MEAN = 0.45
INPUT_STD = 0.25


def _conv(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, padding=dilation, dilation=dilation, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class KeypointNet(nn.Module):
    """Heatmaps and offsets for ``num_keypoints`` keypoints at stride 4 (see the module docstring)."""

    def __init__(self, num_keypoints: int, width: int = 32):
        super().__init__()
        w = int(width)
        self.num_keypoints = int(num_keypoints)
        self.width = w
        self.c1 = nn.Sequential(_conv(1, w // 2, 2), _conv(w // 2, w, 2))
        self.c2 = nn.Sequential(_conv(w, 2 * w, 2), _conv(2 * w, 2 * w))
        self.c3 = nn.Sequential(_conv(2 * w, 3 * w, 2), _conv(3 * w, 3 * w))
        self.c4 = nn.Sequential(_conv(3 * w, 4 * w, 2), _conv(4 * w, 4 * w), _conv(4 * w, 4 * w, dilation=2))
        d = 2 * w
        self.l4 = nn.Conv2d(4 * w, d, 1)
        self.l3 = nn.Conv2d(3 * w, d, 1)
        self.l2 = nn.Conv2d(2 * w, d, 1)
        self.l1 = nn.Conv2d(w, d, 1)
        self.s3 = _conv(d, d)
        self.s2 = _conv(d, d)
        self.s1 = _conv(d, w)
        self.heat = nn.Conv2d(w, self.num_keypoints, 1)
        self.offset = nn.Conv2d(w, 2 * self.num_keypoints, 1)
        nn.init.constant_(self.heat.bias, -4.0)  # CenterNet's prior: almost every cell is background
        nn.init.zeros_(self.offset.weight)
        nn.init.zeros_(self.offset.bias)

    def forward(self, x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        c1 = self.c1(x)
        c2 = self.c2(c1)
        c3 = self.c3(c2)
        c4 = self.c4(c3)
        p = self.l4(c4)
        p = self.s3(self.l3(c3) + F.interpolate(p, size=c3.shape[-2:], mode="nearest"))
        p = self.s2(self.l2(c2) + F.interpolate(p, size=c2.shape[-2:], mode="nearest"))
        p = self.s1(self.l1(c1) + F.interpolate(p, size=c1.shape[-2:], mode="nearest"))
        return self.heat(p), self.offset(p)


def heat_targets(keypoints: np.ndarray, visible: np.ndarray, out_hw: Tuple[int, int], sigma: float = 1.0
                 ) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Targets for one batch.

    :param keypoints: (B, K, 2) pixel positions in the network's input image.
    :param visible: (B, K) bool.
    :returns: ``heat`` (B, K, h, w) float32 Gaussian bumps (peak 1 at the true cell),
        ``index`` (B, K) int64 flat cell index, ``offset`` (B, K, 2) float32 sub-cell
        offset in cells, ``mask`` (B, K) float32 (1 where visible and on the grid).
    """
    B, K, _ = keypoints.shape
    h, w = out_hw
    # Cell c covers input pixels c*S .. c*S+S-1; its centre is at c*S + (S-1)/2.
    g = (keypoints - (STRIDE - 1) / 2.0) / STRIDE
    cell = np.floor(g + 0.5).astype(np.int64)
    inside = visible & (cell[..., 0] >= 0) & (cell[..., 0] < w) & (cell[..., 1] >= 0) & (cell[..., 1] < h)
    cell = np.clip(cell, 0, [w - 1, h - 1])
    offset = (g - cell).astype(np.float32)
    ys = np.arange(h, dtype=np.float32)[None, None, :, None]
    xs = np.arange(w, dtype=np.float32)[None, None, None, :]
    gx, gy = g[..., 0][..., None, None], g[..., 1][..., None, None]
    heat = np.exp(-((xs - gx) ** 2 + (ys - gy) ** 2) / (2.0 * sigma * sigma)).astype(np.float32)
    heat[np.arange(B)[:, None], np.arange(K)[None, :], cell[..., 1], cell[..., 0]] = 1.0
    heat *= inside[..., None, None]
    index = cell[..., 1] * w + cell[..., 0]
    return heat, index, offset, inside.astype(np.float32)


def keypoint_loss(heat_logits: torch.Tensor, offset: torch.Tensor, heat_t: torch.Tensor, index: torch.Tensor,
                  offset_t: torch.Tensor, mask: torch.Tensor, offset_weight: float = 1.0
                  ) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """CenterNet focal loss on the heatmaps + L1 on the offsets at the true cells: (total, focal, offset)."""
    B, K, h, w = heat_logits.shape
    p = torch.sigmoid(heat_logits).clamp(1e-4, 1 - 1e-4)
    pos = heat_t.eq(1.0).float()
    neg = 1.0 - pos
    pos_loss = -(torch.log(p) * (1 - p) ** 2 * pos).sum()
    neg_loss = -(torch.log(1 - p) * p ** 2 * (1 - heat_t) ** 4 * neg).sum()
    n_pos = pos.sum().clamp(min=1.0)
    focal = (pos_loss + neg_loss) / n_pos
    off = offset.view(B, K, 2, h * w)
    idx = index.view(B, K, 1, 1).expand(B, K, 2, 1)
    pred = off.gather(3, idx).squeeze(3)  # (B, K, 2)
    l1 = (torch.abs(pred - offset_t).sum(-1) * mask).sum() / mask.sum().clamp(min=1.0)
    return focal + offset_weight * l1, focal, l1


def decode(heat_logits: torch.Tensor, offset: torch.Tensor) -> Tuple[np.ndarray, np.ndarray]:
    """Keypoint pixels (B, K, 2) in the network's input image and their peak scores (B, K) in [0, 1]."""
    B, K, h, w = heat_logits.shape
    flat = heat_logits.reshape(B, K, h * w)
    score, idx = flat.max(dim=2)
    off = offset.reshape(B, K, 2, h * w)
    o = off.gather(3, idx.view(B, K, 1, 1).expand(B, K, 2, 1)).squeeze(3)
    cx = (idx % w).float() + o[..., 0]
    cy = torch.div(idx, w, rounding_mode="floor").float() + o[..., 1]
    px = torch.stack([cx, cy], dim=-1) * STRIDE + (STRIDE - 1) / 2.0
    return px.float().cpu().numpy(), torch.sigmoid(score).float().cpu().numpy()
