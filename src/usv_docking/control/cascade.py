"""The cascaded docking controller (paper "Motion Controller") as a pure class, time passed in.

One :meth:`CascadeController.step` per control cycle (50 Hz in controller_node)::

    dock_goal in base_link (x, y, yaw)                       odometry twist (surge, yaw rate)
          |                                                             |
          v                                                             v
    guidance + outer PIDs  --v_des [m/s], omega_des [rad/s]-->  inner PIDs + feed-forward
    (distance -> surge speed,                                   (velocity error -> u_v, u_omega)
     heading error -> yaw rate,                                             |
     limits, slow-down, turn in place)                                      v
                                                          paper mixer (alpha, beta) -> efforts -> PWM, CLIP

Guidance, in base_link (REP-103: x forward, y left, yaw counter-clockwise):

* distance ``d = hypot(x, y)``, bearing ``b = atan2(y, x)``.
* Tracking (``d > arrival_radius``): the heading error is the bearing; the
  surge speed comes from the distance PID, capped by ``max_speed``, by a
  linear slow-down inside ``slowdown_radius`` (never below
  ``min_approach_speed``) and by a heading factor that is 1 below
  ``full_speed_angle`` and 0 beyond ``turn_in_place_angle``: the hull is
  underactuated, so with the goal abeam or behind it turns (nearly) in place
  before it drives. With the goal almost dead astern the turn direction is
  kept (``behind_hysteresis``) so estimate noise cannot make it dither.
* Holding (``d <= arrival_radius``, left again beyond ``arrival_radius +
  arrival_hysteresis``): the heading error is the goal's yaw, so the boat
  lines up with the dock, and the surge only creeps along the hull's axis
  onto the goal (P on the goal's forward offset, at most
  ``min_approach_speed``; astern only if ``max_reverse_speed`` allows).

The inner loop adds ``velocity_feedforward`` times the desired velocity to a
PID on the velocity error, so the PIDs only correct what the paper's
steady-state model (v = alpha (T_r + T_l), omega = beta (T_r - T_l)) gets wrong.

Modes (values as in ``ThrustCommand.msg``): STOP (neutral, always safe),
MANUAL (cmd_vel linear.x / angular.z, clipped to the manual limits and mixed
open loop, so a person can drive the boat home when odometry is lost), AUTO.

Safety: :func:`safety_gate` is a pure function of the inputs. Anything it
rejects (estop, lost link, STOP, stale/NaN odometry or goal in AUTO, stale
cmd_vel in MANUAL) gives a neutral, disarmed command with the reason, and
resets every PID so no integrator carries over into the next engagement.
:meth:`CascadeController.step` never raises on bad *inputs*; only bad
configuration raises (:class:`ControlConfigError`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, fields
from typing import Any, Dict, Mapping, Optional, Tuple

from usv_docking.control.mixer import SATURATION_POLICIES, Mixer, MixerConfig
from usv_docking.control.pid import (
    ControlConfigError,
    ControlInputError,
    ParamSpec,
    Pid,
    PidGains,
    pid_param_specs,
    validate_params,
)
from usv_docking.geometry import GeometryError, Pose2D, check_finite, wrap_angle

__all__ = [
    "Mode",
    "Fault",
    "CONTROLLER_PARAMS",
    "NODE_PARAMS",
    "ControllerConfig",
    "BodyTwist",
    "StampedGoal",
    "ManualCommand",
    "ControlInputs",
    "GateResult",
    "ControlOutput",
    "safety_gate",
    "CascadeController",
]


class Mode(enum.IntEnum):
    """Controller modes; the values are ``ThrustCommand.MODE_*``."""

    STOP = 0
    MANUAL = 1
    AUTO = 2

    @classmethod
    def parse(cls, value: Any) -> "Mode":
        """A Mode from a Mode, its int value or its name in any case ("auto", "MANUAL")."""
        if isinstance(value, Mode):
            return value
        if isinstance(value, str):
            try:
                return cls[value.strip().upper()]
            except KeyError:
                raise ControlInputError("unknown mode %r (STOP, MANUAL or AUTO)" % (value,)) from None
        if isinstance(value, int) and not isinstance(value, bool):
            try:
                return cls(value)
            except ValueError:
                raise ControlInputError("unknown mode value %r (0, 1 or 2)" % (value,)) from None
        raise ControlInputError("unknown mode %r" % (value,))


class Fault:
    """Machine-readable codes of why a command is neutral (``ControlOutput.fault``); "" = none."""

    NONE = ""
    CLOCK = "clock"
    ESTOP = "estop"
    LINK = "link_lost"
    STOP = "stop_mode"
    NO_ODOM = "no_odometry"
    ODOM_NAN = "odometry_not_finite"
    ODOM_STALE = "odometry_stale"
    NO_GOAL = "no_goal"
    GOAL_NAN = "goal_not_finite"
    GOAL_STALE = "goal_stale"
    NO_MANUAL = "no_cmd_vel"
    MANUAL_NAN = "cmd_vel_not_finite"
    MANUAL_STALE = "cmd_vel_stale"
    INTERNAL = "internal_error"


# -- parameters ----------------------------------------------------------------

def _f(default: float, lo: float, hi: float, unit: str, text: str, reconf: bool = True) -> ParamSpec:
    return ParamSpec(float(default), float(lo), float(hi), unit, text, reconf)


def _i(default: int, lo: int, hi: int, unit: str, text: str, reconf: bool = True) -> ParamSpec:
    return ParamSpec(int(default), lo, hi, unit, text, reconf)


#: Every controller parameter: ``~name`` of controller_node -> spec. The YAML
#: (config/controller.yaml) and a dynamic_reconfigure .cfg mirror this table;
#: a unit test keeps the YAML in step with it.
CONTROLLER_PARAMS: Dict[str, ParamSpec] = {}
CONTROLLER_PARAMS.update(pid_param_specs("surge_pos", "outer loop, distance -> surge speed",
                                         error_unit="m", output_unit="m/s",
                                         kp=(0.4, 5.0), ki=(0.0, 2.0), kd=(0.0, 5.0)))
CONTROLLER_PARAMS.update(pid_param_specs("yaw", "outer loop, heading error -> yaw rate",
                                         error_unit="rad", output_unit="rad/s",
                                         kp=(1.0, 10.0), ki=(0.0, 5.0), kd=(0.1, 5.0)))
CONTROLLER_PARAMS.update(pid_param_specs("surge_vel", "inner loop, surge speed error -> surge demand",
                                         error_unit="m/s", output_unit="m/s",
                                         kp=(0.5, 10.0), ki=(0.2, 10.0), kd=(0.0, 2.0)))
CONTROLLER_PARAMS.update(pid_param_specs("yaw_rate", "inner loop, yaw rate error -> yaw demand",
                                         error_unit="rad/s", output_unit="rad/s",
                                         kp=(0.5, 10.0), ki=(0.2, 10.0), kd=(0.0, 2.0)))
CONTROLLER_PARAMS.update({
    "surge_vel_correction_max": _f(0.3, 0.0, 2.0, "m/s", "bound on the inner surge PID's output (anti-windup)"),
    "yaw_rate_correction_max": _f(0.5, 0.0, 5.0, "rad/s", "bound on the inner yaw-rate PID's output (anti-windup)"),
    "velocity_feedforward": _f(1.0, 0.0, 2.0, "-", "feed-forward gain of the desired velocity into the mixer"),
    "max_speed": _f(0.4, 0.0, 2.0, "m/s", "surge speed limit in AUTO"),
    "max_reverse_speed": _f(0.1, 0.0, 1.0, "m/s", "astern speed limit in AUTO (0: never reverse)"),
    "min_approach_speed": _f(0.05, 0.0, 0.5, "m/s", "surge floor while tracking, so the boat does not stall short"),
    "max_yaw_rate": _f(0.6, 0.0, 3.0, "rad/s", "yaw rate limit in AUTO"),
    "slowdown_radius": _f(1.5, 0.0, 20.0, "m", "speed cap falls linearly to 0 inside this distance to the goal"),
    "arrival_radius": _f(0.2, 0.0, 5.0, "m", "within this distance: creep onto the goal, align with its yaw"),
    "arrival_hysteresis": _f(0.1, 0.0, 2.0, "m", "leave holding only beyond arrival_radius + this"),
    "full_speed_angle": _f(0.35, 0.0, math.pi, "rad", "heading error below which full surge is allowed"),
    "turn_in_place_angle": _f(1.0, 0.0, math.pi, "rad", "heading error beyond which surge is 0 (turn in place)"),
    "behind_hysteresis": _f(0.35, 0.0, 1.0, "rad", "goal within this of dead astern: keep the turn direction"),
    "alpha": _f(1.1, 0.01, 10.0, "m/s", "mixer surge coefficient: v = alpha (T_r + T_l)"),
    "beta": _f(0.6, 0.01, 10.0, "rad/s", "mixer yaw coefficient: omega = beta (T_r - T_l)"),
    "surge_quadratic": _f(0.0, 0.0, 10.0, "s/m", "thrust curve: the mixer feeds v (1 + this |v|) to the surge "
                          "equation (quadratic drag over linear; 0: the paper's linear model)"),
    "yaw_quadratic": _f(0.0, 0.0, 10.0, "s/rad", "thrust curve: the mixer feeds omega (1 + this |omega|) to the "
                        "yaw equation (0: linear)"),
    "reverse_ratio": _f(1.0, 0.1, 2.0, "-", "thrust curve: reverse over forward thrust at the same PWM offset; "
                        "reverse thrust is divided by it (1: symmetric)"),
    "thrust_expo": _f(0.0, 0.0, 1.0, "-", "thrust curve: the thrusters' thrust over PWM offset is (1 - e) x + e x^2 "
                      "(ArduPilot MOT_THST_EXPO); the mixer inverts it (0: linear in PWM, 1: quadratic)"),
    "pwm_neutral": _i(1500, 800, 2200, "us", "ESC pulse width for no thrust"),
    "pwm_forward_span": _i(400, 1, 1000, "us", "pulse width added at full forward effort"),
    "pwm_reverse_span": _i(400, 1, 1000, "us", "pulse width removed at full reverse effort"),
    "pwm_min": _i(1100, 800, 2200, "us", "CLIP lower bound on the pulse width"),
    "pwm_max": _i(1900, 800, 2200, "us", "CLIP upper bound on the pulse width"),
    "pwm_deadband": _i(25, 0, 200, "us", "ESC deadband each side of neutral: a nonzero effort starts at its edge "
                       "(0: no compensation)"),
    "saturation_policy": ParamSpec("preserve_yaw", None, None, "-", "what gives when efforts exceed +-1",
                                   True, SATURATION_POLICIES),
    "manual_max_speed": _f(0.5, 0.0, 2.0, "m/s", "MANUAL: cmd_vel linear.x is clipped to +- this"),
    "manual_max_yaw_rate": _f(0.8, 0.0, 3.0, "rad/s", "MANUAL: cmd_vel angular.z is clipped to +- this"),
    "manual_timeout": _f(0.5, 0.01, 5.0, "s", "MANUAL: cmd_vel older than this -> neutral (dead-man)"),
    "goal_timeout": _f(1.0, 0.01, 10.0, "s", "AUTO: dock_goal older than this -> neutral"),
    "odom_timeout": _f(0.1, 0.005, 5.0, "s", "AUTO: odometry older than this -> neutral"),
    "future_tolerance": _f(0.05, 0.0, 1.0, "s", "an input stamped further than this ahead of now is rejected"),
    "pid_max_dt": _f(0.5, 0.01, 5.0, "s", "a gap between cycles longer than this restarts the PIDs' D term"),
})

#: Parameters controller_node reads for itself at start-up: the loop, the
#: goal frame and the serial link (:class:`usv_docking.stm32.link.SerialLink`
#: arguments). Not used by this module; kept here so they are validated and
#: documented in the same table as the rest. None is live-tunable.
NODE_PARAMS: Dict[str, ParamSpec] = {
    "rate_hz": _f(50.0, 1.0, 500.0, "Hz", "control loop rate", False),
    "goal_frame": ParamSpec("dock_goal", None, None, "-", "tf2 frame of the goal the controller follows", False),
    "tf_timeout": _f(0.01, 0.0, 0.5, "s", "tf2 lookup timeout for the goal", False),
    "initial_mode": ParamSpec("STOP", None, None, "-", "mode at start-up", False, ("STOP", "MANUAL", "AUTO")),
    "port": ParamSpec("/dev/ttyUSB0", None, None, "-", "serial device of the STM32 (stm32_sim: its pty symlink)",
                      False),
    "baud": _i(115200, 1200, 4000000, "baud", "UART speed", False),
    "write_timeout": _f(0.02, 0.001, 1.0, "s", "serial write timeout; a timeout counts as a link fault", False),
    "reconnect_interval": _f(0.5, 0.01, 10.0, "s", "wait between attempts to reopen a vanished port", False),
    "interbyte_timeout": _f(0.05, 0.001, 1.0, "s", "a partial frame older than this is dropped", False),
    "telemetry_timeout": _f(0.2, 0.01, 5.0, "s", "link counts as lost when telemetry is older than this", False),
}


@dataclass(frozen=True)
class ControllerConfig:
    """Validated values of every :data:`CONTROLLER_PARAMS` entry (field names = parameter names).

    Build with :meth:`from_params` (a dict from ``rospy.get_param("~")`` or a
    dynamic_reconfigure callback) or :meth:`default`; the constructor
    validates ranges and the cross-parameter rules too.
    """

    surge_pos_kp: float
    surge_pos_ki: float
    surge_pos_kd: float
    yaw_kp: float
    yaw_ki: float
    yaw_kd: float
    surge_vel_kp: float
    surge_vel_ki: float
    surge_vel_kd: float
    yaw_rate_kp: float
    yaw_rate_ki: float
    yaw_rate_kd: float
    surge_vel_correction_max: float
    yaw_rate_correction_max: float
    velocity_feedforward: float
    max_speed: float
    max_reverse_speed: float
    min_approach_speed: float
    max_yaw_rate: float
    slowdown_radius: float
    arrival_radius: float
    arrival_hysteresis: float
    full_speed_angle: float
    turn_in_place_angle: float
    behind_hysteresis: float
    alpha: float
    beta: float
    surge_quadratic: float
    yaw_quadratic: float
    reverse_ratio: float
    thrust_expo: float
    pwm_neutral: int
    pwm_forward_span: int
    pwm_reverse_span: int
    pwm_min: int
    pwm_max: int
    pwm_deadband: int
    saturation_policy: str
    manual_max_speed: float
    manual_max_yaw_rate: float
    manual_timeout: float
    goal_timeout: float
    odom_timeout: float
    future_tolerance: float
    pid_max_dt: float

    def __post_init__(self) -> None:
        for name, spec in CONTROLLER_PARAMS.items():
            object.__setattr__(self, name, spec.validate(name, getattr(self, name)))
        if not self.full_speed_angle < self.turn_in_place_angle:
            raise ControlConfigError("full_speed_angle (%r) must be < turn_in_place_angle (%r)"
                                     % (self.full_speed_angle, self.turn_in_place_angle))
        if self.min_approach_speed > self.max_speed:
            raise ControlConfigError("min_approach_speed (%r) must be <= max_speed (%r)"
                                     % (self.min_approach_speed, self.max_speed))
        self.mixer_config()  # PWM ordering, alpha/beta: MixerConfig checks them

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> "ControllerConfig":
        """From a parameter dict; missing keys take their defaults, unknown keys are ignored."""
        return cls(**validate_params(CONTROLLER_PARAMS, params))

    @classmethod
    def default(cls) -> "ControllerConfig":
        """Every parameter at its default."""
        return cls.from_params({})

    def as_params(self) -> Dict[str, Any]:
        """The configuration as a ``{name: value}`` dict (the YAML's shape)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def updated(self, params: Mapping[str, Any]) -> "ControllerConfig":
        """A copy with some parameters changed (a dynamic_reconfigure callback's dict)."""
        merged = self.as_params()
        merged.update({k: v for k, v in params.items() if k in CONTROLLER_PARAMS})
        return ControllerConfig.from_params(merged)

    def mixer_config(self) -> MixerConfig:
        """The mixer part of the configuration."""
        return MixerConfig(alpha=self.alpha, beta=self.beta, pwm_neutral=self.pwm_neutral,
                           pwm_forward_span=self.pwm_forward_span, pwm_reverse_span=self.pwm_reverse_span,
                           pwm_min=self.pwm_min, pwm_max=self.pwm_max, saturation=self.saturation_policy,
                           pwm_deadband=self.pwm_deadband, surge_quadratic=self.surge_quadratic,
                           yaw_quadratic=self.yaw_quadratic, reverse_ratio=self.reverse_ratio,
                           thrust_expo=self.thrust_expo)


# -- inputs and outputs ----------------------------------------------------------

@dataclass(frozen=True)
class BodyTwist:
    """Measured body-frame velocity (odometry twist, child frame): surge [m/s], yaw rate [rad/s], stamp [s]."""

    surge: float
    yaw_rate: float
    stamp: float


@dataclass(frozen=True)
class StampedGoal:
    """The goal ``dock_goal`` expressed in base_link (SE(2)) and the stamp of that transform [s]."""

    pose: Pose2D
    stamp: float


@dataclass(frozen=True)
class ManualCommand:
    """A cmd_vel-like demand: linear.x [m/s], angular.z [rad/s] and its receipt time [s]."""

    linear_x: float
    angular_z: float
    stamp: float


@dataclass(frozen=True)
class ControlInputs:
    """Everything one control cycle looks at; every time is on the same clock as ``now`` [s].

    ``link_ok`` is the serial link's verdict (``SerialLink.telemetry_fresh``);
    ``estop`` is the (latched, if the node latches it) emergency stop.
    """

    now: float
    mode: Mode
    goal: Optional[StampedGoal] = None
    twist: Optional[BodyTwist] = None
    manual: Optional[ManualCommand] = None
    estop: bool = False
    link_ok: bool = True


@dataclass(frozen=True)
class GateResult:
    """Verdict of :func:`safety_gate`: ``ok``, a :class:`Fault` code and a human-readable reason."""

    ok: bool
    fault: str
    reason: str


@dataclass(frozen=True)
class ControlOutput:
    """One cycle's command, ready for the wire and for a ``ThrustCommand`` message.

    Attributes:
        stamp: ``inputs.now`` [s].
        mode: the requested mode.
        pwm_left, pwm_right: pulse widths [us], CLIPped; neutral when not ``arm``.
        effort_left, effort_right: efforts [-1, 1].
        arm: the arm flag to send; False whenever the command is neutral by a fault or STOP.
        fault: a :class:`Fault` code, "" when none.
        reason: why the command is what it is ("" when plainly tracking).
        v_des, omega_des: outer-loop output [m/s], [rad/s] (0 in STOP/fault).
        u_v, u_omega: mixer input [m/s], [rad/s].
        saturated: the mixer had to apply its saturation policy.
    """

    stamp: float
    mode: Mode
    pwm_left: int
    pwm_right: int
    effort_left: float
    effort_right: float
    arm: bool
    fault: str
    reason: str
    v_des: float = 0.0
    omega_des: float = 0.0
    u_v: float = 0.0
    u_omega: float = 0.0
    saturated: bool = False


def _age_check(what: str, stamp: float, now: float, timeout: float, future_tolerance: float,
               stale_code: str) -> Optional[GateResult]:
    age = now - stamp
    if age > timeout:
        return GateResult(False, stale_code, "%s stale %.2f s (limit %.2f s)" % (what, age, timeout))
    if age < -future_tolerance:
        return GateResult(False, stale_code, "%s stamped %.3f s in the future" % (what, -age))
    return None


def _finite(*values: float) -> bool:
    try:
        check_finite("value", *(float(v) for v in values))
    except (GeometryError, TypeError, ValueError):
        return False
    return True


def safety_gate(inputs: ControlInputs, config: ControllerConfig) -> GateResult:
    """Decide whether this cycle may command thrust; pure, never raises on bad inputs.

    Checked in this order, the first failure wins: clock finite, estop, link,
    STOP mode; then in AUTO odometry (present, finite, fresh) and goal
    (present, finite, fresh); in MANUAL cmd_vel (present, finite, fresh).
    MANUAL deliberately does not need odometry: it is the way home when the
    T265 has dropped out.
    """
    now = inputs.now
    if not _finite(now):
        return GateResult(False, Fault.CLOCK, "clock is not finite")
    if inputs.estop:
        return GateResult(False, Fault.ESTOP, "estop")
    if not inputs.link_ok:
        return GateResult(False, Fault.LINK, "link lost: no fresh STM32 telemetry")
    mode = inputs.mode
    if mode == Mode.STOP:
        return GateResult(False, Fault.STOP, "STOP mode")
    tol = config.future_tolerance
    if mode == Mode.AUTO:
        tw = inputs.twist
        if tw is None:
            return GateResult(False, Fault.NO_ODOM, "no odometry yet")
        if not _finite(tw.surge, tw.yaw_rate, tw.stamp):
            return GateResult(False, Fault.ODOM_NAN, "odometry not finite")
        bad = _age_check("odometry", tw.stamp, now, config.odom_timeout, tol, Fault.ODOM_STALE)
        if bad is not None:
            return bad
        g = inputs.goal
        if g is None:
            return GateResult(False, Fault.NO_GOAL, "no dock_goal yet")
        if not _finite(g.pose.x, g.pose.y, g.pose.yaw, g.stamp):
            return GateResult(False, Fault.GOAL_NAN, "dock_goal not finite")
        bad = _age_check("dock_goal", g.stamp, now, config.goal_timeout, tol, Fault.GOAL_STALE)
        if bad is not None:
            return bad
        return GateResult(True, Fault.NONE, "")
    if mode == Mode.MANUAL:
        m = inputs.manual
        if m is None:
            return GateResult(False, Fault.NO_MANUAL, "no cmd_vel yet")
        if not _finite(m.linear_x, m.angular_z, m.stamp):
            return GateResult(False, Fault.MANUAL_NAN, "cmd_vel not finite")
        bad = _age_check("cmd_vel", m.stamp, now, config.manual_timeout, tol, Fault.MANUAL_STALE)
        if bad is not None:
            return bad
        return GateResult(True, Fault.NONE, "")
    return GateResult(False, Fault.INTERNAL, "unknown mode %r" % (mode,))


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class CascadeController:
    """Outer pose loop, inner velocity loop, paper mixer; one :meth:`step` per cycle.

    Not thread-safe: call :meth:`step` and :meth:`reconfigure` from one
    thread (or under one lock) in the node.
    """

    def __init__(self, config: Optional[ControllerConfig] = None):
        self._config = config if config is not None else ControllerConfig.default()
        c = self._config
        self._surge_pos = Pid(self._outer_surge_gains(c), "surge_pos")
        self._yaw = Pid(self._outer_yaw_gains(c), "yaw")
        self._surge_vel = Pid(self._inner_gains(c, "surge_vel", c.surge_vel_correction_max), "surge_vel")
        self._yaw_rate = Pid(self._inner_gains(c, "yaw_rate", c.yaw_rate_correction_max), "yaw_rate")
        self._mixer = Mixer(c.mixer_config())
        self._holding = False
        self._turn_sign = 0.0
        self._last_saturated = False
        self._last_mode: Optional[Mode] = None
        self._engaged = False

    # -- configuration -----------------------------------------------------

    @staticmethod
    def _outer_surge_gains(c: ControllerConfig) -> PidGains:
        return PidGains(c.surge_pos_kp, c.surge_pos_ki, c.surge_pos_kd,
                        -c.max_reverse_speed, max(c.max_speed, 1e-9), max_dt=c.pid_max_dt)

    @staticmethod
    def _outer_yaw_gains(c: ControllerConfig) -> PidGains:
        lim = max(c.max_yaw_rate, 1e-9)
        return PidGains(c.yaw_kp, c.yaw_ki, c.yaw_kd, -lim, lim, max_dt=c.pid_max_dt)

    @staticmethod
    def _inner_gains(c: ControllerConfig, prefix: str, limit: float) -> PidGains:
        lim = max(limit, 1e-9)
        return PidGains(getattr(c, prefix + "_kp"), getattr(c, prefix + "_ki"), getattr(c, prefix + "_kd"),
                        -lim, lim, max_dt=c.pid_max_dt)

    @property
    def config(self) -> ControllerConfig:
        """The configuration in use."""
        return self._config

    def reconfigure(self, config: ControllerConfig) -> None:
        """Swap the configuration live; integrators are kept (bumpless, see :meth:`Pid.set_gains`)."""
        if not isinstance(config, ControllerConfig):
            raise ControlConfigError("reconfigure needs a ControllerConfig, got %r" % (config,))
        self._config = config
        self._surge_pos.set_gains(self._outer_surge_gains(config))
        self._yaw.set_gains(self._outer_yaw_gains(config))
        self._surge_vel.set_gains(self._inner_gains(config, "surge_vel", config.surge_vel_correction_max))
        self._yaw_rate.set_gains(self._inner_gains(config, "yaw_rate", config.yaw_rate_correction_max))
        self._mixer = Mixer(config.mixer_config())

    def reset(self) -> None:
        """Reset every PID and the guidance state (holding, turn direction)."""
        for pid in (self._surge_pos, self._yaw, self._surge_vel, self._yaw_rate):
            pid.reset()
        self._holding = False
        self._turn_sign = 0.0
        self._last_saturated = False

    # -- the cycle ---------------------------------------------------------

    def neutral(self, now: float, mode: Mode, fault: str, reason: str) -> ControlOutput:
        """A neutral, disarmed command with a reason."""
        n = self._config.pwm_neutral
        return ControlOutput(now, mode, n, n, 0.0, 0.0, False, fault, reason)

    def step(self, inputs: ControlInputs) -> ControlOutput:
        """Compute one cycle's command; never raises on bad inputs (they give a neutral command)."""
        try:
            mode = Mode.parse(inputs.mode)
        except ControlInputError as e:
            self._disengage()
            return self.neutral(inputs.now, Mode.STOP, Fault.INTERNAL, str(e))
        if mode != self._last_mode:
            # A new mode starts from clean integrators: AUTO must not inherit
            # whatever MANUAL or a previous approach left in them.
            self.reset()
            self._last_mode = mode
        gate = safety_gate(inputs, self._config)
        if not gate.ok:
            self._disengage()
            return self.neutral(inputs.now, mode, gate.fault, gate.reason)
        try:
            if mode == Mode.MANUAL:
                out = self._manual(inputs)
            else:
                out = self._auto(inputs)
        except (ControlInputError, GeometryError) as e:
            # The gate checked finiteness; this is a last net (e.g. an overflow
            # to inf inside the maths), not an expected path.
            self._disengage()
            return self.neutral(inputs.now, mode, Fault.INTERNAL, "controller input error: %s" % e)
        self._engaged = True
        return out

    def _disengage(self) -> None:
        if self._engaged:
            self.reset()
        self._engaged = False

    def _manual(self, inputs: ControlInputs) -> ControlOutput:
        c = self._config
        m = inputs.manual
        assert m is not None  # the gate guarantees it
        v = _clamp(float(m.linear_x), -c.manual_max_speed, c.manual_max_speed)
        w = _clamp(float(m.angular_z), -c.manual_max_yaw_rate, c.manual_max_yaw_rate)
        mix = self._mixer.mix(v, w)
        return ControlOutput(inputs.now, Mode.MANUAL, mix.pwm_left, mix.pwm_right, mix.effort_left,
                             mix.effort_right, True, Fault.NONE, "", v, w, v, w, mix.saturated)

    def _guidance(self, goal: Pose2D, twist: BodyTwist, now: float) -> Tuple[float, float, str]:
        """Outer loop: (v_des [m/s], omega_des [rad/s], reason)."""
        c = self._config
        d = math.hypot(goal.x, goal.y)
        was_holding = self._holding
        if self._holding:
            self._holding = d <= c.arrival_radius + c.arrival_hysteresis
        else:
            self._holding = d <= c.arrival_radius
        if self._holding != was_holding:
            # The heading error changes meaning (bearing <-> goal yaw): start
            # the heading PID afresh rather than carry an integral across.
            self._yaw.reset()
            self._surge_pos.reset()
            self._turn_sign = 0.0

        if self._holding:
            # Creep onto the goal along the hull's axis (no faster than the
            # approach floor; astern only if reversing is allowed) and line up
            # with the goal's yaw. Lateral error cannot be corrected here: the
            # hull is underactuated, so the approach is what sets it.
            heading_error = wrap_angle(goal.yaw)
            v = self._surge_pos.update_error(goal.x, now, measurement_rate=twist.surge,
                                             output_limits=(-c.max_reverse_speed, c.min_approach_speed))
            omega = self._yaw.update_error(heading_error, now, measurement_rate=twist.yaw_rate)
            return v, omega, "holding at goal, heading error %.2f rad" % heading_error

        bearing = math.atan2(goal.y, goal.x)
        heading_error = bearing
        if abs(bearing) > math.pi - c.behind_hysteresis and self._turn_sign != 0.0:
            # Goal nearly dead astern: atan2 flips sign across +-pi with every
            # bit of estimate noise. Keep turning the way we started.
            heading_error = math.copysign(abs(bearing), self._turn_sign)
        self._turn_sign = math.copysign(1.0, heading_error) if heading_error != 0.0 else self._turn_sign

        err = abs(heading_error)
        if err <= c.full_speed_angle:
            heading_factor = 1.0
        elif err >= c.turn_in_place_angle:
            heading_factor = 0.0
        else:
            heading_factor = (c.turn_in_place_angle - err) / (c.turn_in_place_angle - c.full_speed_angle)
        if c.slowdown_radius > 0.0:
            cap = max(c.min_approach_speed, c.max_speed * min(1.0, d / c.slowdown_radius))
        else:
            cap = c.max_speed
        cap = min(cap, c.max_speed) * heading_factor
        lo = -c.max_reverse_speed * heading_factor
        # The distance shrinks at surge*cos(bearing) when the goal is still:
        # that is the measurement's rate for derivative-on-measurement.
        v = self._surge_pos.update_error(d, now, measurement_rate=twist.surge * math.cos(bearing),
                                         output_limits=(lo, max(cap, lo)))
        if heading_factor > 0.0 and d > c.arrival_radius:
            v = max(v, c.min_approach_speed * heading_factor)
        v = _clamp(v, lo, max(cap, lo))
        omega = self._yaw.update_error(heading_error, now, measurement_rate=twist.yaw_rate)
        if heading_factor == 0.0:
            reason = "turning in place, heading error %.2f rad" % heading_error
        elif heading_factor < 1.0:
            reason = "turning, heading error %.2f rad" % heading_error
        else:
            reason = ""
        return v, omega, reason

    def _auto(self, inputs: ControlInputs) -> ControlOutput:
        c = self._config
        goal, twist, now = inputs.goal, inputs.twist, inputs.now
        assert goal is not None and twist is not None  # the gate guarantees both
        pose = Pose2D.make(goal.pose.x, goal.pose.y, goal.pose.yaw)
        v_des, omega_des, reason = self._guidance(pose, twist, now)
        # Hold the inner integrators while the mixer saturated last cycle: the
        # PIDs cannot see that limit, and winding up against it overshoots.
        integrate = not self._last_saturated
        u_v = c.velocity_feedforward * v_des + self._surge_vel.update(v_des, twist.surge, now, integrate=integrate)
        u_w = c.velocity_feedforward * omega_des + self._yaw_rate.update(omega_des, twist.yaw_rate, now,
                                                                         integrate=integrate)
        mix = self._mixer.mix(u_v, u_w)
        self._last_saturated = mix.saturated
        if mix.saturated and not reason:
            reason = "thrust saturated (%s)" % c.saturation_policy
        return ControlOutput(now, Mode.AUTO, mix.pwm_left, mix.pwm_right, mix.effort_left, mix.effort_right,
                             True, Fault.NONE, reason, v_des, omega_des, u_v, u_w, mix.saturated)
