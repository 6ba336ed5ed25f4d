"""Synthetic NDPE data for the test_ndpe_* modules: a bright square whose place encodes the label.

Imported by the other NDPE tests (pytest puts this folder on sys.path); the
tests here check that the helpers make what they promise.
"""

from __future__ import annotations

import math
import os
from typing import Optional, Tuple

import numpy as np

from usv_docking.dataset.labels import label_pair
from usv_docking.dataset.store import SceneMeta, SceneWriter
from usv_docking.geometry import Pose2D

#: Label ranges of the synthetic data: x [m], y [m], yaw [rad].
X_RANGE, Y_RANGE, YAW_RANGE = (1.0, 9.0), (-2.0, 2.0), (-0.6, 0.6)


#: ndpe_train / ndpe_eval arguments for a tiny, fast resnet_lite on 32 px synthetic images.
TINY = [
    "--backbone",
    "resnet_lite",
    "--arch-arg",
    "widths=[8,8,16,16,32]",
    "--arch-arg",
    "hidden=32",
    "--arch-arg",
    "pool=2",
    "--image-size",
    "32",
]


def random_labels(n: int, rs: np.random.RandomState) -> np.ndarray:
    """(n, 3) labels uniformly in the synthetic ranges."""
    return np.stack([rs.uniform(*X_RANGE, n), rs.uniform(*Y_RANGE, n), rs.uniform(*YAW_RANGE, n)], axis=1)


def square_image(label, height: int = 64, width: int = 64, rs: Optional[np.random.RandomState] = None) -> np.ndarray:
    """Dark noisy background, one bright square: column <- x, row <- y, brightness <- yaw."""
    rs = rs or np.random.RandomState(0)
    img = rs.normal(30, 4, (height, width))
    side = max(4, min(height, width) // 8)
    # Inside the centre square the preprocessing keeps, whatever the aspect ratio.
    s = min(height, width)
    x0, y0 = (width - s) // 2, (height - s) // 2
    col = x0 + int(round((label[0] - X_RANGE[0]) / (X_RANGE[1] - X_RANGE[0]) * (s - side)))
    row = y0 + int(round((label[1] - Y_RANGE[0]) / (Y_RANGE[1] - Y_RANGE[0]) * (s - side)))
    level = 120 + 120 * (label[2] - YAW_RANGE[0]) / (YAW_RANGE[1] - YAW_RANGE[0])
    img[row : row + side, col : col + side] = level
    return np.clip(img, 0, 255).astype(np.uint8)


def synthetic_arrays(n: int, size: int = 64, seed: int = 0) -> Tuple[np.ndarray, np.ndarray]:
    """(images (n, size, size) uint8, labels (n, 3))."""
    rs = np.random.RandomState(seed)
    labels = random_labels(n, rs)
    return np.stack([square_image(lab, size, size, rs) for lab in labels]), labels


def write_synthetic_scene(path: str, n: int, height: int = 64, width: int = 64, seed: int = 0) -> np.ndarray:
    """A scene folder (through the dataset package's SceneWriter) of ``n`` square images; returns the labels."""
    rs = np.random.RandomState(seed)
    labels = random_labels(n, rs)
    meta = SceneMeta(Pose2D(0.0, 0.0, 0.0), width, height, dock_source="test")
    with SceneWriter(path, meta, fsync_images=False) as w:
        for i, lab in enumerate(labels):
            # The reader checks labels against the odometry: with the dock at the
            # origin, W_T_B = (B_T_D)^-1 gives exactly the label wanted.
            label = Pose2D.make(float(lab[0]), float(lab[1]), float(lab[2]))
            stamp = 1700000000 * 10**9 + i * 33333333
            twist = (float(rs.uniform(0, 0.8)), 0.0, 0.0)
            pair = label_pair(label.inverse(), Pose2D(0.0, 0.0, 0.0), meta.dock_pose, stamp, stamp, twist)
            w.append(square_image(lab, height, width, rs), pair, now=float(i))
    return labels


def test_square_moves_with_the_label():
    a = square_image((1.0, -2.0, 0.0))
    b = square_image((9.0, 2.0, 0.0))
    ya, xa = np.unravel_index(np.argmax(a), a.shape)
    yb, xb = np.unravel_index(np.argmax(b), b.shape)
    assert xb > xa + 30 and yb > ya + 30


def test_scene_is_readable(tmp_path):
    from usv_docking.ndpe.train import records_from_dataset_dirs

    labels = write_synthetic_scene(str(tmp_path / "data" / "scene_000"), 5, height=60, width=70)
    records, issues = records_from_dataset_dirs([str(tmp_path / "data")])
    assert issues == [] and len(records) == 5
    assert np.allclose([r.label for r in records], labels)
    assert all(os.path.isfile(r.image) for r in records)
    assert records[0].key == "data/scene_000/images/000000.png" and records[0].group == "scene_000/0"
    assert all(math.isfinite(r.speed) for r in records)
