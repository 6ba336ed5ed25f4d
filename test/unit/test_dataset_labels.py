"""Label maths against hand-computed cases, and the pair filters with their counters."""

from __future__ import annotations

import math
from types import SimpleNamespace as NS

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usv_docking.dataset.labels import (
    REASON_BAD_ENCODING,
    REASON_BAD_IMAGE_SIZE,
    REASON_MIN_MOTION,
    REASON_NO_DOCK,
    REASON_ODOM_INVALID,
    REASON_ODOM_LOW_CONFIDENCE,
    REASON_ODOM_NONFINITE,
    REASON_SKEW,
    REASON_TOO_FAR,
    REASONS,
    FilterCounters,
    LabelerConfig,
    LabelError,
    MotionGate,
    OdometrySample,
    PairLabeler,
    base_speed,
    check_distance,
    check_image,
    check_odometry,
    check_skew,
    dock_pose_from_odometry,
    image_from_msg,
    label_pair,
    odometry_sample_from_msg,
    stamp_to_ns,
)
from usv_docking.geometry import GeometryError, Pose2D, quaternion_from_yaw

pytestmark = pytest.mark.py38

PI = math.pi
ID = Pose2D(0.0, 0.0, 0.0)


def approx_pose(p, x, y, yaw, tol=1e-12):
    assert p.x == pytest.approx(x, abs=tol)
    assert p.y == pytest.approx(y, abs=tol)
    assert math.remainder(p.yaw - yaw, 2 * PI) == pytest.approx(0.0, abs=tol)


# --------------------------------------------------------------------- label maths


def test_label_translated_boat():
    pair = label_pair(Pose2D(1.0, 0.0, 0.0), ID, Pose2D.make(3.0, 1.0, PI / 2))
    approx_pose(pair.label, 2.0, 1.0, PI / 2)
    assert pair.distance == pytest.approx(math.sqrt(5.0))


def test_label_rotated_boat_facing_dock():
    # Boat at (1, 1) heading +y (yaw pi/2); dock 2 m further along +y, same heading: straight ahead.
    pair = label_pair(Pose2D.make(1.0, 1.0, PI / 2), ID, Pose2D.make(1.0, 3.0, PI / 2))
    approx_pose(pair.label, 2.0, 0.0, 0.0)


def test_label_rotated_boat_facing_away():
    # Boat heading -x (yaw pi) at the origin; dock at (-2, 1) heading +x: 2 m ahead, 1 m to the right,
    # and the dock's x axis points back at the boat (yaw pi).
    pair = label_pair(Pose2D.make(0.0, 0.0, PI), ID, Pose2D.make(-2.0, 1.0, 0.0))
    approx_pose(pair.label, 2.0, -1.0, PI)
    assert -PI < pair.label.yaw <= PI


def test_label_with_mount_offset():
    # base_link 0.5 m behind camera_pose_frame: the dock 2 m ahead of the camera is 2.5 m ahead of base_link.
    mount = Pose2D(-0.5, 0.0, 0.0)
    approx_pose(label_pair(ID, mount, Pose2D(2.0, 0.0, 0.0)).label, 2.5, 0.0, 0.0)
    # Same with the boat turned to +y: W_T_B = (0, -0.5, pi/2).
    approx_pose(label_pair(Pose2D.make(0, 0, PI / 2), mount, Pose2D.make(0.0, 2.0, PI / 2)).label, 2.5, 0.0, 0.0)


def test_label_with_rotated_mount():
    # Camera mounted turned 90 deg left of base_link: base_link is the camera frame turned by -pi/2.
    mount = Pose2D.make(0.0, 0.0, -PI / 2)
    # Camera looks along world +x; so base_link looks along world -y; dock at (0, -3) is 3 m ahead of base_link.
    approx_pose(label_pair(ID, mount, Pose2D.make(0.0, -3.0, -PI / 2)).label, 3.0, 0.0, 0.0)


def test_dock_from_docked_boat_gives_zero_label():
    cam, mount = Pose2D.make(4.0, -2.0, 1.0), Pose2D(-0.4, 0.1, 0.05)
    dock = dock_pose_from_odometry(cam, mount)
    approx_pose(label_pair(cam, mount, dock).label, 0.0, 0.0, 0.0, tol=1e-12)


finite = st.floats(-50, 50, allow_nan=False)
angle = st.floats(-PI, PI, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(finite, finite, angle, finite, finite, angle, st.floats(-1, 1), st.floats(-1, 1), angle)
def test_label_composes_back_to_dock(cx, cy, cyaw, dx, dy, dyaw, mx, my, myaw):
    cam, dock, mount = Pose2D.make(cx, cy, cyaw), Pose2D.make(dx, dy, dyaw), Pose2D.make(mx, my, myaw)
    pair = label_pair(cam, mount, dock)
    back = cam.compose(mount).compose(pair.label)
    approx_pose(back, dock.x, dock.y, dock.yaw, tol=1e-9)
    assert pair.distance == pytest.approx(math.hypot(pair.label.x, pair.label.y))


def test_nan_pose_raises_geometry_error():
    with pytest.raises(GeometryError):
        label_pair(Pose2D(float("nan"), 0.0, 0.0), ID, Pose2D(1.0, 0.0, 0.0))


def test_speed_and_skew():
    assert base_speed((0.3, 0.4, 0.0), ID) == pytest.approx(0.5)
    # Turning on the spot at 1 rad/s with base_link 0.5 m behind the camera: base_link moves at 0.5 m/s.
    assert base_speed((0.0, 0.0, 1.0), Pose2D(-0.5, 0.0, 0.0)) == pytest.approx(0.5)
    # ... and the camera's own forward speed cancels it when it matches: v_B = (0.5, 0) + (0, -0.5)
    assert base_speed((0.5, 0.5, 1.0), Pose2D(-0.5, 0.0, 0.0)) == pytest.approx(0.5)
    pair = label_pair(
        ID, ID, Pose2D(1.0, 0.0, 0.0), image_stamp_ns=10**9 + 2000000, odom_stamp_ns=10**9, twist=(0.1, 0.0, 0.2)
    )
    assert pair.skew == pytest.approx(0.002)
    assert pair.yaw_rate == 0.2 and pair.speed == pytest.approx(0.1)


def test_stamp_to_ns():
    assert stamp_to_ns(NS(secs=1700000000, nsecs=123456789)) == 1700000000123456789
    assert stamp_to_ns(5) == 5
    assert stamp_to_ns(1.5) == 1500000000
    with pytest.raises(LabelError):
        stamp_to_ns(float("nan"))
    with pytest.raises(LabelError):
        stamp_to_ns("now")


# --------------------------------------------------------------------- filters

CFG = LabelerConfig(image_width=64, image_height=60)


def img(h=60, w=64):
    return np.zeros((h, w), dtype=np.uint8)


def cov(var_xy=0.01, var_yaw=0.01):
    c = [0.0] * 36
    for k in (0, 7, 14, 21, 28, 35):
        c[k] = var_xy
    c[35] = var_yaw
    return c


def sample(x=0.0, y=0.0, yaw=0.0, stamp=0, twist=(0.0, 0.0, 0.0), covariance=None):
    return OdometrySample(stamp, Pose2D(x, y, yaw), twist, covariance)


def test_check_image():
    assert check_image(img(), "mono8", CFG) is None
    assert check_image(img(), "bgr8", CFG) == REASON_BAD_ENCODING
    assert check_image(img(61, 64), "mono8", CFG) == REASON_BAD_IMAGE_SIZE
    assert check_image(img().astype(np.uint16), "mono8", CFG) == REASON_BAD_IMAGE_SIZE
    assert check_image(np.zeros((60, 64, 3), np.uint8), "mono8", CFG) == REASON_BAD_IMAGE_SIZE
    assert check_image(b"raw bytes", "mono8", CFG) == REASON_BAD_IMAGE_SIZE
    any_size = LabelerConfig(image_width=None, image_height=None)
    assert check_image(img(10, 20), "mono8", any_size) is None


def test_check_odometry_nan_and_confidence():
    assert check_odometry(sample(), CFG) is None
    assert check_odometry(sample(x=float("nan")), CFG) == REASON_ODOM_NONFINITE
    assert check_odometry(sample(twist=(float("inf"), 0, 0)), CFG) == REASON_ODOM_NONFINITE
    # realsense-ros: 0.01 * 10^(3 - confidence) -> high 0.01 kept, medium 0.1 and low 1.0 rejected.
    assert check_odometry(sample(covariance=cov(0.01, 0.01)), CFG) is None
    assert check_odometry(sample(covariance=cov(0.1, 0.01)), CFG) == REASON_ODOM_LOW_CONFIDENCE
    assert check_odometry(sample(covariance=cov(0.01, 1.0)), CFG) == REASON_ODOM_LOW_CONFIDENCE
    assert check_odometry(sample(covariance=cov(float("nan"))), CFG) == REASON_ODOM_NONFINITE
    assert check_odometry(sample(covariance=cov(-0.5)), CFG) == REASON_ODOM_INVALID
    assert check_odometry(sample(covariance=[0.0] * 35), CFG) == REASON_ODOM_INVALID
    unknown = [-1.0] + [0.0] * 35
    assert check_odometry(sample(covariance=unknown), CFG) is None
    strict = LabelerConfig(allow_unknown_covariance=False)
    assert check_odometry(sample(covariance=unknown), strict) == REASON_ODOM_LOW_CONFIDENCE
    assert check_odometry(sample(covariance=None), strict) == REASON_ODOM_LOW_CONFIDENCE
    no_limit = LabelerConfig(max_position_variance=None, max_yaw_variance=None)
    assert check_odometry(sample(covariance=cov(10.0, 10.0)), no_limit) is None


def test_check_distance_and_skew():
    assert check_distance(11.9, CFG) is None
    assert check_distance(12.1, CFG) == REASON_TOO_FAR
    assert check_distance(1e6, LabelerConfig(max_distance=None)) is None
    assert check_skew(0.049, CFG) is None
    assert check_skew(-0.051, CFG) == REASON_SKEW


def test_motion_gate():
    gate = MotionGate(0.1, 0.2)
    assert gate.check(ID) is None  # the first pair is always kept
    gate.accept(ID)
    assert gate.check(Pose2D(0.05, 0.0, 0.0)) == REASON_MIN_MOTION
    assert gate.check(Pose2D(0.05, 0.05, 0.1)) == REASON_MIN_MOTION
    assert gate.check(Pose2D(0.1, 0.0, 0.0)) is None
    assert gate.check(Pose2D(0.0, 0.0, 0.2)) is None
    # Yaw is compared on the circle: pi - 0.05 to -pi + 0.05 is 0.1 rad.
    gate.accept(Pose2D(0.0, 0.0, PI - 0.05))
    assert gate.check(Pose2D(0.0, 0.0, -PI + 0.05)) == REASON_MIN_MOTION
    off = MotionGate(0.0, 0.0)
    off.accept(ID)
    assert not off.enabled and off.check(ID) is None
    only_yaw = MotionGate(0.0, 0.2)
    only_yaw.accept(ID)
    assert only_yaw.check(Pose2D(5.0, 0.0, 0.0)) == REASON_MIN_MOTION


def test_config_validation():
    assert LabelerConfig.from_dict({"max_distance": 8.0}).max_distance == 8.0
    with pytest.raises(LabelError, match="unknown"):
        LabelerConfig.from_dict({"max_distnce": 8.0})
    with pytest.raises(LabelError):
        LabelerConfig(max_distance=-1.0)
    with pytest.raises(LabelError):
        LabelerConfig(min_translation=float("nan"))
    with pytest.raises(LabelError):
        LabelerConfig(image_width=0)
    assert set(LabelerConfig().to_dict()) >= {"max_distance", "min_translation", "min_yaw"}


def test_labeler_counts_every_rejection():
    dock = Pose2D(3.0, 0.0, 0.0)
    lab = PairLabeler(LabelerConfig(image_width=64, image_height=60, min_translation=0.1, min_yaw=0.1))
    good = cov(0.01, 0.01)
    # no dock yet
    assert lab.process(img(), "mono8", 0, sample(covariance=good)).reason == REASON_NO_DOCK
    lab.set_dock(dock)
    steps = [  # (image, encoding, image stamp [ns], odometry, expected reason)
        (img(), "mono8", 0, sample(0.0, stamp=0, covariance=good), None),
        (img(), "mono8", 1, sample(0.01, stamp=1, covariance=good), REASON_MIN_MOTION),
        (img(), "rgb8", 2, sample(0.5, stamp=2, covariance=good), REASON_BAD_ENCODING),
        (img(10, 10), "mono8", 3, sample(0.5, stamp=3, covariance=good), REASON_BAD_IMAGE_SIZE),
        (img(), "mono8", 4, sample(float("nan"), stamp=4, covariance=good), REASON_ODOM_NONFINITE),
        (img(), "mono8", 5, sample(0.5, stamp=5, covariance=cov(1.0)), REASON_ODOM_LOW_CONFIDENCE),
        (img(), "mono8", 10**8, sample(0.5, stamp=0, covariance=good), REASON_SKEW),
        (img(), "mono8", 7, sample(-20.0, stamp=7, covariance=good), REASON_TOO_FAR),
        (img(), "mono8", 6, sample(0.5, stamp=6, covariance=[0.0] * 3), REASON_ODOM_INVALID),
        (img(), "mono8", 8, sample(0.5, stamp=8, covariance=good), None),
    ]
    for image, enc, stamp, odom, want in steps:
        res = lab.process(image, enc, stamp, odom)
        assert res.reason == want, (stamp, res)
        assert res.ok == (want is None)
    c = lab.counters.as_dict()
    assert c["received"] == 11 and c["kept"] == 2 and lab.counters.rejected == 9
    for reason in REASONS:
        assert c[reason] == 1, reason
    # A kept pair carries the label and extras.
    res = lab.process(img(), "mono8", 9, sample(1.0, stamp=9, twist=(0.2, 0.0, 0.0), covariance=good))
    assert res.ok
    approx_pose(res.pair.label, 2.0, 0.0, 0.0)
    assert res.pair.distance == pytest.approx(2.0) and res.pair.speed == pytest.approx(0.2)
    # A new dock starts a new scene: the motion gate forgets, so the same pose is kept again.
    lab.set_dock(Pose2D(5.0, 0.0, 0.0))
    assert lab.process(img(), "mono8", 10, sample(1.0, stamp=10, covariance=good)).ok


def test_counters_reset_and_repr():
    c = FilterCounters()
    c.increment("kept")
    c.increment("custom", 3)
    assert c["custom"] == 3 and c["nonexistent"] == 0
    assert "kept=1" in repr(c)
    c.reset()
    assert all(v == 0 for v in c.as_dict().values())


# --------------------------------------------------------------------- ROS message adapters


def image_msg(h=60, w=64, step=None, encoding="mono8", data=None, stamp=(10, 5)):
    step = w if step is None else step
    if data is None:
        data = bytes(bytearray((i * 7) % 256 for i in range(step * h)))
    return NS(
        height=h, width=w, step=step, encoding=encoding, data=data, header=NS(stamp=NS(secs=stamp[0], nsecs=stamp[1]))
    )


def odom_msg(x=0.0, y=0.0, yaw=0.0, q=None, stamp=(10, 0), covariance=None, twist=(0.0, 0.0, 0.0)):
    qx, qy, qz, qw = q if q is not None else quaternion_from_yaw(yaw)
    return NS(
        header=NS(stamp=NS(secs=stamp[0], nsecs=stamp[1])),
        pose=NS(
            pose=NS(position=NS(x=x, y=y, z=0.1), orientation=NS(x=qx, y=qy, z=qz, w=qw)),
            covariance=covariance if covariance is not None else cov(),
        ),
        twist=NS(twist=NS(linear=NS(x=twist[0], y=twist[1], z=0.0), angular=NS(x=0.0, y=0.0, z=twist[2]))),
    )


def test_image_from_msg_handles_row_padding():
    msg = image_msg(h=3, w=4, step=6)
    arr = image_from_msg(msg)
    assert arr.shape == (3, 4)
    raw = np.frombuffer(msg.data, np.uint8).reshape(3, 6)
    assert (arr == raw[:, :4]).all()
    with pytest.raises(LabelError):
        image_from_msg(image_msg(h=3, w=4, data=b"\0" * 5))


def test_odometry_sample_from_msg():
    s = odometry_sample_from_msg(odom_msg(1.0, 2.0, 0.5, twist=(0.1, 0.2, 0.3), stamp=(3, 4)))
    assert s.stamp_ns == 3000000004
    approx_pose(s.pose, 1.0, 2.0, 0.5, tol=1e-12)
    assert s.twist == (0.1, 0.2, 0.3) and len(s.covariance) == 36
    nan = odometry_sample_from_msg(odom_msg(q=(float("nan"), 0, 0, 1)))
    assert check_odometry(nan, CFG) == REASON_ODOM_NONFINITE
    with pytest.raises(GeometryError):
        odometry_sample_from_msg(odom_msg(q=(0.0, 0.0, 0.0, 2.0)))


def test_process_msgs_live_and_bag_path():
    lab = PairLabeler(LabelerConfig(image_width=64, image_height=60), world_T_dock=Pose2D(3.0, 0.0, 0.0))
    res = lab.process_msgs(image_msg(stamp=(10, 2000000)), odom_msg(1.0, 0.0, 0.0, stamp=(10, 0)))
    assert res.ok and res.image.shape == (60, 64)
    assert res.pair.stamp_ns == 10002000000 and res.pair.odom_stamp_ns == 10000000000
    assert res.pair.skew == pytest.approx(0.002)
    approx_pose(res.pair.label, 2.0, 0.0, 0.0)
    assert lab.process_msgs(image_msg(encoding="16UC1"), odom_msg(2.0)).reason == REASON_BAD_ENCODING
    assert lab.process_msgs(image_msg(data=b"\0" * 10), odom_msg(2.0)).reason == REASON_BAD_IMAGE_SIZE
    assert lab.process_msgs(image_msg(), odom_msg(2.0, q=(0, 0, 0, 3.0))).reason == REASON_ODOM_INVALID
    assert lab.process_msgs(image_msg(h=50), odom_msg(2.0)).reason == REASON_BAD_IMAGE_SIZE
    c = lab.counters
    assert c["received"] == 5 and c["kept"] == 1 and c.rejected == 4
