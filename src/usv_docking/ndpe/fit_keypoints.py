"""Training the keypoint estimator on labelled frames: crops, augmentation, focal loss, resumable.

``ndpe_train_keypoints`` (:func:`main`) reads the ``.npz`` frame sets that
``ndpe_keypoint_data`` writes (images at half size, keypoints, visibility;
:mod:`usv_docking.sim.keypoint_data`), and trains a
:class:`~usv_docking.ndpe.keypoint_model.KeypointNet`:

* **crops** of ``crop`` pixels (default 288 x 320 of the 400 x 424 frame), 70 %
  placed around the dock, 30 % anywhere: the network is fully convolutional, so
  it trains on crops and runs on the whole frame, 1.8x cheaper per step;
* **augmentation**: a horizontal mirror (the keypoints swap sides: the dock is
  symmetric about its axis), gain, gamma, noise and blur;
* AdamW with a one-cycle schedule over a fixed number of steps, which
  ``--minutes`` sizes from the measured speed of the first steps;
* a checkpoint every ``--save-every`` steps with the optimiser, the schedule
  and the random state (``--resume`` continues where it stopped), a tqdm bar,
  and the loss curve as a PNG beside the output.

The result is an estimator checkpoint (:mod:`usv_docking.ndpe.keypoint_estimator`),
after the covariance scale is calibrated on the development frames.
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Dict, List, Optional, Sequence

import cv2
import numpy as np
import torch

from usv_docking.dataset.keypoint_frames import load_frames
from usv_docking.dock_model import DockModel, load_dock_model
from usv_docking.ndpe.checkpoint import read_checkpoint_file, save_checkpoint
from usv_docking.ndpe.keypoint_model import INPUT_MEAN, INPUT_STD, STRIDE, KeypointNet, heat_targets, keypoint_loss

__all__ = ["load_frames", "mirror_permutation", "Batcher", "train", "main"]


def mirror_permutation(dock: DockModel) -> np.ndarray:
    """Index of each keypoint's mirror image about the dock's x axis (y -> -y)."""
    kp = dock.keypoints()
    m = kp * np.array([1.0, -1.0, 1.0])
    d = np.linalg.norm(kp[None, :, :] - m[:, None, :], axis=2)
    perm = d.argmin(axis=1)
    if not np.allclose(kp[perm], m, atol=1e-6):
        raise ValueError("the dock model is not symmetric about its x axis: no mirror augmentation")
    return perm


class Batcher:
    """Draws augmented training batches (numpy): crops, mirror, photometric changes, targets."""

    def __init__(self, frames: Dict[str, np.ndarray], perm: Optional[np.ndarray], crop=(288, 320),
                 sigma: float = 1.0, seed: int = 0):
        self.f = frames
        self.perm = perm
        self.crop = tuple(int(c) for c in crop)
        self.sigma = float(sigma)
        self.rng = np.random.default_rng(seed)
        self.n = len(frames["image"])

    def batch(self, size: int):
        rng = self.rng
        H, W = self.f["image"].shape[1:]
        ch, cw = self.crop
        idx = rng.integers(0, self.n, size)
        imgs = np.empty((size, ch, cw), np.uint8)
        kps = np.empty((size,) + self.f["keypoints"].shape[1:], np.float32)
        vis = np.empty((size,) + self.f["visible"].shape[1:], bool)
        for b, i in enumerate(idx):
            img = self.f["image"][i]
            kp = self.f["keypoints"][i].copy()
            v = self.f["visible"][i].copy()
            if self.perm is not None and rng.uniform() < 0.5:
                img = img[:, ::-1]
                kp[:, 0] = W - 1 - kp[:, 0]
                kp, v = kp[self.perm], v[self.perm]
            if v.any() and rng.uniform() < 0.7:
                c = kp[v].mean(axis=0)
                x0 = int(np.clip(c[0] - cw / 2 + rng.uniform(-cw / 3, cw / 3), 0, W - cw))
                y0 = int(np.clip(c[1] - ch / 2 + rng.uniform(-ch / 3, ch / 3), 0, H - ch))
            else:
                x0, y0 = int(rng.integers(0, W - cw + 1)), int(rng.integers(0, H - ch + 1))
            x0 -= x0 % STRIDE  # keep the output grid aligned with the full frame's
            y0 -= y0 % STRIDE
            imgs[b] = img[y0:y0 + ch, x0:x0 + cw]
            kps[b] = kp - [x0, y0]
            vis[b] = v & (kps[b, :, 0] >= 0) & (kps[b, :, 0] < cw) & (kps[b, :, 1] >= 0) & (kps[b, :, 1] < ch)
        x = imgs.astype(np.float32) / 255.0
        gain = rng.uniform(0.6, 1.5, (size, 1, 1))
        gamma = rng.uniform(0.7, 1.4, (size, 1, 1))
        x = np.clip(x, 0, 1) ** gamma * gain
        blur = rng.uniform(size=size) < 0.25
        for b in np.nonzero(blur)[0]:
            x[b] = cv2.GaussianBlur(x[b], (0, 0), rng.uniform(0.5, 1.5))
        x = x + rng.normal(0, 1, x.shape).astype(np.float32) * rng.uniform(0, 0.03, (size, 1, 1)).astype(np.float32)
        x = np.clip(x, 0, 1).astype(np.float32)
        heat, index, offset, mask = heat_targets(kps, vis, (ch // STRIDE, cw // STRIDE), self.sigma)
        return x, heat, index, offset, mask


def to_input(x: np.ndarray) -> torch.Tensor:
    """(B, H, W) float in [0, 1] -> the network's (B, 1, H, W) input, channels-last."""
    t = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)).unsqueeze(1)
    return ((t - INPUT_MEAN) / INPUT_STD).contiguous(memory_format=torch.channels_last)


def _plot_curve(history: List[Dict[str, float]], path: str) -> None:
    import matplotlib  # heavy optional import: only when a run ends

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not history:
        return
    s = [h["step"] for h in history]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(s, [h["loss"] for h in history], label="total")
    ax.plot(s, [h["focal"] for h in history], label="heatmap focal")
    ax.plot(s, [h["offset"] for h in history], label="offset L1 [cells]")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("training loss (mean over 50 steps)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def train(frames: Dict[str, np.ndarray], out: str, dock: DockModel, steps: Optional[int] = None,
          minutes: Optional[float] = None, batch: int = 16, lr: float = 3e-3, width: int = 24,
          crop=(288, 320), seed: int = 0, resume: bool = False, save_every: int = 200,
          threads: Optional[int] = None, progress: bool = True) -> Dict:
    """Train; returns the final state (also saved at ``out`` + ``.train.pt``)."""
    from tqdm import tqdm  # heavy optional import, only for the progress bar

    if threads:
        torch.set_num_threads(int(threads))
    torch.manual_seed(seed)
    K = len(dock.keypoints())
    state_path = out + ".train.pt"
    net = KeypointNet(K, width).to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    batcher = Batcher(frames, mirror_permutation(dock), crop, seed=seed)
    step, history, total, st = 0, [], steps, None
    if resume and os.path.exists(state_path):
        st = read_checkpoint_file(state_path)
        net.load_state_dict(st["model_state"])
        opt.load_state_dict(st["optimizer_state"])
        step, history, total = int(st["step"]), list(st["history"]), int(st["total_steps"])
        batcher.rng = np.random.default_rng([seed, step])
    if total is None:  # size the run from the speed of a few steps
        t0 = time.perf_counter()
        for _ in range(3):
            x, *_ = batcher.batch(batch)
            hl, of = net(to_input(x))
            (hl.mean() + of.mean()).backward()
        opt.zero_grad()
        per = (time.perf_counter() - t0) / 3
        total = max(50, int((minutes or 30.0) * 60.0 / per))
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=total, pct_start=0.15)
    if st is not None:
        sched.load_state_dict(st["scheduler_state"])
    net.train()
    acc = {"loss": 0.0, "focal": 0.0, "offset": 0.0, "n": 0}
    bar = tqdm(total=total, initial=step, disable=not progress, mininterval=5.0, desc="keypoint training")

    def save():
        save_checkpoint({"model_state": net.state_dict(), "optimizer_state": opt.state_dict(),
                         "scheduler_state": sched.state_dict(), "step": step,
                         "total_steps": total, "history": history, "width": width, "num_keypoints": K},
                        state_path)

    while step < total:
        x, heat, index, offset, mask = batcher.batch(batch)
        hl, of = net(to_input(x))
        loss, focal, l1 = keypoint_loss(hl, of, torch.from_numpy(heat), torch.from_numpy(index),
                                        torch.from_numpy(offset), torch.from_numpy(mask))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
        opt.step()
        sched.step()
        step += 1
        bar.update(1)
        acc["loss"] += float(loss.detach())
        acc["focal"] += float(focal.detach())
        acc["offset"] += float(l1.detach())
        acc["n"] += 1
        if acc["n"] == 50:
            history.append({"step": step, **{k: acc[k] / 50 for k in ("loss", "focal", "offset")}})
            bar.set_postfix(loss="%.3f" % history[-1]["loss"])
            acc = {"loss": 0.0, "focal": 0.0, "offset": 0.0, "n": 0}
        if step % save_every == 0:
            save()
    bar.close()
    save()
    _plot_curve(history, os.path.splitext(out)[0] + "_loss.png")
    return {"net": net.eval(), "history": history, "steps": step}


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="ndpe_train_keypoints", description=__doc__.splitlines()[0])
    ap.add_argument("frames", nargs="*", help="training frame sets (.npz from ndpe_keypoint_data)")
    ap.add_argument("--dev", required=True, nargs="+", help="development frame sets (.npz, full resolution): the "
                                                            "gates and the covariance model are tuned on them")
    ap.add_argument("--out", required=True, help="output estimator checkpoint (.pt)")
    ap.add_argument("--tune", metavar="CKPT", help="only tune CKPT's gates and covariance scale on --dev, "
                                                   "write --out")
    ap.add_argument("--minutes", type=float, default=60.0, help="training time budget [min] (default 60)")
    ap.add_argument("--steps", type=int, help="exact number of steps instead of --minutes")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--width", type=int, default=24, help="network width (channels of the first stage)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--resume", action="store_true", help="continue OUT.train.pt")
    ap.add_argument("--dock", help="dock model (default config/dock.yaml)")
    a = ap.parse_args(argv)
    from usv_docking.ndpe.keypoint_estimator import build_checkpoint, validate  # the rollout side
    from usv_docking.ndpe.keypoint_tuning import calibrate

    if a.tune:
        ckpt = calibrate(validate(read_checkpoint_file(a.tune), a.tune), load_frames(a.dev), progress=True)
        ckpt["metrics"]["dev_sets"] = [os.path.basename(p) for p in a.dev]
        save_checkpoint(ckpt, a.out)
        print("ndpe_train_keypoints: tuned %s on %s: %s, dev %s -> %s"
              % (a.tune, " ".join(a.dev), ckpt["pnp"], ckpt["metrics"], a.out))
        return 0
    if not a.frames:
        ap.error("training frame sets are needed (or --tune CKPT)")
    dock = load_dock_model(a.dock)
    frames = load_frames(a.frames)
    res = train(frames, a.out, dock, steps=a.steps, minutes=a.minutes, batch=a.batch, lr=a.lr, width=a.width,
                seed=a.seed, resume=a.resume, threads=a.threads)
    dev = load_frames(a.dev)
    ckpt = build_checkpoint(res["net"], dock, train_info={"frames": [os.path.basename(p) for p in a.frames],
                                                          "n_frames": int(len(frames["image"])),
                                                          "steps": res["steps"], "batch": a.batch, "lr": a.lr,
                                                          "width": a.width})
    ckpt = calibrate(ckpt, dev, progress=True)
    ckpt["metrics"]["dev_sets"] = [os.path.basename(p) for p in a.dev]
    save_checkpoint(ckpt, a.out)
    print("ndpe_train_keypoints: wrote %s (%s), gates and covariance scale %s" % (a.out, ckpt["model_id"],
                                                                                 ckpt["pnp"]))
    return 0
