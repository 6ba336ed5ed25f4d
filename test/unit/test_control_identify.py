"""identify BAG on a synthetic step test: a bag written message by message from the simulator's
hull model (config/sim_boat.yaml, no ROS running), so the true parameters are known."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest
import yaml

rosbag = pytest.importorskip("rosbag")

import genpy  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402

from usv_docking.control.cascade import ControllerConfig  # noqa: E402
from usv_docking.control.identify import (  # noqa: E402
    IdentifyError,
    PwmMap,
    fit,
    fit_thrust_expo,
    main,
    read_bag,
    step_schedule,
)
from usv_docking.control.mixer import Mixer  # noqa: E402
from usv_docking.geometry import quaternion_from_yaw  # noqa: E402
from usv_docking.msg import ThrustCommand  # noqa: E402
from usv_docking.sim.config import load_boat_config  # noqa: E402
from usv_docking.sim.dynamics import BoatState, UsvDynamics  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
STEPS = ((0.15, 0.0), (-0.15, 0.0), (0.3, 0.0), (-0.3, 0.0), (0.5, 0.0), (0.8, 0.0),
         (0.0, 0.3), (0.0, -0.6), (0.0, 1.0), (0.0, -3.0))


def truth(boat):
    """The hull's parameters in the mixer's units (identify's docstring), with the mixer's span = the ESC's."""
    h, p = boat.hull, boat.thrusters
    air = 0.5 * 1.18 * h.wind_coefficient_surge * h.windage_area_frontal  # the apparent wind of its own speed
    return {"alpha": p.max_thrust_forward / h.damping_surge_linear,
            "beta": p.lateral_offset * p.max_thrust_forward / h.damping_yaw_linear,
            "surge_quadratic": (h.damping_surge_quadratic + air) / h.damping_surge_linear,
            "yaw_quadratic": h.damping_yaw_quadratic / h.damping_yaw_linear,
            "reverse_ratio": p.reverse_ratio, "pwm_deadband": p.pwm_deadband}


def write_step_test(path, boat, odom=True, command=True, current=(0.03, 0.0), seed=1, steps=STEPS):
    """MANUAL steps through the shipped mixer at 50 Hz, the hull at 200 Hz, odometry at 100 Hz with noise."""
    dyn = UsvDynamics(boat.hull, boat.thrusters, boat.integration)
    cfg = ControllerConfig.default().updated({"manual_max_speed": 1.0, "manual_max_yaw_rate": 3.0})
    mixer = Mixer(cfg.mixer_config())
    rows = step_schedule(steps, hold=7.0, coast=5.0)
    rng = np.random.default_rng(seed)
    st, t0, dt = BoatState(yaw=1.0), 50.0, 0.005
    pwm = (1500, 1500)
    j = 0
    with rosbag.Bag(path, "w") as bag:
        for k in range(int(rows[-1][0] / dt)):
            t = k * dt
            stamp = genpy.Time.from_sec(t0 + t)
            if k % 4 == 0:
                while j + 1 < len(rows) and rows[j + 1][0] <= t:
                    j += 1
                m = mixer.mix(*rows[j][1:])
                pwm = (m.pwm_left, m.pwm_right)
                if command:
                    c = ThrustCommand(mode=ThrustCommand.MODE_MANUAL, left_pwm=pwm[0], right_pwm=pwm[1])
                    c.header.stamp = stamp
                    bag.write("/controller/command", c, stamp)
            if odom and k % 2 == 0:
                o = Odometry()
                o.header.stamp = stamp
                q = quaternion_from_yaw(st.yaw)
                o.pose.pose.orientation.x, o.pose.pose.orientation.y = q[0], q[1]
                o.pose.pose.orientation.z, o.pose.pose.orientation.w = q[2], q[3]
                o.twist.twist.linear.x = st.u + 0.01 * rng.standard_normal()
                o.twist.twist.angular.z = st.r + 0.005 * rng.standard_normal()
                bag.write("/camera/odom/sample", o, stamp)
            st = dyn.step(st, pwm[0], pwm[1], dt, current=current)


@pytest.fixture(scope="module")
def boat():
    return load_boat_config(os.path.join(ROOT, "config", "sim_boat.yaml"))


@pytest.fixture(scope="module")
def step_bag(tmp_path_factory, boat):
    path = str(tmp_path_factory.mktemp("identify") / "step_test.bag")
    write_step_test(path, boat)
    return path


def test_recovers_the_known_hull(step_bag, boat):
    res = fit(read_bag(step_bag), PwmMap())
    got, want = res.summary(), truth(boat)
    for name, true in want.items():
        assert got[name] == pytest.approx(true, rel=0.10), name
    # Not gated at 10 %: the lag is short next to the hull's time constants.
    assert got["thruster_time_constant"] == pytest.approx(boat.thrusters.time_constant, rel=0.3)
    assert got["current"] == pytest.approx(0.03, abs=0.02)


def test_the_overlay_loads_into_the_controller_and_matches_the_steady_speed(step_bag, boat, tmp_path):
    out = tmp_path / "identified.yaml"
    assert main([step_bag, "-o", str(out), "--config", os.path.join(ROOT, "config", "controller.yaml")]) == 0
    assert os.path.getsize(str(tmp_path / "identified.png")) > 10000
    base = yaml.safe_load(open(os.path.join(ROOT, "config", "controller.yaml")))
    base.update(yaml.safe_load(out.read_text()))
    cfg = ControllerConfig.from_params(base)
    # MANUAL cmd_vel 0.3 m/s through the identified mixer, held on the true hull: it goes 0.3 m/s.
    dyn, mixer = UsvDynamics(boat.hull, boat.thrusters, boat.integration), Mixer(cfg.mixer_config())
    st = BoatState()
    m = mixer.mix(0.3, 0.0)
    for _ in range(30 * 200):
        st = dyn.step(st, m.pwm_left, m.pwm_right, 0.005)
    assert st.u == pytest.approx(0.3, rel=0.08)


def test_a_bag_without_the_topics_gives_one_clear_error(tmp_path, boat):
    path = str(tmp_path / "odom_only.bag")
    write_step_test(path, boat, command=False)
    with pytest.raises(IdentifyError, match="/controller/command"):
        read_bag(path)
    r = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "identify"), path,
                        "-o", str(tmp_path / "x.yaml")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 1
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "step_test.launch" in err[0] and "/controller/command" in err[0]
    assert not (tmp_path / "x.yaml").exists()


def test_no_yaw_steps_is_said_plainly(tmp_path, boat):
    path = str(tmp_path / "surge_only.bag")
    write_step_test(path, boat, steps=tuple(s for s in STEPS if s[1] == 0.0))
    with pytest.raises(IdentifyError, match="yaw step"):
        fit(read_bag(path), PwmMap())


def test_schedule_holds_then_coasts():
    rows = step_schedule(((0.2, 0.0), (0.0, 0.5)), hold=3.0, coast=2.0, settle=1.0)
    assert rows[0] == (0.0, 0.0, 0.0)
    assert (1.0, 0.2, 0.0) in rows and (4.0, 0.0, 0.0) in rows and (6.0, 0.0, 0.5) in rows
    assert rows[-1] == (11.0, 0.0, 0.0)
    with pytest.raises(IdentifyError):
        step_schedule(((0.2,),))
    assert math.isclose(rows[-1][0], 1.0 + 2 * (3.0 + 2.0))


# -- the bollard test: thrust curve from steady pulls -----------------------------------------

def _bollard(expo, t_max=25.0, noise=0.3, seed=0, reverse=False):
    """Pulls a load cell would read: 1550..1900 us (or 1450..1100) in 50 us steps, five readings each."""
    rng = np.random.default_rng(seed)
    pwm = np.repeat(np.arange(1450, 1099, -50) if reverse else np.arange(1550, 1901, 50), 5).astype(float)
    x = (np.abs(pwm - 1500.0) - 25.0) / 375.0
    pull = t_max * ((1.0 - expo) * x + expo * x * x) + rng.normal(0.0, noise, x.size)
    return x, -pull if reverse else pull


@pytest.mark.parametrize("expo", [0.0, 0.2, 0.5, 0.65, 0.8, 1.0])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bollard_fit_recovers_the_thrust_curve_through_noise(expo, seed):
    x, pull = _bollard(expo, seed=seed)
    e, t_max, rms = fit_thrust_expo(x, pull)
    assert 0.0 <= e <= 1.0
    assert e == pytest.approx(expo, abs=0.05)
    assert t_max == pytest.approx(25.0, rel=0.03)
    assert 0.15 < rms < 0.45  # the 0.3 N noise, not a misfit
    # Astern, recorded as negative pulls, with its own full thrust.
    x, pull = _bollard(expo, t_max=17.5, seed=seed + 10, reverse=True)
    e, t_max, _ = fit_thrust_expo(x, pull)
    assert e == pytest.approx(expo, abs=0.05) and t_max == pytest.approx(17.5, rel=0.04)


def test_bollard_fit_of_the_simulated_thrusters_is_exact():
    # The simulator's own thrust map, varied to a curve: no noise, so the fit is the truth.
    from usv_docking.sim.dynamics import pwm_to_thrust
    from usv_docking.sim.variation import PlantVariation

    tp = PlantVariation(thrust_expo=0.4).apply(load_boat_config()).thrusters
    pwm = np.arange(1550.0, 1901.0, 50.0)
    x = (pwm - tp.pwm_neutral - tp.pwm_deadband) / (tp.pwm_max - tp.pwm_neutral - tp.pwm_deadband)
    e, t_max, rms = fit_thrust_expo(x, [pwm_to_thrust(p, tp) for p in pwm])
    assert (e, t_max) == (pytest.approx(0.4, abs=1e-9), pytest.approx(tp.max_thrust_forward))
    assert rms < 1e-9


def test_bollard_fit_keeps_the_expo_in_range():
    # A curve bent the other way (thrust ~ sqrt x) is outside [0, 1]: the fit gives the nearest edge.
    x = np.linspace(0.1, 1.0, 8)
    assert fit_thrust_expo(x, 20.0 * np.sqrt(x))[0] == 0.0
    assert fit_thrust_expo(x, 20.0 * x ** 3)[0] == 1.0


@pytest.mark.parametrize("x,pull,message", [
    ([0.5, 0.5, 0.5], [5.0, 5.1, 4.9], "two PWM steps"),
    ([0.2, 1.4], [1.0, 20.0], r"in \[0, 1\]"),
    ([0.2, 0.5], [1.0], "2 PWM fractions but 1 thrusts"),
    ([0.2, float("nan")], [1.0, 2.0], "not finite"),
    ([0.2, 0.5, 0.9], [0.0, 0.0, 0.0], "no thrust"),
])
def test_bollard_fit_bad_input_is_said_plainly(x, pull, message):
    with pytest.raises(IdentifyError, match=message):
        fit_thrust_expo(x, pull)
