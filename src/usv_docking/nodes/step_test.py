"""step_test_node: the MANUAL step test that ``identify BAG`` fits (step_test.launch).

Waits for odometry and for the controller's ``set_mode`` service, switches the
controller to MANUAL, then publishes ``cmd_vel`` through the schedule of
:func:`usv_docking.control.identify.step_schedule`: each step (v, omega) held
``~hold`` seconds, then ``~coast`` seconds at rest. At the end it publishes
zero, puts the controller in STOP and ends the launch as Ctrl-C does, so the
bag recorder closes its bag (``~end_launch``). Times are ROS time: simulated
time in the simulator, so ``realtime_factor`` shortens the test.

Publishes
    ``cmd_vel`` (geometry_msgs/Twist) at ``~rate`` (Hz, 20).
Subscribes
    ``odom`` (nav_msgs/Odometry): only to know the boat's odometry is up.
Parameters
    ``~steps`` (list of [v m/s, omega rad/s], identify.DEFAULT_STEPS), ``~hold`` (s, 8),
    ``~coast`` (s, 6), ``~settle`` (s, 2: at rest in MANUAL before the first step),
    ``~controller`` (str, ``controller``: the controller node whose ``set_mode`` is called),
    ``~end_launch`` (bool, true).
"""

from __future__ import annotations

import os
import signal
import threading
import time

import rospy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry

from usv_docking.control.identify import DEFAULT_STEPS, IdentifyError, step_schedule
from usv_docking.nodes.collect_cycler import launcher_pid
from usv_docking.nodes.common import ConfigError, param, run_node
from usv_docking.srv import SetMode


class StepTestNode:
    def __init__(self):
        steps = rospy.get_param("~steps", [list(s) for s in DEFAULT_STEPS])
        try:
            self.rows = step_schedule(steps, param("hold", 8.0, float), param("coast", 6.0, float),
                                      param("settle", 2.0, float))
        except (IdentifyError, TypeError, ValueError) as e:
            raise ConfigError("~steps/~hold/~coast: %s" % e) from None
        self.rate = param("rate", 20.0, float)
        if not self.rate > 0.0:
            raise ConfigError("~rate must be > 0 Hz, got %r" % self.rate)
        self.controller = param("controller", "controller", str).rstrip("/")
        self.pub = rospy.Publisher("cmd_vel", Twist, queue_size=5)
        self.odom_seen = threading.Event()
        rospy.Subscriber("odom", Odometry, lambda _m: self.odom_seen.set(), queue_size=1)

    def set_mode(self, mode):
        name = self.controller + "/set_mode"
        rospy.wait_for_service(name)
        r = rospy.ServiceProxy(name, SetMode)(mode)
        if not r.success:
            rospy.logerr("step_test: %s %s: %s", name, mode, r.message)
        return r.success

    def publish(self, v, w):
        msg = Twist()
        msg.linear.x, msg.angular.z = v, w
        self.pub.publish(msg)

    def run(self):
        rospy.loginfo("step_test: waiting for odometry on %s and %s/set_mode", rospy.resolve_name("odom"),
                      self.controller)
        while not rospy.is_shutdown() and not self.odom_seen.wait(1.0):
            pass
        if rospy.is_shutdown() or not self.set_mode("MANUAL"):
            return
        total = self.rows[-1][0]
        steps = sum(1 for _t, v, w in self.rows if v or w)
        rospy.loginfo("step_test: MANUAL; %d steps, %.0f s of ROS time", steps, total)
        t0 = rospy.get_time()
        period = rospy.Rate(self.rate)
        k = 0
        while not rospy.is_shutdown():
            el = rospy.get_time() - t0
            if el >= total:
                break
            while k + 1 < len(self.rows) and self.rows[k + 1][0] <= el:
                k += 1
                _t, v, w = self.rows[k]
                if v or w:
                    rospy.loginfo("step_test: step v %.2f m/s, omega %.2f rad/s at %.0f s", v, w, el)
            self.publish(self.rows[k][1], self.rows[k][2])
            try:
                period.sleep()
            except rospy.ROSTimeMovedBackwardsException:
                pass
        if rospy.is_shutdown():
            return
        self.publish(0.0, 0.0)
        self.set_mode("STOP")
        rospy.loginfo("step_test: done (%.0f s); controller in STOP; ending the launch", total)
        self.end_launch()
        rospy.signal_shutdown("step test done")

    def end_launch(self):
        if not param("end_launch", True, bool):
            return
        parent = launcher_pid()
        if parent is None:
            return
        os.kill(parent, signal.SIGINT)
        deadline = time.monotonic() + 30.0
        while not rospy.is_shutdown() and time.monotonic() < deadline:
            time.sleep(0.2)


def main():
    run_node("step_test", StepTestNode)
