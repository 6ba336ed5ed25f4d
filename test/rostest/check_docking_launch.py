#!/usr/bin/env python3
"""rostest: docking.launch itself, fed by the simulator (source:=sim) and driving the simulated STM32 on its pty.

``~scenario`` ``full`` (docking_launch.test, oracle estimates): idle holds neutral; /pbvs/start
drives; an estop gives neutral at the MCU and holds it until released; a pulled port trips
the MCU's watchdog (neutral) and the controller says the link is lost, thrust resumes after
the replug; /pbvs/abort ends in ABORTED with neutral; a second /pbvs/start docks, judged on
ground truth; a killed controller leaves the MCU neutral on its watchdog.
``estimates`` (docking_launch_ndpe.test, the NDPE as the user runs it): after /pbvs/start the
filter accepts ndpe_node's estimates, the supervisor finds the dock and approaches it, and it
docks, judged on ground truth.
"""

import os
import signal
import threading
import time
import unittest
import xmlrpc.client

import rosgraph
import rospy
import rostest
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from usv_docking.geometry import pose2d_from_pose_msg
from usv_docking.msg import ContactEvent, DockingState, ThrustCommand
from usv_docking.pbvs.success import docking_success

NEUTRAL = 1500.0


def neutral(m):
    return m.left_pwm == NEUTRAL and m.right_pwm == NEUTRAL


def thrusting(m):
    return abs(m.left_pwm - NEUTRAL) > 20 or abs(m.right_pwm - NEUTRAL) > 20


class DockingLaunchTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rospy.init_node("check_docking_launch")
        cls.lock = threading.Lock()
        cls.applied, cls.commands, cls.contacts = [], [], []
        cls.state, cls.truth, cls.dock = None, None, None
        rospy.Subscriber("/stm32_sim/applied", ThrustCommand, cls._keep(cls.applied), queue_size=200)
        rospy.Subscriber("/controller/command", ThrustCommand, cls._keep(cls.commands), queue_size=200)
        rospy.Subscriber("/pbvs/state", DockingState, lambda m: setattr(cls, "state", m), queue_size=20)
        rospy.Subscriber("/sim/contact", ContactEvent, lambda m: cls.contacts.append(m.impact_speed), queue_size=50)
        rospy.Subscriber("/sim/ground_truth/odom", Odometry, lambda m: setattr(cls, "truth", m.pose.pose), queue_size=5)
        rospy.Subscriber("/sim/ground_truth/dock", PoseStamped, lambda m: setattr(cls, "dock", m.pose), queue_size=1)
        cls.estop = rospy.Publisher("/estop", Bool, queue_size=1, latch=True)
        for srv in ("/pbvs/start", "/pbvs/abort", "/stm32_sim/unplug", "/stm32_sim/replug"):
            rospy.wait_for_service(srv, timeout=120)
        cls.call = {s: rospy.ServiceProxy("/" + s, Trigger)
                    for s in ("pbvs/start", "pbvs/abort", "stm32_sim/unplug", "stm32_sim/replug")}

    @classmethod
    def _keep(cls, into):
        def cb(m):
            with cls.lock:
                into.append((time.monotonic(), m))
                del into[:-3000]
        return cb

    # -- helpers -----------------------------------------------------------------

    def wait_for(self, pred, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not rospy.is_shutdown():
            v = pred()
            if v:
                return v
            time.sleep(0.02)
        return None

    def applied_after(self, since, pred):
        with self.lock:
            return next(((t, m) for t, m in self.applied if t >= since and pred(m)), None)

    def applied_between(self, t0, t1):
        with self.lock:
            return [m for t, m in self.applied if t0 <= t <= t1]

    def last_command(self):
        with self.lock:
            return self.commands[-1][1] if self.commands else None

    def phase(self):
        s = self.state
        return None if s is None else s.phase

    def wait_thrust(self, timeout=30.0):
        t0 = time.monotonic()
        hit = self.wait_for(lambda: self.applied_after(t0, thrusting), timeout)
        self.assertIsNotNone(hit, "no thrust at the MCU within %.0f s; controller says %r, phase %s"
                             % (timeout, getattr(self.last_command(), "reason", None), self.phase()))
        return hit

    # -- the scenarios -----------------------------------------------------------

    def test_docking_launch(self):
        scenario = rospy.get_param("~scenario", "full")
        self.assertIsNotNone(self.wait_for(lambda: self.phase() is not None, 120), "no /pbvs/state from docking.launch")
        self.idle_holds_neutral()
        if scenario == "estimates":
            self.ndpe_estimates_drive_the_approach()
            return
        self.assertTrue(self.call["pbvs/start"]().success)
        self.wait_thrust()
        self.estop_holds_neutral()
        self.watchdog_on_a_pulled_port()
        self.abort_holds_neutral()
        self.docks()
        self.killed_controller_leaves_the_mcu_neutral()

    def idle_holds_neutral(self):
        # autostart:=false: IDLE, no dock_goal, so the controller (in AUTO) holds neutral.
        self.assertEqual(self.phase(), DockingState.PHASE_IDLE)
        self.assertIsNotNone(self.wait_for(lambda: self.applied_after(time.monotonic() - 1.0, lambda m: True), 30),
                             "no applied PWM from stm32_sim")
        t0 = time.monotonic()
        time.sleep(2.0)
        seen = self.applied_between(t0, time.monotonic())
        self.assertTrue(seen and all(neutral(m) for m in seen), "thrust before /pbvs/start")
        cmd = self.last_command()
        self.assertIsNotNone(cmd, "controller publishes no ThrustCommand")
        self.assertEqual(cmd.mode, ThrustCommand.MODE_AUTO)

    def estop_holds_neutral(self):
        t0 = time.monotonic()
        self.estop.publish(Bool(True))
        hit = self.wait_for(lambda: self.applied_after(t0, neutral), 2.0)
        self.assertIsNotNone(hit, "estop did not give neutral at the MCU")
        rospy.loginfo("estop -> neutral at the MCU in %.0f ms", (hit[0] - t0) * 1e3)
        t1 = hit[0]
        time.sleep(2.0)
        held = self.applied_between(t1, time.monotonic())
        self.assertTrue(held and all(neutral(m) for m in held), "thrust while the estop was latched")
        self.assertIn("estop", self.last_command().reason.lower())
        self.estop.publish(Bool(False))
        self.wait_thrust()

    def watchdog_on_a_pulled_port(self):
        self.assertTrue(self.call["stm32_sim/unplug"]().success)
        t0 = time.monotonic()
        # No frames reach the MCU: its watchdog (200 ms) makes the outputs neutral.
        hit = self.wait_for(lambda: self.applied_after(t0, neutral), 2.0)
        self.assertIsNotNone(hit, "the MCU's watchdog did not give neutral with the port pulled")
        rospy.loginfo("port pulled -> neutral at the MCU in %.0f ms", (hit[0] - t0) * 1e3)
        time.sleep(1.0)
        self.assertIn("link", self.last_command().reason.lower(), "the controller should say the link is lost")
        self.assertTrue(self.call["stm32_sim/replug"]().success)
        self.wait_thrust()

    def abort_holds_neutral(self):
        self.assertTrue(self.call["pbvs/abort"]().success)
        self.assertIsNotNone(self.wait_for(lambda: self.phase() == DockingState.PHASE_ABORTED, 5.0),
                             "phase after /pbvs/abort: %s" % self.phase())
        t0 = time.monotonic()
        t_abort = rospy.get_time()  # sim time, the clock the controller's goal_timeout counts in
        # No goal after an abort: the controller's goal goes stale (goal_timeout 1 s) -> neutral.
        hit = self.wait_for(lambda: self.applied_after(t0, neutral), 5.0)
        self.assertIsNotNone(hit, "thrust went on after /pbvs/abort")
        # A small effort inside the ESC deadband is also a neutral PWM: the hold is judged from
        # when the last goal is surely stale, 1.5 s of sim time after the abort (goal_timeout 1 s),
        # however far a loaded host lets the simulator fall behind its 2x real time.
        self.assertIsNotNone(self.wait_for(lambda: rospy.get_time() >= t_abort + 1.5, 30.0),
                             "simulated time stopped after /pbvs/abort")
        t1 = time.monotonic()
        time.sleep(2.0)
        held = self.applied_between(t1, time.monotonic())
        self.assertTrue(held and all(neutral(m) for m in held), "thrust while ABORTED")
        self.assertEqual(self.phase(), DockingState.PHASE_ABORTED)

    def docks(self):
        timeout = rospy.get_param("~dock_timeout", 240.0)  # [s] wall
        self.assertTrue(self.call["pbvs/start"]().success, "no restart from ABORTED")
        self.assertIsNotNone(self.wait_for(lambda: self.phase() != DockingState.PHASE_ABORTED, 10.0))
        self.wait_docked(timeout)

    def wait_docked(self, timeout):
        done = self.wait_for(lambda: self.phase() in (DockingState.PHASE_DOCKED, DockingState.PHASE_ABORTED), timeout)
        self.assertEqual(done and self.phase(), DockingState.PHASE_DOCKED,
                         "not DOCKED within %.0f s: phase %s, %s" % (timeout, self.phase(),
                                                                    getattr(self.state, "reason", "")))
        time.sleep(3.0)  # settle, then judge on ground truth
        judged = docking_success(pose2d_from_pose_msg(self.truth), pose2d_from_pose_msg(self.dock))
        self.assertTrue(judged.success, judged.reason)
        self.assertFalse([c for c in self.contacts if c > 0.5], "hull contact faster than 0.5 m/s: %s" % self.contacts)

    def killed_controller_leaves_the_mcu_neutral(self):
        # The MCU arms only on valid frames, so after the controller dies its watchdog holds neutral.
        uri = rosgraph.Master("/check").lookupNode("/controller")
        code, _msg, pid = xmlrpc.client.ServerProxy(uri).getPid("/check")
        self.assertEqual(code, 1)
        t0 = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        time.sleep(1.0)
        late = self.applied_between(t0 + 0.5, time.monotonic())
        self.assertTrue(late and all(neutral(m) for m in late), "MCU not neutral after the controller died")
        self.assertIn("link_timeout", late[-1].reason)

    def ndpe_estimates_drive_the_approach(self):
        self.assertTrue(self.call["pbvs/start"]().success)
        timeout = rospy.get_param("~approach_timeout", 300.0)  # [s] wall: the model's load and the camera on 2 cores
        phases = (DockingState.PHASE_APPROACH, DockingState.PHASE_ALIGN, DockingState.PHASE_FINAL,
                  DockingState.PHASE_DOCKED)
        hit = self.wait_for(lambda: self.phase() in phases, timeout)
        s = self.state
        self.assertTrue(hit, "no approach within %.0f s on ndpe estimates: phase %s, %s accepted, %s rejected: %s"
                        % (timeout, self.phase(), s.accepted_estimates, s.rejected_estimates, s.reason))
        self.assertGreater(s.accepted_estimates, 0)
        self.wait_thrust()
        self.wait_docked(rospy.get_param("~dock_timeout", 300.0))
        s = self.state
        rospy.loginfo("docking_launch_ndpe: DOCKED at %.1f s sim time; %d accepted, %d rejected",
                      rospy.get_time(), s.accepted_estimates, s.rejected_estimates)


if __name__ == "__main__":
    rostest.rosrun("usv_docking", "docking_launch_check", DockingLaunchTest)
