"""Undocking (usv_docking.pbvs.undock): the goal along the dock axis, the reached test, the ends;
and the plan driven through the real controller against the simulator's dynamics and solid walls."""

from __future__ import annotations

import math

import pytest

from usv_docking.control.cascade import BodyTwist, CascadeController, ControlInputs, Mode, StampedGoal
from usv_docking.geometry import Pose2D, wrap_angle
from usv_docking.loop.closed_loop import SimPlant, build_simulation, load_stack_configs
from usv_docking.pbvs.core import goal_in_base
from usv_docking.pbvs.dock_filter import PbvsConfigError
from usv_docking.pbvs.success import turning_radius
from usv_docking.pbvs.supervisor import (
    ABORTED,
    APPROACH,
    DOCKED,
    FINAL,
    IDLE,
    SEARCH,
    DockingSupervisor,
)
from usv_docking.pbvs.undock import (
    ABORTED_OUTCOME,
    PREEMPTED,
    TIMEOUT,
    UNDOCKED,
    UndockConfig,
    Undocker,
    load_undock_config,
    undock_refusal,
)

pytestmark = pytest.mark.py38

DOCK = Pose2D(3.0, -2.0, 0.7)  # the belief W_T_D: anywhere, turned


def in_d(x, y, yaw=0.0):
    """A boat pose given in D, as W_T_B."""
    return DOCK.compose(Pose2D(x, y, yaw))


def undocker(t0=0.0, timeout=0.0, config=None):
    return Undocker.for_supervisor(DockingSupervisor(), t0, timeout, config)


def test_the_plan_uses_the_supervisors_predock_point_radius_and_commit_line():
    sup = DockingSupervisor()
    u = Undocker.for_supervisor(sup, 0.0)
    assert u.predock_x == sup.predock_x and u.commit_x == sup.commit_x
    assert u.predock_radius == sup.config.predock_radius
    # The commit line: a hull turning in place outside it clears the dock's mouth.
    assert sup.commit_x + turning_radius(sup.geometry.hull) < sup.geometry.dock.mouth_x


def test_inside_the_dock_the_goal_is_a_carrot_just_astern_on_the_docks_heading():
    u = undocker()
    for y, yaw in ((0.0, 0.0), (0.2, 0.1), (-0.25, -0.2)):
        boat = in_d(0.1, y, yaw)
        st = u.step(0.1, boat, DOCK)
        assert st.outcome is None and st.stage == "astern"
        g = goal_in_base(boat, st.goal)
        # Within the controller's arrival radius (0.2 m), so it holds and creeps astern onto it,
        # never turning toward it inside the dock.
        assert math.hypot(g.x, g.y) < 0.2
        assert g.x < 0.0
        # The goal keeps the dock's heading and the boat's own offset from the axis.
        assert abs(wrap_angle(st.goal.yaw - DOCK.yaw)) < 1e-9
        gd = DOCK.inverse().compose(st.goal)
        assert gd.y == pytest.approx(y) and gd.x < 0.1
        assert st.distance == pytest.approx(0.1 - u.predock_x, abs=0.3)


def test_past_the_commit_line_the_goal_is_the_predock_point_and_it_stays_so():
    u = undocker()
    u.step(0.0, in_d(0.0, 0.0), DOCK)
    st = u.step(1.0, in_d(u.commit_x - 0.05, 0.1, 0.2), DOCK)
    assert st.stage == "to_predock"
    p = DOCK.compose(Pose2D(u.predock_x, 0.0, 0.0))
    assert (st.goal.x, st.goal.y) == pytest.approx((p.x, p.y))
    assert abs(wrap_angle(st.goal.yaw - DOCK.yaw)) < 1e-9
    # Drifting back inside the line while turning does not make it back astern again.
    st = u.step(2.0, in_d(u.commit_x + 0.1, 0.1, 2.0), DOCK)
    assert st.stage == "to_predock" and (st.goal.x, st.goal.y) == pytest.approx((p.x, p.y))


def test_within_the_predock_radius_it_is_undocked_and_commands_nothing_more():
    u = undocker()
    r = u.predock_radius
    st = u.step(0.0, in_d(u.predock_x + 0.9 * r, 0.0), DOCK)
    assert st.outcome == UNDOCKED and st.goal is None and st.distance < r
    assert u.finished and u.step(1.0, in_d(0.0, 0.0), DOCK).goal is None  # ended for good
    v = undocker()
    assert v.step(0.0, in_d(u.predock_x, 1.1 * r), DOCK).outcome is None  # beside P, outside the radius


def test_a_lost_belief_aborts_and_no_odometry_holds_without_a_goal():
    u = undocker()
    st = u.step(0.0, None, DOCK)
    assert st.outcome is None and st.goal is None
    assert u.step(0.1, in_d(0.0, 0.0), DOCK).goal is not None
    st = u.step(0.2, in_d(-0.1, 0.0), None)
    assert st.outcome == ABORTED_OUTCOME and st.goal is None and "belief" in st.reason


def test_the_timeout_counts_steps_so_a_clock_jump_neither_ends_nor_stalls_it():
    u = undocker(t0=100.0, timeout=10.0)
    boat = in_d(0.0, 0.0)
    assert u.step(105.0, boat, DOCK).outcome is None
    assert u.step(5000.0, boat, DOCK).outcome is None  # a jump ahead counts as one bounded step
    assert u.step(3.0, boat, DOCK).outcome is None  # a jump back counts nothing
    t = 3.0
    while not u.finished and t < 30.0:
        t += 0.1
        u.step(t, boat, DOCK)
    assert u.outcome == TIMEOUT and 10.0 < u.elapsed < 10.5
    # Without the goal's own timeout, the configured one.
    assert undocker(config=UndockConfig(timeout=7.0)).timeout == 7.0


def test_behind_the_dock_it_refuses_to_back_across_it():
    u = undocker()
    st = u.step(0.0, in_d(2.0, 0.0), DOCK)
    assert st.outcome == ABORTED_OUTCOME and st.goal is None
    # Beside the dock it backs out along the axis (it never turns there).
    assert undocker().step(0.0, in_d(0.5, 2.5), DOCK).stage == "astern"


def test_stop_ends_it_with_the_callers_outcome():
    u = undocker()
    u.step(0.0, in_d(0.0, 0.0), DOCK)
    st = u.stop(PREEMPTED, "cancelled")
    assert st.outcome == PREEMPTED and st.goal is None and u.step(1.0, in_d(0.0, 0.0), DOCK).goal is None
    assert u.stop(UNDOCKED, "late").outcome == PREEMPTED  # the first end stands


def test_undock_refused_while_docking_or_without_a_belief():
    for phase in (IDLE, DOCKED, ABORTED):
        assert undock_refusal(phase, DOCK) is None
        assert undock_refusal(phase, None)
    for phase in (SEARCH, APPROACH, FINAL):
        assert undock_refusal(phase, DOCK)


def test_undock_config_is_validated():
    assert load_undock_config(None) == UndockConfig()
    assert load_undock_config({"astern_step": 0.1}).astern_step == 0.1
    for bad in ({"astern_step": 0.0}, {"timeout": -1.0}, {"astern": 0.1}):
        with pytest.raises(PbvsConfigError):
            load_undock_config(bad)


# --------------------------------------------------------------------------- the plan through the controller


def drive_undock(seed, start=(0.0, 0.0, 0.0), t_max=150.0):
    """The boat docked in the simulator (solid walls, the world's wind), the undock plan at 10 Hz
    on the true dock in the VIO frame, the real cascade at 50 Hz; a trace of the true boat in D."""
    pbvs_cfg, ctrl_cfg = load_stack_configs()
    sim = build_simulation({"seed": seed, "start": list(start)})
    plant = SimPlant(sim)
    ctrl = CascadeController(ctrl_cfg)
    sup = DockingSupervisor(pbvs_cfg.supervisor, pbvs_cfg.geometry)
    u = Undocker.for_supervisor(sup, plant.t)
    neutral = ctrl_cfg.pwm_neutral
    pwm, twist, pose, belief, goal, goal_t = (neutral, neutral), None, None, None, None, 0.0
    next_pbvs = next_ctrl = plant.t
    trace, contacts = [], []
    t0 = plant.t
    while plant.t - t0 < t_max:
        contacts.extend(e.impact_speed for e in plant.step(*pwm))
        odo = plant.odometry()
        if odo is not None:
            stamp, p, surge, yaw_rate = odo
            twist = BodyTwist(surge, yaw_rate, stamp)
            if p is not None:
                pose = p
                if belief is None:  # a perfect belief, in the frame the stack works in (VIO's)
                    belief = pose.compose(plant.true_pose().inverse().compose(plant.dock_pose))
        now = plant.t
        if now >= next_pbvs and pose is not None:
            next_pbvs += 0.1
            st = u.step(now, pose, belief)
            goal, goal_t = st.goal, now
            b = plant.dock_pose.inverse().compose(plant.true_pose())
            trace.append((now - t0, st.stage, b))
            if u.finished:
                break
        if now >= next_ctrl:
            next_ctrl += 0.02
            g = goal_in_base(pose, goal)
            out = ctrl.step(ControlInputs(now=now, mode=Mode.AUTO, goal=StampedGoal(g, goal_t) if g else None,
                                          twist=twist))
            pwm = (out.pwm_left, out.pwm_right)
    return u, sup, trace, contacts


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_docked_boat_backs_out_on_the_docks_heading_and_reaches_the_predock_point(seed):
    u, sup, trace, contacts = drive_undock(seed)
    assert u.outcome == UNDOCKED, (u.last, trace[-1])
    astern = [b for _, stage, b in trace if stage == "astern"]
    assert len(astern) > 10
    # Inside the commit line it never turned: the heading stays the dock's.
    assert max(abs(wrap_angle(b.yaw)) for b in astern) < math.radians(15.0), \
        max(abs(math.degrees(wrap_angle(b.yaw))) for b in astern)
    # It went out astern, not in: the x in D only ever decreases (up to a few cm of surge noise).
    xs = [b.x for b in astern]
    assert all(b2 <= b1 + 0.05 for b1, b2 in zip(xs, xs[1:]))
    # No hard contact with the arms on the way out.
    assert not [c for c in contacts if c > 0.3], contacts
    end = trace[-1][2]
    assert math.hypot(end.x - sup.predock_x, end.y) < u.predock_radius + 0.05
    print("seed %d: undocked in %.0f s (astern %d cycles), %d contacts" % (
        seed, trace[-1][0], len(astern), len(contacts)))
