#!/usr/bin/env python3
"""rostest: controller_node -> pty -> stm32_sim_node, with the faults that must give neutral."""

import os
import signal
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
from std_srvs.srv import Trigger

from usv_docking.msg import ThrustCommand
from usv_docking.srv import SetMode

NEUTRAL = 1500.0


class Feed:
    """Publishes what the controller needs: odometry (100 Hz) and tf base_link, dock_goal (50 Hz)."""

    def __init__(self):
        self.nan = False
        self.odom = rospy.Publisher("/camera/odom/sample", Odometry, queue_size=10)
        self.tf = tf2_ros.TransformBroadcaster()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        i = 0
        while not self.stop.is_set() and not rospy.is_shutdown():
            now = rospy.Time.now()
            m = Odometry()
            m.header.stamp = now
            m.header.frame_id = "camera_odom_frame"
            m.child_frame_id = "camera_pose_frame"
            m.pose.pose.orientation.w = 1.0
            m.twist.twist.linear.x = float("nan") if self.nan else 0.0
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


class ControllerLinkTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rospy.init_node("check_controller_link")
        cls.lock = threading.Lock()
        cls.applied = []  # (wall time, msg)
        cls.commands = []
        rospy.Subscriber("/stm32_sim/applied", ThrustCommand, cls.on_applied, queue_size=200)
        rospy.Subscriber("/controller/command", ThrustCommand, cls.on_command, queue_size=200)
        cls.estop = rospy.Publisher("/estop", Bool, queue_size=1, latch=True)
        cls.feed = Feed()
        rospy.wait_for_service("/controller/set_mode", timeout=30)
        cls.set_mode = rospy.ServiceProxy("/controller/set_mode", SetMode)

    @classmethod
    def on_applied(cls, msg):
        with cls.lock:
            cls.applied.append((time.monotonic(), msg))

    @classmethod
    def on_command(cls, msg):
        with cls.lock:
            cls.commands.append((time.monotonic(), msg))

    def wait_applied(self, pred, timeout, since=None):
        """First applied message after ``since`` satisfying ``pred``: (wall time, msg) or None."""
        since = time.monotonic() if since is None else since
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                for t, m in self.applied:
                    if t >= since and pred(m):
                        return t, m
            time.sleep(0.005)
        return None

    def last_command(self):
        with self.lock:
            return self.commands[-1][1] if self.commands else None

    @staticmethod
    def thrusting(m):
        return m.left_pwm > NEUTRAL + 20 and m.right_pwm > NEUTRAL + 20

    @staticmethod
    def neutral(m):
        return m.left_pwm == NEUTRAL and m.right_pwm == NEUTRAL

    def test_1_stop_mode_is_neutral(self):
        self.assertIsNotNone(self.wait_applied(lambda m: True, 10), "no applied PWM from stm32_sim")
        self.assertIsNotNone(self.wait_applied(self.neutral, 2))
        time.sleep(0.5)
        cmd = self.last_command()
        self.assertIsNotNone(cmd, "controller publishes no ThrustCommand")
        self.assertEqual(cmd.mode, ThrustCommand.MODE_STOP)
        self.assertEqual((cmd.left_pwm, cmd.right_pwm), (NEUTRAL, NEUTRAL))

    def test_2_auto_drives_towards_goal_ahead(self):
        self.assertTrue(self.set_mode("AUTO").success)
        hit = self.wait_applied(self.thrusting, 5)
        self.assertIsNotNone(hit, "AUTO with the goal 5 m ahead gave no forward thrust; last: %s" % self.last_command())
        m = hit[1]
        self.assertAlmostEqual(m.left_pwm, m.right_pwm, delta=30, msg="goal straight ahead: equal thrust")
        self.assertFalse(self.set_mode("SIDEWAYS").success)

    def test_3_estop_neutral_within_100ms(self):
        self.assertIsNotNone(self.wait_applied(self.thrusting, 5))
        t0 = time.monotonic()
        self.estop.publish(Bool(True))
        hit = self.wait_applied(self.neutral, 2, since=t0)
        self.assertIsNotNone(hit, "estop did not give neutral")
        dt = hit[0] - t0
        rospy.loginfo("estop -> neutral at the MCU in %.1f ms", dt * 1e3)
        self.assertLess(dt, 0.100)
        time.sleep(0.3)
        self.assertIn("estop", self.last_command().reason.lower())
        self.estop.publish(Bool(False))
        self.assertIsNotNone(self.wait_applied(self.thrusting, 5), "thrust did not resume after estop release")

    def test_4_nan_odometry_neutral(self):
        self.assertIsNotNone(self.wait_applied(self.thrusting, 5))
        t0 = time.monotonic()
        self.feed.nan = True
        try:
            self.assertIsNotNone(self.wait_applied(self.neutral, 2, since=t0), "NaN odometry did not give neutral")
            time.sleep(0.2)
            self.assertIn("odometry", self.last_command().reason.lower())
        finally:
            self.feed.nan = False
        self.assertIsNotNone(self.wait_applied(self.thrusting, 5), "thrust did not resume with good odometry")

    def test_5_port_vanishes_and_returns(self):
        self.assertIsNotNone(self.wait_applied(self.thrusting, 5))
        rospy.ServiceProxy("/stm32_sim/unplug", Trigger)()
        t_unplug = time.monotonic()
        # The MCU keeps its watchdog while unplugged: neutral within 250 ms.
        self.assertIsNotNone(self.wait_applied(self.neutral, 1, since=t_unplug))
        time.sleep(1.0)
        cmd = self.last_command()
        self.assertIsNotNone(cmd)
        self.assertIn("link", cmd.reason.lower(), "controller should say the link is lost: %r" % cmd.reason)
        with self.lock:
            recent = [c for t, c in self.commands if t > t_unplug + 0.5]
        self.assertGreater(len(recent), 10, "controller stopped cycling while the port was gone")
        self.assertTrue(all(c.left_pwm == NEUTRAL and c.right_pwm == NEUTRAL for c in recent),
                        "controller commanded thrust with no link")
        t_replug = time.monotonic()
        rospy.ServiceProxy("/stm32_sim/replug", Trigger)()
        hit = self.wait_applied(self.thrusting, 10, since=t_replug)
        self.assertIsNotNone(hit, "thrust did not resume after the port came back")

    def test_5b_live_tuning_with_dynamic_reconfigure(self):
        import dynamic_reconfigure.client

        client = dynamic_reconfigure.client.Client("/controller", timeout=10)
        cfg = client.update_configuration({"max_speed": 0.15, "pwm_max": 1700})
        self.assertAlmostEqual(cfg["max_speed"], 0.15)
        self.assertEqual(cfg["pwm_max"], 1700)
        time.sleep(0.5)
        t0 = time.monotonic()
        hit = self.wait_applied(self.thrusting, 5, since=t0)
        self.assertIsNotNone(hit)
        time.sleep(1.0)
        with self.lock:
            recent = [m for t, m in self.applied if t > t0 + 0.5]
        self.assertTrue(recent and max(max(m.left_pwm, m.right_pwm) for m in recent) <= 1700,
                        "the live pwm_max was not applied")
        # Out of range: dynamic_reconfigure clamps to the .cfg's range.
        cfg = client.update_configuration({"max_speed": 99.0})
        self.assertLessEqual(cfg["max_speed"], 2.0)
        client.update_configuration({"max_speed": 0.4, "pwm_max": 1900})

    def test_6_killed_controller_neutral_within_250ms(self):
        self.assertIsNotNone(self.wait_applied(self.thrusting, 5))
        uri = rosgraph.Master("/check").lookupNode("/controller")
        code, _msg, pid = xmlrpc.client.ServerProxy(uri).getPid("/check")
        self.assertEqual(code, 1)
        t0 = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        hit = self.wait_applied(self.neutral, 2, since=t0)
        self.assertIsNotNone(hit, "MCU did not go neutral after the controller died")
        dt = hit[0] - t0
        rospy.loginfo("controller killed -> neutral at the MCU in %.1f ms", dt * 1e3)
        self.assertLess(dt, 0.250)


if __name__ == "__main__":
    rostest.rosrun("usv_docking", "controller_link_check", ControllerLinkTest)
