"""PID: hand-computed steps, derivative on measurement, anti-windup, limits, time rules, parameter specs."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usv_docking.control.pid import (
    ControlConfigError,
    ControlInputError,
    ParamSpec,
    Pid,
    PidGains,
    pid_gains_from_params,
    pid_param_specs,
    validate_params,
)

pytestmark = pytest.mark.py38


def test_hand_computed_steps():
    pid = Pid(PidGains(kp=2.0, ki=0.5, kd=0.1, output_min=-10, output_max=10))
    # First call: P + I only (I = 0), D = 0, no integration.
    assert pid.update(1.0, 0.0, 0.0) == pytest.approx(2.0)
    assert pid.last.d == 0.0 and pid.last.i == 0.0 and pid.last.dt == 0.0
    # e = 0.8: P = 1.6, I = 0.5*0.8*0.1 = 0.04, D = -0.1*(0.2-0)/0.1 = -0.2
    assert pid.update(1.0, 0.2, 0.1) == pytest.approx(1.6 + 0.04 - 0.2)
    # e = 0.5, dt = 0.2: P = 1.0, I = 0.04 + 0.5*0.5*0.2 = 0.09, D = -0.1*0.3/0.2 = -0.15
    assert pid.update(1.0, 0.5, 0.3) == pytest.approx(1.0 + 0.09 - 0.15)
    assert pid.last.p == pytest.approx(1.0)
    assert pid.last.i == pytest.approx(0.09)
    assert pid.last.d == pytest.approx(-0.15)
    assert pid.integral == pytest.approx(0.09)


def test_first_call_after_reset_is_p_plus_i_and_never_none():
    pid = Pid(PidGains(kp=1.0, ki=1.0, kd=5.0, output_min=-100, output_max=100))
    for k in range(5):
        assert pid.update(1.0, 0.0, k * 0.1) is not None
    held = pid.integral
    assert held > 0
    # A gap beyond max_dt: the integral is kept, D restarts, nothing integrated.
    out = pid.update(1.0, 3.0, 10.0)
    assert out == pytest.approx(-2.0 + held)
    assert pid.last.d == 0.0
    pid.reset()
    assert pid.integral == 0.0
    assert pid.update(2.0, 0.5, 11.0) == pytest.approx(1.5)


def test_no_derivative_kick_on_setpoint_step():
    pid = Pid(PidGains(kp=1.0, kd=10.0, output_min=-100, output_max=100))
    pid.update(0.0, 1.0, 0.0)
    pid.update(0.0, 1.0, 0.1)
    out = pid.update(5.0, 1.0, 0.2)  # setpoint jumps, measurement still
    assert pid.last.d == 0.0
    assert out == pytest.approx(4.0)


def test_derivative_from_measured_rate_and_filter():
    pid = Pid(PidGains(kp=0.0, kd=2.0, output_min=-100, output_max=100))
    pid.update_error(0.0, 0.0, measurement_rate=1.0)  # first call: D = 0
    assert pid.last.d == 0.0
    assert pid.update_error(0.0, 0.1, measurement_rate=1.0) == pytest.approx(-2.0)
    # dt == 0: P recomputed, D and I kept
    assert pid.update_error(0.0, 0.1, measurement_rate=5.0) == pytest.approx(-2.0)
    filt = Pid(PidGains(kp=0.0, kd=1.0, derivative_tau=0.1, output_min=-100, output_max=100))
    filt.update_error(0.0, 0.0, measurement_rate=1.0)
    # one step of a first-order low-pass: d = 0 + 0.1/(0.1+0.1) * (-1 - 0) = -0.5
    assert filt.update_error(0.0, 0.1, measurement_rate=1.0) == pytest.approx(-0.5)


def test_output_limits_clip():
    pid = Pid(PidGains(kp=10.0, output_min=-1.0, output_max=2.0))
    assert pid.update(1.0, 0.0, 0.0) == 2.0
    assert pid.last.saturated and pid.last.unclamped == pytest.approx(10.0)
    assert pid.update(-1.0, 0.0, 0.1) == -1.0


def test_conditional_integration_stops_windup():
    pid = Pid(PidGains(kp=0.1, ki=1.0, output_min=-1.0, output_max=1.0))
    t = 0.0
    for _ in range(500):  # error 2 for 10 s: a naive integrator would reach 20
        pid.update(2.0, 0.0, t)
        t += 0.02
    # The integrator stops where P + I meets the limit: 1 - 0.2 = 0.8 (plus at most one step).
    assert 0.75 <= pid.integral <= 0.8 + 1.0 * 2.0 * 0.02 + 1e-9
    assert pid.last.output == 1.0
    # The error reverses: the output leaves saturation at once instead of
    # waiting for a wound-up integrator to unwind.
    out = pid.update(-0.1, 0.0, t)
    assert out < 1.0
    # While saturated low with a negative error the integrator does not move further down.
    low = Pid(PidGains(kp=1.0, ki=1.0, output_min=-0.5, output_max=0.5))
    low.update(-1.0, 0.0, 0.0)
    for k in range(1, 50):
        low.update(-1.0, 0.0, k * 0.02)
    assert low.integral == 0.0


def test_integral_limit_and_integrate_flag_and_call_limits():
    pid = Pid(PidGains(kp=0.0, ki=1.0, output_min=-10, output_max=10, integral_limit=0.3))
    for k in range(100):
        pid.update(1.0, 0.0, k * 0.1)
    assert pid.integral == pytest.approx(0.3)
    held = Pid(PidGains(kp=0.0, ki=1.0, output_min=-10, output_max=10))
    held.update(1.0, 0.0, 0.0)
    held.update(1.0, 0.0, 0.1, integrate=False)
    assert held.integral == 0.0
    capped = Pid(PidGains(kp=1.0, ki=1.0, output_min=-10, output_max=10))
    assert capped.update(5.0, 0.0, 0.0, output_limits=(0.0, 0.5)) == 0.5
    assert capped.update(5.0, 0.0, 0.1, output_limits=(0.0, 0.5)) == 0.5
    assert capped.integral == 0.0  # no windup against the per-call limit either
    with pytest.raises(ControlInputError):
        capped.update(1.0, 0.0, 0.2, output_limits=(1.0, 0.0))


def test_time_going_backwards_resets():
    pid = Pid(PidGains(kp=1.0, ki=1.0, output_min=-10, output_max=10))
    for k in range(10):
        pid.update(1.0, 0.0, 100.0 + k * 0.1)
    assert pid.integral > 0
    out = pid.update(1.0, 0.0, 5.0)  # simulator restarted
    assert pid.integral == 0.0
    assert out == pytest.approx(1.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nan_inputs_rejected_without_state_change(bad):
    pid = Pid(PidGains(kp=1.0, ki=1.0, kd=1.0, output_min=-10, output_max=10), name="yaw")
    pid.update(1.0, 0.0, 0.0)
    pid.update(1.0, 0.1, 0.1)
    before = (pid.integral, pid.last)
    for args in ((bad, 0.0, 0.2), (1.0, bad, 0.2), (1.0, 0.0, bad)):
        with pytest.raises(ControlInputError, match="yaw"):
            pid.update(*args)
    with pytest.raises(ControlInputError):
        pid.update_error(1.0, 0.2, measurement_rate=bad)
    with pytest.raises(ControlInputError):
        pid.update_error(1.0, 0.2, measurement=bad)
    assert (pid.integral, pid.last) == before
    assert isinstance(ControlInputError("x"), ValueError)


def test_set_gains_is_bumpless_and_ki_zero_clears():
    pid = Pid(PidGains(kp=1.0, ki=1.0, output_min=-10, output_max=10))
    t = 0.0
    for k in range(20):
        t = k * 0.1
        pid.update(1.0, 0.5, t)
    before = pid.last.output
    pid.set_gains(PidGains(kp=1.0, ki=4.0, output_min=-10, output_max=10))
    # Same error, dt = 0: the output must not jump although ki quadrupled.
    assert pid.update(1.0, 0.5, t) == pytest.approx(before)
    pid.set_gains(PidGains(kp=1.0, ki=0.0, output_min=-10, output_max=10))
    assert pid.integral == 0.0
    pid.set_gains(PidGains(kp=1.0, ki=1.0, output_min=-0.1, output_max=0.1))
    assert -0.1 <= pid.integral <= 0.1


@pytest.mark.parametrize("kwargs", [
    {"kp": -1.0}, {"ki": -0.1}, {"kd": -2.0}, {"output_min": 1.0, "output_max": 1.0},
    {"output_min": 2.0, "output_max": 1.0}, {"kp": math.nan}, {"integral_limit": -1.0},
    {"derivative_tau": -0.1}, {"max_dt": 0.0}, {"kp": True},
])
def test_bad_gains_rejected(kwargs):
    with pytest.raises(ControlConfigError):
        PidGains(**kwargs)
    with pytest.raises(ControlConfigError):
        Pid("not gains")  # type: ignore[arg-type]


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(finite, finite, st.floats(min_value=-0.2, max_value=1.0)), min_size=1, max_size=30),
       st.floats(min_value=0, max_value=10), st.floats(min_value=0, max_value=10),
       st.floats(min_value=0, max_value=10))
def test_output_always_finite_and_within_limits(samples, kp, ki, kd):
    pid = Pid(PidGains(kp=kp, ki=ki, kd=kd, output_min=-3.0, output_max=2.0, derivative_tau=0.05))
    t = 0.0
    for sp, meas, dt in samples:
        t += dt
        out = pid.update(sp, meas, t)
        assert isinstance(out, float)
        assert math.isfinite(out) and -3.0 <= out <= 2.0
        assert -3.0 <= pid.integral <= 2.0


def test_param_spec_validation():
    spec = ParamSpec(0.5, 0.0, 1.0, "m/s", "a speed")
    assert spec.validate("v", 1) == 1.0 and isinstance(spec.validate("v", 1), float)
    for bad in (1.5, -0.1, True, "0.5", None, math.nan):
        with pytest.raises(ControlConfigError, match="v"):
            spec.validate("v", bad)
    ispec = ParamSpec(1500, 800, 2200, "us", "pwm")
    assert ispec.validate("p", 1600.0) == 1600 and isinstance(ispec.validate("p", 1600.0), int)
    with pytest.raises(ControlConfigError):
        ispec.validate("p", 1600.5)
    sspec = ParamSpec("a", None, None, "-", "choice", True, ("a", "b"))
    assert sspec.validate("s", "b") == "b"
    with pytest.raises(ControlConfigError):
        sspec.validate("s", "c")
    bspec = ParamSpec(False, None, None, "-", "flag")
    assert bspec.validate("f", True) is True
    with pytest.raises(ControlConfigError):
        bspec.validate("f", 1)


def test_pid_param_specs_and_gains():
    specs = pid_param_specs("yaw", "heading", error_unit="rad", output_unit="rad/s",
                            kp=(1.0, 10.0), ki=(0.0, 5.0), kd=(0.1, 5.0))
    assert set(specs) == {"yaw_kp", "yaw_ki", "yaw_kd"}
    assert specs["yaw_kp"].unit == "(rad/s)/(rad)"
    assert specs["yaw_ki"].unit == "(rad/s)/(rad s)"
    assert specs["yaw_kd"].minimum == 0.0 and specs["yaw_kd"].maximum == 5.0
    values = validate_params(specs, {"yaw_kp": 2, "unrelated": "x"})
    assert values == {"yaw_kp": 2.0, "yaw_ki": 0.0, "yaw_kd": 0.1}
    gains = pid_gains_from_params("yaw", values, -0.6, 0.6)
    assert (gains.kp, gains.ki, gains.kd, gains.output_min, gains.output_max) == (2.0, 0.0, 0.1, -0.6, 0.6)
    with pytest.raises(ControlConfigError):
        validate_params(specs, {"yaw_kp": 11.0})


def test_denormal_step_does_not_poison_the_derivative():
    # Found by hypothesis: a dt of 2e-313 s made dy/dt infinite and the output NaN.
    pid = Pid(PidGains(kp=0.0, ki=0.0, kd=1.0, output_min=-3.0, output_max=2.0, derivative_tau=0.05))
    t = 0.0
    for sp, meas, dt in [(0.0, 0.0, 0.0), (0.0, 1.0, 2.2250738585e-313), (0.0, 0.0, 0.5)]:
        t += dt
        out = pid.update(sp, meas, t)
        assert math.isfinite(out) and -3.0 <= out <= 2.0
