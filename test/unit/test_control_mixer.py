"""Mixer: the paper's equations by hand for alpha = 0.35, beta = 0.5, PWM mapping, CLIP and saturation."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usv_docking.control.mixer import (
    ControlConfigError,
    ControlInputError,
    Mixer,
    MixerConfig,
    effort_to_pwm,
    pwm_fraction_to_thrust,
    pwm_to_effort,
    saturate_efforts,
    thrust_to_pwm_fraction,
    thrust_to_velocity,
    velocity_to_thrust,
)

pytestmark = pytest.mark.py38

ALPHA, BETA = 0.35, 0.5


def test_paper_inverse_kinematics_by_hand():
    # T_r = (beta v + alpha omega) / (2 alpha beta) = (0.175 + 0.0875) / 0.35 = 0.75
    # T_l = (beta v - alpha omega) / (2 alpha beta) = (0.175 - 0.0875) / 0.35 = 0.25
    t = velocity_to_thrust(0.35, 0.25, ALPHA, BETA)
    assert t.right == pytest.approx(0.75)
    assert t.left == pytest.approx(0.25)
    # Forward model: v = alpha (T_r + T_l) = 0.35, omega = beta (T_r - T_l) = 0.25
    v, w = thrust_to_velocity(left=0.25, right=0.75, alpha=ALPHA, beta=BETA)
    assert (v, w) == (pytest.approx(0.35), pytest.approx(0.25))
    # Pure surge: equal thrusts; pure yaw (counter-clockwise, REP-103): right forward, left astern.
    assert velocity_to_thrust(0.35, 0.0, ALPHA, BETA) == (pytest.approx(0.5), pytest.approx(0.5))
    spin = velocity_to_thrust(0.0, 0.25, ALPHA, BETA)
    assert spin.right == pytest.approx(0.25) and spin.left == pytest.approx(-0.25)


@settings(max_examples=200, deadline=None)
@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(0.05, 5), st.floats(0.05, 5))
def test_forward_inverts_inverse(v, w, alpha, beta):
    t = velocity_to_thrust(v, w, alpha, beta)
    v2, w2 = thrust_to_velocity(t.left, t.right, alpha, beta)
    assert v2 == pytest.approx(v, abs=1e-9)
    assert w2 == pytest.approx(w, abs=1e-9)


def test_effort_to_pwm_mapping_and_clip():
    cfg = MixerConfig(ALPHA, BETA, pwm_neutral=1500, pwm_forward_span=400, pwm_reverse_span=300,
                      pwm_min=1100, pwm_max=1900)
    assert effort_to_pwm(0.0, cfg) == 1500
    assert effort_to_pwm(0.5, cfg) == 1700
    assert effort_to_pwm(-0.5, cfg) == 1350  # reverse span 300
    assert effort_to_pwm(1.0, cfg) == 1900
    assert effort_to_pwm(-1.0, cfg) == 1200
    assert effort_to_pwm(3.0, cfg) == 1900  # efforts beyond +-1 are clipped first
    # Rounding is half away from neutral, symmetric: 0.00125 * 400 = 0.5 us
    assert effort_to_pwm(0.00125, cfg) == 1501
    sym = MixerConfig(ALPHA, BETA)
    assert effort_to_pwm(-0.00125, sym) == 1499
    # CLIP: a PWM range narrower than the spans bounds the output.
    narrow = MixerConfig(ALPHA, BETA, pwm_min=1300, pwm_max=1750)
    assert effort_to_pwm(1.0, narrow) == 1750
    assert effort_to_pwm(-1.0, narrow) == 1300
    assert pwm_to_effort(1700, cfg) == pytest.approx(0.5)
    assert pwm_to_effort(1350, cfg) == pytest.approx(-0.5)
    with pytest.raises(ControlInputError):
        effort_to_pwm(math.nan, cfg)


def test_deadband_compensation_starts_a_nonzero_effort_at_the_deadband_edge():
    # ESCs ignore +-25 us around neutral: without compensation an effort of 0.05 (20 us) never
    # thrusts, which left the simulated boat creeping nowhere against the wind in the dock.
    cfg = MixerConfig(ALPHA, BETA, pwm_forward_span=400, pwm_reverse_span=300, pwm_deadband=25)
    assert effort_to_pwm(0.0, cfg) == 1500
    assert effort_to_pwm(0.05, cfg) == 1500 + 25 + 19  # 25 + 0.05 * 375 = 43.75 -> 44
    assert effort_to_pwm(-0.05, cfg) == 1500 - 25 - 14  # 25 + 0.05 * 275 = 38.75 -> 39
    assert effort_to_pwm(1e-9, cfg) == 1525 and effort_to_pwm(-1e-9, cfg) == 1475
    assert effort_to_pwm(1.0, cfg) == 1900 and effort_to_pwm(-1.0, cfg) == 1200  # full scale unchanged
    assert pwm_to_effort(1544, cfg) == pytest.approx(19 / 375)
    assert pwm_to_effort(1520, cfg) == 0.0 and pwm_to_effort(1480, cfg) == 0.0  # inside: no thrust
    assert pwm_to_effort(1200, cfg) == pytest.approx(-1.0)
    assert effort_to_pwm(0.05, MixerConfig(ALPHA, BETA)) == 1520  # off by default in the library
    with pytest.raises(ControlConfigError, match="pwm_deadband"):
        MixerConfig(ALPHA, BETA, pwm_reverse_span=300, pwm_deadband=300)


def test_mixer_hand_values_to_pwm():
    mix = Mixer(MixerConfig(ALPHA, BETA)).mix(0.35, 0.25)
    assert (mix.effort_left, mix.effort_right) == (pytest.approx(0.25), pytest.approx(0.75))
    assert (mix.pwm_left, mix.pwm_right) == (1600, 1800)
    assert not mix.saturated
    # Turning left (omega > 0) always puts more on the right thruster.
    left_turn = Mixer(MixerConfig(ALPHA, BETA)).mix(0.2, 0.3)
    assert left_turn.pwm_right > left_turn.pwm_left


def test_saturation_policies_by_hand():
    # v = 0.7, omega = 0.5: T_r = (0.35 + 0.175)/0.35 = 1.5, T_l = (0.35 - 0.175)/0.35 = 0.5
    raw = velocity_to_thrust(0.7, 0.5, ALPHA, BETA)
    assert (raw.left, raw.right) == (pytest.approx(0.5), pytest.approx(1.5))

    keep_yaw, sat = saturate_efforts(raw.left, raw.right, "preserve_yaw")
    assert sat
    assert (keep_yaw.left, keep_yaw.right) == (pytest.approx(0.0), pytest.approx(1.0))
    v, w = thrust_to_velocity(keep_yaw.left, keep_yaw.right, ALPHA, BETA)
    assert w == pytest.approx(0.5)  # the whole yaw demand survives
    assert v == pytest.approx(0.35)  # the surge gives

    scaled, _ = saturate_efforts(raw.left, raw.right, "scale")
    assert (scaled.left, scaled.right) == (pytest.approx(1 / 3), pytest.approx(1.0))
    v, w = thrust_to_velocity(scaled.left, scaled.right, ALPHA, BETA)
    assert v / w == pytest.approx(0.7 / 0.5)  # the curvature survives

    clipped, _ = saturate_efforts(raw.left, raw.right, "clip")
    assert (clipped.left, clipped.right) == (pytest.approx(0.5), pytest.approx(1.0))

    # A yaw demand beyond full differential: even preserve_yaw must cap it.
    spin, _ = saturate_efforts(-2.0, 2.0, "preserve_yaw")
    assert (spin.left, spin.right) == (-1.0, 1.0)
    same, sat = saturate_efforts(0.3, -0.9, "preserve_yaw")
    assert not sat and (same.left, same.right) == (0.3, -0.9)
    with pytest.raises(ControlConfigError):
        saturate_efforts(2.0, 2.0, "no such policy")


@settings(max_examples=300, deadline=None)
@given(st.floats(-3, 3), st.floats(-5, 5), st.sampled_from(["preserve_yaw", "scale", "clip"]))
def test_mix_always_within_limits(v, w, policy):
    cfg = MixerConfig(ALPHA, BETA, pwm_min=1150, pwm_max=1850, saturation=policy)
    out = Mixer(cfg).mix(v, w)
    assert -1.0 <= out.effort_left <= 1.0 and -1.0 <= out.effort_right <= 1.0
    assert 1150 <= out.pwm_left <= 1850 and 1150 <= out.pwm_right <= 1850
    if policy == "preserve_yaw" and abs(w) <= BETA:
        # Any yaw demand the thrusters can give at all is given in full.
        _, w_out = thrust_to_velocity(out.effort_left, out.effort_right, ALPHA, BETA)
        assert w_out == pytest.approx(w, abs=1e-9)
    if w > 1e-6:
        assert out.effort_right >= out.effort_left


@pytest.mark.parametrize("kwargs", [
    {"alpha": 0.0, "beta": 0.5}, {"alpha": 0.3, "beta": -1.0}, {"alpha": math.nan, "beta": 0.5},
    {"alpha": 0.3, "beta": 0.5, "pwm_min": 1600},
    {"alpha": 0.3, "beta": 0.5, "pwm_max": 1400},
    {"alpha": 0.3, "beta": 0.5, "pwm_forward_span": 0},
    {"alpha": 0.3, "beta": 0.5, "saturation": "bogus"},
])
def test_bad_mixer_config_rejected(kwargs):
    with pytest.raises(ControlConfigError):
        MixerConfig(**kwargs)


def test_non_finite_demand_rejected_and_neutral():
    m = Mixer(MixerConfig(ALPHA, BETA))
    with pytest.raises(ControlInputError):
        m.mix(math.nan, 0.0)
    with pytest.raises(ControlInputError):
        m.from_efforts(0.0, math.inf)
    n = m.neutral()
    assert (n.pwm_left, n.pwm_right, n.effort_left, n.effort_right) == (1500, 1500, 0.0, 0.0)
    direct = m.from_efforts(0.5, -0.5)
    assert (direct.pwm_left, direct.pwm_right) == (1700, 1300)


# -- the thrust curve (surge_quadratic, yaw_quadratic, reverse_ratio) ----------------------------

def _curve_mixer(**kw):
    base = dict(alpha=3.0, beta=1.5, pwm_deadband=25, surge_quadratic=1.4, yaw_quadratic=2.0, reverse_ratio=0.7)
    base.update(kw)
    return Mixer(MixerConfig(**base))


@pytest.mark.parametrize("v", [0.05, 0.3, 0.9, -0.2])
def test_thrust_curve_inverts_the_steady_state_surge(v):
    # A hull whose steady surge obeys T_l + T_r = v (1 + q |v|) / alpha in forward-thrust units, with
    # astern thrust 0.7 of ahead at the same effort: the mixed efforts give exactly v.
    mix = _curve_mixer().mix(v, 0.0)
    thrust = [e if e >= 0 else 0.7 * e for e in (mix.effort_left, mix.effort_right)]
    assert sum(thrust) == pytest.approx(v * (1 + 1.4 * abs(v)) / 3.0)
    assert mix.effort_left == pytest.approx(mix.effort_right)


def test_thrust_curve_yaw_and_astern_efforts():
    mix = _curve_mixer().mix(0.0, 0.4)
    assert mix.effort_right > 0 > mix.effort_left
    thrust_diff = mix.effort_right - 0.7 * mix.effort_left
    assert thrust_diff == pytest.approx(0.4 * (1 + 2.0 * 0.4) / 1.5)
    # Astern needs more effort than ahead for the same thrust.
    assert abs(mix.effort_left) == pytest.approx(mix.effort_right / 0.7)


def test_defaults_are_the_papers_linear_mixer():
    a = Mixer(MixerConfig(alpha=ALPHA, beta=BETA)).mix(0.3, -0.2)
    t = velocity_to_thrust(0.3, -0.2, ALPHA, BETA)
    assert (a.effort_left, a.effort_right) == (pytest.approx(t.left), pytest.approx(t.right))


@pytest.mark.parametrize("policy", ["preserve_yaw", "scale", "clip"])
def test_saturation_respects_the_weaker_astern_thrust(policy):
    mix = _curve_mixer(saturation=policy).mix(-2.0, 3.0)
    assert mix.saturated
    for e in (mix.effort_left, mix.effort_right):
        assert -1.0 <= e <= 1.0
    if policy == "preserve_yaw":
        # Full turn: the whole [-0.7, 1] thrust range goes to the difference.
        assert mix.effort_right == pytest.approx(1.0) and mix.effort_left == pytest.approx(-1.0)


@pytest.mark.parametrize("bad", [dict(surge_quadratic=-0.1), dict(reverse_ratio=0.0),
                                 dict(yaw_quadratic=float("nan"))])
def test_bad_thrust_curve_rejected(bad):
    with pytest.raises(ControlConfigError):
        _curve_mixer(**bad)


# -- the thrusters' curve (thrust_expo) ------------------------------------------------------

def test_expo_zero_leaves_the_mixer_as_it_was():
    # PWM the mixer gave before thrust_expo existed (the shipped controller.yaml mixer, and one with the
    # identified curve), recorded from that code: expo 0 must not move a single microsecond.
    shipped = Mixer(MixerConfig(alpha=1.1, beta=0.6, pwm_deadband=25, thrust_expo=0.0))
    for demand, pwm in [((0.0, 0.0), (1500, 1500)), ((0.05, 0.0), (1534, 1534)), ((0.3, 0.1), (1545, 1607)),
                        ((-0.1, 0.0), (1458, 1458)), ((0.5, -0.4), (1735, 1435)), ((1.5, 0.3), (1687, 1874)),
                        ((0.02, 0.01), (1525, 1532)), ((-0.3, 0.5), (1268, 1630))]:
        out = shipped.mix(*demand)
        assert (out.pwm_left, out.pwm_right) == pwm, demand
    curved = Mixer(MixerConfig(alpha=1.1, beta=0.6, pwm_deadband=25, surge_quadratic=1.4, yaw_quadratic=2.0,
                               reverse_ratio=0.7))
    for demand, pwm in [((0.05, 0.0), (1534, 1534)), ((0.3, 0.1), (1560, 1635)), ((-0.1, 0.0), (1447, 1447)),
                        ((0.5, -0.4), (1895, 1361)), ((1.5, 0.3), (1600, 1900)), ((0.02, 0.01), (1525, 1532)),
                        ((-0.3, 0.5), (1100, 1888))]:
        out = curved.mix(*demand)
        assert (out.pwm_left, out.pwm_right) == pwm, demand
    direct = Mixer(MixerConfig(alpha=1.1, beta=0.6, pwm_deadband=25, reverse_ratio=0.7))
    for efforts, pwm in [((0.01, -0.01), (1529, 1471)), ((0.5, -0.5), (1713, 1287)), ((1.2, 0.3), (1900, 1563)),
                         ((-0.9, 0.2), (1137, 1600))]:
        out = direct.from_efforts(*efforts)
        assert (out.pwm_left, out.pwm_right) == pwm, efforts


@pytest.mark.parametrize("expo", [0.0, 0.5, 1.0])
def test_matching_expo_makes_the_plants_thrust_linear_in_effort(expo):
    # The simulator's thrusters with this curve, and a mixer told the same curve: the steady thrust the
    # plant gives for an effort is that fraction of full thrust (ahead) or of full astern thrust.
    from usv_docking.sim.config import load_boat_config
    from usv_docking.sim.dynamics import pwm_to_thrust

    tp = dataclasses.replace(load_boat_config().thrusters, thrust_expo=expo)
    cfg = MixerConfig(ALPHA, BETA, pwm_deadband=int(tp.pwm_deadband), reverse_ratio=tp.reverse_ratio,
                      thrust_expo=expo)
    # Within 1 % of the effort from 0.2 up, and within 1 % of full thrust everywhere: below that the
    # integer microsecond (1/375 of the span) is what is left.
    for k in range(1, 101):
        effort = k / 100.0
        for sign, full in ((1.0, tp.max_thrust_forward), (-1.0, -tp.reverse_ratio * tp.max_thrust_forward)):
            fraction = pwm_to_thrust(effort_to_pwm(sign * effort, cfg), tp) / full
            assert abs(fraction - effort) < 0.01, (sign, effort)
            if effort >= 0.2:
                assert fraction == pytest.approx(effort, rel=0.01), (sign, effort)


def test_an_unmatched_quadratic_plant_is_far_from_linear():
    # The same check against a mixer that assumes linear thrusters: half effort gives a quarter thrust.
    from usv_docking.sim.config import load_boat_config
    from usv_docking.sim.dynamics import pwm_to_thrust

    tp = dataclasses.replace(load_boat_config().thrusters, thrust_expo=1.0)
    cfg = MixerConfig(ALPHA, BETA, pwm_deadband=int(tp.pwm_deadband), reverse_ratio=tp.reverse_ratio)
    assert pwm_to_thrust(effort_to_pwm(0.5, cfg), tp) / tp.max_thrust_forward == pytest.approx(0.25, abs=0.01)


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_expo_inverse_inverts_the_curve(f, expo):
    x = thrust_to_pwm_fraction(f, expo)
    assert 0.0 <= x <= 1.0
    assert pwm_fraction_to_thrust(x, expo) == pytest.approx(f, abs=1e-12)
    # ArduPilot's written form of the inverse gives the same x (where it does not cancel badly).
    if expo > 1e-3:
        ap = ((expo - 1.0) + math.sqrt((1.0 - expo) ** 2 + 4.0 * expo * f)) / (2.0 * expo)
        assert x == pytest.approx(ap, abs=1e-9)


def test_expo_bends_effort_to_pwm_and_back():
    quad = MixerConfig(ALPHA, BETA, pwm_deadband=25, thrust_expo=1.0)
    # A quarter of full thrust on a quadratic thruster needs half the PWM span: 25 + 0.5 * 375.
    assert effort_to_pwm(0.25, quad) == 1500 + 25 + 188
    assert effort_to_pwm(-0.25, quad) == 1500 - 25 - 188
    assert effort_to_pwm(1.0, quad) == 1900 and effort_to_pwm(0.0, quad) == 1500
    assert pwm_to_effort(1525 + 187.5, quad) == pytest.approx(0.25)
    assert pwm_to_effort(1500 - 25 - 187.5, quad) == pytest.approx(-0.25)
    # More curve, more PWM for the same small effort; efforts stay monotonic in PWM.
    pwms = [effort_to_pwm(0.2, MixerConfig(ALPHA, BETA, thrust_expo=e)) for e in (0.0, 0.3, 0.6, 1.0)]
    assert pwms == sorted(pwms) and pwms[0] < pwms[-1]
    ladder = [effort_to_pwm(k / 50.0, quad) for k in range(-50, 51)]
    assert ladder == sorted(ladder)


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan")])
def test_bad_expo_rejected(bad):
    with pytest.raises(ControlConfigError, match="thrust_expo"):
        MixerConfig(ALPHA, BETA, thrust_expo=bad)
