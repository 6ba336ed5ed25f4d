"""identify BAG: the mixer's parameters from a MANUAL step-test bag (no rospy).

``roslaunch usv_docking step_test.launch`` drives the boat in MANUAL through
surge steps (forward and astern) and yaw steps, each held and then coasted,
and records the commanded PWM (``/controller/command``; in the simulator also
the MCU's applied PWM, which is preferred) and the T265's odometry
(``/camera/odom/sample``: body twist and heading). This module fits, from those
alone, the hull model the paper's mixer inverts::

    thrust of one thruster      F(p) = K (p - n - d)          p > n + d   (forward)
                                F(p) = K r (p - n + d_r)      p < n - d_r (astern)
                                0                             in the deadband
    thruster lag                T' = (F(p) - T) / tau
    surge                       u' = (T_l + T_r) / m - D1 u - D2 u |u|
    yaw                         r' = c (T_r - T_l) - G1 r - G2 r |r|

plus a steady water current in the odometry's frame (the drag acts on the speed through the
water), per unit mass (mass, inertia and the thrust's absolute size cannot be told
apart from speeds alone, and the mixer needs none of them). The fit is
linear least squares on the integrated equations (windows of
``window`` seconds: no differentiation of noisy odometry) for every
thruster lag on a grid, refined by golden-section search; the deadband is
re-estimated until the samples inside it stop changing.

From the fitted model come the controller's parameters (config/controller.yaml
names), in the mixer's units (module docstring of :mod:`.mixer`):

* ``alpha`` = K (span - d) / (m D1): the low-speed surge speed per unit thrust sum [m/s];
* ``beta`` = c K (span - d) / G1: the low-speed yaw rate per unit thrust difference [rad/s];
* ``surge_quadratic`` = D2 / D1 [s/m] and ``yaw_quadratic`` = G2 / G1 [s/rad];
* ``reverse_ratio`` = r (span_r - d) / (span - d) and ``pwm_deadband`` = d [us];
* the yaw-rate limit: the steady yaw rate at full differential thrust;
  ``max_yaw_rate`` is written as 2/3 of it (a third left for the inner loop)
  and ``manual_max_yaw_rate`` as the limit itself;
* the thruster lag ``tau`` [s] and the top speed, for the record (no
  controller parameter takes them).

:func:`write_overlay` writes those as a YAML overlay on config/controller.yaml
(load it after that file: ``controller_config:=PATH`` of the launch files, or a
second ``rosparam load``); :func:`plot_fit` draws the fit against the data.

The step test takes each thruster's thrust as linear in PWM. How it bends
(``thrust_expo``) comes from a bollard test instead, the boat tied to a load
cell at the dock (docs/commissioning.md): :func:`fit_thrust_expo` fits
``T_max ((1 - e) x + e x^2)`` to the steady pulls.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

__all__ = [
    "IdentifyError",
    "StepTestData",
    "PwmMap",
    "Identified",
    "DEFAULT_STEPS",
    "step_schedule",
    "read_bag",
    "fit",
    "fit_thrust_expo",
    "simulate",
    "write_overlay",
    "plot_fit",
    "main",
]

COMMAND_TOPIC = "/controller/command"
#: The simulated MCU's applied PWM: preferred when the bag has it (what the thrusters got, after the
#: link's latency, which simulated time faster than real time stretches).
APPLIED_TOPIC = "/stm32_sim/applied"
ODOM_TOPIC = "/camera/odom/sample"

#: The step test: (cmd_vel linear.x [m/s], angular.z [rad/s]) held ``hold`` s, each followed by
#: ``coast`` s at rest. Forward and astern alternate so the boat comes back part of the way;
#: the last yaw step asks more than the hull can give (the mixer saturates: the yaw-rate limit).
DEFAULT_STEPS: Tuple[Tuple[float, float], ...] = (
    (0.15, 0.0), (-0.15, 0.0), (0.3, 0.0), (-0.3, 0.0), (0.5, 0.0), (0.75, 0.0), (1.0, 0.0),
    (0.0, 0.3), (0.0, -0.3), (0.0, 0.6), (0.0, -0.6), (0.0, 1.0), (0.0, -3.0),
)


class IdentifyError(ValueError):
    """The bag cannot be identified from (missing topics, too little data or excitation)."""


def step_schedule(steps: Sequence[Sequence[float]] = DEFAULT_STEPS, hold: float = 8.0, coast: float = 6.0,
                  settle: float = 2.0) -> List[Tuple[float, float, float]]:
    """The step test as (start time [s] from its beginning, v [m/s], omega [rad/s]) rows, rest included.

    The last row is the final rest (0, 0) at the test's end time.
    """
    if not (hold > 0.0 and coast >= 0.0 and settle >= 0.0):
        raise IdentifyError("need hold > 0, coast >= 0, settle >= 0 s, got %r, %r, %r" % (hold, coast, settle))
    rows = [(0.0, 0.0, 0.0)]
    t = settle
    for s in steps:
        if len(s) != 2 or not all(math.isfinite(float(x)) for x in s):
            raise IdentifyError("a step is [v m/s, omega rad/s], got %r" % (s,))
        rows.append((t, float(s[0]), float(s[1])))
        t += hold
        rows.append((t, 0.0, 0.0))
        t += coast
    rows.append((t, 0.0, 0.0))
    return rows


@dataclass(frozen=True)
class PwmMap:
    """The mixer's PWM range (config/controller.yaml): neutral and spans [us]."""

    neutral: float = 1500.0
    forward_span: float = 400.0
    reverse_span: float = 400.0

    @classmethod
    def from_params(cls, params: Dict[str, Any]) -> "PwmMap":
        n = float(params.get("pwm_neutral", 1500))
        fwd = min(float(params.get("pwm_forward_span", 400)), float(params.get("pwm_max", 1900)) - n)
        rev = min(float(params.get("pwm_reverse_span", 400)), n - float(params.get("pwm_min", 1100)))
        return cls(n, fwd, rev)


@dataclass
class StepTestData:
    """What a step-test bag holds: commands and odometry, each with its own stamps [s]."""

    command_t: np.ndarray
    pwm_left: np.ndarray
    pwm_right: np.ndarray
    odom_t: np.ndarray
    surge: np.ndarray
    yaw_rate: np.ndarray
    source: str = ""
    #: Heading [rad] in the odometry's frame, for the water current's share of the surge; None: no pose.
    yaw: Optional[np.ndarray] = None
    command_topic: str = ""


def read_bag(path: str, command_topic: Optional[str] = None, odom_topic: str = ODOM_TOPIC) -> StepTestData:
    """The commands and the body twist of a bag (the rosbag Python API, imported here).

    ``command_topic`` None: the MCU's applied PWM (:data:`APPLIED_TOPIC`) if the bag has it, else
    the controller's :data:`COMMAND_TOPIC`.
    """
    if not os.path.isfile(path):
        raise IdentifyError("%s: no such bag file" % path)
    import rosbag  # ROS Noetic's; only needed to read bags

    try:
        bag = rosbag.Bag(path)
    except (rosbag.ROSBagException, OSError) as e:
        raise IdentifyError("%s: not a readable bag (%s)" % (path, e)) from None
    with bag:
        topics = bag.get_type_and_topic_info().topics
        if command_topic is None:
            applied = topics.get(APPLIED_TOPIC)
            command_topic = APPLIED_TOPIC if applied is not None and applied.message_count > 0 else COMMAND_TOPIC
        missing = [t for t in (command_topic, odom_topic) if t not in topics or topics[t].message_count == 0]
        if missing:
            have = ", ".join(sorted(topics)) or "none"
            raise IdentifyError(
                "%s has no messages on %s (topics in it: %s). Record the step test with "
                "roslaunch usv_docking step_test.launch, or name the topics with --command / --odom"
                % (path, " and ".join(missing), have))
        ct, pl, pr, ot, su, yr, hd = [], [], [], [], [], [], []
        for topic, msg, t in bag.read_messages(topics=[command_topic, odom_topic]):
            stamp = msg.header.stamp.to_sec() if msg.header.stamp.to_sec() > 0.0 else t.to_sec()
            if topic == command_topic:
                ct.append(stamp)
                pl.append(msg.left_pwm)
                pr.append(msg.right_pwm)
            else:
                ot.append(stamp)
                su.append(msg.twist.twist.linear.x)
                yr.append(msg.twist.twist.angular.z)
                q = msg.pose.pose.orientation
                hd.append(math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z)))
    a = np.asarray
    heading = np.unwrap(a(hd, float)) if np.all(np.isfinite(hd)) else None
    return StepTestData(a(ct, float), a(pl, float), a(pr, float), a(ot, float), a(su, float), a(yr, float),
                        source=path, yaw=heading, command_topic=command_topic)


@dataclass
class Identified:
    """The fitted model and the controller parameters it gives (module docstring)."""

    alpha: float
    beta: float
    surge_quadratic: float
    yaw_quadratic: float
    reverse_ratio: float
    pwm_deadband: float
    tau: float
    yaw_rate_limit: float
    top_speed: float
    # Per-unit-mass model terms, in PWM microseconds (the thrust per us of PWM over the mass).
    k_surge: float
    d1: float
    d2: float
    k_yaw: float
    g1: float
    g2: float
    deadband_reverse: float
    thrust_ratio_raw: float
    pwm: PwmMap
    current: float = float("nan")
    r2_surge: float = float("nan")
    r2_yaw: float = float("nan")
    rms_surge: float = float("nan")
    rms_yaw: float = float("nan")
    notes: List[str] = field(default_factory=list)

    def controller_params(self) -> Dict[str, Any]:
        """The config/controller.yaml keys this fit sets."""
        return {
            "alpha": round(self.alpha, 4),
            "beta": round(self.beta, 4),
            "surge_quadratic": round(self.surge_quadratic, 4),
            "yaw_quadratic": round(self.yaw_quadratic, 4),
            "reverse_ratio": round(self.reverse_ratio, 4),
            "pwm_deadband": int(round(self.pwm_deadband)),
            "max_yaw_rate": round(2.0 / 3.0 * self.yaw_rate_limit, 3),
            "manual_max_yaw_rate": round(self.yaw_rate_limit, 3),
        }

    def summary(self) -> Dict[str, float]:
        """Every fitted quantity by name (the report's numbers)."""
        return {
            "alpha": self.alpha, "beta": self.beta, "surge_quadratic": self.surge_quadratic,
            "yaw_quadratic": self.yaw_quadratic, "reverse_ratio": self.reverse_ratio,
            "pwm_deadband": self.pwm_deadband, "thruster_time_constant": self.tau,
            "yaw_rate_limit": self.yaw_rate_limit, "top_speed": self.top_speed, "current": self.current,
            "r2_surge": self.r2_surge, "r2_yaw": self.r2_yaw, "rms_surge": self.rms_surge, "rms_yaw": self.rms_yaw,
        }


# -- the fit -------------------------------------------------------------------------------

def _heading(data: StepTestData, t: np.ndarray) -> np.ndarray:
    """The heading on the grid (0 throughout when the bag has no usable pose)."""
    if data.yaw is None or len(data.yaw) != len(data.odom_t) or not np.all(np.isfinite(data.yaw)):
        return np.zeros_like(t)
    oi = np.argsort(data.odom_t, kind="stable")
    return np.interp(t, data.odom_t[oi], data.yaw[oi])


def _resample(data: StepTestData, dt: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Commands held (zero-order) and odometry interpolated on a uniform grid where both exist."""
    for name in ("command_t", "odom_t"):
        t = getattr(data, name)
        if len(t) < 2:
            raise IdentifyError("too few %s messages (%d)" % ("command" if name == "command_t" else "odometry",
                                                              len(t)))
    ci = np.argsort(data.command_t, kind="stable")
    oi = np.argsort(data.odom_t, kind="stable")
    ct, ot = data.command_t[ci], data.odom_t[oi]
    t0, t1 = max(ct[0], ot[0]), min(ct[-1], ot[-1])
    if not t1 - t0 > 20.0:
        raise IdentifyError("commands and odometry overlap for %.1f s only; a step test lasts minutes"
                            % max(0.0, t1 - t0))
    t = np.arange(t0, t1, dt)
    k = np.clip(np.searchsorted(ct, t, side="right") - 1, 0, len(ct) - 1)
    pl, pr = data.pwm_left[ci][k], data.pwm_right[ci][k]
    u = np.interp(t, ot, data.surge[oi])
    r = np.interp(t, ot, data.yaw_rate[oi])
    for name, x in (("PWM", pl), ("PWM", pr), ("surge", u), ("yaw rate", r)):
        if not np.all(np.isfinite(x)):
            raise IdentifyError("the bag's %s has NaN or infinite values" % name)
    return t, pl, pr, u, r


def _features(p: np.ndarray, neutral: float, db: float, db_r: float) -> np.ndarray:
    """Per sample: [d fwd, 1 fwd, d rev, 1 rev] with d = p - neutral (the thrust's linear pieces)."""
    d = p - neutral
    fwd = (d > db).astype(float)
    rev = (d < -db_r).astype(float)
    return np.stack([d * fwd, fwd, d * rev, rev], axis=1)


def _lag(x: np.ndarray, dt: float, tau: float) -> np.ndarray:
    """First-order lag of held inputs (exact discretisation), along axis 0, from rest."""
    a = math.exp(-dt / tau) if tau > 0.0 else 0.0
    try:
        from scipy.signal import lfilter  # fast path; the loop below gives the same
    except ImportError:
        y = np.zeros_like(x)
        for k in range(1, len(x)):
            y[k] = a * y[k - 1] + (1.0 - a) * x[k - 1]
        return y
    y = lfilter([0.0, 1.0 - a], [1.0, -a], x, axis=0)
    return y


def _windows(n: int, w: int, stride: int) -> Tuple[np.ndarray, np.ndarray]:
    start = np.arange(0, n - w, stride)
    return start, start + w


def _integrate(x: np.ndarray, dt: float) -> np.ndarray:
    """Cumulative trapezoid integral along axis 0, starting at 0."""
    c = np.zeros_like(x)
    c[1:] = np.cumsum(0.5 * (x[1:] + x[:-1]) * dt, axis=0)
    return c


def _lstsq(x: np.ndarray, y: np.ndarray) -> Tuple[np.ndarray, float]:
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    res = y - x @ coef
    return coef, float(res @ res)


class _Problem:
    """The step test on a grid, with its integration windows; evaluates a thruster lag."""

    def __init__(self, t, pl, pr, u, r, pwm: PwmMap, dt: float, window: float, heading: np.ndarray,
                 straight_yaw_rate: float = 0.05, smooth: float = 0.1):
        self.t, self.pl, self.pr, self.u, self.r = t, pl, pr, u, r
        self.pwm, self.dt = pwm, dt
        w = max(2, int(round(window / dt)))
        h = max(0, int(round(smooth / dt)))
        self.i0, self.i1 = _windows(len(t) - 2 * h, w, max(1, w // 4))
        self.i0, self.i1 = self.i0 + h, self.i1 + h
        if len(self.i0) < 20:
            raise IdentifyError("too few samples to fit (%d windows)" % len(self.i0))
        # The surge equation leaves out the sway-yaw coupling (m v r: sway is not in the T265's body
        # twist at base_link), so it is fitted where the boat barely turns: surge steps and coasts.
        turning = np.abs(r) > straight_yaw_rate
        cnt = np.concatenate([[0], np.cumsum(turning)])
        self.straight = (cnt[self.i1 + h + 1] - cnt[self.i0 - h]) == 0
        if int(np.sum(self.straight)) < 20:
            raise IdentifyError("too little straight running (yaw rate under %.2f rad/s) to fit the surge: "
                                "the step test's surge steps are missing" % straight_yaw_rate)
        # Every window's ends are averaged over +-smooth s, the measured rates and the integrated
        # regressors alike (one linear filter on both sides of the equation keeps it exact): the
        # odometry's white noise at the ends is what the integral form does not average away.
        self.kernel = np.ones(2 * max(0, int(round(smooth / dt))) + 1)
        self.kernel /= self.kernel.sum()
        self.du = self._ends(u)
        self.dr = self._ends(r)
        self.iu = self._ends(_integrate(np.stack([u, u * np.abs(u)], axis=1), dt))
        # A steady water current c (or a steady push of the wind) in the odometry's frame: the drag
        # acts on u - c(heading), linearised (D1 + 2 D2 |u|) c(heading) with c(h) = cx cos h + cy sin h.
        ch, sh, au = np.cos(heading), np.sin(heading), np.abs(u)
        self.ic = self._ends(_integrate(np.stack([ch, sh, au * ch, au * sh], axis=1), dt))
        self.ir = self._ends(_integrate(np.stack([r, r * np.abs(r)], axis=1), dt))
        self.db = self.db_r = 0.0
        self.set_deadband(0.0, 0.0)

    def set_deadband(self, db: float, db_r: float) -> None:
        n = self.pwm.neutral
        self.db, self.db_r = db, db_r
        self.fl = _features(self.pl, n, db, db_r)
        self.fr = _features(self.pr, n, db, db_r)

    def _ends(self, x: np.ndarray) -> np.ndarray:
        """x at each window's end minus x at its start, both averaged by the kernel."""
        if x.ndim == 1:
            xs = np.convolve(x, self.kernel, mode="same")
        else:
            xs = np.stack([np.convolve(x[:, j], self.kernel, mode="same") for j in range(x.shape[1])], axis=1)
        return xs[self.i1] - xs[self.i0]

    def _win(self, x: np.ndarray) -> np.ndarray:
        return self._ends(_integrate(x, self.dt))

    def surge(self, tau: float) -> Tuple[np.ndarray, float]:
        """Surge fit at lag tau: coef [a1, a2, a3, a4, D1, D2, current terms x4] of
        u' = a1 Xf - a2 Nf + a3 Xr + a4 Nr - D1 u - D2 u |u| + (current)."""
        f = self._win(_lag(self.fl + self.fr, self.dt, tau))
        x = np.column_stack([f[:, 0], -f[:, 1], f[:, 2], f[:, 3], -self.iu[:, 0], -self.iu[:, 1], self.ic])
        k = self.straight
        return _lstsq(x[k], self.du[k])

    def thrust(self, coef: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Per-unit thrust (in units of a1 = K/m, i.e. PWM us) the surge coefficients give for PWM p."""
        f = _features(p, self.pwm.neutral, self.db, self.db_r)
        a1, a2, a3, a4 = coef[:4]
        return f[:, 0] - (a2 / a1) * f[:, 1] + (a3 / a1) * f[:, 2] + (a4 / a1) * f[:, 3]

    def yaw(self, tau: float, coef_surge: np.ndarray) -> Tuple[np.ndarray, float]:
        """Yaw fit at lag tau with the surge fit's thrust curve: coef [c, G1, G2]."""
        tl = _lag(self.thrust(coef_surge, self.pl), self.dt, tau)
        tr = _lag(self.thrust(coef_surge, self.pr), self.dt, tau)
        f = self._win(tr - tl)
        x = np.column_stack([f, -self.ir[:, 0], -self.ir[:, 1]])
        return _lstsq(x, self.dr)

    def cost(self, tau: float) -> float:
        cs, ss = self.surge(tau)
        _, sy = self.yaw(tau, cs)
        du = self.du[self.straight]
        return ss / max(float(du @ du), 1e-12) + sy / max(float(self.dr @ self.dr), 1e-12)


def _golden(f, lo: float, hi: float, iters: int = 30) -> float:
    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iters):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    return 0.5 * (a + b)


def _steady_rate(drive: float, slope: float, quadratic: float) -> float:
    """The rate x > 0 with (x / slope) (1 + quadratic x) = drive."""
    if quadratic <= 1e-12:
        return slope * drive
    return (-1.0 + math.sqrt(1.0 + 4.0 * quadratic * slope * drive)) / (2.0 * quadratic)


def fit(data: StepTestData, pwm: Optional[PwmMap] = None, dt: float = 0.02, window: float = 0.5,
        tau_range: Tuple[float, float] = (0.01, 1.0)) -> Identified:
    """Fit the model of the module docstring to a step test; raises :class:`IdentifyError` on bad data."""
    pwm = pwm if pwm is not None else PwmMap()
    t, pl, pr, u, r = _resample(data, dt)
    n = pwm.neutral
    dl, dr_ = pl - n, pr - n
    if not np.any((dl > 0) & (dr_ > 0)):
        raise IdentifyError("no forward surge step in the bag (both thrusters ahead): was the controller in MANUAL?")
    if not np.any(np.abs(dl - dr_) > 20.0):
        raise IdentifyError("no yaw step in the bag (the thrusters never differ): the step test's yaw steps are missing")
    notes: List[str] = []
    prob = _Problem(t, pl, pr, u, r, pwm, dt, window, _heading(data, t))
    grid = np.geomspace(tau_range[0], tau_range[1], 24)
    tau = float(tau_range[0])
    for _ in range(4):  # deadband and lag settle together in a few rounds
        costs = [prob.cost(x) for x in grid]
        k = int(np.argmin(costs))
        lo, hi = grid[max(0, k - 1)], grid[min(len(grid) - 1, k + 1)]
        tau = _golden(prob.cost, float(lo), float(hi)) if hi > lo else float(grid[k])
        cs, _ = prob.surge(tau)
        db = float(np.clip(cs[1] / cs[0], 0.0, 0.5 * pwm.forward_span)) if cs[0] > 0 else 0.0
        has_rev = bool(np.any(np.minimum(dl, dr_) < -db - 1.0))
        db_r = float(np.clip(cs[3] / cs[2], 0.0, 0.5 * pwm.reverse_span)) if has_rev and cs[2] > 0 else db
        if abs(db - prob.db) < 0.5 and abs(db_r - prob.db_r) < 0.5:
            break
        prob.set_deadband(db, db_r)
    cs, ss = prob.surge(tau)
    cy, sy = prob.yaw(tau, cs)
    a1, a2, a3, a4, d1, d2 = (float(x) for x in cs[:6])
    current = float(math.hypot(cs[6], cs[7]) / d1) if d1 > 0.0 else float("nan")
    c, g1, g2 = (float(x) for x in cy)
    if not (a1 > 0.0 and d1 > 0.0):
        raise IdentifyError("the surge fit makes no physical sense (thrust gain %.3g, linear drag %.3g): "
                            "the bag has too little surge excitation, or the odometry is not the body twist"
                            % (a1, d1))
    if not (c > 0.0 and g1 > 0.0):
        raise IdentifyError("the yaw fit makes no physical sense (thrust gain %.3g, linear damping %.3g): "
                            "were the thrusters swapped (left/right) or the odometry's yaw sign flipped?"
                            % (c, g1))
    db = prob.db
    has_rev = bool(np.any(np.minimum(dl, dr_) < -db - 1.0))
    if has_rev and a3 > 0.0:
        db_r = prob.db_r
        rr_raw = a3 / a1
    else:
        db_r, rr_raw = db, 1.0
        notes.append("no astern step: reverse_ratio not identified (1.0 kept)")
    if d2 < 0.0:
        notes.append("surge quadratic drag came out negative (%.3g): 0 kept; step faster" % d2)
        d2 = 0.0
    if g2 < 0.0:
        notes.append("yaw quadratic damping came out negative (%.3g): 0 kept; add faster yaw steps" % g2)
        g2 = 0.0
    span_eff = pwm.forward_span - db
    if not span_eff > 0.0:
        raise IdentifyError("the fitted deadband (%.0f us) is wider than the PWM span" % db)
    alpha = a1 * span_eff / d1
    beta = c * span_eff / g1
    q_v, q_w = d2 / d1, g2 / g1
    rr = rr_raw * (pwm.reverse_span - db) / span_eff
    yaw_limit = _steady_rate(1.0 + rr, beta, q_w)
    top = _steady_rate(2.0, alpha, q_v)
    res = Identified(alpha=alpha, beta=beta, surge_quadratic=q_v, yaw_quadratic=q_w, reverse_ratio=rr,
                     pwm_deadband=db, tau=tau, yaw_rate_limit=yaw_limit, top_speed=top, k_surge=a1, d1=d1, d2=d2,
                     k_yaw=c, g1=g1, g2=g2, deadband_reverse=db_r, thrust_ratio_raw=rr_raw, pwm=pwm, notes=notes,
                     current=current)
    du = prob.du[prob.straight]
    res.r2_surge = 1.0 - ss / max(float(du @ du), 1e-12)
    res.r2_yaw = 1.0 - sy / max(float(prob.dr @ prob.dr), 1e-12)
    mu, mr = simulate(res, t, pl, pr, u[0], r[0])
    res.rms_surge = float(np.sqrt(np.mean((mu - u) ** 2)))
    res.rms_yaw = float(np.sqrt(np.mean((mr - r) ** 2)))
    return res


def fit_thrust_expo(pwm_offsets_fraction: Sequence[float],
                    thrust_newton: Sequence[float]) -> Tuple[float, float, float]:
    """Bollard test: the thrust curve ``T = T_max ((1 - e) x + e x^2)`` fitted to steady pulls.

    ``pwm_offsets_fraction``: each sample's PWM offset beyond the deadband as a fraction
    x in [0, 1] of the span beyond it (``(|pwm - neutral| - pwm_deadband) / (span -
    pwm_deadband)``, the mixer's x); ``thrust_newton``: the steady pull [N] (its
    magnitude, so astern pulls may be given negative). One direction per call.

    Least squares over e in [0, 1] with T_max free: ``a x + b x^2`` with a, b >= 0
    (a = T_max (1 - e), b = T_max e) is a convex problem whose minimum is the
    unconstrained one when that has a, b >= 0, else the better of the edges e = 0
    and e = 1. Returns (expo [-], max thrust at x = 1 [N], RMS residual [N]);
    fewer than two distinct PWM steps beyond the deadband, fractions outside [0, 1]
    or no thrust raise :class:`IdentifyError`.
    """
    x = np.asarray(pwm_offsets_fraction, dtype=float).ravel()
    y = np.abs(np.asarray(thrust_newton, dtype=float).ravel())
    if x.shape != y.shape:
        raise IdentifyError("bollard test: %d PWM fractions but %d thrusts" % (x.size, y.size))
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise IdentifyError("bollard test: a PWM fraction or a thrust is not finite")
    if np.any(x < 0.0) or np.any(x > 1.0 + 1e-9):
        raise IdentifyError("bollard test: PWM fractions must lie in [0, 1] (the offset beyond the deadband over "
                            "the span beyond it), got %.3g .. %.3g" % (x.min(), x.max()))
    if np.unique(x[x > 0.0]).size < 2:
        raise IdentifyError("bollard test: need steady pulls at two PWM steps or more beyond the deadband")
    basis = np.column_stack([x, x * x])
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    candidates = [coef] if coef.min() >= 0.0 else []
    if not candidates:
        for k in (0, 1):  # e = 0: thrust linear in x; e = 1: thrust proportional to x^2
            col = basis[:, k]
            c = np.zeros(2)
            c[k] = max(0.0, float(col @ y) / float(col @ col))
            candidates.append(c)
    best = min(candidates, key=lambda c: float(np.sum((basis @ c - y) ** 2)))
    t_max = float(best.sum())
    if not t_max > 0.0:
        raise IdentifyError("bollard test: no thrust measured beyond the deadband")
    rms = float(np.sqrt(np.mean((basis @ best - y) ** 2)))
    return float(best[1]) / t_max, t_max, rms


def _thrust_us(res: Identified, p: np.ndarray) -> np.ndarray:
    d = p - res.pwm.neutral
    out = np.zeros_like(d)
    f = d > res.pwm_deadband
    b = d < -res.deadband_reverse
    out[f] = d[f] - res.pwm_deadband
    out[b] = res.thrust_ratio_raw * (d[b] + res.deadband_reverse)
    return out


def simulate(res: Identified, t: np.ndarray, pwm_left: np.ndarray, pwm_right: np.ndarray,
             u0: float = 0.0, r0: float = 0.0) -> Tuple[np.ndarray, np.ndarray]:
    """The fitted model's surge [m/s] and yaw rate [rad/s] under the PWM sequence (held between samples)."""
    n = len(t)
    tl, tr = _thrust_us(res, np.asarray(pwm_left, float)), _thrust_us(res, np.asarray(pwm_right, float))
    u, r = np.empty(n), np.empty(n)
    su, sr, xl, xr = float(u0), float(r0), 0.0, 0.0
    for k in range(n):
        u[k], r[k] = su, sr
        if k + 1 == n:
            break
        h = float(t[k + 1] - t[k])
        m = max(1, int(math.ceil(h / 0.01)))
        for _ in range(m):  # explicit Euler in <= 10 ms substeps: the fastest pole is the lag
            hs = h / m
            xl += hs * (tl[k] - xl) / res.tau
            xr += hs * (tr[k] - xr) / res.tau
            su += hs * (res.k_surge * (xl + xr) - res.d1 * su - res.d2 * su * abs(su))
            sr += hs * (res.k_yaw * (xr - xl) - res.g1 * sr - res.g2 * sr * abs(sr))
    return u, r


# -- output --------------------------------------------------------------------------------

def write_overlay(path: str, res: Identified, bag: str = "") -> None:
    """The fit as a YAML overlay on config/controller.yaml (keys, units, where they come from)."""
    p = res.controller_params()
    lines = [
        "# controller_node parameters identified by `rosrun usv_docking identify%s`." % (" " + bag if bag else ""),
        "# An overlay on config/controller.yaml: load this after it (controller_config:=THIS_FILE).",
        "# Fit quality: surge R^2 %.3f, yaw R^2 %.3f; the model against the data: surge RMS %.3f m/s,"
        % (res.r2_surge, res.r2_yaw, res.rms_surge),
        "# yaw RMS %.3f rad/s." % res.rms_yaw,
    ]
    lines += ["# Note: " + n for n in res.notes]
    lines += [
        "alpha: %s               # [m/s] low-speed surge speed per unit thrust sum" % p["alpha"],
        "beta: %s                # [rad/s] low-speed yaw rate per unit thrust difference" % p["beta"],
        "surge_quadratic: %s     # [s/m] thrust curve: quadratic over linear surge drag" % p["surge_quadratic"],
        "yaw_quadratic: %s       # [s/rad] thrust curve: quadratic over linear yaw damping" % p["yaw_quadratic"],
        "reverse_ratio: %s       # [-] thrust curve: astern over ahead thrust at the same effort" % p["reverse_ratio"],
        "pwm_deadband: %d          # [us] ESC deadband each side of neutral (astern side: %.0f us)"
        % (p["pwm_deadband"], res.deadband_reverse),
        "max_yaw_rate: %s          # [rad/s] AUTO: 2/3 of the yaw-rate limit, %.3f rad/s at full differential thrust"
        % (p["max_yaw_rate"], res.yaw_rate_limit),
        "manual_max_yaw_rate: %s   # [rad/s] MANUAL: the yaw-rate limit" % p["manual_max_yaw_rate"],
        "# For the record (no controller parameter takes them):",
        "# thruster_time_constant: %.3f  # [s] first-order thruster lag" % res.tau,
        "# top_speed: %.2f               # [m/s] steady surge at full thrust ahead" % res.top_speed,
    ]
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def plot_fit(path: str, data: StepTestData, res: Identified, dt: float = 0.02,
             truth: Optional[Dict[str, float]] = None) -> None:
    """PNG: surge and yaw rate measured vs the fitted model, the PWM, and the steady-state curves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, pl, pr, u, r = _resample(data, dt)
    mu, mr = simulate(res, t, pl, pr, u[0], r[0])
    tt = t - t[0]
    fig = plt.figure(figsize=(13, 9))
    gs = fig.add_gridspec(3, 2, width_ratios=[2.3, 1])
    ax = fig.add_subplot(gs[0, 0])
    ax.plot(tt, u, color="0.55", lw=0.8, label="measured (odometry)")
    ax.plot(tt, mu, color="C0", lw=1.2, label="fitted model")
    ax.set_ylabel("surge [m/s]")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title("step test %s: model RMS %.3f m/s, %.3f rad/s" % (os.path.basename(data.source) or "",
                                                                  res.rms_surge, res.rms_yaw), fontsize=10)
    ax = fig.add_subplot(gs[1, 0], sharex=ax)
    ax.plot(tt, r, color="0.55", lw=0.8, label="measured")
    ax.plot(tt, mr, color="C1", lw=1.2, label="fitted model")
    ax.set_ylabel("yaw rate [rad/s]")
    ax.legend(loc="upper right", fontsize=8)
    ax = fig.add_subplot(gs[2, 0], sharex=ax)
    ax.plot(tt, pl, lw=0.9, label="left")
    ax.plot(tt, pr, lw=0.9, label="right")
    ax.set_ylabel("PWM [us]")
    ax.set_xlabel("time [s]")
    ax.legend(loc="upper right", fontsize=8)

    # Steady state: the mixer's model against the step plateaus (last second of each hold).
    ax = fig.add_subplot(gs[0, 1])
    s_meas, v_meas, d_meas, w_meas = _plateaus(res, t, pl, pr, u, r)
    v = np.linspace(-0.6 * res.top_speed, res.top_speed, 200)
    ax.plot(v, v * (1 + res.surge_quadratic * np.abs(v)) / res.alpha, color="C0", label="fit")
    if truth:
        ax.plot(v, v * (1 + truth["surge_quadratic"] * np.abs(v)) / truth["alpha"], "k--", lw=0.8, label="true")
    ax.plot(v_meas, s_meas, "o", color="0.3", ms=4, label="plateaus")
    ax.set_xlabel("steady surge [m/s]")
    ax.set_ylabel("thrust sum T_l + T_r [-]")
    ax.set_title("alpha %.3f m/s, surge_quadratic %.3f s/m" % (res.alpha, res.surge_quadratic), fontsize=9)
    ax.legend(fontsize=8)
    ax = fig.add_subplot(gs[1, 1])
    w = np.linspace(-res.yaw_rate_limit, res.yaw_rate_limit, 200)
    ax.plot(w, w * (1 + res.yaw_quadratic * np.abs(w)) / res.beta, color="C1", label="fit")
    if truth:
        ax.plot(w, w * (1 + truth["yaw_quadratic"] * np.abs(w)) / truth["beta"], "k--", lw=0.8, label="true")
    ax.plot(w_meas, d_meas, "o", color="0.3", ms=4, label="plateaus")
    ax.set_xlabel("steady yaw rate [rad/s]")
    ax.set_ylabel("thrust difference T_r - T_l [-]")
    ax.set_title("beta %.3f rad/s, yaw_quadratic %.3f s/rad; limit %.2f rad/s"
                 % (res.beta, res.yaw_quadratic, res.yaw_rate_limit), fontsize=9)
    ax.legend(fontsize=8)
    ax = fig.add_subplot(gs[2, 1])
    p = np.linspace(res.pwm.neutral - res.pwm.reverse_span, res.pwm.neutral + res.pwm.forward_span, 400)
    span = res.pwm.forward_span - res.pwm_deadband
    ax.plot(p, _thrust_us(res, p) / span, color="C2", label="fit")
    if truth:
        tr = np.where(p - res.pwm.neutral > truth["pwm_deadband"], (p - res.pwm.neutral - truth["pwm_deadband"]),
                      np.where(p - res.pwm.neutral < -truth["pwm_deadband"],
                               truth["reverse_ratio"] * (p - res.pwm.neutral + truth["pwm_deadband"]), 0.0))
        ax.plot(p, tr / (res.pwm.forward_span - truth["pwm_deadband"]), "k--", lw=0.8, label="true")
    ax.set_xlabel("PWM [us]")
    ax.set_ylabel("thrust / full ahead [-]")
    ax.set_title("deadband %.1f us, reverse_ratio %.3f, lag %.3f s"
                 % (res.pwm_deadband, res.reverse_ratio, res.tau), fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _plateaus(res: Identified, t, pl, pr, u, r):
    """Mean thrust sum/difference (mixer units) and speed over the last second of every held command."""
    span = res.pwm.forward_span - res.pwm_deadband
    tl, tr = _thrust_us(res, pl) / span, _thrust_us(res, pr) / span
    change = np.flatnonzero((np.diff(pl) != 0) | (np.diff(pr) != 0)) + 1
    edges = np.concatenate([[0], change, [len(t)]])
    out = ([], [], [], [])
    for a, b in zip(edges[:-1], edges[1:]):
        if t[b - 1] - t[a] < 4.0 or (pl[a] == res.pwm.neutral and pr[a] == res.pwm.neutral):
            continue
        k = t >= t[b - 1] - 1.0
        k[:a] = False
        k[b:] = False
        s, dd = float(np.mean(tl[k] + tr[k])), float(np.mean(tr[k] - tl[k]))
        if abs(s) >= abs(dd):
            out[0].append(s)
            out[1].append(float(np.mean(u[k])))
        else:
            out[2].append(dd)
            out[3].append(float(np.mean(r[k])))
    return out


# -- the command ---------------------------------------------------------------------------

def _load_params(path: Optional[str]) -> Dict[str, Any]:
    if not path:
        return {}
    import yaml

    try:
        with open(path) as f:
            params = yaml.safe_load(f) or {}
    except (OSError, yaml.YAMLError) as e:
        raise IdentifyError("%s: %s" % (path, e)) from None
    if not isinstance(params, dict):
        raise IdentifyError("%s: not a YAML mapping of controller parameters" % path)
    return params


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(
        prog="identify",
        description="Fit the mixer's alpha/beta, thrust curve, yaw-rate limit and thruster lag from a MANUAL "
                    "step-test bag (roslaunch usv_docking step_test.launch); writes a controller overlay YAML "
                    "and a PNG of the fit against the data.")
    ap.add_argument("bag", help="the step-test bag")
    ap.add_argument("-o", "--output", default=None,
                    help="overlay YAML to write (default: BAG without .bag + _identified.yaml)")
    ap.add_argument("--plot", default=None, help="PNG of the fit (default: next to the YAML, .png)")
    ap.add_argument("--config", default=None,
                    help="the controller YAML the test ran with, for the PWM range (default: the package's "
                         "config/controller.yaml)")
    ap.add_argument("--command", default=None,
                    help="ThrustCommand topic with the PWM (default: %s when the bag has it, else %s)"
                    % (APPLIED_TOPIC, COMMAND_TOPIC))
    ap.add_argument("--odom", default=ODOM_TOPIC, help="odometry topic, twist in the body (default %(default)s)")
    a = ap.parse_args(argv)
    out = a.output or os.path.splitext(a.bag)[0] + "_identified.yaml"
    png = a.plot or os.path.splitext(out)[0] + ".png"
    config = a.config
    if config is None:
        here = os.path.join(os.path.dirname(__file__), "..", "..", "..", "config", "controller.yaml")
        config = here if os.path.isfile(here) else None
    try:
        pwm = PwmMap.from_params(_load_params(config))
        print("identify: reading %s" % a.bag, flush=True)
        data = read_bag(a.bag, a.command, a.odom)
        print("identify: %d commands on %s, %d odometry messages over %.0f s; fitting" % (
            len(data.command_t), data.command_topic, len(data.odom_t), data.odom_t.max() - data.odom_t.min()),
            flush=True)
        res = fit(data, pwm)
        write_overlay(out, res, a.bag)
        plot_fit(png, data, res)
    except IdentifyError as e:
        print("identify: %s" % e, file=sys.stderr)
        return 1
    for note in res.notes:
        print("identify: note: %s" % note)
    s = res.summary()
    print("identify: alpha %.3f m/s, beta %.3f rad/s, surge_quadratic %.3f s/m, yaw_quadratic %.3f s/rad"
          % (s["alpha"], s["beta"], s["surge_quadratic"], s["yaw_quadratic"]))
    print("identify: reverse_ratio %.3f, deadband %.1f us, thruster lag %.3f s, yaw-rate limit %.3f rad/s, "
          "top speed %.2f m/s" % (s["reverse_ratio"], s["pwm_deadband"], s["thruster_time_constant"],
                                  s["yaw_rate_limit"], s["top_speed"]))
    print("identify: model vs data RMS %.3f m/s, %.3f rad/s" % (s["rms_surge"], s["rms_yaw"]))
    print("identify: wrote %s (load after config/controller.yaml: controller_config:=%s) and %s" % (out, out, png))
    return 0
