"""Rendered keypoint frame sets: labels agree with the picture, absent docks have no keypoints, seeds never overlap."""

from __future__ import annotations

import numpy as np
import pytest

from usv_docking.sim.keypoint_data import (
    CONDITIONS,
    DEV_SEED_BASE,
    HELDOUT_SEED_BASE,
    TRAIN_SEED_BASE,
    fingerprint,
    render_scene,
    scene_seeds,
)


@pytest.fixture(scope="module")
def frames():
    # Only clear and no_dock frames, so the check of the picture is not blurred by a condition.
    w = [1.0 if c in ("clear", "no_dock") else 0.0 for c in CONDITIONS]
    return render_scene(TRAIN_SEED_BASE + 7, 6, weights=w)


def test_shapes_and_lens(frames):
    assert frames["image"].shape == (6, 400, 424) and frames["image"].dtype == np.uint8
    assert frames["keypoints"].shape == (6, 16, 2) and frames["visible"].shape == (6, 16)
    assert np.all(np.abs(frames["lens"][:, 0] / 284.9 - 1) < 0.1)  # around the T265's fx


def test_visible_keypoints_sit_on_the_dock_and_absent_docks_have_none(frames):
    for i in range(6):
        cond = CONDITIONS[frames["condition"][i]]
        vis = frames["visible"][i]
        if cond == "no_dock":
            assert not vis.any()
            continue
        img = frames["image"][i].astype(float)
        for (u, v) in frames["keypoints"][i][vis]:
            assert 0 <= u < 424 and 0 <= v < 400
        # The image differs from its neighbourhood's mean near a visible corner (an edge is there).
        if vis.any():
            u, v = frames["keypoints"][i][vis][0]
            patch = img[max(0, int(v) - 4):int(v) + 5, max(0, int(u) - 4):int(u) + 5]
            assert patch.std() > 3.0


def test_same_seed_same_bytes_and_fingerprint(frames):
    w = [1.0 if c in ("clear", "no_dock") else 0.0 for c in CONDITIONS]
    again = render_scene(TRAIN_SEED_BASE + 7, 6, weights=w)
    assert fingerprint(again) == fingerprint(frames)


def test_split_seeds_never_overlap():
    tr, dv, ho = (set(scene_seeds(s, 99999)) for s in ("train", "dev", "heldout"))
    assert not (tr & dv) and not (tr & ho) and not (dv & ho)
    assert min(ho) == HELDOUT_SEED_BASE and min(dv) == DEV_SEED_BASE
