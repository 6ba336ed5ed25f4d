"""The keypoint network's targets, decoding and loss: bumps on the right cells, decode inverts them, it learns."""

from __future__ import annotations

import numpy as np
import torch

from usv_docking.ndpe.keypoint_model import STRIDE, KeypointNet, decode, heat_targets, keypoint_loss


def test_targets_peak_on_the_keypoints_cell_and_decode_recovers_the_pixel():
    kp = np.array([[[41.3, 17.9], [3.0, 5.0], [-20.0, 8.0]]], np.float32)
    vis = np.array([[True, True, True]])
    heat, index, offset, mask = heat_targets(kp, vis, (16, 20))
    assert heat.shape == (1, 3, 16, 20)
    assert mask.tolist() == [[1.0, 1.0, 0.0]]  # off the grid: no target
    assert heat[0, 2].max() == 0.0
    r, c = divmod(int(index[0, 0]), 20)
    assert heat[0, 0, r, c] == 1.0 and (heat[0, 0] == 1.0).sum() == 1
    # Logits that peak where the targets do, offsets as the targets say: decode gives the pixels back.
    logits = torch.from_numpy(np.log(heat + 1e-6) - np.log(1.0 - heat + 1e-6))
    off = np.zeros((1, 6, 16, 20), np.float32)
    for k in range(2):
        rr, cc = divmod(int(index[0, k]), 20)
        off[0, 2 * k:2 * k + 2, rr, cc] = offset[0, k]
    px, score = decode(logits, torch.from_numpy(off))
    np.testing.assert_allclose(px[0, :2], kp[0, :2], atol=1e-4)
    assert score[0, 0] > 0.99


def test_network_shapes_at_stride_four():
    net = KeypointNet(16, 8).eval()
    with torch.no_grad():
        h, o = net(torch.zeros(2, 1, 96, 128))
    assert h.shape == (2, 16, 96 // STRIDE, 128 // STRIDE) and o.shape == (2, 32, 24, 32)


def test_a_tiny_net_learns_a_bright_square():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    net = KeypointNet(1, 8)
    opt = torch.optim.Adam(net.parameters(), 3e-3)
    first = last = None
    for _ in range(120):
        x = np.zeros((8, 64, 64), np.float32)
        kp = np.zeros((8, 1, 2), np.float32)
        for b in range(8):
            u, v = rng.uniform(10, 54, 2)
            x[b, int(v) - 3:int(v) + 3, int(u) - 3:int(u) + 3] = 1.0
            kp[b, 0] = [int(u) - 0.5, int(v) - 0.5]  # the square's centre
        heat, index, offset, mask = heat_targets(kp, np.ones((8, 1), bool), (16, 16))
        h, o = net(torch.from_numpy(x)[:, None])
        loss, _, _ = keypoint_loss(h, o, torch.from_numpy(heat), torch.from_numpy(index),
                                   torch.from_numpy(offset), torch.from_numpy(mask))
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = float(loss.detach()) if first is None else first
        last = float(loss.detach())
    assert last < 0.3 * first
    net.eval()
    with torch.no_grad():
        px, _ = decode(*net(torch.from_numpy(x)[:, None]))
    assert np.median(np.abs(px - kp)) < 2.0
