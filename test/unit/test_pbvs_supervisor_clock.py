"""DockingSupervisor with a clock that jumps (issue 21): a bag looping, /clock reset, a glitch ahead.

Each phase timer is a difference of the times passed in; a jump moves them with it, so a
phase neither freezes (negative elapsed times) nor is skipped or aborted (huge ones).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from usv_docking.geometry import Pose2D, relative_pose
from usv_docking.pbvs.dock_filter import DockEstimate, DockFilter, FilterState
from usv_docking.pbvs.supervisor import (
    ABORTED,
    ALIGN,
    APPROACH,
    CLOCK_BACK_TOLERANCE,
    CLOCK_FORWARD_JUMP,
    DOCKED,
    FINAL,
    SEARCH,
    DockingSupervisor,
    SupervisorConfig,
    sync_filter,
)

pytestmark = pytest.mark.py38

DOCK = Pose2D.make(5.0, -3.0, 0.7)
P_X = -3.25  # the pre-dock point in D


def fs(belief=DOCK, holding=False, hold_since=None, hold_reason="", clock_resets=0):
    return FilterState(
        t=0.0, mode="every_frame", initialised=belief is not None, belief=belief, covariance=None, frozen=False,
        holding=holding, hold_reason=hold_reason, hold_since=hold_since, last_accepted_t=0.0,
        consecutive_rejections=0, accepted=10, rejected=0, rejected_by_reason={}, ignored=0, pending=0,
        reinitialisations=0, last_reason="accepted", clock_resets=clock_resets,
    )


def in_dock(x, y, yaw):
    return DOCK.compose(Pose2D.make(x, y, yaw))


def started(config=None, t=0.0):
    s = DockingSupervisor(config)
    assert s.start(t)
    return s


def run(s, t0, seconds, boat, state, dt=0.1):
    """Cycles at ``dt`` from ``t0`` for ``seconds``; the first time (as t0 + k dt) the phase changed, and it."""
    phase = s.phase
    for k in range(int(round(seconds / dt)) + 1):
        t = t0 + k * dt
        out = s.update(t, boat, state)
        if out.phase != phase:
            return t, out
    return None, out


@pytest.mark.parametrize("jump", [-1000.0, -5.0, 1e6])
def test_the_search_timeout_counts_on_across_a_jump(jump):
    # 4 s of searching, the clock jumps, then the 10 s timeout fires after 6 s more: not when the
    # clock has caught up with the old time line (back), not at once (ahead).
    s = started(SupervisorConfig(search_timeout=10.0), t=1000.0)
    assert run(s, 1000.0, 4.0, in_dock(-8.0, 0.0, 0.0), fs(belief=None))[0] is None
    t1 = 1004.0 + jump
    when, out = run(s, t1, 30.0, in_dock(-8.0, 0.0, 0.0), fs(belief=None))
    assert out.phase == ABORTED and "no dock found" in out.reason, out.reason
    assert when - t1 == pytest.approx(6.0, abs=0.25)
    assert s.clock_jumps == 1
    assert ("back" if jump < 0 else "ahead") in s.last_clock_jump and "SEARCH" in s.last_clock_jump


def test_the_docking_timeout_neither_fires_on_a_jump_ahead_nor_waits_out_a_jump_back():
    s = started(SupervisorConfig(docking_timeout=60.0), t=0.0)
    boat = in_dock(-8.0, 3.0, 0.0)
    assert s.update(0.0, boat, fs()).phase == APPROACH
    assert run(s, 0.1, 19.9, boat, fs())[0] is None
    when, out = run(s, 1e9, 60.0, boat, fs())  # /clock reset forward
    assert out.phase == ABORTED and "within 60 s" in out.reason and when - 1e9 == pytest.approx(40.0, abs=0.25)
    s = started(SupervisorConfig(docking_timeout=60.0), t=500.0)
    assert s.update(500.0, boat, fs()).phase == APPROACH
    assert run(s, 500.1, 19.9, boat, fs())[0] is None
    when, out = run(s, 0.0, 60.0, boat, fs())  # simulated time restarting at 0
    assert out.phase == ABORTED and when == pytest.approx(40.0, abs=0.25)


def test_a_jump_back_does_not_freeze_the_docked_dwell_or_the_misalignment_fall_back():
    cfg = SupervisorConfig(docked_dwell=1.0, final_misalign_time=0.5)
    s = started(cfg)
    s.update(0.0, in_dock(-8.0, 2.0, 0.0), fs())
    s.update(0.1, in_dock(P_X + 0.1, 0.1, 1.0), fs())
    assert s.update(0.2, in_dock(P_X + 0.1, 0.1, 0.05), fs()).phase == FINAL
    # Inside the area for 0.6 s, then the clock goes back 300 s: DOCKED 0.4 s later.
    inside = in_dock(0.0, 0.0, 0.0)
    assert run(s, 0.3, 0.6, inside, fs())[0] is None and s.phase == FINAL
    when, out = run(s, -299.1, 5.0, inside, fs())
    assert out.phase == DOCKED and when + 299.1 == pytest.approx(0.4, abs=0.15)
    # Misaligned before the commit line for 0.3 s, back 60 s: the fall-back 0.2 s later.
    s = started(cfg)
    s.update(0.0, in_dock(-8.0, 2.0, 0.0), fs())
    s.update(0.1, in_dock(P_X + 0.1, 0.1, 1.0), fs())
    assert s.update(0.2, in_dock(P_X + 0.1, 0.1, 0.05), fs()).phase == FINAL
    off = in_dock(-2.8, 0.9, 0.0)
    assert run(s, 0.3, 0.3, off, fs())[0] is None
    when, out = run(s, -59.5, 5.0, off, fs())
    assert out.phase == APPROACH and "misaligned" in out.reason and when + 59.5 == pytest.approx(0.2, abs=0.15)


@pytest.mark.parametrize("jump", [-400.0, 1e6])
def test_a_filter_hold_from_before_the_jump_counts_from_the_jump(jump):
    # The filter's hold_since is on the old time line: back, it lies in the future (the hold would
    # never time out until the clock caught up); ahead, far in the past (an instant re-search).
    s = started(SupervisorConfig(hold_abort_timeout=15.0), t=1000.0)
    boat = in_dock(-8.0, 3.0, 0.0)
    s.update(1000.0, boat, fs())
    assert s.phase == APPROACH
    held = fs(holding=True, hold_since=1001.0, hold_reason="stale: no estimate accepted for 3.0 s")
    assert run(s, 1000.1, 5.0, boat, held)[0] is None
    t1 = 1005.1 + jump
    when, out = run(s, t1, 40.0, boat, held)
    assert out.phase == SEARCH and "on hold" in out.reason, out.reason
    assert when - t1 == pytest.approx(15.0, abs=0.25)


def test_jitter_within_the_tolerances_is_no_jump():
    s = started(SupervisorConfig(search_timeout=10.0))
    boat = in_dock(-8.0, 0.0, 0.0)
    s.update(5.0, boat, fs(belief=None))
    s.update(5.0 - 0.5 * CLOCK_BACK_TOLERANCE, boat, fs(belief=None))  # the other thread's clock read
    assert s.update(10.5, boat, fs(belief=None)).phase == ABORTED  # 10.5 s since the start
    assert s.clock_jumps == 0 and s.last_clock_jump == ""
    s = started(SupervisorConfig(docking_timeout=300.0))
    s.update(1.0, boat, fs())
    assert s.update(0.9 * CLOCK_FORWARD_JUMP, boat, fs()).phase == ABORTED  # a long pause is time that passed
    assert s.clock_jumps == 0


def test_start_and_abort_after_a_jump_back_count_on_the_new_time_line():
    s = started(SupervisorConfig(search_timeout=10.0), t=900.0)
    s.update(900.0, in_dock(-8.0, 0.0, 0.0), fs(belief=None))
    assert s.abort(3.0, "operator")  # after the clock went back to 0
    assert s.start(4.0) and s.phase == SEARCH
    when, out = run(s, 4.0, 20.0, in_dock(-8.0, 0.0, 0.0), fs(belief=None))
    assert out.phase == ABORTED and when == pytest.approx(14.0, abs=0.25)
    assert s.clock_jumps == 1


# --- with the real filter: the clock going back makes it forget the belief -----------------------


def estimate(stamp, boat, rng):
    rel = relative_pose(boat, DOCK)
    rel = Pose2D.make(rel.x + rng.normal(0, 0.03), rel.y + rng.normal(0, 0.03), rel.yaw + rng.normal(0, 0.02))
    return DockEstimate(stamp, rel, boat.compose(rel), (0.03 ** 2, 0, 0, 0, 0.03 ** 2, 0, 0, 0, 0.02 ** 2))


def test_a_belief_forgotten_because_the_clock_went_back_searches_again_and_docks_on():
    rng = np.random.RandomState(4)
    f, s = DockFilter(), started(t=200.0)
    boat = in_dock(-8.0, 2.0, 0.0)
    phases = []

    def cycle(t, with_estimate=True):
        if with_estimate:
            f.update(t, estimate(t - 0.05, boat, rng))
        out = s.update(t, boat, f.state(t))
        sync_filter(s, f, t)
        phases.append(out.phase)
        return out

    for k in range(20):
        cycle(200.0 + 0.1 * k)
    assert s.phase == APPROACH and f.initialised
    # Simulated time restarts at 0 (a bag looping): the filter forgets the belief at its next estimate.
    out = cycle(0.0)
    assert f.state(0.0).clock_resets == 1 and not f.initialised
    assert out.phase == SEARCH and "clock went back" in out.reason, out.reason
    assert s.clock_jumps == 1
    for k in range(1, 20):
        cycle(0.1 * k)
    assert s.phase == APPROACH and ABORTED not in phases
    assert s.rule_counts["searches"] == 2
    # The boat reaches P: the phases go on on the new time line.
    boat = in_dock(P_X + 0.1, 0.1, 1.0)
    cycle(2.0)
    assert s.phase == ALIGN and math.isfinite(out.distance_error)
