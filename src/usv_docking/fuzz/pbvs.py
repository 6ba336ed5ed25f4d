"""Fuzz target ``filter``: random estimates, boat poses and clock jumps through the dock filter and the supervisor.

A boat starts 4-8 m in front of a random dock and moves toward the
supervisor's goal (a kinematic point, 0.6 m/s, 0.6 rad/s), so that the phases
are all reached. Per 50 ms cycle, as pbvs_node does it: maybe one estimate
into :meth:`DockFilter.update <usv_docking.pbvs.dock_filter.DockFilter.update>`,
then ``state``, :meth:`DockingSupervisor.update
<usv_docking.pbvs.supervisor.DockingSupervisor.update>` with the boat's pose
and :func:`~usv_docking.pbvs.supervisor.sync_filter`. Mixed in at random:

* estimates: good ones (the truth plus noise), and bad ones
  (:data:`BAD_ESTIMATES`: NaN, inf or huge poses, NaN, inf, huge,
  asymmetric, non-PSD or negative-diagonal covariances, 8 or 10 of them,
  values that are not numbers, NaN, future, stale or repeated stamps), and
  ``unknown`` ones (an all-zero covariance: allowed, read as the default);
* boat poses: none (no odometry), NaN, inf, huge or merely noisy;
* the clock: jumps back (0.5 s to 10^6 s), forward (10 s to 10^6 s), to
  10^15 s, or standing still;
* commands: start, abort, a filter reset.

Bars: no exception escapes; the filter's belief and covariance and the
supervisor's goal and dock are finite whenever present; no bad estimate is
accepted, used to initialise or buffered for it; no goal is commanded from a
refused boat pose; and the loop reached the docking phases (FINAL at least
once, so the bars covered them).
"""

from __future__ import annotations

import math
import random
from typing import Any, List, Optional, Tuple

from usv_docking.fuzz.core import Report
from usv_docking.geometry import Pose2D, relative_pose, wrap_angle
from usv_docking.pbvs.dock_filter import CLOCK_BACK_TOLERANCE, MAX_POSE_COORDINATE, DockEstimate, DockFilter
from usv_docking.pbvs.supervisor import ABORTED, DOCKED, FINAL, IDLE, PHASE_NAMES, DockingSupervisor, sync_filter

__all__ = ["fuzz_filter", "BAD_ESTIMATES"]

_CYCLES = {"full": 150000, "smoke": 8000}
_DT = 0.05
_GOOD_COV = (0.05 ** 2, 0.0, 0.0, 0.0, 0.05 ** 2, 0.0, 0.0, 0.0, 0.03 ** 2)
_NAN, _INF = float("nan"), float("inf")
#: Kinds of bad estimate; every one must be rejected (or ignored by a frozen belief).
BAD_ESTIMATES = ("nan_pose", "inf_pose", "huge_pose", "huge_world", "nan_cov", "inf_cov", "huge_cov",
                 "asymmetric_cov", "non_psd_cov", "negative_diagonal", "short_cov", "long_cov", "not_numbers",
                 "nan_stamp", "future_stamp", "stale_stamp", "repeated_stamp")
_NOT_USED = ("accepted", "initialised", "reinitialised", "pending")
#: Outcomes after which the filter keeps the estimate's stamp as the last one (it passed checks 1-5).
_TAKEN = _NOT_USED + ("jump", "chi2", "init_outlier", "init_expired")


def _huge(rng: random.Random) -> float:
    return rng.choice((-1.0, 1.0)) * 10.0 ** rng.uniform(4.1, 308)


def _bad(kind: str, good: DockEstimate, rng: random.Random, last_stamp: float) -> DockEstimate:
    rel, world, cov = good.relative, good.world, list(good.covariance)
    if kind in ("nan_pose", "inf_pose", "huge_pose"):
        v = _NAN if kind == "nan_pose" else (rng.choice((_INF, -_INF)) if kind == "inf_pose" else _huge(rng))
        vals = list(rel)
        vals[rng.randrange(3)] = v
        return good._replace(relative=Pose2D(*vals))
    if kind == "huge_world":
        vals = list(world)
        vals[rng.randrange(3)] = _huge(rng)
        return good._replace(world=Pose2D(*vals))
    if kind in ("nan_cov", "inf_cov", "huge_cov"):
        cov[rng.randrange(9)] = _NAN if kind == "nan_cov" else (_INF if kind == "inf_cov" else _huge(rng))
        return good._replace(covariance=tuple(cov))
    if kind == "asymmetric_cov":
        cov[1], cov[3] = 1e-3, -1e-3
        return good._replace(covariance=tuple(cov))
    if kind == "non_psd_cov":
        cov[1] = cov[3] = 10.0 * math.sqrt(cov[0] * cov[4])
        return good._replace(covariance=tuple(cov))
    if kind == "negative_diagonal":
        cov[rng.choice((0, 4, 8))] = -rng.uniform(1e-4, 1.0)
        return good._replace(covariance=tuple(cov))
    if kind in ("short_cov", "long_cov"):
        return good._replace(covariance=tuple(cov[:8]) if kind == "short_cov" else tuple(cov) + (0.0,))
    if kind == "not_numbers":
        what: Any = rng.choice((("x",) * 9, None, "covariance", (None,) * 9))
        return good._replace(covariance=what)
    if kind == "nan_stamp":
        return good._replace(stamp=_NAN)
    if kind == "future_stamp":
        return good._replace(stamp=good.stamp + rng.uniform(1.0, 1e6))
    if kind == "stale_stamp":
        return good._replace(stamp=good.stamp - rng.uniform(2.0, 1e6))
    return good._replace(stamp=last_stamp)  # repeated_stamp


def _boat_pose(true: Pose2D, rng: random.Random) -> Tuple[str, Optional[Pose2D], bool]:
    """(kind, the pose the supervisor is given, whether it is implausible)."""
    r = rng.random()
    if r < 0.86:
        return "true", true, False
    if r < 0.90:
        return "none", None, False
    if r < 0.93:
        vals = list(true)
        vals[rng.randrange(3)] = _NAN
        return "nan", Pose2D(*vals), True
    if r < 0.95:
        vals = list(true)
        vals[rng.randrange(3)] = rng.choice((_INF, -_INF))
        return "inf", Pose2D(*vals), True
    if r < 0.98:
        vals = list(true)
        i = rng.randrange(3)
        vals[i] = rng.choice((-1.0, 1.0)) * 10.0 ** rng.uniform(2.1 if i == 2 else 4.1, 308)
        return "huge", Pose2D(*vals), True
    return "noisy", Pose2D(true.x + rng.gauss(0, 0.3), true.y + rng.gauss(0, 0.3), true.yaw), False


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _drive(boat: Pose2D, goal: Optional[Pose2D], dt: float) -> Pose2D:
    """A point boat toward ``goal``: 0.6 m/s, 0.6 rad/s."""
    if goal is None or not _finite(*goal):
        return boat
    dx, dy = goal.x - boat.x, goal.y - boat.y
    d = math.hypot(dx, dy)
    step = min(d, 0.6 * dt)
    x, y = (boat.x + dx / d * step, boat.y + dy / d * step) if d > 1e-9 else (boat.x, boat.y)
    dyaw = wrap_angle(goal.yaw - boat.yaw)
    return Pose2D.make(x, y, boat.yaw + max(-0.6 * dt, min(0.6 * dt, dyaw)))


def fuzz_filter(report: Report, size: str, seed: int) -> None:
    """The ``filter`` target (module docstring)."""
    rng = random.Random(seed)
    dock = boat = Pose2D(0.0, 0.0, 0.0)
    filt = sup = None
    t = 1000.0
    last_stamp: Optional[float] = None  # the stamp the filter took last (a repeat of it is out of order)
    resets = clock_resets = 0
    prev_good: List[Optional[float]] = [None, -math.inf]  # [previous good stamp, no judging before this t]
    reached: List[int] = []

    def fresh() -> Tuple[DockFilter, DockingSupervisor, Pose2D, Pose2D]:
        d = Pose2D.make(rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-math.pi, math.pi))
        b = d.compose(Pose2D.make(-rng.uniform(4.0, 8.0), rng.uniform(-2.0, 2.0), rng.uniform(-0.6, 0.6)))
        f, s = DockFilter(), DockingSupervisor()
        s.start(t)
        return f, s, d, b

    filt, sup, dock, boat = fresh()
    for _ in range(_CYCLES[size]):
        report.cases += 1
        r = rng.random()
        if r < 0.97:
            dt = _DT * rng.uniform(0.5, 1.5)
        elif r < 0.98:
            dt = 0.0
        elif r < 0.99:
            dt = -rng.choice((0.5, 10.0, 1e3, 1e6))
            report.count("clock_back")
            if -dt < CLOCK_BACK_TOLERANCE:  # within the tolerance: refused as out of order until t is back
                prev_good[1] = max(prev_good[1], t + 0.1)
        elif r < 0.997:
            dt = rng.choice((10.0, 1e3, 1e6))
            report.count("clock_forward")
        else:
            dt = 0.0
            report.count("clock_glitch_to_1e15")
        t += dt
        now = 1e15 if r >= 0.997 else t  # a glitch lasts one cycle
        try:
            if rng.random() < 0.35:
                last_stamp = _estimate(report, filt, dock, boat, now, rng, last_stamp, prev_good)
            kind, pose, implausible = _boat_pose(boat, rng)
            report.count("boat_pose_" + kind)
            c = rng.random()
            if c < 0.0005:
                sup.abort(now, "fuzz")
            elif c < 0.001:
                filt.reset()
                last_stamp = None
            elif sup.phase in (IDLE, ABORTED, DOCKED) and c < 0.02:
                sup.start(now)
            fs = filt.state(now)
            out = sup.update(now, pose, fs)
            sync_filter(sup, filt, now)
            fs = filt.state(now)
        except Exception as e:  # noqa: BLE001 - the bar: nothing may escape the filter or the supervisor
            report.count("exceptions")
            report.example("t=%r: %s: %s" % (now, type(e).__name__, str(e)[:200]))
            resets, clock_resets = resets + filt.state_resets, clock_resets + filt.clock_resets
            filt, sup, dock, boat = fresh()
            last_stamp = None
            continue
        report.count("phase_" + PHASE_NAMES[out.phase])
        if out.phase not in reached:
            reached.append(out.phase)
        if fs.belief is not None and not (_finite(*fs.belief) and fs.covariance is not None
                                          and _finite(*fs.covariance)):
            report.count("non_finite_states")
            report.example("t=%r: filter belief %s covariance %s" % (now, fs.belief, fs.covariance))
        if (out.goal is not None and not _finite(*out.goal)) or (out.dock is not None and not _finite(*out.dock)):
            report.count("non_finite_goals")
            report.example("t=%r: goal %s dock %s" % (now, out.goal, out.dock))
        if implausible and out.goal is not None:
            report.count("goal_from_a_refused_pose")
        boat = _drive(boat, out.goal, min(max(dt, 0.0), _DT))
        if max(abs(boat.x), abs(boat.y)) > MAX_POSE_COORDINATE / 2:
            resets, clock_resets = resets + filt.state_resets, clock_resets + filt.clock_resets
            filt, sup, dock, boat = fresh()
            last_stamp = None
    report.count("filter_state_resets", resets + filt.state_resets)
    report.count("filter_clock_resets", clock_resets + filt.clock_resets)
    report.bar("reached FINAL", int(FINAL in reached), "==", 1)
    report.zero("exceptions", "non_finite_states", "non_finite_goals", "bad_estimate_used", "goal_from_a_refused_pose",
                "good_estimate_refused_as_out_of_order")


def _estimate(report: Report, filt: DockFilter, dock: Pose2D, boat: Pose2D, t: float, rng: random.Random,
              last_stamp: Optional[float], prev_good: List[Optional[float]]) -> Optional[float]:
    """One estimate (good, unknown-covariance or bad) into the filter; counts its kind and outcome.

    :param prev_good: [the stamp of the previous good estimate (updated), judge only after this t].
    :returns: the stamp the filter took last (after this estimate).
    """
    rel = relative_pose(boat, dock)
    noisy = Pose2D(rel.x + rng.gauss(0, 0.05), rel.y + rng.gauss(0, 0.05), wrap_angle(rel.yaw + rng.gauss(0, 0.03)))
    good = DockEstimate(t - 0.1, noisy, boat.compose(noisy), _GOOD_COV, 0.1, "fuzz")
    r = rng.random()
    if r < 0.55:
        kind, est = "good", good
    elif r < 0.6:
        kind, est = "unknown_cov", good._replace(covariance=(0.0,) * 9)
    else:
        kind = rng.choice(BAD_ESTIMATES)
        if kind == "repeated_stamp" and last_stamp is None:
            kind = "nan_stamp"
        est = _bad(kind, good, rng, last_stamp if last_stamp is not None else _NAN)
    result = filt.update(t, est)
    if kind in ("good", "unknown_cov"):
        # Later than the previous good one, yet "out of order": a stamp taken before the clock went
        # back (or during a glitch ahead) would poison the order for good.
        if (result.outcome == "out_of_order" and prev_good[0] is not None and est.stamp > prev_good[0]
                and t > prev_good[1]):
            report.count("good_estimate_refused_as_out_of_order")
            report.example("t=%r: a good estimate stamped %r, after one stamped %r, refused: %s"
                           % (t, est.stamp, prev_good[0], result.detail))
        prev_good[0] = est.stamp
    report.count("estimate_%s" % kind)
    report.count("outcome_%s" % result.outcome)
    if kind not in ("good", "unknown_cov") and result.outcome in _NOT_USED:
        report.count("bad_estimate_used")
        report.example("t=%r: a %s estimate was %s: %s" % (t, kind, result.outcome, est))
    if result.outcome == "reset":
        return None
    return float(est.stamp) if result.outcome in _TAKEN else last_stamp
