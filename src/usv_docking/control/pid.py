"""A PID controller as plain Python, with time passed in, and tunable-parameter specs.

Design rules (uuv_simulator's control PIDs, minus their surprises):

* Time is an argument. :meth:`Pid.update` takes an absolute time ``t`` [s]
  from whatever clock the caller uses (ROS time, sim time, a test's counter);
  the PID derives ``dt`` itself, so a caller cannot pass a stale ``dt``.
* Derivative on measurement. ``D = -kd * d(measurement)/dt``, never the
  derivative of the error, so a setpoint step (a new dock estimate) gives no
  derivative kick. A caller that has the measurement's rate from a sensor
  (the odometry twist) passes it as ``measurement_rate`` and no finite
  difference is taken at all.
* Anti-windup by conditional integration (clamping): the integrator does not
  move further in the direction that would push a saturated output deeper
  into saturation, and the integral term itself is bounded.
* Never returns ``None``. The first call after construction or
  :meth:`Pid.reset` returns ``P + I`` (``I`` is what the integrator holds,
  0 after a reset) with ``D = 0`` and no integration, because there is no
  previous sample to take a ``dt`` from. Every later call returns
  ``P + I + D``, clipped to the output limits.
* NaN or infinite inputs raise :class:`ControlInputError` before any state
  changes, so one bad odometry sample cannot poison the integrator.

:class:`ParamSpec` describes one tunable parameter (default, range, unit,
description): the YAML under ``config/``, the start-up validation and a
hand-written dynamic_reconfigure ``.cfg`` all come from the same table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Dict, Mapping, Optional, Tuple

from usv_docking.errors import ConfigurationError

__all__ = [
    "ControlError",
    "ControlInputError",
    "ControlConfigError",
    "ParamSpec",
    "PidGains",
    "PidTerms",
    "Pid",
    "pid_param_specs",
    "pid_gains_from_params",
    "validate_params",
]


#: Below this step [s] the derivative is held rather than recomputed.
_MIN_DERIVATIVE_DT = 1e-9


class ControlError(Exception):
    """Base class of every error raised by :mod:`usv_docking.control`."""


class ControlInputError(ControlError, ValueError):
    """An input to a controller that cannot be used (NaN/inf, wrong type)."""


class ControlConfigError(ControlError, ConfigurationError):
    """A gain, limit or other configuration value that is missing, mistyped or out of range."""


def _check_finite(what: str, *values: float) -> None:
    for v in values:
        if not math.isfinite(v):
            raise ControlInputError("%s is not finite: %r" % (what, values))


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


@dataclass(frozen=True)
class ParamSpec:
    """One tunable parameter: default, allowed range, unit and a one-line description.

    The type is the type of ``default`` (``float``, ``int``, ``bool`` or
    ``str``). ``minimum``/``maximum`` bound numbers (inclusive) and are
    ``None`` for ``bool`` and ``str``; ``choices`` lists the allowed strings
    (an enum in dynamic_reconfigure terms). ``reconfigurable`` is False for
    values only read at start-up (a port name, a loop rate).
    """

    default: Any
    minimum: Optional[float]
    maximum: Optional[float]
    unit: str
    description: str
    reconfigurable: bool = True
    choices: Tuple[str, ...] = ()

    @property
    def kind(self) -> type:
        """The Python type values of this parameter have."""
        return type(self.default)

    def validate(self, name: str, value: Any) -> Any:
        """Return ``value`` coerced to this parameter's type, or raise :class:`ControlConfigError`.

        ints are accepted for float parameters (YAML writes ``1`` for 1.0);
        bools are never accepted as numbers, nor numbers as bools.
        """
        kind = self.kind
        if kind is bool:
            if not isinstance(value, bool):
                raise ControlConfigError("%s must be true or false, got %r" % (name, value))
            return value
        if kind is str:
            if not isinstance(value, str):
                raise ControlConfigError("%s must be a string, got %r" % (name, value))
            if self.choices and value not in self.choices:
                raise ControlConfigError("%s must be one of %s, got %r" % (name, "/".join(self.choices), value))
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ControlConfigError("%s must be a number [%s], got %r" % (name, self.unit, value))
        if kind is int:
            if float(value) != int(value):
                raise ControlConfigError("%s must be an integer [%s], got %r" % (name, self.unit, value))
            value = int(value)
        else:
            value = float(value)
            if not math.isfinite(value):
                raise ControlConfigError("%s must be finite, got %r" % (name, value))
        if self.minimum is not None and value < self.minimum:
            raise ControlConfigError("%s = %r is below its minimum %r [%s]" % (name, value, self.minimum, self.unit))
        if self.maximum is not None and value > self.maximum:
            raise ControlConfigError("%s = %r is above its maximum %r [%s]" % (name, value, self.maximum, self.unit))
        return value


def validate_params(specs: Mapping[str, ParamSpec], params: Mapping[str, Any]) -> Dict[str, Any]:
    """Validate every parameter of ``specs`` found in ``params``; missing ones take their default.

    Keys of ``params`` that ``specs`` does not know are ignored here (a node's
    private namespace also holds other concerns' keys); a caller that wants
    them reported compares ``params.keys()`` with ``specs.keys()`` itself.
    """
    out: Dict[str, Any] = {}
    for name, spec in specs.items():
        out[name] = spec.validate(name, params.get(name, spec.default))
    return out


@dataclass(frozen=True)
class PidGains:
    """Gains and limits of one :class:`Pid`.

    Units follow the loop: with an error in [E] and an output in [U],
    ``kp`` is [U/E], ``ki`` [U/(E s)], ``kd`` [U s/E].

    Attributes:
        kp, ki, kd: proportional, integral and derivative gains, all >= 0.
        output_min, output_max: output limits [U]; the output is clipped to them.
        integral_limit: bound on ``|I term|`` [U]; ``None`` bounds the I term by
            the output limits instead.
        derivative_tau: time constant of a first-order low-pass on the D term [s];
            0 disables it.
        max_dt: a gap between updates longer than this [s] (a paused node, a
            dropped-out sensor) restarts the derivative and skips integration for
            that step instead of integrating one huge step.
    """

    kp: float = 0.0
    ki: float = 0.0
    kd: float = 0.0
    output_min: float = -1.0
    output_max: float = 1.0
    integral_limit: Optional[float] = None
    derivative_tau: float = 0.0
    max_dt: float = 0.5

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "output_min", "output_max", "derivative_tau", "max_dt"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ControlConfigError("PID %s must be a finite number, got %r" % (name, v))
        if self.kp < 0 or self.ki < 0 or self.kd < 0:
            # Negative gains flip the sign logic of the anti-windup; a loop that
            # needs the opposite action negates its error instead.
            raise ControlConfigError("PID gains must be >= 0, got kp=%r ki=%r kd=%r" % (self.kp, self.ki, self.kd))
        if not self.output_min < self.output_max:
            raise ControlConfigError("PID output_min %r must be < output_max %r" % (self.output_min, self.output_max))
        if self.integral_limit is not None and (not math.isfinite(self.integral_limit) or self.integral_limit < 0):
            raise ControlConfigError("PID integral_limit must be None or >= 0, got %r" % (self.integral_limit,))
        if self.derivative_tau < 0:
            raise ControlConfigError("PID derivative_tau must be >= 0, got %r" % (self.derivative_tau,))
        if self.max_dt <= 0:
            raise ControlConfigError("PID max_dt must be > 0, got %r" % (self.max_dt,))

    def with_limits(self, output_min: float, output_max: float) -> "PidGains":
        """A copy with other output limits."""
        return replace(self, output_min=output_min, output_max=output_max)


@dataclass(frozen=True)
class PidTerms:
    """What the last :meth:`Pid.update` computed, for diagnostics and rqt_plot.

    ``unclamped`` is ``p + i + d`` before the output limits; ``saturated`` is
    True when the output was clipped; ``dt`` is 0.0 on a first call.
    """

    p: float
    i: float
    d: float
    output: float
    unclamped: float
    saturated: bool
    dt: float


class Pid:
    """A PID with derivative on measurement, conditional-integration anti-windup and output limits.

    Usage::

        pid = Pid(PidGains(kp=1.0, ki=0.1, kd=0.05, output_min=-1, output_max=1))
        u = pid.update(setpoint, measurement, t)          # t: absolute time [s]
        u = pid.update_error(wrap_angle(goal - yaw), t,   # error computed by the caller
                             measurement_rate=yaw_rate)   # D from a measured rate

    Discretisation: ``P = kp e(t)``; ``I += ki e(t) dt`` (backward
    rectangle, so the sample just taken counts); ``D = -kd dy/dt``, the
    finite difference ``(y(t) - y(t_previous)) / dt`` or a measured rate,
    optionally low-passed with ``derivative_tau``.

    Time rules: ``dt = t - t_previous``. ``dt == 0`` recomputes P with the new
    error and keeps I and D. ``0 < dt <= max_dt`` is a normal step.
    ``dt > max_dt`` keeps the integrator but restarts the derivative and does
    not integrate (the first-call rule). ``dt < 0`` (the clock jumped back: a
    simulator restart, a looped rosbag) is a full :meth:`reset` followed by a
    first call.
    """

    def __init__(self, gains: PidGains, name: str = "pid"):
        if not isinstance(gains, PidGains):
            raise ControlConfigError("Pid needs PidGains, got %r" % (gains,))
        self.name = name
        self._gains = gains
        self._integral = 0.0
        self._t: Optional[float] = None
        self._prev_measurement: Optional[float] = None
        self._d = 0.0
        self._last = PidTerms(0.0, 0.0, 0.0, 0.0, 0.0, False, 0.0)

    @property
    def gains(self) -> PidGains:
        """The gains in use."""
        return self._gains

    @property
    def integral(self) -> float:
        """The integral term as it stands, in output units (ki already applied)."""
        return self._integral

    @property
    def last(self) -> PidTerms:
        """The terms of the last update (all zero before the first one)."""
        return self._last

    def set_gains(self, gains: PidGains) -> None:
        """Swap gains live (dynamic_reconfigure) without a bump.

        The integrator stores the integral *term* (``ki`` already applied), so
        a change of ``ki`` does not step the output. The held term is clipped
        into the new limits; setting ``ki`` to 0 clears it, since a term that
        can no longer change would otherwise stay in the output unseen.
        """
        if not isinstance(gains, PidGains):
            raise ControlConfigError("Pid needs PidGains, got %r" % (gains,))
        self._gains = gains
        if gains.ki == 0.0:
            self._integral = 0.0
        else:
            lo, hi = self._integral_bounds(gains.output_min, gains.output_max)
            self._integral = _clamp(self._integral, lo, hi)

    def reset(self) -> None:
        """Forget everything: integrator, previous sample, filtered derivative."""
        self._integral = 0.0
        self._t = None
        self._prev_measurement = None
        self._d = 0.0
        self._last = PidTerms(0.0, 0.0, 0.0, 0.0, 0.0, False, 0.0)

    def update(self, setpoint: float, measurement: float, t: float, *, integrate: bool = True,
               output_limits: Optional[Tuple[float, float]] = None) -> float:
        """One step with ``error = setpoint - measurement``; D from the measurement's finite difference.

        Args:
            setpoint: the reference r(t) [E].
            measurement: the measured y(t) [E].
            t: absolute time of this sample [s].
            integrate: False holds the integrator this step (an outer
                saturation the PID cannot see, e.g. the thrust mixer).
            output_limits: (min, max) for this call only, tighter than the gains'
                (a speed cap that depends on the heading error); the anti-windup
                uses them too.

        Returns:
            The output [U], a finite float within the limits.

        Raises:
            ControlInputError: an input is NaN or infinite.
        """
        _check_finite("%s setpoint/measurement/t" % self.name, setpoint, measurement, t)
        return self._step(float(setpoint) - float(measurement), float(t), float(measurement), None,
                          integrate, output_limits)

    def update_error(self, error: float, t: float, *, measurement: Optional[float] = None,
                     measurement_rate: Optional[float] = None, integrate: bool = True,
                     output_limits: Optional[Tuple[float, float]] = None) -> float:
        """One step with an error the caller computed (a wrapped angle, a distance in the body frame).

        The derivative term is ``-kd * measurement_rate`` when a rate is given
        (no differentiation, no noise amplification), else ``-kd`` times the
        finite difference of ``measurement`` when that is given, else 0. The
        measurement is the quantity whose increase reduces the error
        (``error = setpoint - measurement``); its rate has the same sign.

        Args, Returns and Raises: as :meth:`update`.
        """
        _check_finite("%s error/t" % self.name, error, t)
        if measurement is not None:
            _check_finite("%s measurement" % self.name, measurement)
            measurement = float(measurement)
        if measurement_rate is not None:
            _check_finite("%s measurement_rate" % self.name, measurement_rate)
            measurement_rate = float(measurement_rate)
        return self._step(float(error), float(t), measurement, measurement_rate, integrate, output_limits)

    # -- internals -----------------------------------------------------------

    def _integral_bounds(self, out_min: float, out_max: float) -> Tuple[float, float]:
        g = self._gains
        if g.integral_limit is None:
            return out_min, out_max
        return -g.integral_limit, g.integral_limit

    def _step(self, error: float, t: float, measurement: Optional[float], rate: Optional[float],
              integrate: bool, output_limits: Optional[Tuple[float, float]]) -> float:
        g = self._gains
        out_min, out_max = g.output_min, g.output_max
        if output_limits is not None:
            lo, hi = float(output_limits[0]), float(output_limits[1])
            _check_finite("%s output_limits" % self.name, lo, hi)
            if lo > hi:
                raise ControlInputError("%s output_limits (%r, %r) are reversed" % (self.name, lo, hi))
            out_min, out_max = lo, hi

        dt = 0.0
        first = self._t is None
        if not first:
            dt = t - self._t  # type: ignore[operator]
            if dt < 0.0:
                self.reset()
                first, dt = True, 0.0
            elif dt > g.max_dt:
                # Keep the integrator (the boat's steady-state needs are unchanged)
                # but do not trust a derivative or integrate across the gap.
                self._prev_measurement = None
                self._d = 0.0
                first, dt = True, 0.0

        p = g.kp * error

        if first:
            d = 0.0
        elif dt < _MIN_DERIVATIVE_DT:
            # dt == 0, or so small (a denormal from float stamps) that dy/dt
            # would overflow to inf and poison the filter with NaN.
            d = self._d
        else:
            if rate is not None:
                raw = -g.kd * rate
            elif measurement is not None and self._prev_measurement is not None:
                raw = -g.kd * (measurement - self._prev_measurement) / dt
            else:
                raw = 0.0
            if g.derivative_tau > 0.0:
                d = self._d + dt / (g.derivative_tau + dt) * (raw - self._d)
            else:
                d = raw

        i_lo, i_hi = self._integral_bounds(out_min, out_max)
        integral = _clamp(self._integral, i_lo, i_hi)
        if not first and dt > 0.0 and integrate and g.ki > 0.0:
            candidate = _clamp(integral + g.ki * error * dt, i_lo, i_hi)
            trial = p + candidate + d
            winding_up = (trial > out_max and error > 0.0) or (trial < out_min and error < 0.0)
            if not winding_up:
                integral = candidate

        unclamped = p + integral + d
        output = _clamp(unclamped, out_min, out_max)

        self._integral = integral
        self._d = d
        self._t = t
        if measurement is not None:
            self._prev_measurement = measurement
        self._last = PidTerms(p, integral, d, output, unclamped, output != unclamped, dt)
        return output


def _unit_over(out_unit: str, err_unit: str, extra: str = "") -> str:
    return "(%s)/(%s%s)" % (out_unit, err_unit, extra)


def pid_param_specs(prefix: str, what: str, *, error_unit: str, output_unit: str,
                    kp: Tuple[float, float], ki: Tuple[float, float], kd: Tuple[float, float]) -> Dict[str, ParamSpec]:
    """The three gain specs of one loop, named ``<prefix>_kp``, ``<prefix>_ki``, ``<prefix>_kd``.

    Args:
        prefix: parameter name prefix, e.g. ``"surge_pos"``.
        what: what the loop does, for the descriptions.
        error_unit, output_unit: units of the loop's error [E] and output [U].
        kp, ki, kd: (default, maximum) of each gain; every minimum is 0.
    """
    return {
        prefix + "_kp": ParamSpec(float(kp[0]), 0.0, float(kp[1]), _unit_over(output_unit, error_unit),
                                  "%s: proportional gain" % what),
        prefix + "_ki": ParamSpec(float(ki[0]), 0.0, float(ki[1]), _unit_over(output_unit, error_unit, " s"),
                                  "%s: integral gain" % what),
        prefix + "_kd": ParamSpec(float(kd[0]), 0.0, float(kd[1]), "(%s) s/(%s)" % (output_unit, error_unit),
                                  "%s: derivative gain (on the measurement)" % what),
    }


def pid_gains_from_params(prefix: str, params: Mapping[str, Any], output_min: float, output_max: float,
                          max_dt: float = 0.5) -> PidGains:
    """Build :class:`PidGains` from already-validated ``<prefix>_kp/_ki/_kd`` entries."""
    return PidGains(
        kp=float(params[prefix + "_kp"]),
        ki=float(params[prefix + "_ki"]),
        kd=float(params[prefix + "_kd"]),
        output_min=float(output_min),
        output_max=float(output_max),
        max_dt=float(max_dt),
    )
