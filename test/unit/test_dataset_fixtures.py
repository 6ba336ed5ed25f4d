"""Shared helpers for the test_dataset_* modules: small synthetic scenes made in-test.

Imported by the other dataset tests (pytest puts this folder on sys.path);
the one test here checks that the helpers make what they promise.
"""

from __future__ import annotations

import math
import os
from typing import List, Optional, Sequence, Tuple

import numpy as np
import pytest

from usv_docking.dataset.labels import PairLabel, label_pair
from usv_docking.dataset.store import SceneMeta, SceneWriter, load_scene
from usv_docking.geometry import Pose2D

pytestmark = pytest.mark.py38

SMALL_W, SMALL_H = 64, 60
DOCK = Pose2D.make(3.0, 1.0, 0.5)


def make_meta(
    width: int = SMALL_W, height: int = SMALL_H, dock: Pose2D = DOCK, mount: Optional[Pose2D] = None
) -> SceneMeta:
    """A SceneMeta for synthetic images of the given size."""
    return SceneMeta(
        dock, width, height, camera_T_base=mount if mount is not None else Pose2D(0.0, 0.0, 0.0), dock_source="test"
    )


def make_image(rs: np.random.RandomState, height: int = SMALL_H, width: int = SMALL_W) -> np.ndarray:
    """A smooth pattern plus noise (compresses like a photo, unlike pure noise)."""
    yy, xx = np.mgrid[0:height, 0:width]
    fx, fy, ph = rs.uniform(5, 40), rs.uniform(5, 40), rs.uniform(0, 6.28)
    img = 128 + 70 * np.sin(xx / fx + ph) * np.cos(yy / fy) + rs.normal(0, 6, (height, width))
    return np.clip(img, 0, 255).astype(np.uint8)


def make_pair(i: int, rs: np.random.RandomState, dock: Pose2D = DOCK) -> PairLabel:
    """A labeled pair with a random boat pose within ~8 m of the dock and a random twist."""
    r, a, h = rs.uniform(0.5, 8.0), rs.uniform(-math.pi, math.pi), rs.uniform(-math.pi, math.pi)
    pose = Pose2D.make(dock.x + r * math.cos(a), dock.y + r * math.sin(a), h)
    twist = (rs.uniform(-0.5, 0.5), rs.uniform(-0.1, 0.1), rs.uniform(-0.3, 0.3))
    stamp = 1700000000 * 10**9 + i * 33333333
    return label_pair(pose, Pose2D(0.0, 0.0, 0.0), dock, stamp, stamp - int(rs.randint(0, 4000000)), twist)


def write_scene(
    path: str,
    n: int,
    seed: int = 0,
    width: int = SMALL_W,
    height: int = SMALL_H,
    dock: Pose2D = DOCK,
    extra_columns: Sequence[str] = (),
    extras: Optional[Sequence[str]] = None,
) -> Tuple[List[PairLabel], List[np.ndarray]]:
    """Write a closed scene of ``n`` synthetic pairs; returns (pairs, images)."""
    rs = np.random.RandomState(seed)
    pairs, images = [], []
    with SceneWriter(path, make_meta(width, height, dock), extra_columns=extra_columns) as w:
        for i in range(n):
            img, pair = make_image(rs, height, width), make_pair(i, rs, dock)
            w.append(img, pair, now=float(i), extras=extras or ())
            pairs.append(pair)
            images.append(img)
    return pairs, images


def test_write_scene_helper(tmp_path):
    path = os.path.join(str(tmp_path), "scene_000")
    pairs, images = write_scene(path, 5)
    scene = load_scene(path)
    assert len(scene) == 5 and scene.issues == []
    assert images[0].shape == (SMALL_H, SMALL_W) and images[0].dtype == np.uint8
    assert [r.stamp_ns for r in scene.records] == [p.stamp_ns for p in pairs]
