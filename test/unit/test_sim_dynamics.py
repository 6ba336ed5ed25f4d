"""Simulator dynamics: thrust map, straight line, REP-103 turning, top speed, wind, current, integration."""

from __future__ import annotations

import dataclasses
import math

import pytest

from usv_docking.geometry import Pose2D
from usv_docking.sim.config import load_boat_config, load_world_config
from usv_docking.sim.dynamics import BoatSimulator, BoatState, UsvDynamics, WaveMotion, WindModel, pwm_to_thrust

pytestmark = pytest.mark.py38

BOAT = load_boat_config()
WORLD = load_world_config()
TP = BOAT.thrusters
DT = 1.0 / 200.0
FAR = Pose2D(1e4, 1e4, 0.0)  # a dock nowhere near


def _dyn():
    return UsvDynamics(BOAT.hull, TP, BOAT.integration, WORLD.wind.air_density)


def _run(pwm_l, pwm_r, seconds, state=None, dyn=None, dt=DT):
    dyn = dyn or _dyn()
    s = state or BoatState()
    for _ in range(int(round(seconds / dt))):
        s = dyn.step(s, pwm_l, pwm_r, dt)
    return s


def _calm_world(**wind):
    w = dict(mean_speed=0.0, gust_std=0.0, direction_std=0.0)
    w.update(wind)
    return dataclasses.replace(WORLD, wind=dataclasses.replace(WORLD.wind, **w),
                               current=dataclasses.replace(WORLD.current, speed=0.0))


def test_thrust_map_neutral_deadband_saturation_and_weaker_reverse():
    assert pwm_to_thrust(1500.0, TP) == 0.0
    assert pwm_to_thrust(1500.0 + TP.pwm_deadband, TP) == 0.0
    assert pwm_to_thrust(1500.0 - TP.pwm_deadband, TP) == 0.0
    assert pwm_to_thrust(1900.0, TP) == pytest.approx(TP.max_thrust_forward)
    assert pwm_to_thrust(2300.0, TP) == pwm_to_thrust(1900.0, TP)  # saturation
    assert pwm_to_thrust(1100.0, TP) == pytest.approx(-TP.reverse_ratio * TP.max_thrust_forward)
    assert pwm_to_thrust(700.0, TP) == pwm_to_thrust(1100.0, TP)
    for d in (50.0, 150.0, 300.0, 400.0):
        assert 0.0 < -pwm_to_thrust(1500.0 - d, TP) < pwm_to_thrust(1500.0 + d, TP)
    values = [pwm_to_thrust(p, TP) for p in range(1000, 2001, 10)]
    assert values == sorted(values)
    with pytest.raises(ValueError):
        pwm_to_thrust(float("nan"), TP)


@pytest.mark.parametrize("expo", [0.0, 0.3, 0.65, 1.0])
def test_thrust_curve_follows_the_expo_convention_ahead_and_astern(expo):
    p = dataclasses.replace(TP, thrust_expo=expo)
    fwd_span = TP.pwm_max - TP.pwm_neutral - TP.pwm_deadband
    rev_span = TP.pwm_neutral - TP.pwm_deadband - TP.pwm_min
    for x in (0.1, 0.25, 0.5, 0.8, 1.0):
        want = TP.max_thrust_forward * ((1.0 - expo) * x + expo * x * x)
        assert pwm_to_thrust(TP.pwm_neutral + TP.pwm_deadband + x * fwd_span, p) == pytest.approx(want)
        got = pwm_to_thrust(TP.pwm_neutral - TP.pwm_deadband - x * rev_span, p)
        assert got == pytest.approx(-TP.reverse_ratio * want)
    # The ends and the deadband do not move with the curve; the map stays monotonic.
    assert pwm_to_thrust(TP.pwm_max, p) == pytest.approx(TP.max_thrust_forward)
    assert pwm_to_thrust(TP.pwm_neutral + TP.pwm_deadband, p) == 0.0
    values = [pwm_to_thrust(q, p) for q in range(1000, 2001, 10)]
    assert values == sorted(values)


def test_quadratic_thrust_curve_is_weaker_at_part_pwm_than_linear():
    quad = dataclasses.replace(TP, thrust_expo=1.0)
    for pwm in (1600.0, 1700.0, 1800.0, 1400.0, 1300.0):
        assert 0.0 < abs(pwm_to_thrust(pwm, quad)) < abs(pwm_to_thrust(pwm, TP))
    # Thrust proportional to the PWM offset (beyond the deadband) squared.
    a, b = pwm_to_thrust(1525.0 + 93.75, quad), pwm_to_thrust(1525.0 + 187.5, quad)
    assert b == pytest.approx(4.0 * a)


def test_equal_thrust_drives_a_straight_line():
    s = _run(1700.0, 1700.0, 10.0)
    assert s.x > 3.0
    assert s.y == 0.0 and s.yaw == 0.0 and s.v == 0.0 and s.r == 0.0


def test_more_right_thrust_turns_left_rep103():
    left = _run(1600.0, 1800.0, 3.0)
    right = _run(1800.0, 1600.0, 3.0)
    assert left.r > 0.2 and left.yaw > 0.3  # positive yaw = counter-clockwise = left
    assert left.y > 0.0  # and the path bends to the left
    assert right.yaw == pytest.approx(-left.yaw, rel=1e-9)
    assert right.y == pytest.approx(-left.y, rel=1e-9)


def test_top_speed_is_drag_limited_and_plausible():
    s = _run(1900.0, 1900.0, 40.0)
    s2 = _run(1900.0, 1900.0, 1.0, state=s)
    h = BOAT.hull
    # Steady state of d_u U + (d_uu + air drag) U^2 = 2 T_max: in still air the
    # hull still meets a head wind of its own speed.
    air = 0.5 * WORLD.wind.air_density * h.wind_coefficient_surge * h.windage_area_frontal
    a, b, c = h.damping_surge_quadratic + air, h.damping_surge_linear, -2.0 * TP.max_thrust_forward
    u_ss = (-b + math.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)
    assert 1.0 <= s.u <= 2.0
    assert s.u == pytest.approx(u_ss, rel=1e-4)
    assert abs(s2.u - s.u) < 1e-4  # no longer accelerating


def test_reverse_is_weaker_than_forward():
    fwd = _run(1900.0, 1900.0, 30.0)
    rev = _run(1100.0, 1100.0, 30.0)
    assert rev.u < 0.0
    assert 0.5 * fwd.u < -rev.u < fwd.u


def test_thruster_lag_is_first_order():
    s = _run(1900.0, 1900.0, TP.time_constant)
    assert s.thrust_left / TP.max_thrust_forward == pytest.approx(1.0 - math.exp(-1.0), abs=1e-4)


def test_rk4_converges_and_large_steps_are_substepped():
    fine = _run(1750.0, 1650.0, 8.0, dt=0.001)
    coarse = _run(1750.0, 1650.0, 8.0, dt=DT)
    big = _run(1750.0, 1650.0, 8.0, dt=0.05)  # 10 substeps of 5 ms
    assert math.hypot(fine.x - coarse.x, fine.y - coarse.y) < 1e-5
    assert big.as_tuple() == pytest.approx(coarse.as_tuple(), abs=1e-9)
    with pytest.raises(ValueError):
        _dyn().step(BoatState(), 1500, 1500, -0.01)


def test_wind_pushes_a_neutral_boat_downwind():
    world = _calm_world(mean_speed=3.36, from_direction=math.pi / 2)  # from +y: blows toward -y
    sim = BoatSimulator(BOAT, world, FAR)
    for _ in range(int(20.0 / DT)):
        sim.step(1500.0, 1500.0, DT)
    dx, dy = sim.state.x, sim.state.y
    assert -dy > 0.5
    assert -dy > 0.9 * math.hypot(dx, dy)
    # No wind: nothing moves.
    still = BoatSimulator(BOAT, _calm_world(), FAR)
    for _ in range(200):
        still.step(1500.0, 1500.0, DT)
    assert still.state.as_tuple() == BoatState().as_tuple()


def test_a_neutral_boat_drifts_with_the_current():
    world = dataclasses.replace(_calm_world(), current=dataclasses.replace(WORLD.current, speed=0.2, to_direction=1.0))
    sim = BoatSimulator(BOAT, world, FAR)
    for _ in range(int(40.0 / DT)):
        sim.step(1500.0, 1500.0, DT)
    vx, vy = sim.state.world_velocity()
    assert vx == pytest.approx(0.2 * math.cos(1.0), abs=0.005)
    assert vy == pytest.approx(0.2 * math.sin(1.0), abs=0.005)


def test_gusts_are_seeded_and_have_the_configured_spread():
    a, b, c = WindModel(WORLD.wind, 1), WindModel(WORLD.wind, 1), WindModel(WORLD.wind, 2)
    speeds = []
    for _ in range(20000):
        for w in (a, b, c):
            w.step(0.05)
        assert a.velocity() == b.velocity()
        speeds.append(a.speed)
    assert a.velocity() != c.velocity()
    mean = sum(speeds) / len(speeds)
    std = math.sqrt(sum((s - mean) ** 2 for s in speeds) / len(speeds))
    assert mean == pytest.approx(WORLD.wind.mean_speed, abs=0.4)
    assert std == pytest.approx(WORLD.wind.gust_std, rel=0.35)


def test_simulator_is_deterministic_under_a_seed():
    def trajectory(seed):
        sim = BoatSimulator(BOAT, WORLD, FAR, seed=seed)
        out = []
        for k in range(600):
            sim.step(1650.0 + (k % 7), 1700.0, DT)
            out.append(sim.state.as_tuple())
        return out

    assert trajectory(3) == trajectory(3)
    assert trajectory(3) != trajectory(4)


def test_wave_motion_is_small_periodic_and_seeded():
    w1, w2, w3 = WaveMotion(WORLD.waves, 1), WaveMotion(WORLD.waves, 1), WaveMotion(WORLD.waves, 2)
    p = WORLD.waves
    samples = [w1.attitude(0.01 * k) for k in range(2000)]
    assert samples == [w2.attitude(0.01 * k) for k in range(2000)]
    assert samples != [w3.attitude(0.01 * k) for k in range(2000)]
    rolls = [s[0] for s in samples]
    assert max(abs(r) for r in rolls) <= 1.3 * p.roll_amplitude
    assert max(rolls) > 0.7 * p.roll_amplitude and min(rolls) < -0.7 * p.roll_amplitude
