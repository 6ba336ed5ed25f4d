"""Start-up failures on a new boat, through the real nodes: each gives one message that says what to
do, the node stays up in its safe state, and it recovers when the cause goes away.

controller_node: the STM32 port missing, then appearing (the simulated MCU's pty); busy (held by
another process), then released; odometry that never comes. ndpe_node: a missing model file;
no images for ``~startup_timeout``; frames in an encoding the NDPE does not take.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(__file__))
from rosmaster import rosmaster  # noqa: E402

SHIPPED = os.path.join(ROOT, "models", "ndpe.pt")


class Node:
    """A node as a subprocess whose output is collected line by line."""

    def __init__(self, env, *args):
        self.lines = []
        self.lock = threading.Lock()
        self.proc = subprocess.Popen(["rosrun", "usv_docking"] + list(args), env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self):
        for line in self.proc.stdout:
            with self.lock:
                self.lines.append(line.rstrip())

    def text(self):
        with self.lock:
            return "\n".join(self.lines)

    def count(self, needle):
        with self.lock:
            return sum(needle in line for line in self.lines)

    def wait_for(self, needle, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.count(needle):
                return True
            if self.proc.poll() is not None:
                time.sleep(0.2)
                return bool(self.count(needle))
            time.sleep(0.1)
        return False

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.thread.join(timeout=5)


@pytest.fixture()
def master_env():
    with rosmaster() as env:
        yield env


def last_command(env, topic="/controller/command"):
    r = subprocess.run(["rostopic", "echo", "-n", "1", topic], env=env, stdout=subprocess.PIPE,
                       stderr=subprocess.STDOUT, text=True, timeout=30)
    return r.stdout


def test_controller_missing_port_one_error_neutral_then_connects_when_it_appears(master_env, tmp_path):
    port = str(tmp_path / "stm32" / "tty")
    ctl = Node(master_env, "controller_node", "_port:=" + port, "_reconnect_interval:=0.2", "_startup_timeout:=2.0")
    mcu = None
    try:
        needle = "cannot open the STM32 port %s: no such device" % port
        assert ctl.wait_for(needle, 30), ctl.text()
        assert ctl.wait_for("no odometry on /odom for 2 s", 15), ctl.text()
        cmd = last_command(master_env)
        assert "left_pwm: 1500.0" in cmd and "right_pwm: 1500.0" in cmd, cmd  # the safe state
        time.sleep(2.0)  # retries every 0.2 s meanwhile: still one error, and one odometry error
        assert ctl.count(needle) == 1, ctl.text()
        assert ctl.count("no odometry on") == 1, ctl.text()
        assert ctl.proc.poll() is None
        mcu = Node(master_env, "stm32_sim_node", "_link_path:=" + port)
        assert ctl.wait_for("STM32 port %s open" % port, 30), ctl.text()
        assert ctl.count(needle) == 1
    finally:
        ctl.stop()
        if mcu:
            mcu.stop()


def test_controller_busy_port_says_who_to_look_for_and_opens_once_released(master_env, tmp_path):
    import serial

    port = str(tmp_path / "mcu" / "tty")
    mcu = Node(master_env, "stm32_sim_node", "_link_path:=" + port)
    ctl = None
    holder = None
    try:
        deadline = time.monotonic() + 30
        while not os.path.exists(port) and time.monotonic() < deadline:
            time.sleep(0.1)
        holder = serial.Serial(port, 115200, timeout=0, exclusive=True)  # a serial console left open
        ctl = Node(master_env, "controller_node", "_port:=" + port, "_reconnect_interval:=0.2")
        needle = "cannot open the STM32 port %s: it is busy" % port
        assert ctl.wait_for(needle, 30), ctl.text()
        assert "fuser -v %s" % port in ctl.text()
        time.sleep(1.0)
        assert ctl.count(needle) == 1, ctl.text()
        holder.close()
        assert ctl.wait_for("STM32 port %s open" % port, 15), ctl.text()
    finally:
        if holder:
            holder.close()
        if ctl:
            ctl.stop()
        mcu.stop()


def test_ndpe_missing_model_file_says_which_argument_to_give(master_env, tmp_path):
    path = str(tmp_path / "models" / "mine.pt")
    r = subprocess.run(["rosrun", "usv_docking", "ndpe_node", "_model:=" + path], env=master_env,
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=120)
    assert r.returncode == 1, r.stdout
    assert path in r.stdout and "no such file" in r.stdout and "model:=" in r.stdout, r.stdout


def test_ndpe_silent_camera_then_wrong_encoding_each_said_once(master_env):
    ndpe = Node(master_env, "ndpe_node", "_model:=" + SHIPPED, "_startup_timeout:=2.0")
    feed = None
    try:
        assert ndpe.wait_for("ndpe: model", 120), ndpe.text()
        assert ndpe.wait_for("no image on /image for 2 s", 30), ndpe.text()
        # A colour camera's frames at 5 Hz (a small one: the encoding is refused before the size matters).
        frame = "{header: {stamp: now}, height: 4, width: 4, encoding: bgr8, step: 12, data: [%s]}" % ",".join(
            ["0"] * 48)
        feed = subprocess.Popen(["rostopic", "pub", "-r", "5", "/image", "sensor_msgs/Image", frame], env=master_env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        assert ndpe.wait_for("images arriving on /image", 30), ndpe.text()
        assert ndpe.wait_for("'bgr8'; the NDPE takes mono8", 15), ndpe.text()
        time.sleep(3.0)  # 15 more frames of it: not another error each
        assert ndpe.count("'bgr8'; the NDPE takes mono8") == 1, ndpe.text()
        assert ndpe.count("no image on") == 1, ndpe.text()
        assert ndpe.count("images arriving on /image") == 1, ndpe.text()
        assert ndpe.proc.poll() is None, ndpe.text()
    finally:
        if feed:
            feed.terminate()
            feed.wait(timeout=10)
        ndpe.stop()
