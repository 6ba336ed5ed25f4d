"""Geometry core: property-based algebra and hand-computed dock labels."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usv_docking.geometry import (
    GeometryError,
    Pose2D,
    Transform3D,
    pose2d_from_odometry,
    pose2d_from_pose_msg,
    quaternion_from_rpy,
    quaternion_from_yaw,
    relative_pose,
    transform3d_from_pose_msg,
    wrap_angle,
    yaw_from_quaternion,
)

pytestmark = pytest.mark.py38

coord = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)
angle = st.floats(min_value=-20.0, max_value=20.0, allow_nan=False, allow_infinity=False)
poses = st.builds(Pose2D.make, coord, coord, angle)
small = st.floats(min_value=-1.4, max_value=1.4, allow_nan=False)


def assert_pose_close(a: Pose2D, b: Pose2D, tol: float = 1e-7) -> None:
    assert a.x == pytest.approx(b.x, abs=tol)
    assert a.y == pytest.approx(b.y, abs=tol)
    assert abs(wrap_angle(a.yaw - b.yaw)) < tol


def pose_msg(x, y, z, q):
    return SimpleNamespace(
        position=SimpleNamespace(x=x, y=y, z=z),
        orientation=SimpleNamespace(x=q[0], y=q[1], z=q[2], w=q[3]),
    )


# --- angle wrapping -------------------------------------------------------


@given(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False))
def test_wrap_in_half_open_interval(a):
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    # Same direction as the input.
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-6)
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-6)


def test_wrap_edges():
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(0.0) == 0.0
    assert wrap_angle(2 * math.pi + 0.25) == pytest.approx(0.25)
    assert wrap_angle(-0.25) == pytest.approx(-0.25)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_wrap_rejects_non_finite(bad):
    with pytest.raises(GeometryError):
        wrap_angle(bad)


# --- SE(2) algebra ----------------------------------------------------------


@given(poses)
def test_inverse_compose_is_identity(p):
    assert_pose_close(p.compose(p.inverse()), Pose2D.identity(), tol=1e-6)
    assert_pose_close(p.inverse().compose(p), Pose2D.identity(), tol=1e-6)


@given(poses, poses, poses)
@settings(max_examples=60)
def test_compose_is_associative(a, b, c):
    assert_pose_close(a.compose(b).compose(c), a.compose(b.compose(c)), tol=1e-6)


@given(poses, poses)
def test_compose_matches_matrices(a, b):
    m = a.as_matrix() @ b.as_matrix()
    assert_pose_close(a.compose(b), Pose2D.from_matrix(m), tol=1e-6)


@given(poses)
def test_matrix_round_trip(p):
    assert_pose_close(Pose2D.from_matrix(p.as_matrix()), p, tol=1e-9)


@given(poses, coord, coord)
def test_transform_point_matches_matrix(p, px, py):
    x, y = p.transform_point(px, py)
    v = p.as_matrix() @ np.array([px, py, 1.0])
    assert x == pytest.approx(v[0], abs=1e-6)
    assert y == pytest.approx(v[1], abs=1e-6)


def test_make_rejects_nan_and_wraps():
    with pytest.raises(GeometryError):
        Pose2D.make(float("nan"), 0, 0)
    with pytest.raises(GeometryError):
        Pose2D.make(0, float("inf"), 0)
    assert Pose2D.make(1, 2, 2 * math.pi + 0.5).yaw == pytest.approx(0.5)


# --- the dock label dT = (W_T_B)^-1 W_T_D, hand-computed ---------------------


def test_label_boat_at_origin_is_dock_pose():
    d = Pose2D.make(3.0, -1.0, 0.4)
    assert_pose_close(relative_pose(Pose2D.identity(), d), d)


def test_label_translation_only():
    # Boat at (1, 0) facing +x, dock at (3, 1) facing +y: the dock is 2 m ahead,
    # 1 m to the left, rotated +90 deg.
    lab = relative_pose(Pose2D.make(1, 0, 0), Pose2D.make(3, 1, math.pi / 2))
    assert_pose_close(lab, Pose2D(2.0, 1.0, math.pi / 2))


def test_label_boat_rotated():
    # Boat at (0, 0) facing +y (yaw 90 deg); dock at (0, 5) facing +y: the dock
    # is 5 m straight ahead with no relative yaw.
    lab = relative_pose(Pose2D.make(0, 0, math.pi / 2), Pose2D.make(0, 5, math.pi / 2))
    assert_pose_close(lab, Pose2D(5.0, 0.0, 0.0))
    # Dock at (-2, 0) facing -x: for a boat facing +y, -x is its left, so the
    # dock is 2 m to the left -> (0, +2), relative yaw +90 deg.
    lab = relative_pose(Pose2D.make(0, 0, math.pi / 2), Pose2D.make(-2, 0, math.pi))
    assert_pose_close(lab, Pose2D(0.0, 2.0, math.pi / 2))


def test_label_general_case():
    # Boat at (2, 3) yaw 30 deg, dock at (5, 7) yaw -60 deg.
    # d = (3, 4); rotate by -30 deg: x = 3 cos30 + 4 sin30 = 4.598076,
    # y = -3 sin30 + 4 cos30 = 1.964102; yaw = -90 deg.
    lab = relative_pose(Pose2D.make(2, 3, math.radians(30)), Pose2D.make(5, 7, math.radians(-60)))
    assert_pose_close(lab, Pose2D(4.598076211, 1.964101615, -math.pi / 2), tol=1e-8)


def test_label_yaw_wraps_across_pi():
    lab = relative_pose(Pose2D.make(0, 0, math.radians(170)), Pose2D.make(0, 0, math.radians(-170)))
    assert lab.yaw == pytest.approx(math.radians(20))


@given(poses, poses)
def test_label_recomposes_dock(b, d):
    # W_T_B * dT == W_T_D: the rollout formula of the paper inverts the label.
    assert_pose_close(b.compose(relative_pose(b, d)), d, tol=1e-6)


# --- quaternions and ROS-shaped messages --------------------------------------


@given(angle)
def test_yaw_quaternion_round_trip(yaw):
    assert abs(wrap_angle(yaw_from_quaternion(*quaternion_from_yaw(yaw)) - yaw)) < 1e-9


@given(small, small, angle)
def test_yaw_ignores_roll_and_pitch(roll, pitch, yaw):
    q = quaternion_from_rpy(roll, pitch, yaw)
    assert abs(wrap_angle(yaw_from_quaternion(*q) - yaw)) < 1e-7


@pytest.mark.parametrize(
    "q",
    [
        (0.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, 0.5, 0.5),
        (float("nan"), 0.0, 0.0, 1.0),
        (0.0, 0.0, float("inf"), 1.0),
        (0.0, 0.0, 0.0, 1.01),
    ],
)
def test_bad_quaternions_rejected(q):
    with pytest.raises(GeometryError):
        yaw_from_quaternion(*q)
    with pytest.raises(GeometryError):
        pose2d_from_pose_msg(pose_msg(0, 0, 0, q))


def test_pose_from_messages():
    q = quaternion_from_rpy(0.05, -0.03, 1.0)
    msg = pose_msg(1.5, -2.0, 0.3, q)
    p = pose2d_from_pose_msg(msg)
    assert (p.x, p.y) == (1.5, -2.0)
    assert p.yaw == pytest.approx(1.0)
    odom = SimpleNamespace(pose=SimpleNamespace(pose=msg))
    assert pose2d_from_odometry(odom) == p
    with pytest.raises(GeometryError):
        pose2d_from_pose_msg(pose_msg(float("nan"), 0, 0, q))


# --- SE(3) ------------------------------------------------------------------------

se3 = st.builds(
    lambda x, y, z, r, p, yaw: Transform3D.from_quaternion((x, y, z), quaternion_from_rpy(r, p, yaw)),
    coord, coord, coord, small, small, angle,
)


@given(se3)
def test_se3_inverse_compose_is_identity(t):
    i = t.compose(t.inverse())
    assert np.allclose(i.R, np.eye(3), atol=1e-9)
    assert np.allclose(i.t, 0.0, atol=1e-6)


@given(se3, se3)
@settings(max_examples=60)
def test_se3_compose_matches_matrices(a, b):
    assert np.allclose(a.compose(b).as_matrix(), a.as_matrix() @ b.as_matrix(), atol=1e-6)


@given(se3)
def test_se3_quaternion_round_trip(t):
    back = Transform3D.from_quaternion(t.t, t.quaternion())
    assert np.allclose(back.R, t.R, atol=1e-9)


@given(poses)
def test_se3_of_planar_pose_projects_back(p):
    assert_pose_close(Transform3D.from_pose2d(p, z=0.7).to_pose2d(), p, tol=1e-6)


def test_se3_from_transform_message():
    q = quaternion_from_yaw(math.pi / 2)
    tf = SimpleNamespace(
        translation=SimpleNamespace(x=1.0, y=2.0, z=0.5),
        rotation=SimpleNamespace(x=q[0], y=q[1], z=q[2], w=q[3]),
    )
    t = transform3d_from_pose_msg(tf)
    assert np.allclose(t.transform_point((1, 0, 0)), (1.0, 3.0, 0.5))


def test_se3_rejects_non_finite():
    with pytest.raises(GeometryError):
        Transform3D(np.eye(3), (0, float("nan"), 0))
