"""The Simulation facade without images: clocks, ground truth, camera_pose twist, determinism."""

from __future__ import annotations

import dataclasses
import math

import pytest

from usv_docking.geometry import Pose2D, relative_pose
from usv_docking.sim.config import load_boat_config, load_world_config
from usv_docking.sim.simulation import Simulation
from usv_docking.sim.world import Scene

pytestmark = pytest.mark.py38

BOAT = load_boat_config()
WORLD = load_world_config()


def _sim(seed=1, boat=BOAT, world=WORLD, start=None):
    scene = Scene.random(seed, world)
    start = start or scene.dock_pose.compose(Pose2D(-6.0, 0.5, 0.1))
    return Simulation(boat, world, scene, start, seed=seed, render=False)


def _drive(sim, seconds, pwm=(1700.0, 1620.0)):
    odom = []
    while sim.t < seconds - 1e-9:
        if sim.odometry_due():
            odom.append(sim.sample_odometry())
        if sim.image_due():
            sim.take_image_slot()
        sim.step(pwm[0], pwm[1], 0.005)
    return odom


def test_odometry_runs_at_200_hz_and_frames_are_scheduled_at_30_hz():
    sim = _sim()
    frames = 0
    odom = 0
    while sim.t < 2.0 - 1e-9:
        if sim.odometry_due():
            sim.sample_odometry()
            odom += 1
        if sim.image_due():
            sim.take_image_slot()
            frames += 1
        sim.step(1600.0, 1600.0, 0.005)
    assert odom == 400 and frames == 60
    assert not sim.odometry_due() or sim.t == pytest.approx(2.0)


def test_ground_truth_is_consistent():
    sim = _sim(3)
    _drive(sim, 3.0)
    assert sim.dock_relative_pose() == relative_pose(sim.true_pose(), sim.dock_pose)
    assert sim.true_pose() == sim.state.pose()
    u, v, r = sim.true_velocity()
    assert u > 0.2 and r < 0.0  # more left than right thrust turns right (negative yaw rate)
    T = sim.world_T_camera_pose()
    b = sim.true_pose()
    # The camera sits 0.45 m ahead of base_link (plus a little wave tilt).
    assert math.hypot(T.t[0] - b.x, T.t[1] - b.y) == pytest.approx(0.45, abs=0.01)
    info = sim.camera_info()
    assert info.K[0] == pytest.approx(sim.camera.fx) and info.distortion_model == "equidistant"


def test_camera_pose_twist_adds_the_lever_arm():
    calm = dataclasses.replace(WORLD, waves=dataclasses.replace(WORLD.waves, roll_amplitude=0.0,
                                                                pitch_amplitude=0.0, heave_amplitude=0.0))
    sim = _sim(2, world=calm)
    _drive(sim, 2.0, pwm=(1600.0, 1850.0))
    (vx, vy, vz), (wx, wy, wz) = sim.camera_pose_twist()
    u, v, r = sim.true_velocity()
    assert (vx, vy, vz) == pytest.approx((u, v + 0.45 * r, 0.0), abs=1e-12)
    assert (wx, wy, wz) == pytest.approx((0.0, 0.0, r), abs=1e-12)


def test_vio_starts_at_the_odom_origin_and_reports_covariance():
    sim = _sim(5)
    camera_at_start = sim.world_T_camera_pose()
    assert sim.odometry_origin() is None
    odom = _drive(sim, 1.0)
    first = odom[0]
    assert first.position == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    # camera_odom_frame is where camera_pose_frame was at the first sample (planar part and height).
    assert tuple(sim.odometry_origin().to_pose2d()) == pytest.approx(tuple(camera_at_start.to_pose2d()), abs=1e-12)
    assert sim.odometry_origin().t[2] == pytest.approx(camera_at_start.t[2], abs=1e-12)
    assert all(o.confidence == 3 and o.pose_covariance[0] == pytest.approx(0.01) for o in odom)
    last = odom[-1]
    # The VIO's planar report agrees with the truth expressed in camera_odom_frame (little drift in 1 s).
    origin = sim.odometry_origin().to_pose2d()
    truth = origin.inverse().compose(sim.world_T_camera_pose().to_pose2d())
    assert math.hypot(last.position[0] - truth.x, last.position[1] - truth.y) < 0.05


def test_whole_simulation_is_deterministic_under_a_seed():
    def run(seed):
        sim = _sim(seed)
        odom = _drive(sim, 4.0)
        return tuple(sim.state.as_tuple()), [o.position for o in odom[::50]], sim.wind_velocity()

    assert run(6) == run(6)
    assert run(6) != run(7)
