"""DockFilter: a gated Kalman filter over the dock pose W_T_D in SE(2), time passed in.

The NDPE turns every camera image into a ``DockPoseEstimate``: the dock seen
from the boat (dT^ = B_T_D, with a covariance in base_link) and the same pose
in the world, W_T_D^ = W_T_B(stamp) * dT^. The dock does not move, so one
belief over W_T_D (x, y, yaw) is kept and each estimate is a direct
measurement of it (H = I). The world frame is the T265's odometry frame and
drifts slowly; a random-walk process noise lets the belief follow.

Per estimate, in this order (the first failing check names the rejection):

1. ``not_finite``: NaN/inf anywhere (stamp, poses, covariance).
   ``implausible``: a pose coordinate beyond :data:`MAX_POSE_COORDINATE` or a
   yaw beyond :data:`MAX_POSE_YAW` (finite, but no dock or boat is there; a
   value near 1e308 would overflow the averaging below).
2. ``out_of_order``: stamp not newer than the last one processed.
   ``future``: stamped more than ``future_tolerance`` ahead of ``t``.
   ``too_old``: older than ``max_estimate_age`` at ``t``.
3. ``bad_covariance``: beyond physical bounds (a sigma above
   :data:`MAX_COVARIANCE_SIGMA_POSITION` or :data:`MAX_COVARIANCE_SIGMA_YAW`,
   or an off-diagonal term no positive semi-definite matrix within those
   sigmas can have), not symmetric, or not positive semi-definite. The bounds
   are checked by comparisons alone, before any arithmetic on the matrix, so
   a huge finite entry cannot overflow into NaN and slip past the PSD test.
   An all-zero covariance means "unknown" (message definition) and is
   replaced by ``default_sigma_*``, never read as certainty.
4. ``out_of_range``: the dock further than ``max_range`` from the boat.
5. ``uncertain``: the estimate's own uncertainty is too large (per-axis
   sigmas or the position trace).
6. Against the belief (once there is one): ``jump``, a position or yaw jump
   beyond a bound (``max_jump_*``, widened to ``jump_sigmas`` sigmas of the
   innovation P + R where that is larger, so a coarse belief or an honestly
   vague estimate is weighed rather than refused); then ``chi2``, the squared
   Mahalanobis distance of the innovation (yaw wrapped) under P + R beyond a
   chi-square threshold with 3 degrees of freedom (11.34: 99 %).

The covariance of ``relative`` is in base_link; it is rotated into the world
by the boat's yaw W_theta_B = world.theta - relative.theta (the Jacobian of
W_T_B * dT with respect to dT), and a floor (``min_sigma_*``) is added so
that an over-confident network cannot freeze the filter.

Initialisation: estimates that pass the checks 1-5 are buffered. When
``init_count`` of them, stamped within ``init_window`` seconds, agree (within
``init_spread_*`` of one of them, or within ``init_chi2`` of it under both
covariances, so far estimates with an honest metre of sigma can start a coarse
belief that nearer ones then refine), the belief starts at their median, so one
outlier can neither seed nor bias it; the buffered estimates that do not
agree are counted as ``init_outlier``, those that age out as ``init_expired``.

Hold: after ``hold_after_rejections`` consecutive rejections, or when no
estimate was accepted for ``stale_timeout`` seconds, the filter reports
``holding`` with a reason; the belief keeps its last value (only its
covariance grows with the process noise). The supervisor decides what to do.
An accepted estimate ends the hold.

Recovery: estimates rejected by ``jump`` or ``chi2`` are remembered for
``recover_window`` seconds. When the last ``recover_count`` of them agree
with each other (each lies within ``recover_spread_*`` of their median, or
within ``recover_chi2`` of it under its own covariance, so that agreement is
judged fairly for noisy far-range estimates), the belief was wrong (e.g. the
VIO pose jumped) and is re-initialised from their median. Accepted estimates
in between do not reset this: with a moderate shift some estimates still
pass the gates, while the belief follows only slowly. Rejections of a right
belief are outliers or noise tails on all sides of it, far from their own
median, and do not agree.

Modes (the paper's two implementations): ``every_frame`` (default, the
"last single-frame"): every accepted estimate updates the belief;
``first_estimate`` (the "first single-frame"): the belief is frozen once
initialised (set ``init_count: 1`` for the paper's literal single frame).

Freeze: one flag. ``first_estimate`` mode sets it when the belief starts;
the caller sets and clears it with :meth:`DockFilter.set_frozen` (the
supervisor freezes the belief for the last metres of the final approach).
While frozen, every estimate is counted as ``ignored``, and the belief neither
holds nor goes stale.

Never non-finite: after every update (and before every :meth:`DockFilter.state`)
the belief and its covariance, predicted to now, are checked. Should they be
NaN/inf anyway (a clock jump of 1e308 s times the process noise; numerical
failure), the belief is forgotten (uninitialised, buffers cleared, counters
kept, the stamp order forgotten), ``state_resets`` counts it and
``last_reason`` says why; the update returns the outcome ``reset``.

A clock that goes back: a receipt time ``t`` of :meth:`DockFilter.update`
more than :data:`CLOCK_BACK_TOLERANCE` before the latest one seen (simulated time restarting, a bag looping, a one-off glitch
ahead) forgets the belief and the stamp order, as tf2 clears its buffer on a
jump back in time; ``clock_resets`` counts it and ``last_reason`` says so.
Without it, stamps taken before the jump would make every later estimate
``out_of_order`` for good.

No rospy: estimates are :class:`DockEstimate` (see
:func:`estimate_from_msg` for the ROS message), times are float seconds.
"""

from __future__ import annotations

import collections
import dataclasses
import difflib
import math
from typing import Any, Deque, Dict, List, Mapping, NamedTuple, Optional, Sequence, Tuple, Type, TypeVar

import numpy as np

from usv_docking.errors import ConfigurationError
from usv_docking.geometry import GeometryError, Pose2D, wrap_angle

__all__ = [
    "PbvsConfigError",
    "CLOCK_BACK_TOLERANCE",
    "MAX_POSE_COORDINATE",
    "MAX_POSE_YAW",
    "MAX_COVARIANCE_SIGMA_POSITION",
    "MAX_COVARIANCE_SIGMA_YAW",
    "MODES",
    "REJECT_REASONS",
    "FilterConfig",
    "DockEstimate",
    "estimate_from_msg",
    "world_covariance",
    "FilterUpdate",
    "FilterState",
    "DockFilter",
    "config_param",
    "config_from_mapping",
    "describe_config",
]


class PbvsConfigError(ConfigurationError):
    """A PBVS parameter that is unknown, mistyped or out of range."""


#: Filter modes: the paper's "last single-frame" and "first single-frame".
MODES = ("every_frame", "first_estimate")

#: Every rejection reason, in the order the checks run. Counters exist for all of them.
REJECT_REASONS = (
    "not_finite",
    "implausible",
    "out_of_order",
    "future",
    "too_old",
    "bad_covariance",
    "out_of_range",
    "uncertain",
    "jump",
    "chi2",
    "init_outlier",
    "init_expired",
)

#: Physical bounds on an estimate, checked before any arithmetic on it: |x|, |y| of the
#: relative and world poses [m], |yaw| [rad] (a few unwrapped turns are fine, 1e308 is not),
#: and the sigmas its covariance may claim [m], [rad].
MAX_POSE_COORDINATE = 1e4
MAX_POSE_YAW = 100.0
MAX_COVARIANCE_SIGMA_POSITION = 100.0
MAX_COVARIANCE_SIGMA_YAW = math.pi

#: How far a receipt time may fall behind the latest one before the clock counts as gone back [s]
#: (an estimate's callback and the cycle read the clock on different threads: milliseconds apart).
CLOCK_BACK_TOLERANCE = 1.0

#: Rejections that say "this estimate disagrees with the belief" (recovery candidates).
_BELIEF_REJECTS = ("jump", "chi2")


# --------------------------------------------------------------------------- configuration


def config_param(default: Any, unit: str, text: str, lo: Optional[float] = None, hi: Optional[float] = None,
           choices: Optional[Sequence[str]] = None, lo_open: bool = False) -> Any:
    """Declare one parameter: default, unit, one-line meaning, closed range (``lo_open``: lo excluded)."""
    return dataclasses.field(default=default, metadata={
        "unit": unit, "text": text, "lo": lo, "hi": hi, "choices": choices, "lo_open": lo_open})


T = TypeVar("T")


def config_from_mapping(cls: Type[T], values: Optional[Mapping[str, Any]], section: str) -> T:
    """Build the frozen config dataclass ``cls`` from a parameter mapping, validating every value.

    Missing keys take the declared default; an unknown key (a typo must not be
    silently ignored), a wrong type or an out-of-range value raises
    :class:`PbvsConfigError` naming ``section/key``.
    """
    values = dict(values or {})
    known = {f.name: f for f in dataclasses.fields(cls)}
    for key in values:
        if key not in known:
            near = difflib.get_close_matches(str(key), list(known), n=1)
            hint = " (did you mean %r?)" % near[0] if near else ""
            raise PbvsConfigError("unknown parameter %s/%s%s" % (section, key, hint))
    out: Dict[str, Any] = {}
    for name, f in known.items():
        v = values.get(name, f.default)
        out[name] = _check_value("%s/%s" % (section, name), v, f.default, f.metadata)
    return cls(**out)


def _check_value(where: str, v: Any, default: Any, meta: Mapping[str, Any]) -> Any:
    if isinstance(default, bool):
        if not isinstance(v, bool):
            raise PbvsConfigError("%s must be true or false, got %r" % (where, v))
        return v
    if isinstance(default, str):
        if not isinstance(v, str):
            raise PbvsConfigError("%s must be a string, got %r" % (where, v))
        choices = meta.get("choices")
        if choices and v not in choices:
            raise PbvsConfigError("%s must be one of %s, got %r" % (where, ", ".join(choices), v))
        return v
    if isinstance(default, int):
        if isinstance(v, bool) or not isinstance(v, int):
            raise PbvsConfigError("%s must be an integer, got %r" % (where, v))
    elif isinstance(v, bool) or not isinstance(v, (int, float)):
        raise PbvsConfigError("%s must be a number [%s], got %r" % (where, meta.get("unit", ""), v))
    num = float(v)
    if not math.isfinite(num):
        raise PbvsConfigError("%s must be finite, got %r" % (where, v))
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (num < lo or (meta.get("lo_open") and num == lo)):
        raise PbvsConfigError("%s = %r is below its range (%s %s)" % (
            where, v, ">" if meta.get("lo_open") else ">=", lo))
    if hi is not None and num > hi:
        raise PbvsConfigError("%s = %r is above its range (<= %s)" % (where, v, hi))
    return int(v) if isinstance(default, int) else num


def describe_config(cls: Type[Any]) -> List[Tuple[str, Any, str, str]]:
    """(name, default, unit, meaning) of every parameter of a config dataclass, for docs and tests."""
    return [(f.name, f.default, f.metadata["unit"], f.metadata["text"]) for f in dataclasses.fields(cls)]


@dataclasses.dataclass(frozen=True)
class FilterConfig:
    """Every DockFilter parameter (``~filter/<name>`` of pbvs_node); see ``config/pbvs.yaml``."""

    mode: str = config_param("every_frame", "-", "every_frame: update on every estimate; first_estimate: freeze the "
                       "belief once initialised", choices=MODES)
    init_count: int = config_param(3, "-", "agreeing estimates needed to initialise the belief", 1, 50)
    init_window: float = config_param(3.0, "s", "those estimates must be stamped within this span", 0.0, 60.0,
                                lo_open=True)
    init_spread_position: float = config_param(0.5, "m", "position agreement radius for initialisation", 0.0, 10.0,
                                         lo_open=True)
    init_spread_yaw: float = config_param(0.26, "rad", "yaw agreement for initialisation (15 deg)", 0.0, math.pi,
                                    lo_open=True)
    init_chi2: float = config_param(7.81, "-", "or agreement within this squared Mahalanobis distance under both "
                                    "estimates' covariances, so far, vague estimates can start a coarse belief "
                                    "(7.81: 95 %, 3 dof; 0: spreads only)", 0.0, 1e3)
    process_noise_position: float = config_param(1e-3, "m^2/s", "random-walk variance rate of x and y (VIO drift)",
                                           0.0, 10.0)
    process_noise_yaw: float = config_param(1e-5, "rad^2/s", "random-walk variance rate of yaw (VIO drift)", 0.0, 1.0)
    default_sigma_position: float = config_param(0.3, "m", "sigma of x, y used when the covariance is all zeros",
                                           0.0, 10.0, lo_open=True)
    default_sigma_yaw: float = config_param(0.1, "rad", "sigma of yaw used when the covariance is all zeros", 0.0,
                                      math.pi, lo_open=True)
    min_sigma_position: float = config_param(0.03, "m", "sigma floor added to x, y of every estimate", 0.0, 10.0)
    min_sigma_yaw: float = config_param(0.01, "rad", "sigma floor added to yaw of every estimate", 0.0, math.pi)
    max_sigma_position: float = config_param(6.0, "m", "reject an estimate whose x or y sigma exceeds this", 0.0, 100.0,
                                       lo_open=True)
    max_sigma_yaw: float = config_param(0.35, "rad", "reject an estimate whose yaw sigma exceeds this (20 deg)", 0.0,
                                  2 * math.pi, lo_open=True)
    max_position_trace: float = config_param(72.0, "m^2", "reject an estimate whose var(x) + var(y) exceeds this", 0.0,
                                       1e4, lo_open=True)
    max_range: float = config_param(15.0, "m", "reject an estimate placing the dock further than this from the boat",
                              0.0, 1e3, lo_open=True)
    chi2_threshold: float = config_param(11.34, "-", "squared Mahalanobis gate, 3 dof (11.34: 99 %, 7.81: 95 %)", 0.0,
                                   1e3, lo_open=True)
    max_jump_position: float = config_param(0.75, "m", "reject a position this far from the belief, whatever the "
                                      "covariance", 0.0, 100.0, lo_open=True)
    max_jump_yaw: float = config_param(0.35, "rad", "reject a yaw this far from the belief (20 deg)", 0.0, math.pi,
                                 lo_open=True)
    jump_sigmas: float = config_param(3.0, "-", "the jump bounds widen to this many sigmas of the innovation (P + R) "
                                      "where that is larger: a coarse belief or a vague estimate is weighed by the "
                                      "chi2 gate, not refused (0: fixed bounds)", 0.0, 100.0)
    max_estimate_age: float = config_param(1.0, "s", "reject an estimate stamped longer ago than this", 0.0, 60.0,
                                     lo_open=True)
    future_tolerance: float = config_param(0.1, "s", "reject an estimate stamped further ahead than this", 0.0, 10.0)
    hold_after_rejections: int = config_param(10, "-", "consecutive rejections that put the belief on hold", 1, 1000)
    stale_timeout: float = config_param(2.0, "s", "no accepted estimate for this long puts the belief on hold", 0.0,
                                  600.0, lo_open=True)
    recover_count: int = config_param(6, "-", "jump/chi2 rejections that, if they agree, re-initialise", 2, 1000)
    recover_window: float = config_param(3.0, "s", "those rejections must be stamped within this span", 0.0, 600.0,
                                         lo_open=True)
    recover_chi2: float = config_param(6.25, "-", "or each within this squared Mahalanobis distance of their median "
                                       "(6.25: 90 %, 3 dof)", 0.0, 1e3)
    recover_spread_position: float = config_param(0.3, "m", "position agreement radius for recovery", 0.0, 10.0,
                                            lo_open=True)
    recover_spread_yaw: float = config_param(0.15, "rad", "yaw agreement for recovery (8.6 deg)", 0.0, math.pi,
                                       lo_open=True)
    recover_max_sigma_position: float = config_param(
        0.35, "m", "only estimates this sure of x and y count towards recovery", 0.0, 100.0, lo_open=True)
    recover_max_sigma_yaw: float = config_param(
        0.12, "rad", "only estimates this sure of yaw count towards recovery (6.9 deg)", 0.0, math.pi, lo_open=True)
    hint_sigma_position: float = config_param(
        1.0, "m", "a dock hint (the Dock action's) starts the belief with this sigma on x and y", 0.0, 100.0,
        lo_open=True)
    hint_sigma_yaw: float = config_param(0.26, "rad", "and this sigma on yaw (15 deg)", 0.0, math.pi, lo_open=True)

    def __post_init__(self) -> None:
        if self.default_sigma_position > self.max_sigma_position or self.default_sigma_yaw > self.max_sigma_yaw:
            raise PbvsConfigError("filter/default_sigma_* must not exceed filter/max_sigma_*, or estimates "
                                  "without covariance would all be rejected")


# --------------------------------------------------------------------------- inputs and outputs


class DockEstimate(NamedTuple):
    """One NDPE estimate, as the filter needs it (mirrors ``msg/DockPoseEstimate.msg``).

    ``stamp`` [s]: the image's stamp. ``relative``: dT^ = B_T_D (x, y [m], yaw
    [rad]) in base_link. ``world``: W_T_B(stamp) * dT^ in the world frame.
    ``covariance``: 9 floats, row-major 3x3 over relative (x, y, yaw) [m^2,
    m rad, rad^2]; all zeros means unknown. Values are not validated here
    (Pose2D's plain constructor), so NaN reaches the filter and is counted.
    """

    stamp: float
    relative: Pose2D
    world: Pose2D
    covariance: Tuple[float, ...] = (0.0,) * 9
    latency: float = 0.0
    model_id: str = ""


def _stamp_seconds(stamp: Any) -> float:
    to_sec = getattr(stamp, "to_sec", None)
    if callable(to_sec):
        return float(to_sec())
    return float(stamp.secs) + 1e-9 * float(stamp.nsecs)


def estimate_from_msg(msg: Any) -> DockEstimate:
    """A :class:`DockEstimate` from a ``usv_docking/DockPoseEstimate`` (duck-typed, no rospy import)."""
    rel, world = msg.relative, msg.world
    return DockEstimate(
        stamp=_stamp_seconds(msg.header.stamp),
        relative=Pose2D(float(rel.x), float(rel.y), float(rel.theta)),
        world=Pose2D(float(world.x), float(world.y), float(world.theta)),
        covariance=tuple(float(c) for c in msg.covariance),
        latency=float(msg.latency),
        model_id=str(msg.model_id),
    )


class FilterUpdate(NamedTuple):
    """What :meth:`DockFilter.update` did with one estimate.

    ``outcome``: ``accepted``, ``initialised``, ``reinitialised``, ``pending``
    (buffered for initialisation), ``ignored`` (first_estimate mode, frozen),
    ``reset`` (the state became non-finite and the belief was forgotten) or
    one of :data:`REJECT_REASONS`. ``mahalanobis2``: the chi-square statistic
    against the belief, NaN when not computed.
    """

    accepted: bool
    outcome: str
    detail: str
    mahalanobis2: float


class FilterState(NamedTuple):
    """A snapshot of the filter at time ``t`` [s], for the supervisor and the DockingState message."""

    t: float
    mode: str
    initialised: bool
    belief: Optional[Pose2D]  #: W_T_D, None until initialised
    covariance: Optional[Tuple[float, ...]]  #: 9 floats, row-major, predicted to ``t`` [m^2, m rad, rad^2]
    frozen: bool
    holding: bool
    hold_reason: str
    hold_since: Optional[float]  #: [s] when the current hold began
    last_accepted_t: Optional[float]  #: [s] receipt time of the last accepted estimate (or initialisation)
    consecutive_rejections: int  #: rejections since the last accepted estimate (0 before initialisation)
    accepted: int
    rejected: int
    rejected_by_reason: Dict[str, int]
    ignored: int
    pending: int  #: estimates buffered for initialisation
    reinitialisations: int
    last_reason: str
    #: times the belief was forgotten because the filter's own state became non-finite (since construction)
    state_resets: int = 0
    #: times the belief and the stamp order were forgotten because the clock went back (since construction)
    clock_resets: int = 0


class _Meas(NamedTuple):
    t: float
    stamp: float
    z: np.ndarray  # (3,) world x, y, yaw
    R: np.ndarray  # (3, 3) world covariance, floor added


# --------------------------------------------------------------------------- the filter


def _circular_median(yaws: Sequence[float], ref: float) -> float:
    """Median of angles taken as offsets from ``ref`` (the spread is small, so no ambiguity)."""
    return wrap_angle(ref + float(np.median([wrap_angle(y - ref) for y in yaws])))


def _median_pose(members: Sequence[_Meas], ref: float) -> np.ndarray:
    """Per-axis median of the members' world poses (yaw: circular, around ``ref``)."""
    zs = np.array([m.z for m in members])
    return np.array([np.median(zs[:, 0]), np.median(zs[:, 1]), _circular_median(zs[:, 2], ref)])


def _near(m: _Meas, centre: np.ndarray, spread_pos: float, spread_yaw: float) -> bool:
    """``m`` lies within ``spread_pos`` [m] and ``spread_yaw`` [rad] of ``centre``."""
    return (math.hypot(m.z[0] - centre[0], m.z[1] - centre[1]) <= spread_pos
            and abs(wrap_angle(m.z[2] - centre[2])) <= spread_yaw)


def _chi2(a: _Meas, b: _Meas) -> float:
    """Squared Mahalanobis distance between two measurements under the sum of their covariances (yaw wrapped)."""
    d = a.z - b.z
    d[2] = wrap_angle(d[2])
    return float(d @ np.linalg.solve(a.R + b.R, d))


def _sigmas(m: _Meas) -> Tuple[float, float, float]:
    """Standard deviations of x, y [m] and yaw [rad] of ``m``'s world covariance."""
    sx, sy, syaw = (math.sqrt(max(0.0, float(m.R[i, i]))) for i in range(3))
    return sx, sy, syaw


#: Largest variance each axis (x, y, yaw) of a covariance may claim [m^2, m^2, rad^2].
_MAX_VARIANCE = np.array([MAX_COVARIANCE_SIGMA_POSITION ** 2, MAX_COVARIANCE_SIGMA_POSITION ** 2,
                          MAX_COVARIANCE_SIGMA_YAW ** 2])


def _covariance_bounds(cov: np.ndarray) -> str:
    """Why the finite 3x3 ``cov`` is beyond physical bounds, or "" if it is not.

    Comparisons only, no arithmetic on its entries: a variance above
    :data:`_MAX_VARIANCE`, a negative variance, or an off-diagonal term larger
    than any positive semi-definite matrix within those variances can hold
    (|c_ij| <= sqrt(c_ii c_jj) <= sqrt(max_i max_j)). Whatever passes has every
    entry below 1e4, so the symmetry and eigenvalue tests that follow cannot
    overflow.
    """
    diag = np.diag(cov)
    if np.any(diag > _MAX_VARIANCE):
        return "a sigma beyond physical bounds (%g m, %g rad): variances %s" % (
            MAX_COVARIANCE_SIGMA_POSITION, MAX_COVARIANCE_SIGMA_YAW, np.array2string(diag, precision=3))
    if np.any(diag < 0.0):
        return "covariance is not positive semi-definite (a negative variance)"
    limit = np.sqrt(np.outer(_MAX_VARIANCE, _MAX_VARIANCE))
    if np.any(np.abs(cov) > limit):
        return "covariance has an off-diagonal term beyond physical bounds"
    return ""


def _rot3(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def world_covariance(relative_covariance: np.ndarray, boat_yaw: float) -> np.ndarray:
    """Covariance of W_T_D = W_T_B * dT from that of dT (3x3 over x, y, yaw in base_link).

    The Jacobian of the composition with respect to dT is the rotation by the
    boat's yaw ``boat_yaw`` [rad] on (x, y) and 1 on yaw, so ``J C J^T``. The
    boat pose's own uncertainty is not included (the process noise and the
    floor stand in for it).
    """
    J = _rot3(boat_yaw)
    return J @ np.asarray(relative_covariance, dtype=float).reshape(3, 3) @ J.T


class DockFilter:
    """Gated SE(2) Kalman filter over W_T_D; see the module docstring for the rules.

    Use::

        f = DockFilter.from_params(rospy_params["filter"])
        result = f.update(now, estimate_from_msg(msg))   # per estimate
        state = f.state(now)                             # per supervisor cycle
    """

    def __init__(self, config: Optional[FilterConfig] = None):
        self.config = config if config is not None else FilterConfig()
        c = self.config
        self._Q = np.diag([c.process_noise_position, c.process_noise_position, c.process_noise_yaw])
        self._floor = np.diag([c.min_sigma_position ** 2, c.min_sigma_position ** 2, c.min_sigma_yaw ** 2])
        self._default_R = np.diag([c.default_sigma_position ** 2, c.default_sigma_position ** 2,
                                   c.default_sigma_yaw ** 2])
        #: Times the state became non-finite and the belief was forgotten, since construction
        #: (a safety counter: :meth:`reset` keeps it).
        self.state_resets = 0
        #: Times the clock went back and the belief and stamp order were forgotten, since construction.
        self.clock_resets = 0
        self._latest_t: Optional[float] = None  # the latest receipt time an update saw
        self.reset()

    @classmethod
    def from_params(cls, params: Optional[Mapping[str, Any]]) -> DockFilter:
        """From the ``filter`` section of pbvs.yaml; raises :class:`PbvsConfigError`."""
        return cls(config_from_mapping(FilterConfig, params, "filter"))

    def reset(self) -> None:
        """Forget the belief, the buffers and the counters (but :attr:`state_resets` and :attr:`clock_resets`)."""
        self._forget_belief()
        self._last_stamp: Optional[float] = None
        self.accepted = 0
        self.ignored = 0
        self.reinitialisations = 0
        self.rejected_by_reason: Dict[str, int] = {r: 0 for r in REJECT_REASONS}
        self.last_reason = "no estimate yet"

    def _forget_belief(self) -> None:
        """Back to uninitialised: belief, buffers, hold and freeze cleared; counters and the last stamp kept."""
        self._mu: Optional[np.ndarray] = None
        self._P: Optional[np.ndarray] = None
        self._t_belief = 0.0  # stamp the belief refers to
        self._last_accept_t: Optional[float] = None
        self._init_buf: List[_Meas] = []
        self._recover_buf: Deque[_Meas] = collections.deque(maxlen=self.config.recover_count)
        self._consecutive_rejections = 0
        self._reject_hold_since: Optional[float] = None
        self._reject_hold_reason = ""
        self._frozen = False  # see the module docstring, "Freeze"

    def _state_is_finite(self, t: float) -> bool:
        """The belief, its covariance and their prediction to ``t`` hold no NaN/inf."""
        if self._mu is None:
            return True
        if self._P is None or not (np.all(np.isfinite(self._mu)) and np.all(np.isfinite(self._P))):
            return False
        with np.errstate(over="ignore", invalid="ignore"):
            return bool(np.all(np.isfinite(self._P_at(t))))

    def _check_clock(self, t: float) -> bool:
        """Note receipt time ``t``; True (and the belief and stamp order forgotten) if the clock went back."""
        latest = self._latest_t
        if not math.isfinite(t):
            return False  # the estimate's own checks refuse it
        if latest is not None and t < latest - CLOCK_BACK_TOLERANCE:
            self._forget_belief()
            self._last_stamp = None
            self._latest_t = t
            self.clock_resets += 1
            self.last_reason = ("reset: the clock went back %.3f s (from %r to %r); belief and stamp order forgotten"
                                % (latest - t, latest, t))
            return True
        self._latest_t = t if latest is None else max(latest, t)
        return False

    def _reset_non_finite(self, why: str) -> FilterUpdate:
        """The state went non-finite (it must not): forget the belief, count it and say why."""
        self._forget_belief()
        self._last_stamp = None  # a stamp that broke the arithmetic (1e308) must not block all later ones
        self.state_resets += 1
        self.last_reason = "reset: filter state became non-finite (%s); belief forgotten" % (why,)
        return FilterUpdate(False, "reset", self.last_reason, float("nan"))

    # -- queries --------------------------------------------------------------

    @property
    def initialised(self) -> bool:
        return self._mu is not None

    @property
    def rejected(self) -> int:
        """Total rejections, every reason."""
        return sum(self.rejected_by_reason.values())

    @property
    def belief(self) -> Optional[Pose2D]:
        """The current W_T_D, or None before initialisation."""
        if self._mu is None:
            return None
        return Pose2D.make(*self._mu)

    def _P_at(self, stamp: float) -> np.ndarray:
        assert self._P is not None
        return self._P + self._Q * max(0.0, stamp - self._t_belief)

    def set_frozen(self, frozen: bool, t: float) -> None:
        """Freeze (or thaw) an initialised belief at time ``t`` [s] (module docstring, "Freeze").

        Thawing restarts the staleness clock at ``t``, so the boat is not put on hold for the
        time it spent frozen. Freezing and thawing both clear the consecutive-rejection count
        and its hold: no estimate is tested against a frozen belief, so a count left over from
        before would otherwise pause the supervisor's final approach for good. In
        ``first_estimate`` mode the belief stays frozen (a thaw is ignored).
        """
        frozen = bool(frozen) or (self.config.mode == "first_estimate" and self._mu is not None)
        if frozen != self._frozen and self._mu is not None:
            if not frozen:
                self._last_accept_t = float(t)
            self._consecutive_rejections = 0
            self._reject_hold_since = None
            self._reject_hold_reason = ""
        self._frozen = frozen and self._mu is not None

    def seed(self, t: float, belief: Pose2D) -> bool:
        """Start the belief at ``belief`` (W_T_D, a dock hint) at time ``t`` [s], uninitialised only.

        Its covariance is ``hint_sigma_*``: estimates then refine it as they would any coarse
        belief (the jump bounds widen with P). False, and nothing changes, if the filter already
        has a belief or ``belief`` is not finite or beyond the physical bounds.
        """
        if self._mu is not None:
            return False
        try:
            mu = np.array([float(belief.x), float(belief.y), wrap_angle(float(belief.yaw))])
            t = float(t)
        except (TypeError, ValueError, AttributeError):
            return False
        if not (np.all(np.isfinite(mu)) and math.isfinite(t) and max(abs(mu[0]), abs(mu[1])) <= MAX_POSE_COORDINATE):
            return False
        c = self.config
        self._mu = mu
        self._P = np.diag([c.hint_sigma_position ** 2, c.hint_sigma_position ** 2, c.hint_sigma_yaw ** 2])
        self._t_belief = t
        self._accepted_now(t)
        self._frozen = c.mode == "first_estimate"
        self.last_reason = "seeded from a dock hint at (%.2f, %.2f, %.1f deg)" % (mu[0], mu[1], math.degrees(mu[2]))
        return True

    def state(self, t: float) -> FilterState:
        """Snapshot at time ``t`` [s]: belief, hold flag (staleness is judged against ``t``), counters.

        A belief whose prediction to ``t`` is not finite is forgotten first (module docstring).
        """
        if not self._state_is_finite(t):
            self._reset_non_finite("covariance predicted to t = %r" % (t,))
        frozen = self.initialised and self._frozen
        holding, reason, since = False, "", None
        if self.initialised and not frozen:
            if self._reject_hold_since is not None:
                holding, reason, since = True, self._reject_hold_reason, self._reject_hold_since
            assert self._last_accept_t is not None
            age = t - self._last_accept_t
            if age > self.config.stale_timeout:
                stale_since = self._last_accept_t + self.config.stale_timeout
                stale_reason = "stale: no estimate accepted for %.1f s" % age
                if not holding or stale_since < since:
                    holding, since = True, stale_since
                    reason = stale_reason if not reason else "%s; %s" % (stale_reason, reason)
                else:
                    reason = "%s; %s" % (reason, stale_reason)
        cov = None
        if self._P is not None:
            cov = tuple(float(v) for v in self._P_at(t).reshape(9))
        return FilterState(
            t=t, mode=self.config.mode, initialised=self.initialised, belief=self.belief, covariance=cov,
            frozen=frozen, holding=holding, hold_reason=reason, hold_since=since,
            last_accepted_t=self._last_accept_t, consecutive_rejections=self._consecutive_rejections,
            accepted=self.accepted, rejected=self.rejected,
            rejected_by_reason=dict(self.rejected_by_reason), ignored=self.ignored, pending=len(self._init_buf),
            reinitialisations=self.reinitialisations, last_reason=self.last_reason, state_resets=self.state_resets,
            clock_resets=self.clock_resets,
        )

    # -- the update -----------------------------------------------------------

    def update(self, t: float, estimate: DockEstimate) -> FilterUpdate:
        """Gate one estimate received at time ``t`` [s] and fold it into the belief if it passes.

        Never raises on a bad estimate: it is counted under its reason and the
        reason is returned (and kept in :attr:`last_reason`). Never leaves the
        state non-finite: if the arithmetic broke anyway, the belief is
        forgotten and the outcome is ``reset``.
        """
        try:
            self._check_clock(float(t))
        except (TypeError, ValueError):
            pass  # a t that is not a number: _measurement refuses the estimate (not_finite)
        try:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                result = self._update(t, estimate)
        except (np.linalg.LinAlgError, GeometryError, FloatingPointError) as err:
            return self._reset_non_finite("%s: %s" % (type(err).__name__, err))
        if not self._state_is_finite(t):
            return self._reset_non_finite("after an update at t = %r" % (t,))
        return result

    def _update(self, t: float, estimate: DockEstimate) -> FilterUpdate:
        if self._mu is not None and self._frozen:
            self.ignored += 1
            self.last_reason = "ignored: belief frozen (%s)" % (
                "first_estimate mode" if self.config.mode == "first_estimate" else "final approach")
            return FilterUpdate(False, "ignored", self.last_reason, float("nan"))
        meas, reason, detail = self._measurement(t, estimate)
        if meas is None:
            return self._reject(t, reason, detail)
        self._last_stamp = meas.stamp

        if self._mu is None:
            return self._try_initialise(t, meas)

        c = self.config
        nu = meas.z - self._mu
        nu[2] = wrap_angle(nu[2])
        dpos = math.hypot(nu[0], nu[1])
        S = self._P_at(meas.stamp) + meas.R
        d2 = float(nu @ np.linalg.solve(S, nu))
        jump_pos, jump_yaw = c.max_jump_position, c.max_jump_yaw
        if c.jump_sigmas > 0.0:
            jump_pos = max(jump_pos, c.jump_sigmas * math.sqrt(max(0.0, float(np.linalg.eigvalsh(S[:2, :2])[-1]))))
            jump_yaw = max(jump_yaw, c.jump_sigmas * math.sqrt(max(0.0, float(S[2, 2]))))
        if dpos > jump_pos or abs(nu[2]) > jump_yaw:
            reason, detail = "jump", "jump of %.2f m / %.1f deg from the belief (bounds %.2f m / %.1f deg)" % (
                dpos, math.degrees(nu[2]), jump_pos, math.degrees(jump_yaw))
        elif d2 > c.chi2_threshold:
            reason, detail = "chi2", "chi2 %.1f > %.2f (%.2f m / %.1f deg from the belief)" % (
                d2, c.chi2_threshold, dpos, math.degrees(nu[2]))
        else:
            reason = detail = ""
        if reason:
            return self._reject_vs_belief(t, meas, reason, detail, d2)

        # Kalman update with H = I, Joseph form so P stays symmetric positive definite.
        P = self._P_at(meas.stamp)
        K = P @ np.linalg.inv(S)
        mu = self._mu + K @ nu
        mu[2] = wrap_angle(mu[2])
        IK = np.eye(3) - K
        P = IK @ P @ IK.T + K @ meas.R @ K.T
        self._mu, self._P, self._t_belief = mu, 0.5 * (P + P.T), meas.stamp
        self._accepted_now(t)
        self.accepted += 1
        self.last_reason = "accepted (chi2 %.2f)" % d2
        return FilterUpdate(True, "accepted", self.last_reason, d2)

    # -- helpers --------------------------------------------------------------

    def _measurement(self, t: float, e: DockEstimate) -> Tuple[Optional[_Meas], str, str]:
        """Checks 1-5 of the module docstring; returns the world measurement or the reason it fails."""
        c = self.config
        try:
            cov = np.asarray(e.covariance, dtype=float).reshape(3, 3)
            nums = [float(t), float(e.stamp)] + [float(v) for v in tuple(e.relative) + tuple(e.world)]
        except (TypeError, ValueError) as err:
            return None, "not_finite", "malformed estimate: %s" % (err,)
        if not (all(math.isfinite(v) for v in nums) and np.all(np.isfinite(cov))):
            return None, "not_finite", "estimate has NaN/inf values"
        poses = (e.relative, e.world)
        if any(max(abs(float(p.x)), abs(float(p.y))) > MAX_POSE_COORDINATE or abs(float(p.yaw)) > MAX_POSE_YAW
               for p in poses):
            return None, "implausible", "pose beyond physical bounds (|x|, |y| <= %g m, |yaw| <= %g rad)" % (
                MAX_POSE_COORDINATE, MAX_POSE_YAW)
        stamp = float(e.stamp)
        if self._last_stamp is not None and stamp <= self._last_stamp:
            return None, "out_of_order", "stamp %.3f not after the last one (%.3f)" % (stamp, self._last_stamp)
        if stamp - t > c.future_tolerance:
            return None, "future", "stamped %.3f s in the future" % (stamp - t,)
        if t - stamp > c.max_estimate_age:
            return None, "too_old", "estimate is %.2f s old (max %.2f s)" % (t - stamp, c.max_estimate_age)
        if not np.any(cov):
            cov = self._default_R
        else:
            bounds = _covariance_bounds(cov)
            if bounds:
                return None, "bad_covariance", bounds
            if not np.allclose(cov, cov.T, rtol=1e-6, atol=1e-12):
                return None, "bad_covariance", "covariance is not symmetric"
            cov = 0.5 * (cov + cov.T)
            if float(np.linalg.eigvalsh(cov)[0]) < -1e-12:
                return None, "bad_covariance", "covariance is not positive semi-definite"
        rng = math.hypot(e.relative.x, e.relative.y)
        if rng > c.max_range:
            return None, "out_of_range", "dock %.1f m away (max %.1f m)" % (rng, c.max_range)
        sx, sy, syaw = (math.sqrt(max(0.0, cov[i, i])) for i in range(3))
        if (max(sx, sy) > c.max_sigma_position or syaw > c.max_sigma_yaw
                or cov[0, 0] + cov[1, 1] > c.max_position_trace):
            return None, "uncertain", "estimate too uncertain: sigma %.2f / %.2f m, %.1f deg" % (
                sx, sy, math.degrees(syaw))
        # dT's covariance is in base_link: rotate by the boat's yaw into the world.
        R = world_covariance(cov, e.world.yaw - e.relative.yaw) + self._floor
        z = np.array([e.world.x, e.world.y, wrap_angle(e.world.yaw)], dtype=float)
        return _Meas(float(t), stamp, z, R), "", ""

    def _count_reject(self, reason: str, detail: str, n: int = 1) -> None:
        self.rejected_by_reason[reason] += n
        self.last_reason = "rejected (%s): %s" % (reason, detail)

    def _reject(self, t: float, reason: str, detail: str, d2: float = float("nan")) -> FilterUpdate:
        self._count_reject(reason, detail)
        if self._mu is not None:
            self._consecutive_rejections += 1
            if (self._reject_hold_since is None
                    and self._consecutive_rejections >= self.config.hold_after_rejections):
                self._reject_hold_since = t
                self._reject_hold_reason = "%d consecutive rejections (last: %s)" % (
                    self._consecutive_rejections, reason)
        return FilterUpdate(False, reason, self.last_reason, d2)

    def _reject_vs_belief(self, t: float, meas: _Meas, reason: str, detail: str, d2: float) -> FilterUpdate:
        result = self._reject(t, reason, detail, d2)
        c = self.config
        sx, sy, syaw = _sigmas(meas)
        if max(sx, sy) > c.recover_max_sigma_position or syaw > c.recover_max_sigma_yaw:
            # Vague estimates "agree" under their own covariance wherever they land: a network
            # that is consistently wrong and unsure (the dock at the edge of the view while the
            # boat turns) must not move the belief. Only sure, agreeing estimates re-initialise.
            return result
        self._recover_buf.append(meas)
        if len(self._recover_buf) == self._recover_buf.maxlen:
            members = [m for m in self._recover_buf if meas.stamp - m.stamp <= self.config.recover_window]
            mu = None
            if len(members) == self._recover_buf.maxlen:
                mu = self._agreeing_centre(members, self.config.recover_spread_position,
                                           self.config.recover_spread_yaw, self.config.recover_chi2)
            if mu is not None:
                assert self._mu is not None
                shift = math.hypot(mu[0] - self._mu[0], mu[1] - self._mu[1])
                turn = wrap_angle(mu[2] - self._mu[2])
                self._set_belief(t, mu, members)
                self.reinitialisations += 1
                self.last_reason = ("reinitialised: %d rejected estimates agree on a dock %.2f m / %.1f deg "
                                    "from the old belief" % (len(members), shift, math.degrees(turn)))
                return FilterUpdate(False, "reinitialised", self.last_reason, d2)
        return result

    def _accepted_now(self, t: float) -> None:
        self._last_accept_t = t
        self._consecutive_rejections = 0
        self._reject_hold_since = None
        self._reject_hold_reason = ""

    @staticmethod
    def _agreeing_centre(members: Sequence[_Meas], spread_pos: float, spread_yaw: float,
                         chi2: float) -> Optional[np.ndarray]:
        """Median of ``members`` if every one lies within the spreads, or ``chi2`` under its own R, of it."""
        centre = _median_pose(members, members[0].z[2])
        for m in members:
            d = m.z - centre
            d[2] = wrap_angle(d[2])
            if math.hypot(d[0], d[1]) <= spread_pos and abs(d[2]) <= spread_yaw:
                continue
            if float(d @ np.linalg.solve(m.R, d)) <= chi2:
                continue
            return None
        return centre

    def _set_belief(self, t: float, mu: np.ndarray, members: Sequence[_Meas]) -> None:
        """Start the belief at ``mu`` from agreeing measurements: mean covariance / n plus their scatter."""
        n = len(members)
        R_mean = sum((m.R for m in members), np.zeros((3, 3))) / n
        dev = np.array([[m.z[0] - mu[0], m.z[1] - mu[1], wrap_angle(m.z[2] - mu[2])] for m in members])
        scatter = dev.T @ dev / max(1, n - 1)
        P = R_mean / n + scatter
        self._mu = np.array(mu, dtype=float)
        self._P = 0.5 * (P + P.T)
        self._t_belief = max(m.stamp for m in members)
        self._recover_buf.clear()  # its members now agree with the belief
        self._accepted_now(t)

    def _try_initialise(self, t: float, meas: _Meas) -> FilterUpdate:
        c = self.config
        self._init_buf.append(meas)
        # Bounded so a long stream of disagreeing estimates cannot make the O(n^2) search slow.
        cap = max(4 * c.init_count, 30)
        expired = [m for i, m in enumerate(self._init_buf)
                   if meas.stamp - m.stamp > c.init_window or i < len(self._init_buf) - cap]
        if expired:
            # Stamps strictly increase (out_of_order check), so the expired ones are a prefix.
            self._init_buf = self._init_buf[len(expired):]
            self._count_reject("init_expired", "%d buffered estimate(s) older than %.1f s found no agreement"
                               % (len(expired), c.init_window), len(expired))
        best: List[_Meas] = []
        for cand in reversed(self._init_buf):  # newest first: on a tie the newest cluster wins
            members = [m for m in self._init_buf if _near(m, cand.z, c.init_spread_position, c.init_spread_yaw)
                       or (c.init_chi2 > 0.0 and _chi2(m, cand) <= c.init_chi2)]
            if len(members) > len(best):
                best = members
        if len(best) < c.init_count:
            self.last_reason = "initialising: %d of %d agreeing estimates" % (len(best), c.init_count)
            return FilterUpdate(False, "pending", self.last_reason, float("nan"))
        mu = _median_pose(best, best[-1].z[2])
        outliers = len(self._init_buf) - len(best)
        self._init_buf = []
        self._set_belief(t, mu, best)
        self._frozen = self.config.mode == "first_estimate"
        self.accepted += len(best)
        if outliers:
            self._count_reject("init_outlier", "%d buffered estimate(s) disagreed with the initial cluster"
                               % outliers, outliers)
        self.last_reason = "initialised from %d agreeing estimates at (%.2f, %.2f, %.1f deg)" % (
            len(best), mu[0], mu[1], math.degrees(mu[2]))
        return FilterUpdate(True, "initialised", self.last_reason, float("nan"))
