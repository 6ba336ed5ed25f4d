"""Fisheye PnP of the dock's keypoints: exact, robust to outliers, calibrated covariance, refuses too few."""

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


def _view(rel: Pose2D, roll=0.0, pitch=0.0):
    """Pixels and visibility of the keypoints for the dock at ``rel`` = B_T_D (boat rolled/pitched)."""
    base_T_dock = Transform3D.from_quaternion((rel.x, rel.y, 0.0), quaternion_from_rpy(roll, pitch, rel.yaw))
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
