"""Fisheye PnP of the dock's keypoints: exact (a waving boat too), robust to outliers, one keypoint per spot, calibrated covariance, refuses too few."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usv_docking.dock_model import load_dock_model
from usv_docking.fisheye import CameraMount, FisheyeCamera
from usv_docking.geometry import Pose2D, Transform3D, quaternion_from_rpy
from usv_docking.ndpe.dock_pnp import solve_dock_pose

DOCK = load_dock_model()
KP = DOCK.keypoints()
CAM = FisheyeCamera.t265()
MOUNT = CameraMount(0.45, 0.0, 0.25)


def _view(rel: Pose2D, roll=0.0, pitch=0.0, heave=0.0):
    """Pixels and visibility of the keypoints for the dock at the planar ``rel`` from a boat that waves
    roll, pitch and heave (the simulator's ``W_T_B = Q A``, so ``B_T_D = A^-1 Q``)."""
    attitude = Transform3D.from_quaternion((0.0, 0.0, heave), quaternion_from_rpy(roll, pitch, 0.0))
    planar = Transform3D.from_quaternion((rel.x, rel.y, 0.0), quaternion_from_rpy(0.0, 0.0, rel.yaw))
    base_T_dock = attitude.inverse().compose(planar)
    opt_T_dock = MOUNT.base_T_optical.inverse().compose(base_T_dock)
    p = KP @ opt_T_dock.R.T + opt_T_dock.t
    return CAM.project(p), DOCK.keypoint_visibility(CAM, opt_T_dock, p)


def _err(res, rel):
    return np.array([res.pose[0] - rel.x, res.pose[1] - rel.y, math.remainder(res.pose[2] - rel.yaw, 2 * math.pi)])


@pytest.mark.parametrize("rel", [Pose2D(3.0, 0.2, 0.1), Pose2D(1.2, -0.1, -0.2), Pose2D(8.0, 2.0, 0.6),
                                 Pose2D(4.0, -1.5, -0.9)])
def test_exact_keypoints_give_the_exact_pose(rel):
    px, vis = _view(rel)
    res = solve_dock_pose(CAM, MOUNT.base_T_optical, KP, px, vis.astype(float))
    assert res is not None
    np.testing.assert_allclose(_err(res, rel), 0.0, atol=2e-3)
    assert res.rms_px < 0.05


def test_wave_roll_and_pitch_do_not_bias_the_planar_pose():
    rel = Pose2D(3.0, 0.3, 0.15)
    px, vis = _view(rel, roll=math.radians(2.5), pitch=math.radians(-2.0))
    res = solve_dock_pose(CAM, MOUNT.base_T_optical, KP, px, vis.astype(float))
    assert np.all(np.abs(_err(res, rel)) < [0.01, 0.01, math.radians(0.2)])


@pytest.mark.parametrize("rel", [Pose2D(9.0, 0.5, 0.1), Pose2D(6.0, -2.0, -0.4)])
def test_a_pitched_boat_far_from_the_dock_gives_the_exact_planar_pose(rel):
    # 3 deg of pitch lifts a dock 9 m ahead by ~0.5 m in base_link: the level priors are on the
    # boat's attitude, so they do not pull the fit off (a prior on the dock's own height would).
    px, vis = _view(rel, roll=math.radians(-2.0), pitch=math.radians(3.0), heave=0.02)
    res = solve_dock_pose(CAM, MOUNT.base_T_optical, KP, px, vis.astype(float))
    assert res is not None and res.rms_px < 0.1
    np.testing.assert_allclose(_err(res, rel), 0.0, atol=2e-3)
    # The attitude itself is what the priors may pull a little (heave trades against pitch far out).
    np.testing.assert_allclose(res.full[3:5], [math.radians(-2.0), math.radians(3.0)], atol=math.radians(0.5))


def test_one_spot_is_one_keypoint():
    rel = Pose2D(3.0, 0.2, 0.1)
    px, vis = _view(rel)
    w = vis.astype(float)
    seen = np.nonzero(vis)[0]
    hidden = np.nonzero(~vis)[0][0]
    px = px.copy()
    px[hidden] = px[seen[0]] + [1.0, -1.0]   # a corner it cannot see, guessed onto one it sees
    w[hidden] = 0.5
    res = solve_dock_pose(CAM, MOUNT.base_T_optical, KP, px, w)
    assert res is not None and not res.inliers[hidden] and res.inliers[seen[0]]
    np.testing.assert_allclose(_err(res, rel), 0.0, atol=2e-3)
    # Of two detections on one spot the weaker is dropped before any fit; apart, both stay.
    from usv_docking.ndpe.dock_pnp import _shadowed
    two = np.array([[100.0, 100.0], [101.5, 99.0], [140.0, 100.0]])
    np.testing.assert_array_equal(_shadowed(two, np.array([0.4, 0.9, 0.5]), np.ones(3, bool)), [True, False, False])
    np.testing.assert_array_equal(_shadowed(two, np.array([0.4, 0.9, 0.5]), np.array([True, False, True])),
                                  [False, False, False])
    # Detections folded onto four spots are four keypoints: too few for a pose.
    folded = px.copy()
    folded[seen] = px[seen[np.arange(len(seen)) % 4]] + 0.5
    assert solve_dock_pose(CAM, MOUNT.base_T_optical, KP, folded, vis.astype(float)) is None


def test_two_gross_outliers_are_down_weighted():
    rel = Pose2D(3.0, 0.2, 0.1)
    px, vis = _view(rel)
    idx = np.nonzero(vis)[0][:2]
    px = px.copy()
    px[idx] += [[60.0, -40.0], [-35.0, 50.0]]
    res = solve_dock_pose(CAM, MOUNT.base_T_optical, KP, px, vis.astype(float))
    assert np.all(np.abs(_err(res, rel)) < [0.05, 0.03, math.radians(1.0)])
    assert not res.inliers[idx].any()


def test_fewer_than_five_keypoints_give_no_pose():
    px, vis = _view(Pose2D(3.0, 0.0, 0.0))
    w = vis.astype(float)
    w[np.nonzero(vis)[0][4:]] = 0.0
    assert solve_dock_pose(CAM, MOUNT.base_T_optical, KP, px, w) is None


def test_covariance_describes_the_spread_of_noisy_solutions():
    rng = np.random.default_rng(3)
    rel = Pose2D(4.0, 0.5, 0.2)
    px, vis = _view(rel)
    inside = []
    for _ in range(150):
        noisy = px + rng.normal(0.0, 1.0, px.shape)
        res = solve_dock_pose(CAM, MOUNT.base_T_optical, KP, noisy, vis.astype(float), min_pixel_sigma=1.0)
        e = _err(res, rel)
        inside.append(np.abs(e) <= 2.0 * np.sqrt(np.diag(res.cov)))
    frac = np.mean(inside, axis=0)
    assert np.all(frac > 0.85) and np.all(frac <= 1.0)
