"""DockFilter + DockingSupervisor in a closed loop with a kinematic unicycle, no simulator.

The boat is a unicycle (surge v and yaw rate w only: no sway, like the
underactuated twin-thruster hull) with |v| <= 0.6 m/s and |w| <= 0.6 rad/s,
driven by a go-to-goal controller written here (turn toward the goal, drive,
turn to the goal's yaw when close: the guidance of control/cascade.py in
miniature). Its pose in the VIO world drifts slowly. A synthetic NDPE sees the
dock only within the fisheye's field of view and returns the true relative
pose plus Gaussian noise growing with distance, with injected 1 m / 30 deg
outliers, and garbage when the dock is out of view. Success is judged on TRUE
poses: hull footprint inside the 1.5 x 1.5 m area, heading error <= 20 deg,
within 120 s, no contact with the modelled dock walls.

The walls are not solid here, so contacts are detected, not prevented; wind,
waves and currents are for the simulator (issue 7's benchmark).
"""

from __future__ import annotations

import collections
import math
from typing import Dict, List, NamedTuple, Optional, Tuple

import numpy as np
import pytest

from usv_docking.geometry import Pose2D, relative_pose, wrap_angle
from usv_docking.pbvs.dock_filter import DockEstimate, DockFilter, FilterConfig
from usv_docking.pbvs.success import docking_success, hull_wall_contact
from usv_docking.pbvs.supervisor import (
    ABORTED,
    ALIGN,
    ALLOWED_TRANSITIONS,
    APPROACH,
    DOCKED,
    FINAL,
    PHASE_NAMES,
    SEARCH,
    DockingSupervisor,
    sync_filter,
)

pytestmark = pytest.mark.py38

V_MAX = 0.6  # [m/s]
W_MAX = 0.6  # [rad/s]
DT = 0.05  # [s] simulation and supervisor step (20 Hz)
ESTIMATE_EVERY = 3  # steps: 6.7 Hz, about the paper's 6 Hz rollout
LATENCY = 0.1  # [s] image stamp to estimate arrival
FOV_HALF = math.radians(80.0)  # the T265 fisheye sees about +-80 deg (173 deg diagonal)
T_MAX = 120.0  # [s] the trials' limit
DOCK = Pose2D.make(5.0, -3.0, 0.7)  # true W_T_D, turned so no axis is special


class GoToGoal:
    """Turn toward the goal, drive (slowing inside 1.5 m), turn to the goal yaw within 0.05 m.

    Like controller_node, which creeps onto its goal inside its arrival radius
    rather than stopping short of it.
    """

    arrival, hysteresis, slowdown, v_min = 0.05, 0.05, 1.5, 0.05
    full_speed_angle, turn_in_place_angle, k_yaw = 0.35, 1.0, 1.5

    def __init__(self) -> None:
        self.holding = False

    def __call__(self, pose: Pose2D, goal: Optional[Pose2D]) -> Tuple[float, float]:
        if goal is None:
            self.holding = False
            return 0.0, 0.0
        lx, ly = pose.inverse().transform_point(goal.x, goal.y)
        d = math.hypot(lx, ly)
        if self.holding and d > self.arrival + self.hysteresis:
            self.holding = False
        elif not self.holding and d < self.arrival:
            self.holding = True
        if self.holding:
            err, v = wrap_angle(goal.yaw - pose.yaw), 0.0
        else:
            err = math.atan2(ly, lx)
            a = abs(err)
            if a <= self.full_speed_angle:
                f = 1.0
            elif a >= self.turn_in_place_angle:
                f = 0.0
            else:
                f = (self.turn_in_place_angle - a) / (self.turn_in_place_angle - self.full_speed_angle)
            v = max(min(V_MAX, V_MAX * d / self.slowdown), self.v_min) * f
        return v, max(-W_MAX, min(W_MAX, self.k_yaw * err))


class Trial(NamedTuple):
    phases: List[int]  # distinct phases in the order visited
    transitions: List[Tuple[int, int]]
    docked_t: Optional[float]
    final_t: float
    success: bool
    margin: float
    position_error: float
    yaw_error_deg: float
    contact: bool
    outlier_outcomes: List[Tuple[float, str]]  # (distance to the dock [m], filter outcome) per injected outlier
    garbage_outcomes: List[str]
    inliers_sent: int
    accepted: int
    rejected: int
    rejected_by_reason: Dict[str, int]
    beliefs: List[Pose2D]  # the filter's belief at every step once it has one
    last_reason: str


def run_trial(seed: int, distance: float, bearing_deg: float, heading_err_deg: float, heading_ref: str = "dock",
              p_outlier: float = 0.1, p_garbage: float = 0.3, drift=(0.004, -0.003, 0.0005),
              jump: Optional[Tuple[float, Tuple[float, float, float]]] = None, mode: str = "every_frame",
              lag=(0.0, 0.0), abort_at_approach: Optional[float] = None, settle: float = 3.0) -> Trial:
    """One docking from a start ``distance`` m out at ``bearing_deg`` off the dock axis.

    ``heading_ref``: the heading error is relative to the dock's yaw ("dock")
    or to the line of sight to the dock ("los"). ``drift``: VIO drift of W
    (m/s, m/s, rad/s); ``jump``: (t, (dx, dy, dyaw)) a VIO pose jump. ``lag``:
    first-order time constants [s] of surge and yaw rate (0: none).
    ``abort_at_approach``: call abort this many seconds into APPROACH.
    """
    rng = np.random.RandomState(seed)
    b = math.radians(bearing_deg)
    bx, by = -distance * math.cos(b), distance * math.sin(b)
    yaw = math.radians(heading_err_deg)
    if heading_ref == "los":
        yaw += math.atan2(-by, -bx)
    true_b = DOCK.compose(Pose2D.make(bx, by, yaw))

    filt = DockFilter(FilterConfig(mode=mode))
    sup = DockingSupervisor()
    ctl = GoToGoal()
    sup.start(0.0)
    history = collections.deque(maxlen=20)  # (t, reported W_T_B) to look up the pose at an image stamp
    phases = [sup.phase]
    beliefs: List[Pose2D] = []
    outliers: List[str] = []
    garbage: List[str] = []
    inliers = 0
    contact = False
    docked_t = None
    approach_t = None
    v_now = w_now = 0.0
    t, k = 0.0, 0
    out = None
    while t < T_MAX:
        drift_T = Pose2D.make(drift[0] * t, drift[1] * t, drift[2] * t)
        if jump is not None and t >= jump[0]:
            drift_T = Pose2D.make(*jump[1]).compose(drift_T)
        reported = drift_T.compose(true_b)  # what VIO says W_T_B is
        history.append((t, reported, true_b))

        stamp_i = len(history) - 1 - int(round(LATENCY / DT))
        if k % ESTIMATE_EVERY == 0 and stamp_i >= 0:
            stamp, rep_then, true_then = history[stamp_i]
            rel = relative_pose(true_then, DOCK)
            back = true_then.inverse().compose(DOCK).transform_point(1.0, 0.0)  # back wall centre
            dist = math.hypot(rel.x, rel.y)
            if abs(math.atan2(back[1], back[0])) < FOV_HALF and dist < 15.0:
                sp, sy = 0.05 + 0.02 * dist, 0.03 + 0.005 * dist  # NDPE noise grows with distance
                noisy = Pose2D.make(rel.x + rng.normal(0, sp), rel.y + rng.normal(0, sp), rel.yaw + rng.normal(0, sy))
                is_outlier = rng.rand() < p_outlier
                if is_outlier:
                    kind = rng.randint(3)  # 1 m, 30 deg, or both
                    a = rng.uniform(-math.pi, math.pi)
                    dx, dy = (math.cos(a), math.sin(a)) if kind != 1 else (0.0, 0.0)
                    dyaw = math.radians(30.0) * rng.choice([-1.0, 1.0]) if kind != 0 else 0.0
                    noisy = Pose2D.make(noisy.x + dx, noisy.y + dy, noisy.yaw + dyaw)
                est = DockEstimate(stamp, noisy, rep_then.compose(noisy), (sp * sp, 0, 0, 0, sp * sp, 0, 0, 0, sy * sy))
                r = filt.update(t, est)
                if is_outlier:
                    outliers.append((dist, r.outcome))
                elif r.outcome != "ignored":  # the frozen final approach ignores every estimate
                    inliers += 1
            elif rng.rand() < p_garbage:
                # Out of view the network still answers something.
                noisy = Pose2D.make(rng.uniform(0.5, 10.0), rng.uniform(-5.0, 5.0), rng.uniform(-3.0, 3.0))
                est = DockEstimate(stamp, noisy, rep_then.compose(noisy), (0.04, 0, 0, 0, 0.04, 0, 0, 0, 0.01))
                garbage.append(filt.update(t, est).outcome)

        state = filt.state(t)
        if state.belief is not None:
            beliefs.append(state.belief)
        out = sup.update(t, reported, state)
        sync_filter(sup, filt, t)
        if out.phase != phases[-1]:
            phases.append(out.phase)
        if out.phase == APPROACH and approach_t is None:
            approach_t = t
        if abort_at_approach is not None and approach_t is not None and t >= approach_t + abort_at_approach:
            sup.abort(t, "test abort")
            abort_at_approach = None
        if out.phase == DOCKED and docked_t is None:
            docked_t = t
        if docked_t is not None and t >= docked_t + settle:
            break

        v, w = ctl(reported, out.goal)
        v_now += (v - v_now) * (min(1.0, DT / lag[0]) if lag[0] > 0 else 1.0)
        w_now += (w - w_now) * (min(1.0, DT / lag[1]) if lag[1] > 0 else 1.0)
        true_b = Pose2D.make(true_b.x + v_now * math.cos(true_b.yaw) * DT,
                             true_b.y + v_now * math.sin(true_b.yaw) * DT, true_b.yaw + w_now * DT)
        if math.hypot(true_b.x - DOCK.x, true_b.y - DOCK.y) < 2.5 and hull_wall_contact(true_b, DOCK):
            contact = True
        t += DT
        k += 1

    res = docking_success(true_b, DOCK)
    s = filt.state(t)
    return Trial(phases, [(tr.from_phase, tr.to_phase) for tr in sup.transitions], docked_t, t, res.success,
                 res.margin, res.position_error, math.degrees(res.yaw_error), contact, outliers, garbage, inliers,
                 s.accepted, s.rejected, {k: v for k, v in s.rejected_by_reason.items() if v}, beliefs,
                 out.reason if out is not None else "")


def assert_docked_in_order(trial: Trial) -> None:
    info = "%s, %s" % ([PHASE_NAMES[p] for p in trial.phases], trial.last_reason)
    assert trial.phases[:2] == [SEARCH, APPROACH], info
    assert trial.phases[-1] == DOCKED, info
    assert ABORTED not in trial.phases, info
    for a, b in trial.transitions:
        assert (a, b) in ALLOWED_TRANSITIONS
        # Forward one phase at a time, or a documented fall-back to APPROACH.
        assert b == a + 1 or (b == APPROACH and a in (ALIGN, FINAL)), info
    assert trial.docked_t is not None and trial.docked_t <= T_MAX, info
    assert trial.success, "not docked: margin %.2f m, yaw error %.1f deg; %s" % (trial.margin, trial.yaw_error_deg,
                                                                              info)
    assert abs(trial.yaw_error_deg) <= 20.0
    assert not trial.contact, "hull touched the dock walls; " + info


def assert_outliers_rejected(trial: Trial) -> None:
    assert trial.outlier_outcomes, "no outliers were injected"
    used = ("accepted", "initialised")
    # Within 4 m (estimate noise <= 0.13 m, a 1 m outlier is 7 sigma) no 1 m / 30 deg outlier
    # enters the belief. Further out the noise (0.25 m at 10 m) can carry a 1 m outlier inside the
    # gates now and then (about 2 in 1000 over 300 random trials): at most 5 %.
    near = [o for d, o in trial.outlier_outcomes if d < 4.0]
    assert near and not any(o in used for o in near), near
    n_used = sum(o in used for _, o in trial.outlier_outcomes)
    assert n_used <= max(2.0, 0.05 * len(trial.outlier_outcomes)), trial.outlier_outcomes
    # Garbage is uniform over 10 x 10 m and all yaws: about 1 in 500 lands inside the gates.
    n_garbage = sum(o in used for o in trial.garbage_outcomes)
    assert n_garbage <= max(2.0, 0.05 * len(trial.garbage_outcomes)), trial.garbage_outcomes
    assert trial.accepted >= 0.9 * trial.inliers_sent  # and the good ones were used


# The cases the paper failed on and the corners of issue 7's start set: (distance m, bearing deg,
# heading error deg, heading reference).
HARD_STARTS = [
    (3.0, 0.0, 90.0, "dock"),     # close, on the axis, broadside
    (3.0, 0.0, -90.0, "dock"),
    (3.0, 60.0, 90.0, "dock"),    # close, at the edge of the bearing range, broadside
    (3.0, -60.0, -90.0, "dock"),
    (3.0, 60.0, -90.0, "los"),    # close, dock abeam: not even in view at the start
    (3.0, -60.0, 90.0, "los"),
    (10.0, 60.0, 90.0, "dock"),   # far, at an angle
    (10.0, -60.0, -90.0, "los"),
    (6.0, 30.0, 0.0, "los"),      # a plain one: pointing at the dock
]


@pytest.mark.parametrize("distance, bearing, heading, ref", HARD_STARTS)
def test_hard_starts_dock(distance, bearing, heading, ref):
    trial = run_trial(int(distance * 1000 + bearing * 10 + heading), distance, bearing, heading, ref)
    assert_docked_in_order(trial)
    assert_outliers_rejected(trial)


def _seeded_starts(n: int, seed: int = 7):
    rng = np.random.RandomState(seed)
    return [(i, rng.uniform(3.0, 10.0), rng.uniform(-60.0, 60.0), rng.uniform(-90.0, 90.0),
             "dock" if i % 2 else "los") for i in range(n)]


# Twenty seeded trials, like the paper's twenty, over issue 7's start set.
@pytest.mark.parametrize("seed, distance, bearing, heading, ref", _seeded_starts(20))
def test_seeded_random_starts_dock(seed, distance, bearing, heading, ref):
    trial = run_trial(100 + seed, distance, bearing, heading, ref, p_outlier=0.15)
    assert_docked_in_order(trial)
    assert_outliers_rejected(trial)


@pytest.mark.parametrize("seed, t_jump, jump", [
    (1, 8.0, (1.0, -0.8, 0.2)),   # while approaching
    (2, 14.0, (-0.7, 0.9, -0.15)),  # around ALIGN / early FINAL
])
def test_vio_pose_jump_is_recovered_and_the_boat_docks(seed, t_jump, jump):
    trial = run_trial(seed, 6.0, 20.0, 45.0, jump=(t_jump, jump))
    assert_docked_in_order(trial)
    assert trial.rejected_by_reason.get("jump", 0) > 0


@pytest.mark.parametrize("lag", [(1.0, 0.5), (0.5, 0.3)])
def test_docks_with_surge_and_yaw_inertia(lag):
    trial = run_trial(5, 7.0, -40.0, 80.0, lag=lag)
    assert_docked_in_order(trial)


def test_first_estimate_mode_freezes_the_goal_in_the_loop():
    trial = run_trial(3, 5.0, 10.0, 20.0, mode="first_estimate", p_outlier=0.0, p_garbage=0.0, settle=0.0)
    assert trial.beliefs and all(bl == trial.beliefs[0] for bl in trial.beliefs)
    assert trial.accepted == 3  # the initialising ones; everything later is ignored
    every = run_trial(3, 5.0, 10.0, 20.0, p_outlier=0.0, p_garbage=0.0, settle=0.0)
    assert len(set(every.beliefs)) > 10


def test_abort_mid_approach_stops_the_boat():
    trial = run_trial(4, 8.0, 30.0, 60.0, abort_at_approach=3.0)
    assert trial.phases == [SEARCH, APPROACH, ABORTED]
    assert trial.last_reason == "aborted: test abort"
    assert trial.docked_t is None and not trial.success
    assert trial.final_t == pytest.approx(T_MAX, abs=DT * 2)
