"""Plant variation: draws within the issue's ranges, apply() changes the dynamics, the identity changes nothing."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from usv_docking.geometry import Pose2D
from usv_docking.sim.config import SimConfigError, load_boat_config, load_world_config
from usv_docking.sim.dynamics import BoatSimulator, pwm_to_thrust
from usv_docking.sim.variation import NOMINAL, VARIATION_RANGES, PlantVariation, draw_variation, nominal

pytestmark = pytest.mark.py38

BOAT = load_boat_config()
WORLD = load_world_config()
FAR = Pose2D(1e4, 1e4, 0.0)  # a dock nowhere near
DT = 0.02


def _calm():
    return dataclasses.replace(
        WORLD, wind=dataclasses.replace(WORLD.wind, mean_speed=0.0, gust_std=0.0, direction_std=0.0),
        current=dataclasses.replace(WORLD.current, speed=0.0))


def _sim(boat):
    return BoatSimulator(boat, _calm(), FAR, seed=1)


def _run(boat, pwm_l, pwm_r, seconds):
    sim = _sim(boat)
    for _ in range(int(round(seconds / DT))):
        sim.step(pwm_l, pwm_r, DT)
    return sim.state


def test_draws_stay_inside_the_ranges_and_cover_them():
    rng = np.random.RandomState(17)
    draws = [draw_variation(rng) for _ in range(1000)]
    for name, (lo, hi, dist) in VARIATION_RANGES.items():
        v = np.array([getattr(d, name) for d in draws])
        assert v.min() >= lo and v.max() <= hi, name
        # Covered: the extremes come within 2 % of the range of each bound, and every tenth is hit.
        if dist == "log-uniform":
            v, lo, hi = np.log(v), math.log(lo), math.log(hi)
        assert v.min() < lo + 0.02 * (hi - lo) and v.max() > hi - 0.02 * (hi - lo), name
        counts = np.histogram(v, bins=10, range=(lo, hi))[0]
        assert counts.min() > 50, (name, counts)  # 100 expected per bin
    # The ranges, read back from the draws.
    mass = [d.mass_scale for d in draws]
    assert 0.7 <= min(mass) < 0.72 and 1.28 < max(mass) <= 1.3
    lag = [d.thruster_time_constant for d in draws]
    assert 0.05 <= min(lag) and max(lag) <= 0.3
    # Log-uniform yaw damping: as many draws halve (below 1) as double (above 1).
    below = sum(d.yaw_damping_scale < 1.0 for d in draws)
    assert 430 < below < 570


def test_draws_are_seeded():
    a = [draw_variation(np.random.RandomState(5)) for _ in range(3)]
    b = draw_variation(np.random.RandomState(6))
    assert a[0] == a[1] == a[2] != b


def test_identity_leaves_the_config_equal():
    assert NOMINAL.apply(BOAT) == BOAT
    assert nominal(BOAT).apply(BOAT) == BOAT
    n = nominal(BOAT)
    assert (n.thrust_expo, n.reverse_ratio, n.thruster_time_constant) == (
        BOAT.thrusters.thrust_expo, BOAT.thrusters.reverse_ratio, BOAT.thrusters.time_constant)


def test_apply_scales_mass_and_yaw_damping_together_and_sets_the_thrusters():
    v = PlantVariation(mass_scale=1.3, thrust_expo=1.0, reverse_ratio=0.5, yaw_damping_scale=2.0,
                       thruster_time_constant=0.3)
    b = v.apply(BOAT)
    h0, h = BOAT.hull, b.hull
    for name in ("mass", "yaw_inertia", "added_mass_surge", "added_mass_sway", "added_inertia_yaw"):
        assert getattr(h, name) == pytest.approx(1.3 * getattr(h0, name)), name
    for name in ("damping_yaw_linear", "damping_yaw_quadratic"):
        assert getattr(h, name) == pytest.approx(2.0 * getattr(h0, name)), name
    assert h.damping_surge_linear == h0.damping_surge_linear and h.length == h0.length
    assert (b.thrusters.thrust_expo, b.thrusters.reverse_ratio, b.thrusters.time_constant) == (1.0, 0.5, 0.3)
    assert b.camera == BOAT.camera and b.vio == BOAT.vio
    assert BOAT.hull.mass == 18.0  # the original is untouched


def test_a_heavier_boat_accelerates_slower():
    # Half a second from rest, before the drag catches up: the speed goes nearly as 1 / mass.
    light = _run(PlantVariation(mass_scale=0.7).apply(BOAT), 1800.0, 1800.0, 0.5)
    heavy = _run(PlantVariation(mass_scale=1.3).apply(BOAT), 1800.0, 1800.0, 0.5)
    assert 0.0 < heavy.u < 0.8 * light.u
    assert heavy.x < light.x


def _time_to_63_percent(boat):
    sim = _sim(boat)
    target = (1.0 - math.exp(-1.0)) * pwm_to_thrust(1900.0, boat.thrusters)
    t = 0.0
    while sim.state.thrust_left < target:
        sim.step(1900.0, 1900.0, 0.005)
        t += 0.005
        assert t < 5.0
    return t


def test_a_slower_thruster_reaches_63_percent_of_a_step_later():
    fast = _time_to_63_percent(PlantVariation(thruster_time_constant=0.05).apply(BOAT))
    slow = _time_to_63_percent(PlantVariation(thruster_time_constant=0.3).apply(BOAT))
    assert fast == pytest.approx(0.05, abs=0.006)
    assert slow == pytest.approx(0.3, abs=0.006)


def test_a_quadratic_thrust_curve_gives_less_thrust_at_half_pwm():
    lin = PlantVariation(thrust_expo=0.0).apply(BOAT).thrusters
    quad = PlantVariation(thrust_expo=1.0).apply(BOAT).thrusters
    half = 1500.0 + BOAT.thrusters.pwm_deadband + 0.5 * (400.0 - BOAT.thrusters.pwm_deadband)
    assert pwm_to_thrust(half, quad) == pytest.approx(0.5 * pwm_to_thrust(half, lin))
    assert pwm_to_thrust(1900.0, quad) == pytest.approx(pwm_to_thrust(1900.0, lin))  # same full thrust
    # ... and in the water: at the same half PWM the quadratic boat runs slower.
    u_lin = _run(PlantVariation(thrust_expo=0.0).apply(BOAT), half, half, 20.0).u
    u_quad = _run(PlantVariation(thrust_expo=1.0).apply(BOAT), half, half, 20.0).u
    assert 0.0 < u_quad < 0.8 * u_lin


def test_more_yaw_damping_turns_slower():
    spin = dict(pwm_l=1300.0, pwm_r=1700.0, seconds=10.0)
    soft = _run(PlantVariation(yaw_damping_scale=0.5).apply(BOAT), **spin)
    stiff = _run(PlantVariation(yaw_damping_scale=2.0).apply(BOAT), **spin)
    assert 0.0 < stiff.r < 0.8 * soft.r


def test_weaker_reverse_backs_slower():
    strong = _run(PlantVariation(reverse_ratio=0.8).apply(BOAT), 1200.0, 1200.0, 10.0)
    weak = _run(PlantVariation(reverse_ratio=0.5).apply(BOAT), 1200.0, 1200.0, 10.0)
    assert strong.u < weak.u < 0.0


def test_as_dict_round_trips_through_json():
    v = draw_variation(np.random.RandomState(3))
    d = json.loads(json.dumps(v.as_dict()))
    assert set(d) == set(VARIATION_RANGES)
    assert PlantVariation(**d) == v
    assert PlantVariation(**json.loads(json.dumps(NOMINAL.as_dict()))) == NOMINAL


@pytest.mark.parametrize("kwargs,message", [
    (dict(mass_scale=0.0), r"plant variation\.mass_scale: must be a finite number > 0"),
    (dict(yaw_damping_scale=float("nan")), r"yaw_damping_scale"),
    (dict(thrust_expo=1.5), r"plant variation\.thrust_expo: 1\.5 \[-\] must be <= 1"),
    (dict(reverse_ratio=0.0), r"plant variation\.reverse_ratio: 0\.0 \[-\] must be > 0"),
    (dict(thruster_time_constant=-0.1), r"thruster_time_constant"),
    (dict(thrust_expo="quadratic"), r"thrust_expo: expected a number"),
])
def test_bad_variation_is_rejected_by_name(kwargs, message):
    with pytest.raises(SimConfigError, match=message):
        PlantVariation(**kwargs)


def test_a_variation_that_breaks_the_config_ranges_is_rejected_by_key():
    huge = dataclasses.replace(BOAT, hull=dataclasses.replace(BOAT.hull, mass=9000.0))
    with pytest.raises(SimConfigError, match=r"plant variation\.hull\.mass"):
        PlantVariation(mass_scale=2.0).apply(huge)
