"""DockingSupervisor: phases, goals, fall-backs, aborts and configuration, one cycle at a time."""

from __future__ import annotations

import math
import os
import re

import pytest
import yaml

from usv_docking.geometry import Pose2D
from usv_docking.pbvs import supervisor as sup_mod
from usv_docking.pbvs.dock_filter import (
    DockEstimate,
    DockFilter,
    FilterConfig,
    FilterState,
    PbvsConfigError,
    describe_config,
)
from usv_docking.pbvs.supervisor import (
    ABORTED,
    ALIGN,
    ALLOWED_TRANSITIONS,
    APPROACH,
    DOCKED,
    FINAL,
    IDLE,
    PHASE_NAMES,
    SEARCH,
    DockingSupervisor,
    GeometryConfig,
    NodeConfig,
    SupervisorConfig,
    load_pbvs_config,
)

pytestmark = pytest.mark.py38

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DOCK = Pose2D.make(5.0, -3.0, 0.7)
P_X = -3.25  # pre-dock point in D: opening (-0.75) minus predock_distance (2.5)


def fs(belief=DOCK, holding=False, hold_since=None, hold_reason="", rejections=0, frozen=False):
    """A FilterState as DockFilter.state() would give it."""
    return FilterState(
        t=0.0, mode="every_frame", initialised=belief is not None, belief=belief, covariance=None, frozen=frozen,
        holding=holding, hold_reason=hold_reason, hold_since=hold_since, last_accepted_t=0.0,
        consecutive_rejections=rejections, accepted=10, rejected=0, rejected_by_reason={}, ignored=0, pending=0,
        reinitialisations=0, last_reason="accepted (chi2 1.00)",
    )


def in_dock(x, y, yaw):
    return DOCK.compose(Pose2D.make(x, y, yaw))


def local(p: Pose2D) -> Pose2D:
    return DOCK.inverse().compose(p)


def started(config=None, t=0.0):
    s = DockingSupervisor(config)
    assert s.start(t)
    return s


def to_final(s, t=0.0):
    """Walk a supervisor SEARCH -> APPROACH -> ALIGN -> FINAL with the boat placed where each needs it."""
    assert s.update(t, in_dock(-8.0, 2.0, 0.0), fs()).phase == APPROACH
    assert s.update(t + 0.1, in_dock(P_X + 0.1, 0.1, 1.0), fs()).phase == ALIGN
    assert s.update(t + 0.2, in_dock(P_X + 0.1, 0.1, 0.05), fs()).phase == FINAL
    return t + 0.2


def test_phase_values_match_the_message():
    with open(os.path.join(ROOT, "msg", "DockingState.msg")) as f:
        values = dict((m.group(1), int(m.group(2))) for m in re.finditer(r"PHASE_(\w+)=(\d+)", f.read()))
    assert values == {name: getattr(sup_mod, name) for name in values}
    assert {v: k for k, v in values.items()} == PHASE_NAMES


def test_idle_commands_nothing_until_started():
    s = DockingSupervisor()
    out = s.update(0.0, in_dock(-5.0, 0.0, 0.0), fs())
    assert out.phase == IDLE and out.goal is None and math.isnan(out.distance_error)
    assert s.start(1.0)
    assert not s.start(1.5)  # already docking
    assert s.phase == SEARCH


def test_search_turns_in_place_until_the_filter_has_a_belief():
    s = started()
    boat = in_dock(-6.0, 1.0, 2.0)
    out = s.update(0.1, boat, fs(belief=None))
    assert out.phase == SEARCH
    assert (out.goal.x, out.goal.y) == pytest.approx((boat.x, boat.y))  # no translation
    assert out.heading_error == pytest.approx(0.5)
    assert out.distance_error == pytest.approx(0.0)
    quiet = started(SupervisorConfig(search_spin=False))
    assert quiet.update(0.1, boat, fs(belief=None)).goal is None


def test_approach_goal_is_the_predock_point_on_the_axis_facing_in():
    s = started()
    out = s.update(1.0, in_dock(-8.0, 3.0, 1.0), fs())
    assert out.phase == APPROACH and out.changed
    assert local(out.goal) == pytest.approx((P_X, 0.0, 0.0), abs=1e-9)
    assert out.goal.yaw == pytest.approx(DOCK.yaw)
    assert out.dock == DOCK
    assert out.dock_T_base == pytest.approx((-8.0, 3.0, 1.0))
    assert out.distance_error == pytest.approx(math.hypot(-8.0 - P_X, 3.0))
    assert out.heading_error == pytest.approx(-1.0)
    assert "approaching" in out.reason


def test_align_then_final_then_docked_with_goals():
    s = started()
    s.update(0.0, in_dock(-8.0, 0.0, 0.0), fs())
    out = s.update(0.1, in_dock(P_X + 0.3, 0.1, 1.4), fs())
    assert out.phase == ALIGN
    # Turn in place: the boat's own position, the dock's yaw.
    assert local(out.goal) == pytest.approx((P_X + 0.3, 0.1, 0.0), abs=1e-9)
    assert out.distance_error == pytest.approx(0.0, abs=1e-9) and out.heading_error == pytest.approx(-1.4)
    # Heading error 20 deg: still aligning.
    assert s.update(0.2, in_dock(P_X, 0.1, math.radians(20)), fs()).phase == ALIGN
    out = s.update(0.3, in_dock(P_X, 0.1, math.radians(5)), fs())
    assert out.phase == FINAL
    # The carrot: on the axis, 1 m ahead of the boat's projection onto it.
    assert local(out.goal) == pytest.approx((P_X + 1.0, 0.0, 0.0), abs=1e-9)
    out = s.update(0.4, in_dock(-0.5, 0.05, 0.0), fs())
    assert out.phase == FINAL
    inset = s.config.final_goal_inset
    # Saturated at the final goal; laterally half-way (0.5 m of the 1 m lookahead left) between the
    # boat's offset and the integral aim point (0.1/s * 0.05 m * 0.1 s across the axis).
    aim = -0.1 * 0.05 * 0.1
    assert local(out.goal) == pytest.approx((inset, 0.5 * 0.05 + 0.5 * aim, 0.0), abs=1e-9)
    # Inside, but DOCKED only after the dwell (1 s).
    assert s.update(1.0, in_dock(-0.1, 0.0, 0.02), fs()).phase == FINAL
    assert s.update(1.5, in_dock(-0.1, 0.0, 0.02), fs()).phase == FINAL
    out = s.update(2.01, in_dock(-0.1, 0.0, 0.02), fs())
    assert out.phase == DOCKED and "docked" in out.reason
    # DOCKED holds its goal further in, so a gust has room to push the hull back.
    hold = inset + s.config.docked_hold_inset
    # Further than the controller's arrival radius, inside which it stops: a hull DOCKED at the final
    # goal itself still creeps on (at 0.15 m it did not: NDPE seed 108 rested 1 cm astern of the area).
    with open(os.path.join(ROOT, "config", "controller.yaml")) as f:
        arrival = yaml.safe_load(f)["arrival_radius"]
    assert s.config.docked_hold_inset > arrival
    assert local(out.goal) == pytest.approx((hold, 0.0, 0.0), abs=1e-9)
    phases = [(tr.from_phase, tr.to_phase) for tr in s.transitions]
    assert phases == [(IDLE, SEARCH), (SEARCH, APPROACH), (APPROACH, ALIGN), (ALIGN, FINAL), (FINAL, DOCKED)]


def test_docked_needs_the_footprint_inside_and_the_heading():
    s = started()
    t = to_final(s)
    # Rear still 0.05 m outside the opening.
    for k in range(30):
        assert s.update(t + 0.1 * k, in_dock(-0.25, 0.0, 0.0), fs()).phase == FINAL
    # Inside, but 25 deg off.
    for k in range(30):
        assert s.update(t + 3 + 0.1 * k, in_dock(0.0, 0.0, math.radians(25)), fs()).phase == FINAL


def test_final_falls_back_to_approach_when_misaligned_before_the_commit_line():
    s = started()
    t = to_final(s)
    assert s.commit_x == pytest.approx(-1.25 - math.hypot(0.55, 0.39) - 0.1)
    off = in_dock(-2.9, 0.7, 0.0)  # drifted 0.7 m off the axis, still outside the commit line
    assert s.update(t + 0.1, off, fs()).phase == FINAL  # must last 0.5 s
    out = s.update(t + 0.7, off, fs())
    assert out.phase == APPROACH and "misaligned" in out.reason
    assert local(out.goal) == pytest.approx((P_X, 0.0, 0.0), abs=1e-9)
    # And it can come back in.
    assert s.update(t + 1.0, in_dock(P_X, 0.0, 0.0), fs()).phase == ALIGN
    assert s.update(t + 1.1, in_dock(P_X, 0.0, 0.0), fs()).phase == FINAL


def test_past_the_commit_line_a_drift_is_steered_out_but_a_boat_carried_beside_the_dock_backs_out():
    s = started()
    t = to_final(s)
    for k in range(20):  # 0.6 m off the axis past the commit line: no room to turn, the guidance steers
        out = s.update(t + 0.1 * (k + 1), in_dock(-1.6, 0.6, 0.0), fs())
        assert out.state == "TRACK" and "committed" in out.reason
    # A cross-current carrying the hull sideways out past an arm (walls that are not solid): it does not
    # go on reporting FINAL and steering for the mouth; it backs out astern first.
    t += 2.1
    out = s.update(t, in_dock(-1.4, 1.3, 0.0), fs())
    assert out.state == "TRACK"  # must last final_misalign_time
    out = s.update(t + 0.6, in_dock(-1.4, 1.3, 0.0), fs())
    assert out.phase == FINAL and out.state == "BACK_OUT" and "beside the dock" in out.reason
    # Astern along its own heading, inside the arrival radius.
    assert local(out.goal) == pytest.approx((-1.4 - s.config.backout_distance, 1.3, 0.0), abs=1e-9)
    out = s.update(t + 5.0, in_dock(s.commit_x - 0.01, 1.3, 0.0), fs())
    assert out.phase == APPROACH and local(out.goal) == pytest.approx((P_X, 0.0, 0.0), abs=1e-9)
    assert s.rule_counts["back_outs"] == 1 and s.rule_counts["reapproaches"] == 1


def test_final_holds_still_while_estimates_are_rejected():
    s = started()
    t = to_final(s)
    boat = in_dock(-2.0, 0.1, 0.0)
    out = s.update(t + 0.1, boat, fs(rejections=3))
    assert out.phase == FINAL and out.state == "HOLD" and out.changed
    assert out.goal == boat and out.distance_error == pytest.approx(0.0)
    out = s.update(t + 0.2, boat, fs(rejections=4))
    assert out.state == "HOLD" and out.goal == boat
    out = s.update(t + 0.3, boat, fs(rejections=0))
    # Steering again: the carrot 1 m ahead on the axis.
    assert out.state == "TRACK"
    assert local(out.goal) == pytest.approx((-1.0, 0.0, 0.0), abs=1e-9)
    assert s.rule_counts["holds"] == 1


def test_align_falls_back_when_the_boat_drifts_away_from_the_predock_point():
    s = started()
    s.update(0.0, in_dock(-8.0, 0.0, 0.0), fs())
    assert s.update(0.1, in_dock(P_X, 0.2, 1.5), fs()).phase == ALIGN
    out = s.update(0.2, in_dock(P_X - 1.1, 0.2, 1.5), fs())
    assert out.phase == APPROACH and "drifted" in out.reason


def test_abort_mid_approach():
    s = started()
    s.update(0.0, in_dock(-8.0, 2.0, 0.5), fs())
    assert s.phase == APPROACH
    assert s.abort(3.0, "abort service called")
    out = s.update(3.1, in_dock(-7.0, 2.0, 0.5), fs())
    assert out.phase == ABORTED and out.goal is None
    assert out.reason == "aborted: abort service called"
    assert not s.abort(3.2, "again")  # already aborted
    assert s.update(10.0, in_dock(-7.0, 2.0, 0.5), fs()).phase == ABORTED
    assert s.start(11.0) and s.phase == SEARCH  # ABORTED -> SEARCH on start


def test_aborts_when_the_filter_holds_too_long():
    s = started(SupervisorConfig(hold_research_max=0))
    s.update(0.0, in_dock(-8.0, 2.0, 0.5), fs())
    held = fs(holding=True, hold_since=1.0, hold_reason="stale: no estimate accepted for 3.0 s")
    assert s.update(15.9, in_dock(-7.0, 2.0, 0.5), held).phase == APPROACH
    out = s.update(16.1, in_dock(-7.0, 2.0, 0.5), held)
    assert out.phase == ABORTED and "on hold for 15.1 s" in out.reason and "stale" in out.reason
    assert not s.take_reset_request()


def test_a_long_hold_forgets_the_belief_and_searches_again_then_aborts():
    # Three of eight NDPE failures in one bench run were this abort, with the boat turned away from
    # the dock: forgetting the belief and turning in place finds it again.
    s = started(SupervisorConfig(hold_research_max=2))
    boat = in_dock(-7.0, 2.0, 0.5)
    s.update(0.0, boat, fs())
    held = fs(holding=True, hold_since=1.0, hold_reason="stale: no estimate accepted for 3.0 s")
    out = s.update(16.1, boat, held)
    assert out.phase == SEARCH and "searching again (1 of 2)" in out.reason and "stale" in out.reason
    # Until the caller has reset the filter, the old belief does not count: still searching, spinning.
    out = s.update(16.2, boat, fs())
    assert out.phase == SEARCH and out.goal.yaw == pytest.approx(boat.yaw + s.config.search_yaw_step)
    assert s.take_reset_request() and not s.take_reset_request()
    assert s.update(16.3, boat, fs(belief=None)).phase == SEARCH  # the caller forgot it
    assert s.update(17.0, boat, fs()).phase == APPROACH  # a new belief: approaching again
    # In ALIGN too (the second and last re-search), then ABORTED.
    s.update(18.0, in_dock(P_X, 0.1, 1.0), fs())
    assert s.phase == ALIGN
    assert s.update(34.1, in_dock(P_X, 0.1, 1.0), fs(holding=True, hold_since=19.0)).phase == SEARCH
    assert s.take_reset_request()
    s.update(35.0, boat, fs())
    out = s.update(51.0, boat, fs(holding=True, hold_since=35.5, hold_reason="jump"))
    assert out.phase == ABORTED and "on hold" in out.reason
    assert s.rule_counts["searches"] == 3  # the first search and the two re-searches
    # start() begins a fresh count.
    assert s.start(60.0) and s.update(60.1, boat, fs()).phase == APPROACH
    assert s.rule_counts == {"back_outs": 0, "holds": 0, "pushes": 0, "reapproaches": 0, "searches": 1}
    assert s.update(76.0, boat, fs(holding=True, hold_since=60.5)).phase == SEARCH


def test_a_long_hold_past_the_commit_line_aborts():
    s = started()
    t = to_final(s)
    s.update(t + 0.1, in_dock(-1.8, 0.0, 0.0), fs())  # past the commit line (frozen normally; not here)
    out = s.update(t + 20.0, in_dock(-1.8, 0.0, 0.0), fs(holding=True, hold_since=t + 1.0))
    assert out.phase == ABORTED and not s.take_reset_request()


def test_align_turns_the_short_way_and_reapproaches_when_aligned_off_the_axis():
    s = started()
    s.update(0.0, in_dock(-8.0, 0.0, 0.0), fs())
    # Coasted 0.3 m past P, heading 100 deg off: the goal is where the boat is, so the controller
    # turns in place instead of turning round toward P behind it.
    out = s.update(0.1, in_dock(P_X + 0.3, -0.1, math.radians(100)), fs())
    assert out.phase == ALIGN and out.distance_error == pytest.approx(0.0, abs=1e-9)
    assert out.heading_error == pytest.approx(math.radians(-100))
    out = s.update(0.2, in_dock(P_X + 0.35, -0.2, math.radians(40)), fs())
    assert out.phase == ALIGN and local(out.goal) == pytest.approx((P_X + 0.35, -0.2, 0.0), abs=1e-9)
    # The wind drifted it 0.45 m off the axis while it turned: aligned, but back to P.
    out = s.update(0.3, in_dock(P_X + 0.2, -0.45, math.radians(5)), fs())
    assert out.phase == APPROACH and "off the axis" in out.reason
    assert local(out.goal) == pytest.approx((P_X, 0.0, 0.0), abs=1e-9)


def test_search_and_docking_timeouts_and_lost_belief():
    s = started(SupervisorConfig(search_timeout=10.0))
    assert s.update(9.0, in_dock(-8.0, 0.0, 0.0), fs(belief=None)).phase == SEARCH
    out = s.update(10.5, in_dock(-8.0, 0.0, 0.0), fs(belief=None))
    assert out.phase == ABORTED and "no dock found" in out.reason
    s = started(SupervisorConfig(docking_timeout=60.0))
    s.update(1.0, in_dock(-8.0, 0.0, 0.0), fs())
    out = s.update(61.0, in_dock(-8.0, 0.0, 0.0), fs())
    assert out.phase == ABORTED and "within 60 s" in out.reason
    s = started()
    s.update(1.0, in_dock(-8.0, 0.0, 0.0), fs())
    out = s.update(2.0, in_dock(-8.0, 0.0, 0.0), fs(belief=None))
    assert out.phase == ABORTED and "belief lost" in out.reason


def test_missing_odometry_keeps_phase_and_goal():
    s = started()
    goal = s.update(0.0, in_dock(-8.0, 0.0, 0.0), fs()).goal
    out = s.update(0.1, None, fs())
    assert out.phase == APPROACH and out.goal == goal and "no odometry" in out.reason
    assert math.isnan(out.distance_error)


def test_docked_restarts_into_search():
    s = started()
    t = to_final(s)
    for k in range(12):
        s.update(t + 0.1 * k + 0.1, in_dock(-0.1, 0.0, 0.0), fs())
    assert s.phase == DOCKED
    assert s.start(t + 5.0) and s.phase == SEARCH


def test_the_table_is_the_only_way_between_states():
    forward = [(SEARCH, APPROACH), (APPROACH, ALIGN), (ALIGN, FINAL), (FINAL, DOCKED)]
    assert set(forward) <= ALLOWED_TRANSITIONS
    assert (DOCKED, FINAL) not in ALLOWED_TRANSITIONS and (SEARCH, FINAL) not in ALLOWED_TRANSITIONS
    for row in sup_mod.TABLE:  # every row names states that exist and a guard that is implemented
        assert row.target in sup_mod.STATES and set(row.sources) <= set(sup_mod.STATES)
        assert callable(getattr(DockingSupervisor, "_when_" + row.guard))
    # Every state but the three resting ones can be left by a row; the resting ones only by start/abort.
    left = {src for row in sup_mod.TABLE for src in row.sources}
    assert left == set(sup_mod.STATES) - {"IDLE", "DOCKED", "ABORTED"}
    s = started()
    t = to_final(s)
    with pytest.raises(sup_mod.SupervisorError):
        s._goto(t, "IDLE", "not a transition")


def test_docs_draw_the_table_the_code_runs():
    with open(os.path.join(ROOT, "docs", "pbvs.md")) as f:
        docs = f.read()
    assert sup_mod.table_markdown() in docs


def test_supervisor_configuration_is_checked():
    with pytest.raises(PbvsConfigError, match="commit line"):
        DockingSupervisor(SupervisorConfig(predock_distance=0.5))
    with pytest.raises(PbvsConfigError, match="realign_radius"):
        DockingSupervisor(SupervisorConfig(realign_radius=0.3))
    with pytest.raises(PbvsConfigError, match="does not fit"):
        GeometryConfig(hull_width=1.6)
    with pytest.raises(PbvsConfigError, match="unknown parameter supervisor/predock_distanse"):
        DockingSupervisor.from_params({"predock_distanse": 3.0})
    with pytest.raises(PbvsConfigError, match="search_spin must be true or false"):
        DockingSupervisor.from_params({"search_spin": 1})
    s = DockingSupervisor.from_params({"predock_distance": 3.0}, {"hull_length": 1.0})
    assert s.predock_x == pytest.approx(-3.75) and s.geometry.hull.length == 1.0


def test_yaml_is_in_step_with_the_code():
    with open(os.path.join(ROOT, "config", "pbvs.yaml")) as f:
        params = yaml.safe_load(f)
    cfg = load_pbvs_config(params)
    for section, cls in (("filter", FilterConfig), ("supervisor", SupervisorConfig), ("geometry", GeometryConfig),
                         ("node", NodeConfig)):
        names = [name for name, _, _, _ in describe_config(cls)]
        assert sorted(params[section]) == sorted(names), section
        for name, default, _, _ in describe_config(cls):
            assert getattr(getattr(cfg, section), name) == pytest.approx(default), "%s/%s" % (section, name)
    # Every value in the file carries a comment with its unit or meaning.
    with open(os.path.join(ROOT, "config", "pbvs.yaml")) as f:
        for line in f:
            if re.match(r"^\s+\w+:\s*[-\d.]", line):
                assert "#" in line, line
    with pytest.raises(PbvsConfigError, match="unknown parameter section"):
        load_pbvs_config({"filtre": {}})
    assert load_pbvs_config({}).filter == FilterConfig()
    assert load_pbvs_config({"use_sim_time": True}).node == NodeConfig()  # stray scalars are the node's business


def test_final_integral_line_of_sight_counters_a_steady_cross_track_error():
    s = started()
    t = to_final(s)
    # Held 0.2 m off the axis, 3 m out (a crosswind): the carrot moves to the other side.
    ys = []
    for k in range(1, 101):
        out = s.update(t + 0.1 * k, in_dock(-3.0, 0.2, 0.0), fs())
        assert out.phase == FINAL
        ys.append(local(out.goal)[1])
    assert ys[0] < 0.0 and all(b < a for a, b in zip(ys, ys[1:]))
    assert ys[-1] == pytest.approx(-0.1 * 0.2 * 10.0, abs=1e-6)  # ki * y * 10 s
    for k in range(101, 400):
        out = s.update(t + 0.1 * k, in_dock(-3.0, 0.2, 0.0), fs())
    assert local(out.goal)[1] == pytest.approx(-s.config.final_cross_track_max)  # bounded
    # Close in, the pursuit angle stays that of the lookahead: no steepening into the blocks.
    near = s.update(t + 40.1, in_dock(-0.3, 0.2, 0.0), fs())
    gx, gy, _ = local(near.goal)
    far_angle = math.atan2(-s.config.final_cross_track_max - 0.2, s.config.final_lookahead)
    assert math.atan2(gy - 0.2, gx + 0.3) == pytest.approx(far_angle, abs=0.05)


def test_docked_goal_keeps_the_boats_lateral_offset():
    s = started()
    t = to_final(s)
    for k in range(12):
        out = s.update(t + 0.1 * k + 0.1, in_dock(-0.1, 0.15, 0.0), fs())
    assert s.phase == DOCKED
    hold = s.config.final_goal_inset + s.config.docked_hold_inset
    assert local(out.goal) == pytest.approx((hold, 0.15, 0.0), abs=1e-9)


def test_belief_freezes_in_the_last_metres_of_final_and_thaws_outside():
    s = started()
    t = to_final(s)
    assert s.phase == FINAL
    s.update(t + 0.1, in_dock(-3.0, 0.0, 0.0), fs())
    assert not s.freeze_belief  # 3 m out: still servoing on estimates
    s.update(t + 0.2, in_dock(-2.4, 0.0, 0.0), fs())
    assert s.freeze_belief and s.config.final_freeze_distance == pytest.approx(2.5)
    s.update(t + 0.3, in_dock(-2.6, 0.0, 0.0), fs())
    assert s.freeze_belief  # stays frozen while in FINAL (the frozen belief does not move)
    s.abort(t + 0.4, "test")
    s.update(t + 0.5, in_dock(-2.6, 0.0, 0.0), fs())
    assert not s.freeze_belief


def test_rejections_left_over_from_before_the_freeze_do_not_pause_the_frozen_final_approach():
    # A trial sat 70 s paused in FINAL: 5 rejections counted just before the freeze, and a frozen
    # filter ignores every estimate, so the count never went back to 0. The real filter here.
    def filter_estimate(t, offset=(0.0, 0.0, 0.0)):  # the dock seen from 4 m out, exactly
        boat = DOCK.compose(Pose2D.make(-4.0, 0.0, 0.0))
        rel = boat.inverse().compose(Pose2D.make(DOCK.x + offset[0], DOCK.y + offset[1], DOCK.yaw))
        return DockEstimate(t, rel, boat.compose(rel), (0.0025, 0, 0, 0, 0.0025, 0, 0, 0, 0.0003))

    f = DockFilter()
    for k in range(3):
        f.update(0.1 * k, filter_estimate(0.1 * k))
    for k in range(3, 8):  # 5 estimates 1 m off: rejected
        assert not f.update(0.1 * k, filter_estimate(0.1 * k, offset=(1.0, 0.0, 0.0))).accepted
    s = started()
    t = to_final(s)
    out = s.update(t + 0.1, in_dock(-2.0, 0.0, 0.0), f.state(0.8))
    assert out.state == "HOLD"  # not frozen yet: the estimates disagree with the belief
    f.set_frozen(True, 0.9)
    out = s.update(t + 0.2, in_dock(-2.0, 0.0, 0.0), f.state(0.9))
    assert out.state == "TRACK" and local(out.goal)[0] > -2.0
    for k in range(12):  # and DOCKED holds its goal, not the boat's pose
        out = s.update(t + 0.3 + 0.1 * k, in_dock(-0.1, 0.1, 0.0), f.state(1.0 + 0.1 * k))
    assert out.phase == DOCKED
    hold = s.config.final_goal_inset + s.config.docked_hold_inset
    assert local(out.goal) == pytest.approx((hold, 0.1, 0.0), abs=1e-9)


def stall(s, t0, boat, seconds, step=0.1):
    """Hold the boat still for ``seconds``; the Outputs."""
    return [s.update(t0 + step * k, boat, fs()) for k in range(int(round(seconds / step)) + 1)]


def test_a_stall_past_the_commit_line_backs_out_and_approaches_again_without_moving_the_belief():
    s = started()
    t = to_final(s)
    boat = in_dock(-1.0, 0.3, 0.1)  # wedged at the mouth: no progress, 1 m to go
    outs = stall(s, t + 0.1, boat, 2.5)
    assert all(o.state == "TRACK" for o in outs)  # under stall_time (3 s)
    outs = stall(s, t + 2.7, boat, 1.0)
    backing = [o for o in outs if o.state == "BACK_OUT"]
    assert backing and "wedged" in backing[0].reason
    # Backing out: astern along the boat's heading; the belief the goals are built on is the filter's.
    assert all(o.dock == DOCK for o in outs)
    assert local(backing[0].goal) == pytest.approx(
        local(boat.compose(Pose2D(-s.config.backout_distance, 0.0, 0.0))), abs=1e-9)
    out = s.update(t + 10.0, in_dock(s.commit_x - 0.05, 0.3, 0.1), fs())
    assert out.phase == APPROACH and s.rule_counts["back_outs"] == 1


def test_a_stall_near_the_goal_pushes_then_tracks_again():
    s = started()
    t = to_final(s)
    boat = in_dock(-0.45, 0.1, 0.0)  # 0.45 m to go, held up (a creep against the current)
    outs = stall(s, t + 0.1, boat, 3.5)
    pushing = [o for o in outs if o.state == "PUSH"]
    assert pushing and "pushing" in pushing[0].reason and s.rule_counts["pushes"] == 1
    # Straight on along the axis from where it is, far enough ahead for real thrust.
    assert local(pushing[0].goal) == pytest.approx((-0.45 + s.config.push_distance, 0.1, 0.0), abs=1e-9)
    assert all(o.dock == DOCK for o in outs)  # the belief is never moved
    t1 = s.transitions[-1].t
    out = s.update(t1 + 0.5, in_dock(-0.40, 0.1, 0.0), fs())  # moving again
    assert out.state == "TRACK"
    outs = stall(s, t1 + 0.6, in_dock(-0.40, 0.1, 0.0), 3.5)  # held again: another push ...
    assert outs[-1].state == "PUSH"
    t2 = s.transitions[-1].t
    out = s.update(t2 + s.config.push_time + 0.1, in_dock(-0.40, 0.1, 0.0), fs())
    assert out.state == "TRACK" and "no progress" in out.reason  # ... that gives way after push_time


def test_no_stall_before_the_commit_line_or_while_moving_in():
    s = started()
    t = to_final(s)
    assert all(o.state == "TRACK" for o in stall(s, t + 0.1, in_dock(-2.9, 0.0, 0.0), 10.0))  # outside
    for k in range(100):  # 2 cm per 0.1 s: 0.2 m/s in along the axis, 0.6 m in 3 s
        assert s.update(t + 10.3 + 0.1 * k, in_dock(-1.9 + 0.02 * k, 0.0, 0.0), fs()).state != "BACK_OUT"


def test_a_back_out_that_gets_nowhere_approaches_again_after_its_timeout():
    s = started()
    t = to_final(s)
    boat = in_dock(-1.0, 0.3, 0.1)
    stall(s, t + 0.1, boat, 3.5)
    assert s.state == "BACK_OUT"
    t_back = s.transitions[-1].t
    assert s.update(t_back + s.config.backout_timeout - 0.1, boat, fs()).state == "BACK_OUT"
    out = s.update(t_back + s.config.backout_timeout + 0.1, boat, fs())
    assert out.phase == APPROACH and "not done" in out.reason


# --------------------------------------------------------------------- implausible boat poses


IMPLAUSIBLE_POSES = [
    Pose2D(1e308, 0.0, 0.0),
    Pose2D(1.7e308, 1e308, 0.0),  # composed with the dock, overflowed to inf and raised
    Pose2D(-1e308, 1.7e308, 1e308),
    Pose2D(0.0, 2e4, 0.0),
    Pose2D(float("nan"), 0.0, 0.0),
    Pose2D(0.0, 0.0, float("inf")),
]


def docked(s, t):
    """Walk a started supervisor into DOCKED (as test_the_full_sequence does)."""
    t = to_final(s, t)
    for _k in range(25):
        t += 0.1
        s.update(t, in_dock(-0.1, 0.0, 0.02), fs())
    assert s.phase == DOCKED
    return t


@pytest.mark.parametrize("pose", IMPLAUSIBLE_POSES)
@pytest.mark.parametrize("walk", ["search", "search_with_belief", "approach", "final", "docked"])
def test_an_implausible_boat_pose_is_refused_with_no_goal(pose, walk):
    s = started()
    t = 0.0
    belief = None if walk == "search" else DOCK
    if walk == "approach":
        s.update(t, in_dock(-8.0, 2.0, 0.0), fs())
    elif walk == "final":
        t = to_final(s)
    elif walk == "docked":
        t = docked(s, t)
    phase = s.phase
    for _k in range(3):
        t += 0.1
        out = s.update(t, pose, fs(belief=belief))
        assert out.phase == phase and out.goal is None and out.dock_T_base is None
        assert math.isnan(out.distance_error) and math.isnan(out.heading_error)
        assert "implausible" in out.reason
    assert s.refused_poses == 3
    # A good pose again: the supervisor goes on from where it was.
    t += 0.1
    out = s.update(t, in_dock(-8.0, 2.0, 0.0) if walk != "docked" else in_dock(-0.1, 0.0, 0.02), fs(belief=belief))
    assert out.goal is not None and s.refused_poses == 3


def test_an_implausible_belief_is_no_belief():
    s = started()
    s.update(0.0, in_dock(-8.0, 2.0, 0.0), fs())
    assert s.phase == APPROACH
    out = s.update(0.1, in_dock(-8.0, 2.0, 0.0), fs(belief=Pose2D(1e308, 0.0, 0.0)))
    assert out.phase == ABORTED and out.goal is None  # as with a lost belief, not a raise
