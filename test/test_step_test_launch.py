"""step_test.launch source:=sim, as docs/commissioning.md runs it, on a short schedule.

The real launch file on its own master and pty path: the simulator (no camera, no wind), the
simulated STM32, the controller, step_test_node and rosbag record. Checked: the launch ends by
itself with exit 0 and no "has died"; the bag holds the four topics; cmd_vel follows the schedule;
the controller is in MANUAL while it steps and in STOP at the end; every thrusting PWM the
simulated MCU applied reports MANUAL (the mode in force, not AUTO); the hull moved ahead on the
surge step and turned on the yaw step; and ``identify`` reads the bag (a two-step test is too
short to fit, so its last line must say why, with exit 1 and no file, or it fits).
"""

from __future__ import annotations

import os
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from rosmaster import launch_to_end  # noqa: E402

HOLD, COAST, SETTLE = 4.0, 3.0, 2.0
STEPS = [[0.4, 0.0], [0.0, 0.6]]


def test_step_test_launch_records_a_manual_step_test(tmp_path):
    import rosbag

    from usv_docking.msg import ThrustCommand

    bag = tmp_path / "step_test.bag"
    rc, text, env = launch_to_end(["usv_docking", "step_test.launch", "source:=sim", "port:=%s" % (tmp_path / "stm32"),
                                   "bag:=%s" % bag, "hold:=%g" % HOLD, "coast:=%g" % COAST, "steps:=%s" % STEPS,
                                   "realtime_factor:=2"], tmp_path / "launch.log", 240)
    assert rc == 0, text[-3000:]
    assert "step_test: done" in text and "has died" not in text and "Traceback" not in text, text[-3000:]
    assert bag.exists(), text[-3000:]

    msgs = {"/camera/odom/sample": [], "/controller/command": [], "/cmd_vel": [], "/stm32_sim/applied": []}
    with rosbag.Bag(str(bag)) as b:
        for topic, m, t in b.read_messages(topics=list(msgs)):
            msgs[topic].append((t.to_sec(), m))
    for topic, rows in msgs.items():
        assert len(rows) > 10, (topic, len(rows))

    # cmd_vel is the schedule: both steps, at their values, and rest.
    vs = {round(m.linear.x, 3) for _t, m in msgs["/cmd_vel"]}
    ws = {round(m.angular.z, 3) for _t, m in msgs["/cmd_vel"]}
    assert vs == {0.0, 0.4} and ws == {0.0, 0.6}, (vs, ws)

    cmds = msgs["/controller/command"]
    assert {m.mode for _t, m in cmds} <= {ThrustCommand.MODE_STOP, ThrustCommand.MODE_MANUAL}
    assert any(m.mode == ThrustCommand.MODE_MANUAL for _t, m in cmds)
    assert cmds[-1][1].mode == ThrustCommand.MODE_STOP, "the test ends with the controller in STOP"

    applied = msgs["/stm32_sim/applied"]
    thrusting = [m for _t, m in applied if abs(m.left_pwm - 1500.0) > 1.0 or abs(m.right_pwm - 1500.0) > 1.0]
    assert len(thrusting) > 10
    assert all(m.mode == ThrustCommand.MODE_MANUAL for m in thrusting), {m.mode for m in thrusting}
    assert applied[-1][1].left_pwm == 1500.0 and applied[-1][1].right_pwm == 1500.0

    # The hull answered: ahead on the surge step, turning on the yaw step (body twist of the T265 topic).
    t_first = msgs["/cmd_vel"][0][0]
    surge = [m.twist.twist.linear.x for t, m in msgs["/camera/odom/sample"]
             if t_first + SETTLE + 0.5 * HOLD <= t <= t_first + SETTLE + HOLD]
    t_yaw = t_first + SETTLE + HOLD + COAST
    yaw = [m.twist.twist.angular.z for t, m in msgs["/camera/odom/sample"] if t_yaw + 0.5 * HOLD <= t <= t_yaw + HOLD]
    assert surge and min(surge) > 0.15, surge[:5]
    assert yaw and min(yaw) > 0.15, yaw[:5]

    # identify reads it: a fit, or one plain line saying why not, never a traceback.
    out = tmp_path / "identified.yaml"
    r = subprocess.run(["rosrun", "usv_docking", "identify", str(bag), "-o", str(out)], env=env,
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=120)
    assert "Traceback" not in r.stdout, r.stdout
    if r.returncode == 0:
        assert out.exists() and "alpha" in out.read_text(), r.stdout
    else:
        last = r.stdout.strip().splitlines()[-1]
        assert r.returncode == 1 and last.startswith("identify: ") and "step test" in last, r.stdout
        assert not out.exists(), r.stdout
