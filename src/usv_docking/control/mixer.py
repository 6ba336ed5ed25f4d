"""The paper's differential-thrust mixer: (v, omega) <-> (T_r, T_l) <-> PWM.

The paper ("Control Allocation") models the two rear thrusters as

    v     = alpha (T_r + T_l)        surge speed [m/s]
    omega = beta  (T_r - T_l)        yaw rate [rad/s], counter-clockwise positive (REP-103)

with proportional thrusts T in [-1, 1] (normalised *efforts* here: -1 full
reverse, 0 neutral, +1 full forward), and inverts it as

    T_r = (beta v + alpha omega) / (2 alpha beta)
    T_l = (beta v - alpha omega) / (2 alpha beta)

So ``alpha`` [m/s] is half the surge speed both thrusters at full effort give,
and ``beta`` [rad/s] half the yaw rate full differential effort gives.
A positive omega (turn left) needs the right thruster to push harder.

Efforts map to ESC pulse widths around a neutral PWM with separate forward
and reverse spans (many ESCs are asymmetric), and the result is clipped to
[pwm_min, pwm_max] (the paper's CLIP) as the last line of defence. ESCs do
nothing within a deadband around neutral (typically +-25 us): with
``pwm_deadband`` set, a nonzero effort starts at the deadband's edge, so the
thrust stays proportional to the effort down to zero. Without it, the slow
creep of the last decimetres (efforts of a few percent) produced no thrust at
all, and the wind held the boat short of the dock.

Saturation: when the demanded (v, omega) needs an effort beyond +-1, one of
:data:`SATURATION_POLICIES` decides what gives:

``preserve_yaw`` (default)
    keep the differential (turning) part and cut the common (surge) part
    until both efforts fit. The hull is underactuated: losing heading
    authority is what made the paper's two failed dockings fail, while
    losing some speed only makes the approach slower.
``scale``
    scale both efforts by the same factor: keeps the ratio omega/v (the path
    curvature) but loses turning authority at speed.
``clip``
    clip each effort on its own (CLIP only): simplest, distorts both.

The thrust curve (the linearisation that makes the paper's linear model fit a
real hull; ``identify BAG`` measures every term from a MANUAL step test):

* ``surge_quadratic`` q_v [s/m] and ``yaw_quadratic`` q_w [s/rad]: drag grows
  with speed, so the steady-state surge speed is not proportional to the
  thrust. The mixer feeds the paper's equations ``v (1 + q_v |v|)`` and
  ``omega (1 + q_w |omega|)`` instead of v and omega: ``alpha`` and ``beta``
  are then the low-speed slopes, and the model holds over the whole speed
  range (linear drag d1 plus quadratic d2 gives q_v = d2 / d1). 0: the
  paper's linear model.
* ``reverse_ratio`` [-]: reverse thrust over forward thrust at the same PWM
  offset (propellers pitched for forward thrust give 0.6-0.8). The paper's
  thrusts T then are fractions of the *forward* full thrust, so T lies in
  [-reverse_ratio, 1]; saturation works in that range and a reverse thrust is
  divided by the ratio on its way to an effort. 1: symmetric thrusters.
* ``thrust_expo`` e [-] in [0, 1]: the thrusters' own curve, thrust over PWM
  offset (ArduPilot's ``MOT_THST_EXPO`` convention). A thruster whose thrust
  at the PWM fraction x (of the span beyond the deadband) is ``(1 - e) x +
  e x^2`` of full thrust is linearised by commanding, for a wanted thrust
  fraction f, ``x = ((e - 1) + sqrt((1 - e)^2 + 4 e |f|)) / (2 e)`` (sign
  kept; computed as ``2 |f| / ((1 - e) + sqrt(...))``, the same value without
  cancellation for small e). 0: thrust linear in PWM (no change); 1: thrust
  proportional to the offset squared (x = sqrt(f)). The bollard test of
  docs/commissioning.md measures it (:func:`usv_docking.control.identify.fit_thrust_expo`).

The order, demand to pulse: (u_v, u_omega) -> quadratic bends (speed and yaw
rate -> the thrust they need) -> the paper's equations (thrusts in units of the
forward full thrust) -> saturation in [-reverse_ratio, 1] -> a reverse thrust
divided by reverse_ratio (thrust -> effort: the fraction of full thrust in its
own direction, in [-1, 1]) -> thrust_expo (effort -> PWM fraction x) -> deadband
and span (``neutral +- (pwm_deadband + x (span - pwm_deadband))``) -> CLIP. So
an effort is always a thrust fraction: with the expo matching the thrusters,
thrust is linear in effort; every term before the expo is unchanged by it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Tuple

from usv_docking.control.pid import ControlConfigError, ControlInputError

__all__ = [
    "SATURATION_POLICIES",
    "ThrustPair",
    "MixerConfig",
    "MixerOutput",
    "Mixer",
    "velocity_to_thrust",
    "thrust_to_velocity",
    "saturate_efforts",
    "linearise",
    "thrust_to_pwm_fraction",
    "pwm_fraction_to_thrust",
    "effort_to_pwm",
    "pwm_to_effort",
]

SATURATION_POLICIES = ("preserve_yaw", "scale", "clip")


class ThrustPair(NamedTuple):
    """Left and right proportional thrusts (efforts) [-]; left first, as on the wire."""

    left: float
    right: float


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _check_coefficients(alpha: float, beta: float) -> None:
    if not (math.isfinite(alpha) and math.isfinite(beta) and alpha > 0.0 and beta > 0.0):
        raise ControlConfigError("alpha and beta must be finite and > 0, got alpha=%r beta=%r" % (alpha, beta))


def thrust_to_velocity(left: float, right: float, alpha: float, beta: float) -> Tuple[float, float]:
    """The paper's forward model: (T_l, T_r) [-] -> (v [m/s], omega [rad/s])."""
    _check_coefficients(alpha, beta)
    return alpha * (right + left), beta * (right - left)


def velocity_to_thrust(v: float, omega: float, alpha: float, beta: float) -> ThrustPair:
    """The paper's inverse kinematics: (v [m/s], omega [rad/s]) -> (T_l, T_r) [-], unsaturated."""
    _check_coefficients(alpha, beta)
    if not (math.isfinite(v) and math.isfinite(omega)):
        raise ControlInputError("mixer input is not finite: v=%r omega=%r" % (v, omega))
    den = 2.0 * alpha * beta
    return ThrustPair(left=(beta * v - alpha * omega) / den, right=(beta * v + alpha * omega) / den)


def saturate_efforts(left: float, right: float, policy: str = "preserve_yaw",
                     reverse_limit: float = 1.0) -> Tuple[ThrustPair, bool]:
    """Bring both efforts into [-reverse_limit, 1] by ``policy``; returns (efforts, saturated).

    Efforts already inside come back unchanged with ``saturated`` False.
    ``reverse_limit`` is the mixer's ``reverse_ratio`` when the efforts are
    thrusts in units of the forward full thrust (1: the symmetric [-1, 1]).
    """
    if policy not in SATURATION_POLICIES:
        raise ControlConfigError("unknown saturation policy %r (one of %s)" % (policy, SATURATION_POLICIES))
    lo = -float(reverse_limit)
    if not lo < 0.0:
        raise ControlConfigError("reverse_limit must be > 0, got %r" % (reverse_limit,))
    if lo <= left <= 1.0 and lo <= right <= 1.0:
        return ThrustPair(left, right), False
    if policy == "scale":
        k = min(1.0 / e if e > 0.0 else lo / e for e in (left, right) if e != 0.0)
        out = ThrustPair(left * k, right * k)
    elif policy == "clip":
        out = ThrustPair(_clamp(left, lo, 1.0), _clamp(right, lo, 1.0))
    else:
        half = 0.5 * (1.0 - lo)
        common = 0.5 * (right + left)
        diff = _clamp(0.5 * (right - left), -half, half)
        common = _clamp(common, lo + abs(diff), 1.0 - abs(diff))
        out = ThrustPair(common - diff, common + diff)
    # Guard the bounds against rounding in the sums above.
    return ThrustPair(_clamp(out.left, lo, 1.0), _clamp(out.right, lo, 1.0)), True


def linearise(rate: float, quadratic: float) -> float:
    """``rate (1 + quadratic |rate|)``: the thrust curve's bend applied to a demanded speed or yaw rate."""
    return rate * (1.0 + quadratic * abs(rate))


def thrust_to_pwm_fraction(thrust: float, expo: float) -> float:
    """PWM fraction x in [0, 1] that gives the thrust fraction ``thrust`` in [0, 1] on a curve with ``expo``.

    The inverse of :func:`pwm_fraction_to_thrust` (module docstring; ArduPilot's
    ``apply_thrust_curve_and_volt_scaling`` without the voltage term). ``thrust``
    is clipped to [0, 1].
    """
    f = _clamp(thrust, 0.0, 1.0)
    if expo == 0.0 or f == 0.0:
        return f
    a = 1.0 - expo
    return _clamp(2.0 * f / (a + math.sqrt(a * a + 4.0 * expo * f)), 0.0, 1.0)


def pwm_fraction_to_thrust(x: float, expo: float) -> float:
    """Thrust fraction ``(1 - expo) x + expo x^2`` for the PWM fraction ``x`` in [0, 1] (clipped)."""
    x = _clamp(x, 0.0, 1.0)
    return x * ((1.0 - expo) + expo * x)


@dataclass(frozen=True)
class MixerConfig:
    """Mixer coefficients and the ESC's PWM range.

    Attributes:
        alpha: surge coefficient [m/s per unit effort sum].
        beta: yaw coefficient [rad/s per unit effort difference].
        pwm_neutral: pulse width that gives no thrust [us].
        pwm_forward_span: pulse width added at effort +1 [us].
        pwm_reverse_span: pulse width removed at effort -1 [us].
        pwm_min, pwm_max: the CLIP range [us]; neutral must lie inside.
        saturation: one of :data:`SATURATION_POLICIES`.
        pwm_deadband: the ESCs' deadband [us] each side of neutral; a nonzero effort e maps to
            neutral +- (pwm_deadband + |e| (span - pwm_deadband)). 0: no compensation.
        surge_quadratic: thrust curve's surge bend q_v [s/m] (module docstring); 0: linear.
        yaw_quadratic: thrust curve's yaw bend q_w [s/rad]; 0: linear.
        reverse_ratio: reverse over forward thrust at the same PWM offset [-]; 1: symmetric.
        thrust_expo: the thrusters' curve, thrust over PWM offset [-] in [0, 1] (module docstring);
            the mixer inverts it. 0: thrust linear in PWM.
    """

    alpha: float
    beta: float
    pwm_neutral: int = 1500
    pwm_forward_span: int = 400
    pwm_reverse_span: int = 400
    pwm_min: int = 1100
    pwm_max: int = 1900
    saturation: str = "preserve_yaw"
    pwm_deadband: int = 0
    surge_quadratic: float = 0.0
    yaw_quadratic: float = 0.0
    reverse_ratio: float = 1.0
    thrust_expo: float = 0.0

    def __post_init__(self) -> None:
        _check_coefficients(self.alpha, self.beta)
        for name in ("surge_quadratic", "yaw_quadratic"):
            q = getattr(self, name)
            if not (math.isfinite(q) and q >= 0.0):
                raise ControlConfigError("%s must be finite and >= 0, got %r" % (name, q))
        if not (math.isfinite(self.reverse_ratio) and self.reverse_ratio > 0.0):
            raise ControlConfigError("reverse_ratio must be finite and > 0, got %r" % (self.reverse_ratio,))
        if not (math.isfinite(self.thrust_expo) and 0.0 <= self.thrust_expo <= 1.0):
            raise ControlConfigError("thrust_expo must be in [0, 1], got %r" % (self.thrust_expo,))
        if not self.pwm_min <= self.pwm_neutral <= self.pwm_max:
            raise ControlConfigError("need pwm_min <= pwm_neutral <= pwm_max, got %r <= %r <= %r"
                                     % (self.pwm_min, self.pwm_neutral, self.pwm_max))
        if self.pwm_min < 0 or self.pwm_max > 0xFFFF:
            raise ControlConfigError("PWM range must fit uint16 microseconds, got [%r, %r]"
                                     % (self.pwm_min, self.pwm_max))
        if self.pwm_forward_span <= 0 or self.pwm_reverse_span <= 0:
            raise ControlConfigError("PWM spans must be > 0, got forward %r reverse %r"
                                     % (self.pwm_forward_span, self.pwm_reverse_span))
        if not 0 <= self.pwm_deadband < min(self.pwm_forward_span, self.pwm_reverse_span):
            raise ControlConfigError("need 0 <= pwm_deadband < both PWM spans, got %r" % (self.pwm_deadband,))
        if self.saturation not in SATURATION_POLICIES:
            raise ControlConfigError("unknown saturation policy %r (one of %s)"
                                     % (self.saturation, SATURATION_POLICIES))


def effort_to_pwm(effort: float, config: MixerConfig) -> int:
    """Effort (thrust fraction) in [-1, 1] -> pulse width [us], rounded half away from neutral, then CLIPped.

    Through the thrust curve (``thrust_expo``) and the deadband compensation; efforts outside
    [-1, 1] are clipped first; NaN raises :class:`ControlInputError`.
    """
    if not math.isfinite(effort):
        raise ControlInputError("effort is not finite: %r" % (effort,))
    e = _clamp(effort, -1.0, 1.0)
    span = config.pwm_forward_span if e >= 0.0 else config.pwm_reverse_span
    db = config.pwm_deadband
    x = thrust_to_pwm_fraction(abs(e), config.thrust_expo)
    offset = math.copysign(db + x * (span - db), e) if e != 0.0 else 0.0
    # Round half away from zero: symmetric for +e and -e (round() would be banker's).
    pwm = config.pwm_neutral + int(math.copysign(math.floor(abs(offset) + 0.5), offset))
    return int(_clamp(pwm, config.pwm_min, config.pwm_max))


def pwm_to_effort(pwm: float, config: MixerConfig) -> float:
    """Pulse width [us] -> effort in [-1, 1] (inverse of :func:`effort_to_pwm` up to rounding, thrust curve included)."""
    if not math.isfinite(pwm):
        raise ControlInputError("pwm is not finite: %r" % (pwm,))
    offset = pwm - config.pwm_neutral
    span = config.pwm_forward_span if offset >= 0 else config.pwm_reverse_span
    db = config.pwm_deadband
    if abs(offset) <= db:
        return 0.0
    x = (abs(offset) - db) / (span - db)
    return math.copysign(pwm_fraction_to_thrust(x, config.thrust_expo), offset)


@dataclass(frozen=True)
class MixerOutput:
    """One mixed command.

    Attributes:
        effort_left, effort_right: efforts after saturation [-1, 1].
        pwm_left, pwm_right: pulse widths after CLIP [us].
        raw_left, raw_right: thrusts straight from the inverse kinematics [-] (fractions of the
            forward full thrust; the efforts themselves when reverse_ratio is 1).
        saturated: True when the saturation policy had to change the efforts.
    """

    effort_left: float
    effort_right: float
    pwm_left: int
    pwm_right: int
    raw_left: float
    raw_right: float
    saturated: bool


class Mixer:
    """(u_v [m/s], u_omega [rad/s]) -> efforts -> PWM, by the paper's equations."""

    def __init__(self, config: MixerConfig):
        if not isinstance(config, MixerConfig):
            raise ControlConfigError("Mixer needs a MixerConfig, got %r" % (config,))
        self.config = config

    def mix(self, u_v: float, u_omega: float) -> MixerOutput:
        """Allocate a surge demand [m/s] and yaw-rate demand [rad/s] to the two thrusters.

        Through the thrust curve (module docstring): the demands are bent by the quadratic
        terms, the paper's equations give thrusts in [-reverse_ratio, 1] after saturation,
        a reverse thrust becomes the effort that gives it, and ``thrust_expo`` turns each
        effort into the PWM that gives that thrust fraction.
        """
        c = self.config
        if not (math.isfinite(u_v) and math.isfinite(u_omega)):
            raise ControlInputError("mixer input is not finite: v=%r omega=%r" % (u_v, u_omega))
        raw = velocity_to_thrust(linearise(u_v, c.surge_quadratic), linearise(u_omega, c.yaw_quadratic),
                                 c.alpha, c.beta)
        thrust, saturated = saturate_efforts(raw.left, raw.right, c.saturation, c.reverse_ratio)
        left, right = (t if t >= 0.0 else _clamp(t / c.reverse_ratio, -1.0, 0.0) for t in thrust)
        return MixerOutput(left, right, effort_to_pwm(left, c), effort_to_pwm(right, c),
                           raw.left, raw.right, saturated)

    def from_efforts(self, left: float, right: float) -> MixerOutput:
        """PWM for efforts given directly (saturated by the same policy)."""
        c = self.config
        if not (math.isfinite(left) and math.isfinite(right)):
            raise ControlInputError("efforts are not finite: %r, %r" % (left, right))
        eff, saturated = saturate_efforts(left, right, c.saturation)
        return MixerOutput(eff.left, eff.right, effort_to_pwm(eff.left, c), effort_to_pwm(eff.right, c),
                           left, right, saturated)

    def neutral(self) -> MixerOutput:
        """Both thrusters at neutral PWM."""
        n = self.config.pwm_neutral
        return MixerOutput(0.0, 0.0, n, n, 0.0, 0.0, False)
