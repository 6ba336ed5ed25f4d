#!/usr/bin/env python3
"""rostest: controller_node -> pty -> the thruster-board firmware running in QEMU.

The firmware's telemetry is read from QEMU's log of its USART1 TX bytes (a tap on the TX
line; the controller still gets every byte on the pty). Checked:

* boot: neutral, LINK_TIMEOUT and NOT_ARMED before the first command;
* commands applied: the pulse widths the firmware reports (read back from its compare
  registers) are pulse widths the controller commanded, clamped into [1100, 1900];
* estop -> neutral; garbage on the line (random bytes, bit-flipped, torn and overlong
  copies of a full-thrust armed command) never actuates and shows up in rx_errors;
* controller killed -> neutral by the firmware's own watchdog, 200 ms after the last good
  command in the firmware's time (telemetry uptime), and within a generous wall-clock bound.

What QEMU cannot cover (its stm32vldiscovery models the USART and the Cortex-M3 core only;
see firmware/port/board.h): the PWM waveform on PA6/PA7 (TIM3 is not emulated, so under QEMU
the port layer reports a RAM copy of the compare registers it wrote), the IWDG reset, the LEDs,
the clock tree and baud rate (QEMU's UART moves bytes without baud-rate timing), and the ESC.
"""

import os
import random
import signal
import statistics
import sys
import threading
import time
import unittest
import xmlrpc.client

import rosgraph
import rospy
import rostest
import tf2_ros
from geometry_msgs.msg import TransformStamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Bool

from usv_docking.msg import ThrustCommand
from usv_docking.srv import SetMode
from usv_docking.stm32.protocol import FAULT_LINK_TIMEOUT, FAULT_NOT_ARMED, CommandFrame, encode

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.realpath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "firmware"))
from qemu_board import TelemetryTap, qemu_available  # noqa: E402

NEUTRAL = 1500
WHY_NOT = qemu_available()


class Feed:
    """Odometry (100 Hz) and tf base_link, dock_goal 5 m ahead (50 Hz): AUTO gives forward thrust."""

    def __init__(self):
        self.odom = rospy.Publisher("/camera/odom/sample", Odometry, queue_size=10)
        self.tf = tf2_ros.TransformBroadcaster()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        i = 0
        while not rospy.is_shutdown():
            now = rospy.Time.now()
            m = Odometry()
            m.header.stamp = now
            m.header.frame_id = "camera_odom_frame"
            m.child_frame_id = "camera_pose_frame"
            m.pose.pose.orientation.w = 1.0
            self.odom.publish(m)
            if i % 2 == 0:
                self.tf.sendTransform([self.transform("base_link", 0.0, now), self.transform("dock_goal", 5.0, now)])
            i += 1
            time.sleep(0.01)

    @staticmethod
    def transform(child, x, stamp):
        t = TransformStamped()
        t.header.stamp = stamp
        t.header.frame_id = "camera_odom_frame"
        t.child_frame_id = child
        t.transform.translation.x = x
        t.transform.rotation.w = 1.0
        return t


@unittest.skipIf(WHY_NOT is not None, "QEMU unavailable: %s" % WHY_NOT)
class FirmwareLinkTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rospy.init_node("check_firmware_link")
        cls.link_path = rospy.get_param("~link_path")
        cls.tap = TelemetryTap(rospy.get_param("~log_path"))
        cls.lock = threading.Lock()
        cls.telemetry = []  # (wall time, TelemetryFrame)
        cls.commands = []  # (wall time, ThrustCommand)
        rospy.Subscriber("/controller/command", ThrustCommand, cls.on_command, queue_size=200)
        cls.estop = rospy.Publisher("/estop", Bool, queue_size=1, latch=True)
        cls.feed = Feed()
        cls.reader = threading.Thread(target=cls.read_tap, daemon=True)
        cls.reader.start()
        rospy.wait_for_service("/controller/set_mode", timeout=30)
        cls.set_mode = rospy.ServiceProxy("/controller/set_mode", SetMode)

    @classmethod
    def read_tap(cls):
        while not rospy.is_shutdown():
            got = cls.tap.poll()
            if got:
                with cls.lock:
                    cls.telemetry.extend(got)
            time.sleep(0.002)

    @classmethod
    def on_command(cls, msg):
        with cls.lock:
            cls.commands.append((time.monotonic(), msg))

    def wait_telemetry(self, pred, timeout, since=None):
        """First telemetry read after ``since`` satisfying ``pred``: (wall time, frame) or None."""
        since = time.monotonic() if since is None else since
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                for t, f in self.telemetry:
                    if t >= since and pred(f):
                        return t, f
            time.sleep(0.005)
        return None

    def telemetry_since(self, since):
        with self.lock:
            return [(t, f) for t, f in self.telemetry if t >= since]

    @staticmethod
    def thrusting(f):
        return f.pwm_left > NEUTRAL + 20 and f.pwm_right > NEUTRAL + 20 and f.faults & FAULT_NOT_ARMED == 0

    @staticmethod
    def neutral(f):
        return f.pwm_left == NEUTRAL and f.pwm_right == NEUTRAL

    def test_1_boot_neutral_and_stop_mode_neutral(self):
        first = self.wait_telemetry(lambda f: True, 20, since=0.0)
        self.assertIsNotNone(first, "no telemetry from the firmware in QEMU")
        with self.lock:
            boot = self.telemetry[0][1]
        self.assertTrue(self.neutral(boot), boot)
        self.assertEqual(boot.faults & (FAULT_LINK_TIMEOUT | FAULT_NOT_ARMED), FAULT_LINK_TIMEOUT | FAULT_NOT_ARMED)
        # The controller (STOP mode) is heard: telemetry echoes its commands, outputs stay neutral.
        hit = self.wait_telemetry(lambda f: f.echo_seq != 0 and not f.faults & FAULT_LINK_TIMEOUT, 20)
        self.assertIsNotNone(hit, "the firmware never saw a valid command from controller_node")
        time.sleep(0.5)
        recent = self.telemetry_since(time.monotonic() - 0.4)
        self.assertTrue(recent and all(self.neutral(f) and f.faults & FAULT_NOT_ARMED for _, f in recent))

    def test_2_auto_commands_applied_as_commanded(self):
        self.assertTrue(self.set_mode("AUTO").success)
        # 10 s: the firmware holds neutral for its 2 s ESC arming hold after boot.
        hit = self.wait_telemetry(self.thrusting, 10)
        self.assertIsNotNone(hit, "AUTO with the goal 5 m ahead gave no thrust at the firmware")
        t0 = time.monotonic()
        time.sleep(1.5)
        with self.lock:
            sent = {(int(m.left_pwm), int(m.right_pwm)) for t, m in self.commands if t > t0 - 1.0}  # as SerialLink sends them
        applied = [f for _, f in self.telemetry_since(t0) if self.thrusting(f)]
        self.assertGreater(len(applied), 20)
        clamp = lambda v: min(max(v, 1100), 1900)  # noqa: E731
        sent_clamped = {(clamp(a), clamp(b)) for a, b in sent}
        for f in applied:
            self.assertIn((f.pwm_left, f.pwm_right), sent_clamped, "the firmware applies what nobody commanded")

    def test_3_estop_neutral(self):
        delays = []
        for _ in range(3):
            self.assertIsNotNone(self.wait_telemetry(self.thrusting, 5))
            t0 = time.monotonic()
            self.estop.publish(Bool(True))
            hit = self.wait_telemetry(self.neutral, 3, since=t0)
            self.assertIsNotNone(hit, "estop did not give neutral at the firmware")
            delays.append(hit[0] - t0)
            time.sleep(0.3)
            self.assertTrue(all(self.neutral(f) for _, f in self.telemetry_since(hit[0])))
            self.estop.publish(Bool(False))
        rospy.loginfo("estop -> neutral at the firmware: %s ms", ", ".join("%.1f" % (d * 1e3) for d in delays))
        self.assertLess(statistics.median(delays), 0.300)

    def test_4_garbage_on_the_line_never_actuates(self):
        self.assertTrue(self.set_mode("STOP").success)
        self.assertIsNotNone(self.wait_telemetry(lambda f: self.neutral(f) and f.faults & FAULT_NOT_ARMED, 3))
        time.sleep(0.2)
        before = self.telemetry_since(time.monotonic() - 0.2)[-1][1].rx_errors
        rng = random.Random(19)
        full = bytearray(encode(CommandFrame(rng.getrandbits(16), 1900, 1900, True)))
        t0 = time.monotonic()
        # A second writer on the pty, as a noisy line would be; only writes, so the controller
        # still reads all telemetry. Closed again before anything else happens.
        fd = os.open(self.link_path, os.O_WRONLY | os.O_NOCTTY)
        try:
            sent = 0
            while time.monotonic() - t0 < 2.0:
                kind = rng.randrange(4)
                if kind == 0:
                    junk = bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 60)))
                elif kind == 1:
                    junk = bytearray(full)
                    junk[rng.randrange(1, len(junk) - 1)] ^= 1 << rng.randrange(8)
                elif kind == 2:
                    junk = bytes(full[:rng.randrange(2, len(full) - 1)])
                else:
                    junk = b"\x00" + bytes(rng.randrange(1, 256) for _ in range(rng.randrange(75, 150))) + b"\x00"
                os.write(fd, bytes(junk))
                sent += 1
                time.sleep(0.003)
        finally:
            os.close(fd)
        time.sleep(0.3)
        during = self.telemetry_since(t0)
        self.assertGreater(len(during), 50)
        self.assertTrue(all(self.neutral(f) for _, f in during), "garbage on the line actuated the thrusters")
        self.assertGreater(during[-1][1].rx_errors - before, sent // 4, "the firmware did not see the garbage")

    def test_5_killed_controller_neutral_by_the_firmware_watchdog(self):
        self.assertTrue(self.set_mode("AUTO").success)
        self.assertIsNotNone(self.wait_telemetry(self.thrusting, 5))
        time.sleep(0.5)
        uri = rosgraph.Master("/check").lookupNode("/controller")
        code, _msg, pid = xmlrpc.client.ServerProxy(uri).getPid("/check")
        self.assertEqual(code, 1)
        t0 = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        hit = self.wait_telemetry(self.neutral, 5, since=t0)
        self.assertIsNotNone(hit, "the firmware did not go neutral after the controller died")
        neutral = hit[1]
        self.assertEqual(neutral.faults & FAULT_LINK_TIMEOUT, FAULT_LINK_TIMEOUT)
        # In the firmware's own time: from the reply to the last command it got to the first neutral frame.
        with self.lock:
            replies = [f for _, f in self.telemetry if f.echo_seq == neutral.echo_seq and self.thrusting(f)]
        self.assertTrue(replies)
        dt_fw = neutral.uptime_ms - replies[0].uptime_ms
        rospy.loginfo("controller killed -> neutral: %d ms firmware time, %.0f ms wall", dt_fw, (hit[0] - t0) * 1e3)
        self.assertGreaterEqual(dt_fw, 200)
        self.assertLessEqual(dt_fw, 200 + 20 + 10)  # + one telemetry period + one tick
        self.assertLess(hit[0] - t0, 1.5)  # QEMU on a loaded host runs late; the bench measures it


if __name__ == "__main__":
    rostest.rosrun("usv_docking", "firmware_link_check", FirmwareLinkTest)
