"""The T265's visual-inertial odometry as the boat sees it: drift, covariance, faults.

The tracked frame is ``camera_pose_frame``; the caller passes its true pose in
the world W and its true body twist at each sample time (200 Hz on the boat).

Drift is dead-reckoning-like, the way a VIO drifts: each reported pose is the
previous reported pose composed with the true planar motion increment since the
last sample, perturbed by

* a constant per-run scale error and misalignment of that increment, both
  1-sigma ``distance_drift`` (error grows in proportion to the path, as the
  Intel datasheet's "< 1 % drift" puts it);
* white noise of ``position_random_walk * sqrt(dt)`` per axis and
  ``yaw_random_walk * sqrt(dt)`` in yaw (error grows with sqrt(time) even at
  rest, and a yaw error rotates all later motion).

Roll, pitch and height come from the truth (gravity keeps the T265's tilt
good). Reported poses are in ``camera_odom_frame`` O: where the tracked frame
was at the first sample (``origin_at_start``, as the T265 does) or W itself.

Faults, from Poisson rates and/or a schedule of simulated times:

* ``jump``: the reported pose steps by (dx, dy, dyaw) in O and stays there
  (relocalisation);
* ``nan``: pose and twist are NaN for ``duration`` seconds, confidence 0;
* ``dropout``: no message at all (:meth:`VioSimulator.sample` returns None).

After a jump or a NaN burst the tracker confidence is 1 for
``low_confidence_duration`` seconds, else 3. The covariance follows
realsense-ros 2.3.x: pose diagonal ``linear_covariance * 10^(3 - confidence)``,
twist diagonal ``angular_covariance * 10^(4 - confidence)``.

numpy only, no rospy; time is passed in.
"""

from __future__ import annotations

import dataclasses
import math
from typing import List, Optional, Sequence, Tuple

import numpy as np

from usv_docking.geometry import Pose2D, Transform3D, quaternion_from_rpy
from usv_docking.sim.config import VioParams

__all__ = ["VioSample", "VioSimulator", "rpy_from_matrix"]

NAN = float("nan")


def rpy_from_matrix(R: np.ndarray) -> Tuple[float, float, float]:
    """(roll, pitch, yaw) [rad], ZYX convention as tf uses, of a rotation matrix."""
    pitch = -math.asin(max(-1.0, min(1.0, float(R[2, 0]))))
    roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
    yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return roll, pitch, yaw


@dataclasses.dataclass(frozen=True)
class VioSample:
    """One odometry message's worth: ``camera_odom_frame`` -> ``camera_pose_frame``.

    ``position`` [m] and ``orientation`` (quaternion x, y, z, w) in O;
    ``linear_velocity`` [m/s] and ``angular_velocity`` [rad/s] in the child
    (body) frame; covariances row-major 6x6 over (x, y, z, roll, pitch, yaw);
    ``confidence`` the T265 tracker confidence 0..3. NaN fields during a NaN burst.
    """

    time: float
    position: Tuple[float, float, float]
    orientation: Tuple[float, float, float, float]
    linear_velocity: Tuple[float, float, float]
    angular_velocity: Tuple[float, float, float]
    pose_covariance: Tuple[float, ...]
    twist_covariance: Tuple[float, ...]
    confidence: int

    def is_finite(self) -> bool:
        """False during a NaN burst."""
        return all(math.isfinite(v) for v in self.position + self.orientation)

    def pose2d(self) -> Pose2D:
        """Planar (x, y, yaw) of the report; raises GeometryError on NaN."""
        x, y, z, w = self.orientation
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        return Pose2D.make(self.position[0], self.position[1], yaw)


def _diag6(value: float) -> Tuple[float, ...]:
    return tuple(value if i % 7 == 0 else 0.0 for i in range(36))


class VioSimulator:
    """Turns true poses of the tracked frame into T265-like odometry (see the module docstring)."""

    def __init__(self, p: VioParams, seed: int = 0):
        self.p = p
        self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x710]))
        self._scale = 1.0 + float(self._rng.normal(0.0, p.distance_drift))
        self._misalign = float(self._rng.normal(0.0, p.distance_drift))
        self._origin: Optional[Transform3D] = None  # W_T_O
        self._last_t: Optional[float] = None
        self._last_true: Optional[Pose2D] = None
        self._reported: Optional[Pose2D] = None  # planar reported pose, in W
        self._jump = Pose2D(0.0, 0.0, 0.0)  # accumulated jumps, in O
        self._nan_until = -math.inf
        self._drop_until = -math.inf
        self._low_conf_until = -math.inf
        self._schedule = sorted(p.schedule, key=lambda e: e["time"])
        self._next_scheduled = 0
        #: (time, kind) of every fault that started, for tests and ground-truth logs.
        self.fault_log: List[Tuple[float, str]] = []

    @property
    def origin(self) -> Optional[Transform3D]:
        """``W_T_O``: camera_odom_frame in the world (None before the first sample)."""
        return self._origin

    def drift(self, world_T_tracked: Transform3D) -> Pose2D:
        """Planar error of the current report against a true pose, both in O: ``true^-1 * reported``."""
        if self._reported is None:
            return Pose2D(0.0, 0.0, 0.0)
        true_o = self._to_odom_2d(_planar(world_T_tracked))
        rep_o = self._jump.compose(self._to_odom_2d(self._reported))
        return true_o.inverse().compose(rep_o)

    def _to_odom_2d(self, p: Pose2D) -> Pose2D:
        o = self._origin.to_pose2d()
        return o.inverse().compose(p)

    def _start_fault(self, t: float, kind: str, duration: float = 0.0,
                     jump: Optional[Tuple[float, float, float]] = None) -> None:
        p = self.p
        self.fault_log.append((t, kind))
        if kind == "dropout":
            self._drop_until = max(self._drop_until, t + duration)
        elif kind == "nan":
            self._nan_until = max(self._nan_until, t + duration)
            self._low_conf_until = max(self._low_conf_until, t + duration + p.low_confidence_duration)
        else:
            if jump is None:
                jump = (float(self._rng.normal(0.0, p.jump_position_std)),
                        float(self._rng.normal(0.0, p.jump_position_std)),
                        float(self._rng.normal(0.0, p.jump_yaw_std)))
            self._jump = Pose2D.make(*jump).compose(self._jump)
            self._low_conf_until = max(self._low_conf_until, t + p.low_confidence_duration)

    def _faults(self, t: float, dt: float) -> None:
        p = self.p
        while self._next_scheduled < len(self._schedule) and self._schedule[self._next_scheduled]["time"] <= t:
            e = self._schedule[self._next_scheduled]
            self._next_scheduled += 1
            jump = (e.get("dx", 0.0), e.get("dy", 0.0), e.get("dyaw", 0.0)) if e["kind"] == "jump" else None
            self._start_fault(t, e["kind"], e.get("duration", 0.0), jump)
        # Always draw the three uniforms, so enabling one fault type does not
        # change when the others happen for the same seed.
        draws = self._rng.random(3)
        for draw, rate, kind, duration in ((draws[0], p.jump_rate, "jump", 0.0),
                                           (draws[1], p.nan_rate, "nan", p.nan_duration),
                                           (draws[2], p.dropout_rate, "dropout", p.dropout_duration)):
            if rate > 0.0 and dt > 0.0 and draw < -math.expm1(-rate * dt):
                self._start_fault(t, kind, duration)

    def sample(self, t: float, world_T_tracked: Transform3D, linear_velocity: Sequence[float],
               angular_velocity: Sequence[float]) -> Optional[VioSample]:
        """The odometry at time ``t`` [s] for the tracked frame's true pose and body twist.

        Call at the odometry rate with non-decreasing ``t``. Returns None during
        a dropout. The drift keeps evolving during dropouts and NaN bursts.
        """
        p = self.p
        true2d = _planar(world_T_tracked)
        if self._last_t is None:
            self._origin = Transform3D.from_pose2d(true2d, float(world_T_tracked.t[2])) if p.origin_at_start \
                else Transform3D.identity()
            self._reported = true2d
            dt = 0.0
        else:
            if t < self._last_t:
                raise ValueError("VIO time went backwards: %.9f < %.9f" % (t, self._last_t))
            dt = t - self._last_t
            self._reported = self._propagate(true2d, dt)
        self._last_t, self._last_true = t, true2d
        self._faults(t, dt)
        noise = self._rng.standard_normal(6)
        if t < self._drop_until:
            return None
        conf = 1 if t < self._low_conf_until else 3
        if t < self._nan_until:
            nan3 = (NAN, NAN, NAN)
            return VioSample(t, nan3, (NAN, NAN, NAN, NAN), nan3, nan3, _diag6(NAN), _diag6(NAN), 0)
        rep_o = self._jump.compose(self._to_odom_2d(self._reported))
        roll, pitch, _ = rpy_from_matrix(world_T_tracked.R)
        z = float(world_T_tracked.t[2] - self._origin.t[2])
        lv = tuple(float(a) + p.velocity_noise * float(n) for a, n in zip(linear_velocity, noise[:3]))
        av = tuple(float(a) + p.angular_velocity_noise * float(n) for a, n in zip(angular_velocity, noise[3:]))
        return VioSample(
            time=t,
            position=(rep_o.x, rep_o.y, z),
            orientation=quaternion_from_rpy(roll, pitch, rep_o.yaw),
            linear_velocity=lv,
            angular_velocity=av,
            pose_covariance=_diag6(p.linear_covariance * 10.0 ** (3 - conf)),
            twist_covariance=_diag6(p.angular_covariance * 10.0 ** (4 - conf)),
            confidence=conf,
        )

    def _propagate(self, true2d: Pose2D, dt: float) -> Pose2D:
        p = self.p
        inc = self._last_true.inverse().compose(true2d)  # true motion, in the previous body frame
        c, s = math.cos(self._misalign), math.sin(self._misalign)
        dx = self._scale * (c * inc.x - s * inc.y)
        dy = self._scale * (s * inc.x + c * inc.y)
        n = self._rng.standard_normal(3)
        sq = math.sqrt(dt)
        dx += p.position_random_walk * sq * float(n[0])
        dy += p.position_random_walk * sq * float(n[1])
        dyaw = inc.yaw + p.yaw_random_walk * sq * float(n[2])
        return self._reported.compose(Pose2D.make(dx, dy, dyaw))


def _planar(T: Transform3D) -> Pose2D:
    return Pose2D.make(float(T.t[0]), float(T.t[1]), T.yaw())
