"""SE(2)/SE(3) geometry shared by the logger, the NDPE node, PBVS and the controller.

Conventions (REP-103): metres, radians, x forward, y left, z up. A transform
``a_T_b`` is the pose of frame ``b`` expressed in frame ``a``; composing
``a_T_b.compose(b_T_c)`` gives ``a_T_c``.

The dock label of the paper is ``dT = B_T_D = (W_T_B)^-1 * W_T_D`` reduced to
SE(2) by dropping roll and pitch (the paper assumes both float at the water
line). :func:`relative_pose` computes it.

Nothing here imports rospy: ROS messages are read by duck typing
(``msg.position.x``, ``msg.orientation.w``, ...), so plain pytest covers it.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence, Tuple

import numpy as np

__all__ = [
    "GeometryError",
    "Pose2D",
    "Transform3D",
    "wrap_angle",
    "check_finite",
    "check_quaternion",
    "yaw_from_quaternion",
    "quaternion_from_yaw",
    "quaternion_from_rpy",
    "pose2d_from_pose_msg",
    "pose2d_from_odometry",
    "transform3d_from_pose_msg",
    "relative_pose",
]

TWO_PI = 2.0 * math.pi

#: How far a quaternion's norm may stray from 1 before it is rejected. ROS
#: messages carry float64 but many publishers normalise in float32.
QUATERNION_NORM_TOLERANCE = 1e-3


class GeometryError(ValueError):
    """A pose, angle or quaternion that cannot be used: NaN/inf, not unit, out of range."""


def check_finite(name: str, *values: float) -> None:
    """Raise :class:`GeometryError` naming ``name`` if any value is NaN or infinite."""
    for v in values:
        if not math.isfinite(v):
            raise GeometryError("%s is not finite: %r" % (name, values))


def wrap_angle(angle: float) -> float:
    """Wrap an angle to (-pi, pi].

    ``-pi`` maps to ``+pi`` so every heading has exactly one representation.
    """
    check_finite("angle", angle)
    a = math.fmod(angle + math.pi, TWO_PI)
    if a <= 0.0:
        a += TWO_PI
    return a - math.pi


class Pose2D(NamedTuple):
    """A rigid transform in SE(2): translation (x, y) in metres and yaw in radians.

    ``yaw`` is kept wrapped to (-pi, pi] by every constructor in this module;
    use :meth:`make` to build one from raw values with validation.
    """

    x: float
    y: float
    yaw: float

    @classmethod
    def make(cls, x: float, y: float, yaw: float) -> Pose2D:
        """Validated constructor: rejects NaN/inf, wraps yaw."""
        x, y, yaw = float(x), float(y), float(yaw)
        check_finite("pose", x, y, yaw)
        return cls(x, y, wrap_angle(yaw))

    @classmethod
    def identity(cls) -> Pose2D:
        return cls(0.0, 0.0, 0.0)

    def compose(self, other: Pose2D) -> Pose2D:
        """``self * other``: ``other`` expressed in the parent frame of ``self``."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2D.make(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            self.yaw + other.yaw,
        )

    def inverse(self) -> Pose2D:
        """The inverse transform: ``p.compose(p.inverse())`` is the identity."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2D.make(-c * self.x - s * self.y, s * self.x - c * self.y, -self.yaw)

    def transform_point(self, px: float, py: float) -> Tuple[float, float]:
        """Map a point given in the child frame into the parent frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return self.x + c * px - s * py, self.y + s * px + c * py

    def distance(self) -> float:
        """Length of the translation [m]."""
        return math.hypot(self.x, self.y)

    def as_matrix(self) -> np.ndarray:
        """3x3 homogeneous matrix."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s, self.x], [s, c, self.y], [0.0, 0.0, 1.0]])

    @classmethod
    def from_matrix(cls, m: np.ndarray) -> Pose2D:
        m = np.asarray(m, dtype=float)
        if m.shape != (3, 3):
            raise GeometryError("SE(2) matrix must be 3x3, got %s" % (m.shape,))
        return cls.make(m[0, 2], m[1, 2], math.atan2(m[1, 0], m[0, 0]))


def check_quaternion(x: float, y: float, z: float, w: float) -> None:
    """Raise :class:`GeometryError` unless (x, y, z, w) is a finite unit quaternion."""
    check_finite("quaternion", x, y, z, w)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if abs(n - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise GeometryError("quaternion is not unit (norm %.6f): %r" % (n, (x, y, z, w)))


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about z, ZYX convention) of a unit quaternion; roll and pitch dropped."""
    check_quaternion(x, y, z, w)
    return wrap_angle(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def quaternion_from_yaw(yaw: float) -> Tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a pure rotation about z."""
    check_finite("yaw", yaw)
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> Tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) from roll, pitch, yaw (ZYX, as tf does)."""
    check_finite("rpy", roll, pitch, yaw)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def _rotation_from_quaternion(x: float, y: float, z: float, w: float) -> np.ndarray:
    check_quaternion(x, y, z, w)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


class Transform3D:
    """A rigid transform in SE(3): rotation matrix ``R`` (3x3) and translation ``t`` (3,)."""

    __slots__ = ("R", "t")

    def __init__(self, R: np.ndarray, t: Sequence[float]):
        R = np.asarray(R, dtype=float)
        t = np.asarray(t, dtype=float).reshape(3)
        if R.shape != (3, 3):
            raise GeometryError("rotation must be 3x3, got %s" % (R.shape,))
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            raise GeometryError("transform is not finite")
        self.R = R
        self.t = t

    @classmethod
    def identity(cls) -> Transform3D:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_quaternion(cls, translation: Sequence[float], q: Sequence[float]) -> Transform3D:
        """From a translation (x, y, z) [m] and a unit quaternion (x, y, z, w)."""
        tx, ty, tz = (float(v) for v in translation)
        check_finite("translation", tx, ty, tz)
        return cls(_rotation_from_quaternion(*(float(v) for v in q)), (tx, ty, tz))

    @classmethod
    def from_pose2d(cls, p: Pose2D, z: float = 0.0) -> Transform3D:
        return cls.from_quaternion((p.x, p.y, z), quaternion_from_yaw(p.yaw))

    def compose(self, other: Transform3D) -> Transform3D:
        return Transform3D(self.R @ other.R, self.R @ other.t + self.t)

    def inverse(self) -> Transform3D:
        Rt = self.R.T
        return Transform3D(Rt, -Rt @ self.t)

    def transform_point(self, p: Sequence[float]) -> np.ndarray:
        return self.R @ np.asarray(p, dtype=float) + self.t

    def yaw(self) -> float:
        """Yaw of the rotation (ZYX), roll and pitch dropped."""
        return wrap_angle(math.atan2(self.R[1, 0], self.R[0, 0]))

    def to_pose2d(self) -> Pose2D:
        """Project onto the water plane: (x, y, yaw), z, roll and pitch dropped."""
        return Pose2D.make(self.t[0], self.t[1], self.yaw())

    def quaternion(self) -> Tuple[float, float, float, float]:
        """The rotation as a unit quaternion (x, y, z, w)."""
        R = self.R
        tr = R[0, 0] + R[1, 1] + R[2, 2]
        if tr > 0:
            s = math.sqrt(tr + 1.0) * 2
            w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
        elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
            s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
            w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
        elif R[1, 1] > R[2, 2]:
            s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
            w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
        else:
            s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
            w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
        n = math.sqrt(x * x + y * y + z * z + w * w)
        return x / n, y / n, z / n, w / n

    def as_matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.R
        m[:3, 3] = self.t
        return m

    def __repr__(self) -> str:
        return "Transform3D(t=%s, yaw=%.4f)" % (np.array2string(self.t, precision=4), self.yaw())


def transform3d_from_pose_msg(pose) -> Transform3D:
    """From anything shaped like geometry_msgs/Pose (or Transform: translation/rotation)."""
    position = getattr(pose, "position", None)
    if position is None:
        position = pose.translation
    orientation = getattr(pose, "orientation", None)
    if orientation is None:
        orientation = pose.rotation
    return Transform3D.from_quaternion(
        (position.x, position.y, position.z),
        (orientation.x, orientation.y, orientation.z, orientation.w),
    )


def pose2d_from_pose_msg(pose) -> Pose2D:
    """SE(2) pose from a geometry_msgs/Pose-like object: (x, y, yaw), z/roll/pitch dropped.

    Raises :class:`GeometryError` on NaN/inf or a non-unit quaternion.
    """
    p, q = pose.position, pose.orientation
    check_finite("position", p.x, p.y, p.z)
    return Pose2D.make(p.x, p.y, yaw_from_quaternion(q.x, q.y, q.z, q.w))


def pose2d_from_odometry(odom) -> Pose2D:
    """SE(2) pose of the odometry's child frame in its header frame (nav_msgs/Odometry-like)."""
    return pose2d_from_pose_msg(odom.pose.pose)


def relative_pose(world_T_base: Pose2D, world_T_dock: Pose2D) -> Pose2D:
    """The paper's label dT = B_T_D = (W_T_B)^-1 * W_T_D: the dock seen from the boat."""
    return world_T_base.inverse().compose(world_T_dock)
