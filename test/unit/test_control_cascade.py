"""Cascaded controller: behaviour by case, the safety gate, MANUAL, closed loop on the paper's model, YAML."""

from __future__ import annotations

import math
import os

import pytest
import yaml

from usv_docking.control import (
    CONTROLLER_PARAMS,
    NODE_PARAMS,
    BodyTwist,
    CascadeController,
    ControlConfigError,
    ControlInputError,
    ControlInputs,
    ControllerConfig,
    Fault,
    ManualCommand,
    Mode,
    StampedGoal,
    safety_gate,
)
from usv_docking.geometry import Pose2D, relative_pose

pytestmark = pytest.mark.py38

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
NEUTRAL = 1500


def auto_inputs(goal, now=10.0, twist=(0.0, 0.0), goal_age=0.0, odom_age=0.0, **kw):
    return ControlInputs(now=now, mode=Mode.AUTO, goal=StampedGoal(Pose2D.make(*goal), now - goal_age),
                         twist=BodyTwist(twist[0], twist[1], now - odom_age), **kw)


def run_steps(ctrl, goal, n=5, dt=0.02, t0=10.0):
    out = None
    for k in range(n):
        out = ctrl.step(auto_inputs(goal, now=t0 + k * dt))
    return out


def test_goal_ahead_gives_forward_thrust_on_both_sides():
    out = run_steps(CascadeController(), (3.0, 0.0, 0.0))
    assert out.arm and out.fault == ""
    assert out.pwm_left > NEUTRAL and out.pwm_right > NEUTRAL
    assert out.pwm_left == out.pwm_right
    assert out.v_des == pytest.approx(0.4)  # max_speed
    assert out.omega_des == pytest.approx(0.0)


def test_goal_to_the_left_pushes_right_thruster_harder():
    out = run_steps(CascadeController(), (3.0, 1.0, 0.0))
    assert out.pwm_right > out.pwm_left
    assert out.omega_des > 0  # counter-clockwise, REP-103
    right = run_steps(CascadeController(), (3.0, -1.0, 0.0))
    assert right.pwm_left > right.pwm_right and right.omega_des < 0


def test_goal_behind_turns_in_place_and_does_not_dither():
    ctrl = CascadeController()
    out = run_steps(ctrl, (-3.0, 0.2, 0.0))
    assert out.v_des == 0.0
    assert out.omega_des > 0
    assert out.effort_right > 0 > out.effort_left
    assert "turning in place" in out.reason
    # Estimate noise moves the goal across dead astern: keep turning the same way.
    flipped = ctrl.step(auto_inputs((-3.0, -0.2, 0.0), now=10.2))
    assert flipped.omega_des > 0


def test_speed_falls_near_the_goal():
    c = ControllerConfig.default()
    far = run_steps(CascadeController(), (5.0, 0.0, 0.0))
    near = run_steps(CascadeController(), (0.5, 0.0, 0.0))
    assert far.v_des == pytest.approx(c.max_speed)
    # cap = max_speed * 0.5 / slowdown_radius = 0.133; P = 0.4 * 0.5 = 0.2 -> capped
    assert near.v_des == pytest.approx(c.max_speed * 0.5 / c.slowdown_radius)
    # A soft distance gain would stall short of the goal: the approach floor keeps it moving.
    soft = CascadeController(c.updated({"surge_pos_kp": 0.1}))
    crawl = run_steps(soft, (0.3, 0.0, 0.0))  # P = 0.03 m/s
    assert crawl.v_des == pytest.approx(c.min_approach_speed)


def test_large_heading_error_limits_speed():
    c = ControllerConfig.default()
    mid = math.radians(40)  # between full_speed_angle (20 deg) and turn_in_place_angle (57 deg)
    out = run_steps(CascadeController(), (5 * math.cos(mid), 5 * math.sin(mid), 0.0))
    factor = (c.turn_in_place_angle - mid) / (c.turn_in_place_angle - c.full_speed_angle)
    assert out.v_des == pytest.approx(c.max_speed * factor)
    assert out.reason.startswith("turning")


def test_holding_aligns_with_goal_yaw():
    out = run_steps(CascadeController(), (0.05, 0.0, 0.8))
    assert out.omega_des > 0
    assert "holding" in out.reason
    assert 0.0 <= out.v_des <= ControllerConfig.default().min_approach_speed


@pytest.mark.parametrize("inputs, fault", [
    (dict(goal_age=1.5), Fault.GOAL_STALE),
    (dict(odom_age=0.3), Fault.ODOM_STALE),
    (dict(goal_age=-0.5), Fault.GOAL_STALE),  # stamped in the future
    (dict(estop=True), Fault.ESTOP),
    (dict(link_ok=False), Fault.LINK),
])
def test_faults_give_neutral_with_reason(inputs, fault):
    ctrl = CascadeController()
    run_steps(ctrl, (3.0, 0.0, 0.0))
    out = ctrl.step(auto_inputs((3.0, 0.0, 0.0), now=10.2, **inputs))
    assert (out.pwm_left, out.pwm_right) == (NEUTRAL, NEUTRAL)
    assert (out.effort_left, out.effort_right) == (0.0, 0.0)
    assert not out.arm
    assert out.fault == fault
    assert out.reason


@pytest.mark.parametrize("twist", [(math.nan, 0.0), (0.0, math.inf)])
def test_nan_odometry_gives_neutral(twist):
    out = CascadeController().step(auto_inputs((3.0, 0.0, 0.0), twist=twist))
    assert (out.pwm_left, out.pwm_right, out.arm, out.fault) == (NEUTRAL, NEUTRAL, False, Fault.ODOM_NAN)


def test_missing_and_nan_inputs():
    ctrl = CascadeController()
    assert ctrl.step(ControlInputs(now=1.0, mode=Mode.AUTO)).fault == Fault.NO_ODOM
    assert ctrl.step(ControlInputs(now=1.0, mode=Mode.AUTO, twist=BodyTwist(0, 0, 1.0))).fault == Fault.NO_GOAL
    bad_goal = StampedGoal(Pose2D(math.nan, 0.0, 0.0), 1.0)  # built without validation
    out = ctrl.step(ControlInputs(now=1.0, mode=Mode.AUTO, twist=BodyTwist(0, 0, 1.0), goal=bad_goal))
    assert out.fault == Fault.GOAL_NAN and out.pwm_left == NEUTRAL
    assert ctrl.step(ControlInputs(now=math.nan, mode=Mode.AUTO)).fault == Fault.CLOCK
    stop = ctrl.step(auto_inputs((3.0, 0.0, 0.0)).__class__(now=1.0, mode=Mode.STOP))
    assert stop.fault == Fault.STOP and not stop.arm


def test_estop_wins_over_everything():
    gate = safety_gate(ControlInputs(now=1.0, mode=Mode.AUTO, estop=True, link_ok=False),
                       ControllerConfig.default())
    assert (gate.ok, gate.fault) == (False, Fault.ESTOP)


def test_fault_resets_integrators():
    cfg = ControllerConfig.default().updated({"max_speed": 0.2})  # stay clear of mixer saturation
    goal = (3.0, 0.3, 0.0)
    ctrl = CascadeController(cfg)
    for k in range(100):  # the boat does not move: the inner integrators charge up
        ctrl.step(auto_inputs(goal, now=10.0 + 0.02 * k))
    charged = ctrl.step(auto_inputs(goal, now=12.0))
    assert not charged.saturated
    ctrl.step(auto_inputs(goal, now=12.02, estop=True))
    fresh = ctrl.step(auto_inputs(goal, now=12.04))
    first = CascadeController(cfg).step(auto_inputs(goal, now=12.04))
    assert fresh.u_omega == pytest.approx(first.u_omega)
    assert fresh.u_v == pytest.approx(first.u_v)
    assert charged.u_v == pytest.approx(first.u_v + 0.2 * 0.2 * 2.0, abs=0.01)  # ki * error * 2 s


def test_mixer_saturation_holds_inner_integrators():
    # A weak boat (small alpha, beta), so the demand saturates the mixer.
    ctrl = CascadeController(ControllerConfig.default().updated({"alpha": 0.35, "beta": 0.5}))
    outs = [ctrl.step(auto_inputs((3.0, 1.0, 0.0), now=10.0 + 0.02 * k)) for k in range(100)]
    assert all(o.saturated for o in outs[1:])
    # Saturated all along: the inner integrators never moved, so u is what the first cycles gave.
    assert outs[-1].u_v == pytest.approx(outs[1].u_v)


def test_manual_mode_from_cmd_vel():
    c = ControllerConfig.default()
    ctrl = CascadeController()
    fwd = ctrl.step(ControlInputs(now=5.0, mode=Mode.MANUAL, manual=ManualCommand(0.3, 0.0, 4.9)))
    assert fwd.arm and fwd.mode == Mode.MANUAL
    assert fwd.pwm_left == fwd.pwm_right > NEUTRAL
    # cmd_vel beyond the manual limits is clipped to them
    fast = ctrl.step(ControlInputs(now=5.0, mode=Mode.MANUAL, manual=ManualCommand(9.0, -9.0, 5.0)))
    assert fast.v_des == c.manual_max_speed and fast.omega_des == -c.manual_max_yaw_rate
    assert fast.pwm_left > fast.pwm_right  # turning right (clockwise)
    # MANUAL needs no odometry; it needs a fresh cmd_vel (dead-man)
    stale = ctrl.step(ControlInputs(now=6.0, mode=Mode.MANUAL, manual=ManualCommand(0.3, 0.0, 5.0)))
    assert stale.fault == Fault.MANUAL_STALE and stale.pwm_left == NEUTRAL
    assert ctrl.step(ControlInputs(now=6.0, mode=Mode.MANUAL)).fault == Fault.NO_MANUAL
    nan = ctrl.step(ControlInputs(now=6.0, mode=Mode.MANUAL, manual=ManualCommand(math.nan, 0.0, 6.0)))
    assert nan.fault == Fault.MANUAL_NAN


def test_mode_parse():
    assert Mode.parse("auto") is Mode.AUTO and Mode.parse(1) is Mode.MANUAL and Mode.parse(Mode.STOP) is Mode.STOP
    for bad in ("dock", 7, None, True):
        with pytest.raises(ControlInputError):
            Mode.parse(bad)
    out = CascadeController().step(ControlInputs(now=1.0, mode="fly"))  # type: ignore[arg-type]
    assert out.fault == Fault.INTERNAL and not out.arm


def _simulate(start, goal_w, seconds=40.0, dt=0.02, tau_v=0.8, tau_w=0.4, alpha=0.5, beta=0.6):
    """The paper's model with first-order lag (and alpha/beta different from the controller's)."""
    ctrl = CascadeController()
    x, y, th = start
    v = w = 0.0
    goal = Pose2D.make(*goal_w)
    max_pwm = 0
    for k in range(int(seconds / dt)):
        t = k * dt
        rel = relative_pose(Pose2D.make(x, y, th), goal)
        out = ctrl.step(ControlInputs(now=t, mode=Mode.AUTO, goal=StampedGoal(rel, t), twist=BodyTwist(v, w, t)))
        max_pwm = max(max_pwm, out.pwm_left, out.pwm_right)
        v += (alpha * (out.effort_right + out.effort_left) - v) / tau_v * dt
        w += (beta * (out.effort_right - out.effort_left) - w) / tau_w * dt
        x += v * math.cos(th) * dt
        y += v * math.sin(th) * dt
        th += w * dt
    return relative_pose(Pose2D.make(x, y, th), goal), v, max_pwm


@pytest.mark.parametrize("start, goal", [
    ((0.0, 0.0, 0.0), (4.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (3.0, 2.0, 0.5)),
    ((0.0, 0.0, 0.0), (-3.0, 0.0, math.pi)),  # behind: turn first
    ((1.0, -1.0, 1.5), (5.0, -2.0, 0.0)),
])
def test_closed_loop_reaches_goal(start, goal):
    rel, v, max_pwm = _simulate(start, goal)
    c = ControllerConfig.default()
    assert rel.distance() < c.arrival_radius + c.arrival_hysteresis
    assert abs(rel.yaw) < 0.1
    assert abs(v) < 0.05
    assert max_pwm <= c.pwm_max


def test_reconfigure_live():
    ctrl = CascadeController()
    run_steps(ctrl, (3.0, 0.0, 0.0))
    ctrl.reconfigure(ctrl.config.updated({"max_speed": 0.2, "pwm_max": 1700}))
    out = run_steps(ctrl, (3.0, 0.0, 0.0), t0=11.0)
    assert out.v_des == pytest.approx(0.2)
    assert out.pwm_left <= 1700
    with pytest.raises(ControlConfigError):
        ctrl.config.updated({"max_speed": -1.0})
    with pytest.raises(ControlConfigError):
        ctrl.reconfigure({"max_speed": 0.2})  # type: ignore[arg-type]


@pytest.mark.parametrize("params", [
    {"full_speed_angle": 1.2, "turn_in_place_angle": 1.0},
    {"pwm_min": 1600},
    {"min_approach_speed": 0.5, "max_speed": 0.3},
    {"saturation_policy": "nope"},
    {"alpha": 0.0},
    {"surge_pos_kp": "fast"},
])
def test_bad_config_rejected(params):
    with pytest.raises(ControlConfigError):
        ControllerConfig.from_params(params)


def test_yaml_matches_the_parameter_table():
    with open(os.path.join(ROOT, "config", "controller.yaml")) as f:
        params = yaml.safe_load(f)
    specs = dict(CONTROLLER_PARAMS)
    specs.update(NODE_PARAMS)
    assert set(params) == set(specs)
    for name, spec in specs.items():
        assert spec.validate(name, params[name]) == spec.default, name
        assert spec.unit and spec.description, name
    cfg = ControllerConfig.from_params(params)
    assert cfg == ControllerConfig.default()
    assert set(cfg.as_params()) == set(CONTROLLER_PARAMS)
    # Every line with a key carries a comment with a unit.
    with open(os.path.join(ROOT, "config", "controller.yaml")) as f:
        for line in f:
            if line.strip() and not line.lstrip().startswith("#"):
                assert "# [" in line, line
