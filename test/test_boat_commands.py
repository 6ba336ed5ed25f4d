"""The README's boat section and docs/commissioning.md, run as a user types them (those that need no boat).

- README step 3, literally, on a private master and a private pty path (``-p``, ``port:=``, so
  that it cannot meet another test's simulator): ``docking.launch source:=sim``, then
  ``rosservice call /pbvs/start`` and the estop, which must make the simulated MCU neutral;
- every ``roslaunch usv_docking ...`` line of both documents resolves (``roslaunch --nodes``),
  except the T265 ones where realsense2_camera is not installed (it is not in Debian);
- the mount check: ``rosrun tf2_tools echo.py camera_pose_frame base_link`` prints the mount
  that docking.launch's static transform publishes.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import time

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(__file__))
from rosmaster import free_port, rosmaster  # noqa: E402


def section(path, start, end=None):
    text = open(os.path.join(ROOT, path), encoding="utf-8").read()
    i = text.index(start)
    j = text.index(end, i + 1) if end else len(text)
    return text[i:j]


def commands(text):
    """The lines of the ```bash blocks, comments dropped."""
    out = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in block.splitlines():
            line = line.split("  #")[0].strip()
            if line and not line.startswith("#"):
                out.append(line)
    return out


README_BOAT = section("README.md", "## The boat:", "\n## ")
COMMISSIONING = section("docs/commissioning.md", "# Commissioning")


def run(cmd, env, timeout=60):
    return subprocess.run(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=timeout)


def have_realsense(env):
    return run(["rospack", "find", "realsense2_camera"], env).returncode == 0


LAUNCH_LINES = sorted({c for c in commands(README_BOAT) + commands(COMMISSIONING) if c.startswith("roslaunch ")})


@pytest.mark.parametrize("line", LAUNCH_LINES)
def test_every_roslaunch_line_resolves(line):
    env = dict(os.environ)
    args = shlex.split(line)[1:]
    if "source:=" not in line and not have_realsense(env):
        pytest.skip("needs realsense2_camera (rosdep installs it on the boat; Debian has none)")
    r = run(["roslaunch", "--nodes"] + args, env)
    assert r.returncode == 0, r.stdout
    assert "/controller" in r.stdout or "/data_logger" in r.stdout, r.stdout


def test_record_adds_the_bag_recorder_with_the_report_topics():
    from usv_docking.viz.report import REPORT_TOPICS
    env = dict(os.environ)
    plain = run(["roslaunch", "--nodes", "usv_docking", "docking.launch", "source:=topics"], env)
    rec = run(["roslaunch", "--nodes", "usv_docking", "docking.launch", "source:=topics", "record:=true"], env)
    assert plain.returncode == 0 and rec.returncode == 0, plain.stdout + rec.stdout
    assert "/record" not in plain.stdout.split() and "/record" in rec.stdout.split()
    args = run(["roslaunch", "--args", "/record", "usv_docking", "docking.launch", "source:=topics", "record:=true"], env)
    assert args.returncode == 0, args.stdout
    for topic in REPORT_TOPICS:
        assert topic in args.stdout.split(), (topic, args.stdout)


def test_readme_step_3_on_the_simulator(tmp_path):
    block = [c for c in commands(README_BOAT) if "source:=sim" in c or c.startswith(("rosservice", "rostopic"))]
    launch, start, estop = block[0], block[1], block[2]
    assert launch == "roslaunch usv_docking docking.launch source:=sim", block
    assert start == "rosservice call /pbvs/start" and estop.startswith("rostopic pub -1 /estop"), block
    port = free_port()
    env = dict(os.environ, ROS_MASTER_URI="http://localhost:%d" % port, ROS_IP="127.0.0.1", ROS_HOSTNAME="localhost")
    log = open(tmp_path / "launch.log", "w")
    proc = subprocess.Popen(shlex.split(launch) + ["-p", str(port), "port:=%s" % (tmp_path / "stm32")], env=env,
                            stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 240
        while run(["rosservice", "list"], env).stdout.find("/pbvs/start") < 0:
            assert time.monotonic() < deadline and proc.poll() is None, (tmp_path / "launch.log").read_text()[-3000:]
            time.sleep(1.0)
        r = run(shlex.split(start), env)
        assert r.returncode == 0 and "success: True" in r.stdout, r.stdout
        r = run(shlex.split(estop), env)
        assert r.returncode == 0, r.stdout
        # The estop reaches the MCU: its applied PWM is neutral and the controller says why.
        cmd = run(["rostopic", "echo", "-n", "1", "/controller/command/reason"], env).stdout
        applied = run(["rostopic", "echo", "-n", "1", "/stm32_sim/applied"], env).stdout
        assert "estop" in cmd.lower(), cmd
        assert "left_pwm: 1500.0" in applied and "right_pwm: 1500.0" in applied, applied
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def test_mount_check_prints_the_mount():
    lines = [c for c in commands(COMMISSIONING) if c.startswith("rosrun tf2_tools echo.py camera_pose_frame")]
    assert lines, "docs/commissioning.md has no mount check"
    with rosmaster() as env:
        # The static transform exactly as docking.launch's base_link_mount node publishes it (its default mount).
        launch = open(os.path.join(ROOT, "launch", "docking.launch"), encoding="utf-8").read()
        mount = re.search(r'<arg name="mount" default="([^"]+)"', launch).group(1).split()
        pub = subprocess.Popen(["rosrun", "tf2_ros", "static_transform_publisher"] + mount +
                               ["camera_pose_frame", "base_link"], env=env, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
        try:
            echo = subprocess.Popen(shlex.split(lines[0]), env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    text=True)
            try:
                out, _ = echo.communicate(timeout=8)
            except subprocess.TimeoutExpired:
                echo.terminate()
                out, _ = echo.communicate()
        finally:
            pub.terminate()
            pub.wait(timeout=10)
    want = "Translation: [%.3f, %.3f, %.3f]" % tuple(float(v) for v in mount[:3])
    assert want in out, out
