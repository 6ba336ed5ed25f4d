"""Scoring estimates against the truth: errors in the dock frame, bands, coverage, absent frames, confident wrong."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usv_docking.ndpe.scoring import frame_errors, score


def test_lateral_and_along_are_measured_in_the_dock_frame():
    # Dock 4 m straight ahead, facing the boat (B_T_D yaw 0): an estimate 0.1 m further left in
    # base_link puts the boat 0.1 m to the right of the dock's axis: lateral 0.1, along 0.
    truth = np.array([[4.0, 0.0, 0.0]])
    e = frame_errors(np.array([[4.0, 0.1, 0.0]]), truth)
    assert e["lateral"][0] == pytest.approx(0.1) and e["along"][0] == pytest.approx(0.0, abs=1e-12)
    # A yaw error of 1 deg at 4 m swings the boat 4 * sin(1 deg) across the axis.
    e = frame_errors(np.array([[4.0, 0.0, math.radians(1.0)]]), truth)
    assert e["lateral"][0] == pytest.approx(4.0 * math.sin(math.radians(1.0)), rel=1e-6)
    assert math.degrees(e["yaw"][0]) == pytest.approx(1.0)


def test_bands_coverage_absent_frames_and_confident_wrong():
    truth = np.array([[2.0, 0.0, 0.0], [4.0, 0.0, 0.0], [7.0, 1.0, 0.2], [3.0, 0.0, 0.0], [6.0, 0.0, 0.0]])
    visible = np.array([True, True, True, False, True])
    c_small = np.diag([0.01, 0.01, 1e-4])  # sigma 0.1 m: confident
    estimates = [
        (2.05, 0.0, 0.0, c_small, {}),        # 0.05 m off, within 1 sigma
        (4.0, 0.25, 0.0, c_small, {}),        # 0.25 m off: outside 2 sigma
        (8.5, 1.0, 0.2, c_small, {}),         # 1.5 m off and confident: confident wrong
        (3.0, 0.0, 0.0, c_small, {}),         # an estimate where no dock is: confident wrong
        None,                                  # the dock is there but no estimate
    ]
    s = score(estimates, truth, visible, ["a", "a", "b", "b", "b"])
    assert s["bands"]["0-3"]["n"] == 1 and s["bands"]["0-3"]["lateral_median_m"] == pytest.approx(0.0, abs=1e-9)
    assert s["bands"]["0-5"]["n"] == 2 and s["bands"]["5-10"]["frames"] == 2 and s["bands"]["5-10"]["n"] == 1
    assert s["bands"]["5-10"]["answered"] == 0.5
    assert s["dock_absent_frames"] == 1 and s["estimates_on_absent_frames"] == 1
    assert s["confident_wrong"] == 2
    # Per axis over the 3 answered dock frames (9 values): x within 1 sigma in 2 of 3, y in 2, yaw in 3.
    assert s["coverage_1sigma"] == pytest.approx(7 / 9)
    assert s["conditions"]["b"]["absent_frames"] == 1
