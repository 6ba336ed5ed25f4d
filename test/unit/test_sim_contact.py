"""Simulator hull-dock contact: detection with impact speed, and no passing through the cubes."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from usv_docking.dock_model import load_dock_model
from usv_docking.geometry import Pose2D
from usv_docking.sim.config import load_boat_config, load_world_config
from usv_docking.sim.dynamics import BoatSimulator, BoatState, DockContact, OrientedRect

pytestmark = pytest.mark.py38

BOAT = load_boat_config()
WORLD = load_world_config()
CALM = dataclasses.replace(
    WORLD,
    wind=dataclasses.replace(WORLD.wind, mean_speed=0.0, gust_std=0.0, direction_std=0.0),
    current=dataclasses.replace(WORLD.current, speed=0.0),
)
DOCK = Pose2D(3.0, -2.0, 0.7)  # an arbitrary dock pose: the maths must not assume D = W
LAYOUT = load_dock_model()
DT = 1.0 / 200.0
TOL = 0.02  # [m] how far the hull may sink into a cube within one substep


def _sim(rel_start, u=0.0, boat=BOAT):
    start = BoatState.at(DOCK.compose(rel_start), u=u)
    return BoatSimulator(boat, CALM, DOCK, start)


def _in_dock(sim):
    return DOCK.inverse().compose(sim.pose())


def _max_penetration(rel):
    """Deepest sample point of the hull footprint inside any cube [m] (independent of the SAT code)."""
    half_l, half_w = BOAT.hull.length / 2, BOAT.hull.width / 2
    xs, ys = np.meshgrid(np.linspace(-half_l, half_l, 23), np.linspace(-half_w, half_w, 17))
    c, s = math.cos(rel.yaw), math.sin(rel.yaw)
    px = rel.x + c * xs - s * ys
    py = rel.y + s * xs + c * ys
    deepest = 0.0
    h = LAYOUT.block_size / 2
    for bx, by in LAYOUT.block_centres():
        depth = np.minimum(h - np.abs(px - bx), h - np.abs(py - by))
        deepest = max(deepest, float(depth.max()))
    return deepest


def _drive(sim, pwm_l, pwm_r, seconds):
    events, deepest = [], 0.0
    for _ in range(int(round(seconds / DT))):
        events.extend(sim.step(pwm_l, pwm_r, DT))
        deepest = max(deepest, _max_penetration(_in_dock(sim)))
    return events, deepest


def test_sat_detects_overlap_and_points_the_normal_out_of_the_obstacle():
    block = OrientedRect(0.0, 0.0, 0.0, 0.25, 0.25)
    hull = OrientedRect(0.75, 0.1, 0.0, 0.55, 0.39)  # overlaps 5 cm along x
    depth, nx, ny, _ = DockContact.penetration(hull, block)
    assert depth == pytest.approx(0.05)
    assert (nx, ny) == pytest.approx((1.0, 0.0))
    assert DockContact.penetration(OrientedRect(0.81, 0.0, 0.0, 0.55, 0.39), block) is None
    # Rotated 45 deg: its half extent along y is (0.55 + 0.39) / sqrt(2) = 0.665 m.
    rot = OrientedRect(0.0, 0.85, math.pi / 4, 0.55, 0.39)
    pen = DockContact.penetration(rot, block)
    assert pen is not None and pen[2] > 0.0  # pushed toward +y, away from the block
    assert DockContact.penetration(OrientedRect(0.0, 0.92, math.pi / 4, 0.55, 0.39), block) is None


def test_docked_and_still_is_not_a_contact():
    sim = _sim(Pose2D(0.0, 0.0, 0.0))
    assert sim.step(1500.0, 1500.0, 1.0) == []
    assert not sim.contact.in_contact


def test_driving_into_the_back_wall_is_detected_with_its_impact_speed():
    sim = _sim(Pose2D(-0.3, 0.0, 0.0))  # inside the docking area, bow 0.5 m from the wall
    speeds, events, deepest = [], [], 0.0
    for _ in range(int(3.0 / DT)):
        speeds.append(sim.state.u)
        events.extend(sim.step(1900.0, 1900.0, DT))
        deepest = max(deepest, _max_penetration(_in_dock(sim)))
    # The first hit, then ever smaller bounces (restitution), then it rests against the wall.
    ev = events[0]
    bounces = [e.impact_speed for e in events]
    assert bounces == sorted(bounces, reverse=True) and bounces[-1] < 0.1 * bounces[0]
    assert bounces[1] == pytest.approx(BOAT.contact.restitution * bounces[0], rel=0.05)
    k = int(round(ev.time / DT)) - 1
    assert ev.impact_speed == pytest.approx(speeds[k], rel=0.05)
    assert ev.impact_speed > 0.3
    # The normal points from the wall back out toward the opening: -x of D, in W.
    assert ev.normal == pytest.approx((-math.cos(DOCK.yaw), -math.sin(DOCK.yaw)), abs=1e-9)
    bx, by = LAYOUT.block_centres()[ev.block]
    assert (bx, by) == pytest.approx((1.0, 0.0))  # the back-wall cube dead ahead
    assert ev.point == pytest.approx(DOCK.transform_point(0.75, 0.0), abs=1e-2)
    rel = _in_dock(sim)
    assert rel.x + 0.55 <= 0.75 + TOL  # bow at the wall, not through it
    assert deepest < TOL
    assert abs(sim.state.u) < 0.05  # pinned against the wall by the thrust


def test_ramming_at_full_speed_from_outside_does_not_pass_through():
    sim = _sim(Pose2D(5.0, 0.2, math.pi), u=1.79)  # behind the dock, heading at the back wall
    events, deepest = _drive(sim, 1900.0, 1900.0, 6.0)
    assert events and events[0].impact_speed > 1.5
    assert deepest < TOL
    assert _in_dock(sim).x > 1.75 + 0.55 - TOL


def test_driving_sideways_into_an_arm_and_at_a_corner_is_stopped():
    sim = _sim(Pose2D(0.0, 3.0, -math.pi / 2), u=1.0)  # heading -y of D at the left arm
    events, deepest = _drive(sim, 1800.0, 1800.0, 5.0)
    assert events and deepest < TOL
    assert _in_dock(sim).y > 1.25 + 0.55 - 0.1  # it may slide and turn along the arm, not cross it
    sim = _sim(Pose2D(-2.5, 2.0, -0.8), u=0.8)  # oblique, at the end of the left arm
    events, deepest = _drive(sim, 1800.0, 1750.0, 6.0)
    assert events and deepest < TOL


def test_without_contact_the_hull_would_pass_through():
    boat = dataclasses.replace(BOAT, contact=dataclasses.replace(BOAT.contact, enabled=False))
    sim = _sim(Pose2D(-0.3, 0.0, 0.0), boat=boat)
    events, deepest = _drive(sim, 1900.0, 1900.0, 3.0)
    assert events == [] and deepest > 0.2  # the checks above can fail


def test_restitution_bounces_the_hull_back():
    boat = dataclasses.replace(BOAT, contact=dataclasses.replace(BOAT.contact, restitution=0.5, friction=0.0))
    sim = _sim(Pose2D(3.0, 0.0, math.pi), u=0.6, boat=boat)  # coasting at the outer back wall
    before = None
    for _ in range(int(3.0 / DT)):
        u_prev = sim.state.u
        if sim.step(1500.0, 1500.0, DT):
            before = u_prev
            break
    assert before is not None
    assert sim.state.u == pytest.approx(-0.5 * before, rel=0.1)
