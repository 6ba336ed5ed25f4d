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


def saturate_efforts(left: float, right: float, policy: str = "preserve_yaw") -> Tuple[ThrustPair, bool]:
    """Bring both efforts into [-1, 1] by ``policy``; returns (efforts, saturated).

    Efforts already inside [-1, 1] come back unchanged with ``saturated`` False.
    """
    if policy not in SATURATION_POLICIES:
        raise ControlConfigError("unknown saturation policy %r (one of %s)" % (policy, SATURATION_POLICIES))
    if abs(left) <= 1.0 and abs(right) <= 1.0:
        return ThrustPair(left, right), False
    if policy == "scale":
        k = 1.0 / max(abs(left), abs(right))
        out = ThrustPair(left * k, right * k)
    elif policy == "clip":
        out = ThrustPair(_clamp(left, -1.0, 1.0), _clamp(right, -1.0, 1.0))
    else:
        common = 0.5 * (right + left)
        diff = _clamp(0.5 * (right - left), -1.0, 1.0)
        room = 1.0 - abs(diff)
        common = _clamp(common, -room, room)
        out = ThrustPair(common - diff, common + diff)
    # Guard the +-1 bound against rounding in the sums above.
    return ThrustPair(_clamp(out.left, -1.0, 1.0), _clamp(out.right, -1.0, 1.0)), True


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

    def __post_init__(self) -> None:
        _check_coefficients(self.alpha, self.beta)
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
    """Effort in [-1, 1] -> pulse width [us], rounded half away from neutral, then CLIPped.

    Efforts outside [-1, 1] are clipped first; NaN raises :class:`ControlInputError`.
    """
    if not math.isfinite(effort):
        raise ControlInputError("effort is not finite: %r" % (effort,))
    e = _clamp(effort, -1.0, 1.0)
    span = config.pwm_forward_span if e >= 0.0 else config.pwm_reverse_span
    db = config.pwm_deadband
    offset = math.copysign(db + abs(e) * (span - db), e) if e != 0.0 else 0.0
    # Round half away from zero: symmetric for +e and -e (round() would be banker's).
    pwm = config.pwm_neutral + int(math.copysign(math.floor(abs(offset) + 0.5), offset))
    return int(_clamp(pwm, config.pwm_min, config.pwm_max))


def pwm_to_effort(pwm: float, config: MixerConfig) -> float:
    """Pulse width [us] -> effort in [-1, 1] (inverse of :func:`effort_to_pwm` up to rounding)."""
    if not math.isfinite(pwm):
        raise ControlInputError("pwm is not finite: %r" % (pwm,))
    offset = pwm - config.pwm_neutral
    span = config.pwm_forward_span if offset >= 0 else config.pwm_reverse_span
    db = config.pwm_deadband
    if abs(offset) <= db:
        return 0.0
    e = math.copysign((abs(offset) - db) / (span - db), offset)
    return _clamp(e, -1.0, 1.0)


@dataclass(frozen=True)
class MixerOutput:
    """One mixed command.

    Attributes:
        effort_left, effort_right: efforts after saturation [-1, 1].
        pwm_left, pwm_right: pulse widths after CLIP [us].
        raw_left, raw_right: efforts straight from the inverse kinematics [-].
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
        """Allocate a surge demand [m/s] and yaw-rate demand [rad/s] to the two thrusters."""
        c = self.config
        raw = velocity_to_thrust(u_v, u_omega, c.alpha, c.beta)
        eff, saturated = saturate_efforts(raw.left, raw.right, c.saturation)
        return MixerOutput(eff.left, eff.right, effort_to_pwm(eff.left, c), effort_to_pwm(eff.right, c),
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
