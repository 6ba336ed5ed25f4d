"""The shipped keypoint estimator's tracked look, on rendered development frames.

After an answer, the next frame is looked at around that answer's detections (a crop at the
scale the full look would see it at); the pose still comes from that frame alone. These tests
check that it agrees with the full look, picks its crop by the dock's size, and lets go of the
track whenever there is no answer, a bad frame, a reset or another camera.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from usv_docking.ndpe.keypoint_estimator import KeypointEstimator
from usv_docking.ndpe.keypoint_tuning import _frame_camera
from usv_docking.ndpe.preprocess import PreprocessError
from usv_docking.ndpe.scoring import frame_errors
from usv_docking.sim.keypoint_data import render_scene, scene_seeds

MODEL = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                     "models", "ndpe.pt")
#: Development scenes (never the held-out ones): clear weather, full resolution.
SEEDS = scene_seeds("dev", 3)
FRAMES_PER_SCENE = 6


@pytest.fixture(scope="module")
def est():
    return KeypointEstimator.load(MODEL, num_threads=1)


@pytest.fixture(scope="module")
def answered(est):
    """(image, camera, truth B_T_D, full-look estimate) for each rendered frame the full look answers."""
    out = []
    for seed in SEEDS:
        f = render_scene(seed, FRAMES_PER_SCENE, scale=1.0, conditions=("clear",), weights=(1.0,))
        for i in range(FRAMES_PER_SCENE):
            cam = _frame_camera(f["lens"][i])
            est.set_camera(cam)  # resets the track
            e = est.predict(f["image"][i])
            if e is not None:
                out.append((f["image"][i], cam, f["pose"][i], e))
    assert len(out) >= 4, "the shipped model answered only %d of %d clear development frames" % (
        len(out), len(SEEDS) * FRAMES_PER_SCENE)
    return out


def _pos_err(e, truth):
    return float(frame_errors(np.array([[e[0], e[1], e[2]]]), np.array([truth]))["pos"][0])


def test_a_frame_after_an_answer_is_looked_at_around_it_and_agrees_with_the_full_look(est, answered):
    tracked = 0
    for img, cam, truth, full in answered:
        est.set_camera(cam)
        first = est.predict(img)
        assert first is not None and first[4]["look"] in ("full", "full+zoom")
        again = est.predict(img)
        if again is None:
            continue  # lost: the next frame takes the full look (test below)
        assert again[4]["look"] in ("tracked", "tracked_zoom", "full", "full+zoom")
        tracked += again[4]["look"].startswith("tracked")
        d = np.hypot(truth[0], truth[1])
        assert _pos_err(again, truth) <= max(0.1 + 0.03 * d, 2.0 * _pos_err(full, truth)), (d, again, full)
        assert abs(np.degrees(np.angle(np.exp(1j * (again[2] - truth[2]))))) <= max(3.0, 2 * np.degrees(
            abs(np.angle(np.exp(1j * (full[2] - truth[2]))))))
    assert tracked >= len(answered) // 2, "%d of %d answers were followed by a tracked look" % (tracked, len(answered))


def test_no_answer_a_bad_frame_a_reset_or_another_camera_ends_the_track(est, answered):
    img, cam, _truth, _full = answered[0]
    noise = np.random.default_rng(0).integers(30, 220, img.shape, dtype=np.uint8)
    black = np.zeros_like(img)

    def after(end):
        est.set_camera(cam)
        assert est.predict(img) is not None
        end()
        e = est.predict(img)
        assert e is not None and e[4]["look"] in ("full", "full+zoom"), e[4]["look"] if e else None

    after(lambda: est.predict(noise))  # an answer-less frame (None)
    after(lambda: pytest.raises(PreprocessError, est.predict, black))
    after(est.reset_track)
    after(lambda: est.set_camera(cam))
    est.track = False
    try:
        est.set_camera(cam)
        est.predict(img)
        e = est.predict(img)
        assert e is not None and e[4]["look"] in ("full", "full+zoom")
    finally:
        est.track = True


def test_the_crop_is_chosen_by_the_size_of_the_dock(est, answered):
    img = answered[0][0]
    small = est.tracked(img, (np.array([400.0, 380.0]), np.array([460.0, 420.0])))
    assert small is not None and small[2] == "tracked_zoom"
    mid = est.tracked(img, (np.array([300.0, 300.0]), np.array([500.0, 440.0])))
    assert mid is not None and mid[2] == "tracked"
    assert est.tracked(img, (np.array([50.0, 100.0]), np.array([800.0, 700.0]))) is None  # the full look
    for px, _score, _look in (small, mid):
        assert px.shape == (len(est.points), 2) and np.all(np.isfinite(px))
    # A region at the frame's edge is clipped into it, never out of range.
    edge = est.tracked(img, (np.array([-40.0, -40.0]), np.array([10.0, 10.0])))
    assert edge is not None and np.all(np.isfinite(edge[0]))
