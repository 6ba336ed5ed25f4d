"""Simulated T265 VIO: drift that grows, realsense-style covariance, and faults as configured."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from usv_docking.geometry import GeometryError, Pose2D, Transform3D, wrap_angle
from usv_docking.sim.config import load_boat_config
from usv_docking.sim.vio import VioSimulator, rpy_from_matrix

pytestmark = pytest.mark.py38

BASE = load_boat_config().vio
QUIET = dataclasses.replace(BASE, position_random_walk=0.0, yaw_random_walk=0.0, distance_drift=0.0,
                            velocity_noise=0.0, angular_velocity_noise=0.0, origin_at_start=False)


def _vio(**kw):
    return dataclasses.replace(QUIET, **kw)


def _pose(x, y, yaw, z=0.25):
    return Transform3D.from_pose2d(Pose2D.make(x, y, yaw), z)


def _run(p, seed, seconds, rate, path=lambda t: (0.0, 0.0, 0.0)):
    v = VioSimulator(p, seed)
    out = []
    for k in range(int(round(seconds * rate)) + 1):
        t = k / rate
        T = _pose(*path(t))
        out.append((t, T, v.sample(t, T, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))))
    return v, out


def test_noise_free_vio_reports_the_truth_and_starts_at_the_odom_origin():
    path = lambda t: (0.5 * t, 0.1 * t * t, 0.2 * t)  # noqa: E731
    _, out = _run(QUIET, 0, 5.0, 50.0, path)
    for _t, T, s in out:
        assert s.pose2d() == pytest.approx(tuple(T.to_pose2d()), abs=1e-9)
        assert s.position[2] == pytest.approx(0.25)
    c, sn = math.cos(1.0), math.sin(1.0)
    v, out = _run(dataclasses.replace(QUIET, origin_at_start=True), 0, 1.0, 50.0,
                  lambda t: (2.0 + c * t, 3.0 + sn * t, 1.0))
    first, last = out[0][2], out[-1][2]
    assert first.position == pytest.approx((0.0, 0.0, 0.0)) and first.pose2d().yaw == pytest.approx(0.0)
    # 1 m along the start heading (yaw 1 rad in W) is 1 m along +x of camera_odom_frame.
    assert last.position == pytest.approx((1.0, 0.0, 0.0), abs=1e-9)
    assert v.origin.to_pose2d() == pytest.approx((2.0, 3.0, 1.0))


def test_drift_at_rest_grows_like_a_random_walk():
    p = _vio(position_random_walk=0.01, yaw_random_walk=0.002)
    err10, err90 = [], []
    for seed in range(24):
        v, out = _run(p, seed, 90.0, 20.0)
        err10.append(math.hypot(*out[200][2].position[:2]))
        err90.append(math.hypot(*out[-1][2].position[:2]))
    # Expected RMS: 0.01 * sqrt(2 t): 0.045 m at 10 s, 0.134 m at 90 s (ratio 3).
    rms10 = math.sqrt(np.mean(np.square(err10)))
    rms90 = math.sqrt(np.mean(np.square(err90)))
    assert rms10 == pytest.approx(0.01 * math.sqrt(20.0), rel=0.4)
    assert rms90 == pytest.approx(0.01 * math.sqrt(180.0), rel=0.4)
    assert rms90 > 2.0 * rms10


def test_drift_grows_with_the_distance_travelled():
    p = _vio(distance_drift=0.01)
    errs = []
    for seed in range(16):
        v, out = _run(p, seed, 50.0, 10.0, lambda t: (1.0 * t, 0.0, 0.0))  # 50 m straight
        t, T, s = out[-1]
        errs.append(math.hypot(s.position[0] - T.t[0], s.position[1] - T.t[1]))
        assert v.drift(T).distance() == pytest.approx(errs[-1], abs=1e-9)
    rms = math.sqrt(np.mean(np.square(errs)))
    # Scale and misalignment errors, each 1 % (1-sigma), over 50 m: sqrt(2) * 0.5 m RMS.
    assert rms == pytest.approx(math.sqrt(2.0) * 0.5, rel=0.45)
    _, still = _run(QUIET, 0, 50.0, 10.0, lambda t: (1.0 * t, 0.0, 0.0))
    assert still[-1][2].position[0] == pytest.approx(50.0, abs=1e-9)


def test_yaw_drift_rotates_later_motion():
    p = _vio(yaw_random_walk=0.02)
    v, out = _run(p, 1, 20.0, 20.0, lambda t: (0.0, 0.0, 0.0))
    yaw_err = out[-1][2].pose2d().yaw
    assert abs(yaw_err) > 0.005
    # Now move 10 m straight along true +x: the report goes off at the yaw error
    # (moved fast, so the yaw walk adds little meanwhile).
    t0 = out[-1][0]
    s = None
    for k in range(1, 101):
        s = v.sample(t0 + 1e-4 * k, _pose(0.1 * k, 0.0, 0.0), (0, 0, 0), (0, 0, 0))
    assert math.atan2(s.position[1], s.position[0]) == pytest.approx(yaw_err, abs=0.01)


def test_scheduled_faults_happen_when_configured():
    sched = ({"kind": "nan", "time": 1.0, "duration": 0.1},
             {"kind": "dropout", "time": 2.0, "duration": 0.5},
             {"kind": "jump", "time": 4.0, "dx": 1.0, "dy": -0.5, "dyaw": 0.1})
    v, out = _run(_vio(schedule=sched), 0, 8.0, 200.0)
    by_t = {round(t, 3): s for t, _, s in out}
    nan_ts = [t for t, _, s in out if s is not None and not s.is_finite()]
    assert nan_ts[0] == pytest.approx(1.0) and nan_ts[-1] == pytest.approx(1.095) and len(nan_ts) == 20
    assert by_t[1.05].confidence == 0 and math.isnan(by_t[1.05].pose_covariance[0])
    with pytest.raises(GeometryError):
        by_t[1.05].pose2d()
    # Low confidence for a second after the burst, then back to 3; covariance as realsense-ros.
    assert by_t[1.5].confidence == 1 and by_t[1.5].pose_covariance[0] == pytest.approx(0.01 * 100)
    assert by_t[3.0].confidence == 3 and by_t[3.0].pose_covariance[0] == pytest.approx(0.01)
    assert by_t[3.0].twist_covariance[0] == pytest.approx(0.01 * 10) and by_t[3.0].pose_covariance[1] == 0.0
    dropped = [t for t, _, s in out if s is None]
    assert dropped[0] == pytest.approx(2.0) and dropped[-1] == pytest.approx(2.495) and len(dropped) == 100
    # The jump moves the report and stays.
    assert by_t[3.995].position[:2] == pytest.approx((0.0, 0.0), abs=1e-12)
    for t in (4.0, 6.0, 8.0):
        s = by_t[t]
        assert s.position[:2] == pytest.approx((1.0, -0.5), abs=1e-9)
        assert s.pose2d().yaw == pytest.approx(0.1, abs=1e-9)
    assert [k for _, k in v.fault_log] == ["nan", "dropout", "jump"]


def test_random_faults_follow_their_rates():
    p = _vio(jump_rate=0.5, nan_rate=0.2, dropout_rate=0.1)
    v, out = _run(p, 5, 200.0, 50.0)
    kinds = [k for _, k in v.fault_log]
    assert 60 <= kinds.count("jump") <= 140  # Poisson, mean 100
    assert 20 <= kinds.count("nan") <= 60  # mean 40
    assert 8 <= kinds.count("dropout") <= 35  # mean 20
    assert any(s is None for _, _, s in out)
    assert any(s is not None and not s.is_finite() for _, _, s in out)
    none, _ = _run(QUIET, 5, 200.0, 50.0)
    assert none.fault_log == []


def test_vio_is_deterministic_under_a_seed():
    p = dataclasses.replace(BASE, jump_rate=0.2, nan_rate=0.2, origin_at_start=False)

    def run(seed):
        _, out = _run(p, seed, 20.0, 50.0, lambda t: (0.3 * t, math.sin(t), 0.1 * t))
        return [None if s is None else (s.position, s.orientation, s.confidence) for _, _, s in out]

    a, b, c = run(2), run(2), run(3)
    assert repr(a) == repr(b)  # NaNs compare unequal, their repr does not
    assert repr(a) != repr(c)


def test_twist_noise_and_roll_pitch_pass_through():
    p = _vio(velocity_noise=0.01)
    v = VioSimulator(p, 0)
    R = Transform3D.from_quaternion((0, 0, 0.25), (0.0174524, 0.0, 0.0, 0.9998477))  # 2 deg roll
    s = v.sample(0.0, R, (0.5, 0.0, 0.0), (0.0, 0.0, 0.1))
    roll, pitch, yaw = rpy_from_matrix(Transform3D.from_quaternion((0, 0, 0), s.orientation).R)
    assert roll == pytest.approx(math.radians(2.0), abs=1e-6) and wrap_angle(yaw) == pytest.approx(0.0, abs=1e-9)
    assert s.linear_velocity[0] == pytest.approx(0.5, abs=0.05) and s.linear_velocity[0] != 0.5
    assert s.angular_velocity == (0.0, 0.0, 0.1)
    with pytest.raises(ValueError):
        v.sample(-1.0, R, (0, 0, 0), (0, 0, 0))
