"""A Dock action goal through the supervisor's cycles (usv_docking.pbvs.dock_goal) and the filter
mode a goal asks for (PbvsCore.set_filter_mode)."""

from __future__ import annotations

import math

import pytest

from usv_docking.geometry import Pose2D
from usv_docking.pbvs.core import PbvsCore
from usv_docking.pbvs.dock_filter import DockEstimate, PbvsConfigError
from usv_docking.pbvs.dock_goal import (
    DEFAULT,
    EVERY_FRAME,
    FIRST_FRAME,
    OUTCOME_ABORTED,
    OUTCOME_DOCKED,
    OUTCOME_PREEMPTED,
    OUTCOME_TIMEOUT,
    DockRun,
    filter_mode,
)
from usv_docking.pbvs.supervisor import ABORTED, APPROACH, DOCKED, FINAL, SEARCH, Output

pytestmark = pytest.mark.py38


def out(phase, reason="", dist=1.0, heading=0.1):
    return Output(phase, None, reason, dist, heading)


def test_goal_modes_map_to_the_filter_modes():
    assert filter_mode(FIRST_FRAME, "every_frame") == "first_estimate"
    assert filter_mode(EVERY_FRAME, "first_estimate") == "every_frame"
    assert filter_mode(DEFAULT, "first_estimate") == "first_estimate"
    with pytest.raises(PbvsConfigError):
        filter_mode(7, "every_frame")


def test_a_run_succeeds_at_docked_with_the_final_errors_and_keeps_the_phases_seen():
    run = DockRun(0.0)
    for i, phase in enumerate((SEARCH, SEARCH, APPROACH, FINAL)):
        assert run.step(0.1 * (i + 1), out(phase)) is None
    v = run.step(0.5, out(DOCKED, "docked: inside", 0.05, -0.02))
    assert v.outcome == OUTCOME_DOCKED and v.succeeded
    assert (v.distance_error, v.heading_error) == (0.05, -0.02) and v.reason.startswith("docked")
    assert run.phases == [SEARCH, APPROACH, FINAL, DOCKED]


def test_a_run_aborts_with_the_supervisors_reason():
    run = DockRun(0.0, note="dock hint not used yet")
    run.step(0.1, out(SEARCH))
    v = run.step(0.2, out(ABORTED, "aborted: no dock found"))
    assert v.outcome == OUTCOME_ABORTED and not v.succeeded
    assert "no dock found" in v.reason and "hint" in v.reason


def test_the_goals_timeout_counts_cycles_across_clock_jumps():
    run = DockRun(50.0, timeout=5.0)
    assert run.step(10000.0, out(APPROACH)) is None  # a jump ahead: one bounded step
    assert run.step(1.0, out(APPROACH)) is None  # a jump back: nothing
    t, v = 1.0, None
    while v is None and t < 20.0:
        t += 0.1
        v = run.step(t, out(APPROACH))
    assert v is not None and v.outcome == OUTCOME_TIMEOUT and not v.succeeded
    assert 5.0 < run.elapsed < 5.3
    # No timeout: it runs on.
    run = DockRun(0.0, timeout=0.0)
    assert all(run.step(float(k), out(APPROACH)) is None for k in range(1, 2000))


def test_a_preempted_run_reports_the_last_errors():
    run = DockRun(0.0)
    assert math.isnan(run.preempted("cancelled").distance_error)
    run.step(0.1, out(APPROACH, dist=3.0, heading=0.4))
    v = run.preempted("cancelled")
    assert v.outcome == OUTCOME_PREEMPTED and not v.succeeded and v.distance_error == 3.0


def estimate(t, x=4.0):
    cov = tuple(float(v) for v in (0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.001))
    return DockEstimate(stamp=t, relative=Pose2D(x, 0.0, 0.0), world=Pose2D(x, 0.0, 0.0), covariance=cov)


def test_set_filter_mode_rebuilds_the_filter_in_that_mode_only_when_not_docking():
    core = PbvsCore()
    assert core.filter.config.mode == "every_frame"
    assert not core.set_filter_mode("every_frame")
    old = core.filter
    assert core.set_filter_mode("first_estimate")
    assert core.filter is not old and core.config.filter.mode == "first_estimate"
    assert core.config.filter.init_count == old.config.init_count  # the rest kept
    core.start(0.0)
    with pytest.raises(RuntimeError):
        core.set_filter_mode("every_frame")  # docking: no change under its feet
    with pytest.raises(PbvsConfigError):
        PbvsCore().set_filter_mode("last_frame")
    # The mode is the filter's behaviour: in first_estimate the belief is frozen once initialised.
    t = 0.0
    for _ in range(core.config.filter.init_count + 2):
        t += 0.2
        core.on_estimate(t, estimate(t))
    assert core.filter.initialised
    before = core.filter.belief
    r = core.on_estimate(t + 0.2, estimate(t + 0.2, x=4.3))
    assert r.outcome == "ignored" and core.filter.belief == before


def test_a_hint_starts_the_approach_toward_it_before_any_estimate():
    core = PbvsCore()
    hint = Pose2D.make(12.0, -4.0, 0.5)
    boat = Pose2D.make(0.0, 0.0, 0.0)  # 12.6 m out: beyond the estimator's range
    assert core.start(0.0, hint)
    cycle = core.cycle(0.1, boat)
    assert cycle.output.phase == APPROACH
    predock = hint.compose(Pose2D(core.supervisor.predock_x, 0.0, 0.0))
    assert cycle.output.goal == pytest.approx(predock)
    # Without a hint the same start searches.
    plain = PbvsCore()
    assert plain.start(0.0) and plain.cycle(0.1, boat).output.phase == SEARCH
