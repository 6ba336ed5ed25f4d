"""controller_node: cascaded PID + the paper's mixer, out to the STM32 over UART.

Every cycle (``~rate_hz``, 50 Hz): look up ``~goal_frame`` (dock_goal) in
``~base_frame`` through tf2, take the body twist from odometry, run
:class:`usv_docking.control.cascade.CascadeController`, send the PWM to the
STM32 through :class:`usv_docking.stm32.link.SerialLink`, and publish the
command as ``ThrustCommand``. Anything wrong — estop, STOP mode, a stale goal,
stale or NaN odometry, a lost serial link — gives neutral PWM with the reason
in the message and on ``/diagnostics``.

The subscriber callbacks and the cycle timer are
:func:`~usv_docking.nodes.common.guarded`: an exception in any of them is
logged (throttled) and the node keeps running. odom and cmd_vel drop the
message (what they store goes stale, which the gate turns into neutral);
estop and the cycle send a neutral, disarmed frame to the STM32 at once. An
exception escaping the rospy.Timer would end the cycle for good, leaving the
MCU's watchdog as the only safety.

Subscribes
    ``odom`` (nav_msgs/Odometry, twist in the body frame), ``cmd_vel``
    (geometry_msgs/Twist, MANUAL mode), ``estop`` (std_msgs/Bool: True stops
    and latches until False).
Publishes
    ``~command`` (usv_docking/ThrustCommand) every cycle, ``/diagnostics``.
Services
    ``~set_mode`` (usv_docking/SetMode: STOP, MANUAL, AUTO).
Parameters
    ``config/controller.yaml`` (every one with its unit and range, from
    ``usv_docking.control.cascade.CONTROLLER_PARAMS`` and ``NODE_PARAMS``);
    ``~base_frame`` from ``config/frames.yaml``. Gains are live-tunable with
    dynamic_reconfigure (rqt_reconfigure). ``~startup_timeout`` (10 s, wall time): no
    odometry for this long gives one error saying where it should come from.

A port that does not open (missing, busy, permission denied) gives one error naming the
port and the fix (:func:`usv_docking.stm32.link.open_error_hint`), again only when the kind
of problem changes; meanwhile the output is neutral and the link retries every
``reconnect_interval``.
"""

from __future__ import annotations

import threading
import time

import rospy
import tf2_ros
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_updater import Updater
from dynamic_reconfigure.server import Server as ReconfigureServer
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from std_msgs.msg import Bool

from usv_docking.cfg import ControllerConfig as ControllerReconfigure
from usv_docking.control.cascade import (
    NODE_PARAMS,
    BodyTwist,
    CascadeController,
    ControlInputError,
    ControlInputs,
    ControllerConfig,
    ManualCommand,
    Mode,
    StampedGoal,
)
from usv_docking.geometry import GeometryError, transform3d_from_pose_msg
from usv_docking.msg import ThrustCommand
from usv_docking.nodes.common import TF_ERRORS, guarded, param, run_node
from usv_docking.srv import SetMode, SetModeResponse
from usv_docking.startup import SilenceWatch, silent_topic_hint
from usv_docking.stm32.link import SerialLink

#: [s] a port missing this soon after start is not reported yet (the simulated STM32 makes its pty then).
PORT_GRACE = 2.0


def node_params():
    """NODE_PARAMS read once from ``~``, validated against their table."""
    return {name: spec.validate(name, rospy.get_param("~" + name, spec.default)) for name, spec in NODE_PARAMS.items()}


class ControllerNode:
    def __init__(self):
        p = node_params()
        self.base_frame = param("base_frame", "base_link", str)
        self.goal_frame = p["goal_frame"]
        self.tf_timeout = rospy.Duration(p["tf_timeout"])
        self.period = 1.0 / p["rate_hz"]
        self.telemetry_timeout = p["telemetry_timeout"]
        self.ctrl = CascadeController(ControllerConfig.from_params(rospy.get_param("~", {})))
        self.mode = Mode.parse(p["initial_mode"])
        self.lock = threading.Lock()
        self.cycle_lock = threading.Lock()  # the serial link is used from one thread at a time
        self.twist = None
        self.manual = None
        self.estop = False
        self.bad_goal = 0
        self.last_out = None
        self.port_problem = None  # the kind of open failure last reported
        self.t_start = time.monotonic()
        self.odom_watch = SilenceWatch(param("startup_timeout", 10.0, float), time.monotonic())
        self.tf_buffer = tf2_ros.Buffer(cache_time=rospy.Duration(10.0))
        self.tf_listener = tf2_ros.TransformListener(self.tf_buffer)
        self.link = SerialLink(p["port"], p["baud"], write_timeout=p["write_timeout"],
                               reconnect_interval=p["reconnect_interval"], interbyte_timeout=p["interbyte_timeout"])
        self.pub = rospy.Publisher("~command", ThrustCommand, queue_size=10)
        # A dropped odom or cmd_vel message needs no action: what it would have stored goes stale,
        # and the cycle's safety gate turns that into neutral.
        rospy.Subscriber("odom", Odometry, guarded("controller", self.on_odom), queue_size=20)
        rospy.Subscriber("cmd_vel", Twist, guarded("controller", self.on_cmd_vel), queue_size=5)
        rospy.Subscriber("estop", Bool, guarded("controller", self.on_estop, self.neutral), queue_size=5)
        rospy.Service("~set_mode", SetMode, self.on_set_mode)
        self.reconfigure = ReconfigureServer(ControllerReconfigure, self.on_reconfigure)
        self.diag = Updater()
        self.diag.setHardwareID("stm32:%s" % p["port"])
        self.diag.add("controller", self.diagnose)
        rospy.on_shutdown(self.shutdown)
        rospy.loginfo("controller: %s mode, goal %s in %s, %.0f Hz; opening the STM32 port %s at %d baud",
                      self.mode.name, self.goal_frame, self.base_frame, p["rate_hz"], p["port"], p["baud"])
        if self.link.open():
            rospy.loginfo("controller: STM32 port %s open", p["port"])
        self.timer = rospy.Timer(rospy.Duration(self.period), guarded("controller", self.cycle, self.neutral),
                                 reset=True)

    # -- inputs (callbacks only store) -------------------------------------------

    def on_odom(self, msg):
        # NaN is passed through on purpose: the safety gate turns it into neutral with a reason.
        t = msg.twist.twist
        with self.lock:
            self.twist = BodyTwist(t.linear.x, t.angular.z, msg.header.stamp.to_sec())
            self.odom_watch.heard(time.monotonic())

    def on_cmd_vel(self, msg):
        with self.lock:
            self.manual = ManualCommand(msg.linear.x, msg.angular.z, rospy.get_time())

    def on_estop(self, msg):
        with self.lock:
            if msg.data and not self.estop:
                rospy.logwarn("controller: ESTOP engaged")
            elif not msg.data and self.estop:
                rospy.logwarn("controller: estop released (mode %s)", self.mode.name)
            self.estop = bool(msg.data)
        if msg.data:
            self.cycle(None)  # act now, not at the next tick

    def on_set_mode(self, req):
        try:
            mode = Mode.parse(req.mode)
        except ControlInputError as e:
            return SetModeResponse(success=False, message=str(e))
        with self.lock:
            old, self.mode = self.mode, mode
        rospy.loginfo("controller: mode %s -> %s", old.name, mode.name)
        return SetModeResponse(success=True, message="mode %s" % mode.name)

    def on_reconfigure(self, config, _level):
        try:
            self.ctrl.reconfigure(self.ctrl.config.updated(config))
        except ValueError as e:
            rospy.logerr("controller: reconfigure refused: %s", e)
            return self.ctrl.config.as_params()
        return config

    def lookup_goal(self):
        try:
            tf = self.tf_buffer.lookup_transform(self.base_frame, self.goal_frame, rospy.Time(0), self.tf_timeout)
        except TF_ERRORS as e:
            rospy.logdebug_throttle(5.0, "controller: no %s in %s: %s" % (self.goal_frame, self.base_frame, e))
            return None
        try:
            pose = transform3d_from_pose_msg(tf.transform).to_pose2d()
        except GeometryError as e:
            self.bad_goal += 1
            rospy.logwarn_throttle(2.0, "controller: bad %s transform (%d so far): %s" % (self.goal_frame, self.bad_goal, e))
            return None
        return StampedGoal(pose, tf.header.stamp.to_sec())

    # -- start-up problems, each said once --------------------------------------------

    def report_port(self):
        """One error when the port's problem changes kind (missing, busy, permission), one line when it opens."""
        prob = self.link.open_problem
        kind = prob[0] if prob else None
        if kind == self.port_problem or (prob is not None and time.monotonic() - self.t_start < PORT_GRACE):
            return
        if prob is not None:
            rospy.logerr("controller: %s. Holding neutral; retrying every %.1f s.", prob[1],
                         self.link.reconnect_interval)
        elif self.link.connected:
            rospy.loginfo("controller: STM32 port %s open", self.link.port)
        self.port_problem = kind

    def report_odometry(self, mono):
        with self.lock:
            what = self.odom_watch.check(mono)
        if what == "silent":
            rospy.logerr("controller: %s", silent_topic_hint(rospy.resolve_name("odom"), self.odom_watch.timeout,
                                                              "odometry"))
        elif what == "back":
            rospy.loginfo("controller: odometry arriving on %s", rospy.resolve_name("odom"))

    # -- the cycle ---------------------------------------------------------------

    def cycle(self, _event):
        with self.cycle_lock:
            self._cycle()

    def _cycle(self):
        mono = time.monotonic()
        with self.lock:
            mode, twist, manual, estop = self.mode, self.twist, self.manual, self.estop
        goal = self.lookup_goal() if mode == Mode.AUTO and not estop else None
        self.link.poll(mono)
        self.report_port()
        self.report_odometry(mono)
        inputs = ControlInputs(now=rospy.get_time(), mode=mode, goal=goal, twist=twist, manual=manual,
                               estop=estop, link_ok=self.link.telemetry_fresh(mono, self.telemetry_timeout))
        out = self.ctrl.step(inputs)
        # Sent every cycle, neutral included: the MCU replies to each frame, and
        # that telemetry is what lets the link count as fresh again.
        self.link.send_command(out.pwm_left, out.pwm_right, out.arm, mono)
        if out.reason and (self.last_out is None or self.last_out.reason != out.reason):
            rospy.logwarn_throttle(1.0, "controller: neutral/limited: %s" % out.reason)
        self.last_out = out
        msg = ThrustCommand()
        msg.header.stamp = rospy.Time.now()
        msg.header.frame_id = self.base_frame
        msg.mode = int(out.mode)
        msg.left_pwm, msg.right_pwm = float(out.pwm_left), float(out.pwm_right)
        msg.left_effort, msg.right_effort = out.effort_left, out.effort_right
        msg.reason = out.reason
        self.pub.publish(msg)
        self.diag.update()

    def neutral(self):
        """The safe state after a failed callback: one neutral, disarmed frame to the STM32 now."""
        n = self.ctrl.config.pwm_neutral
        with self.cycle_lock:
            self.link.send_command(n, n, False, time.monotonic())

    def diagnose(self, stat):
        out = self.last_out
        s = self.link.stats
        if out is None:
            stat.summary(DiagnosticStatus.WARN, "no cycle yet")
        elif out.fault:
            stat.summary(DiagnosticStatus.WARN if out.fault == "stop_mode" else DiagnosticStatus.ERROR,
                         "neutral: %s" % out.reason)
        else:
            stat.summary(DiagnosticStatus.OK, "%s, tracking" % out.mode.name)
        stat.add("mode", self.mode.name)
        stat.add("estop", str(self.estop))
        stat.add("link state", self.link.state.name)
        stat.add("link last error", self.link.last_error)
        for k, v in vars(s).items():
            stat.add("link " + k, str(v))
        if self.link.rtt_ms:
            stat.add("link rtt p50 [ms]", "%.2f" % self.link.rtt_percentile(50))
            stat.add("link rtt p99 [ms]", "%.2f" % self.link.rtt_percentile(99))
        return stat

    def shutdown(self):
        # Best effort: one neutral, disarmed frame; the MCU's watchdog covers a crash.
        try:
            self.timer.shutdown()
            n = self.ctrl.config.pwm_neutral
            with self.cycle_lock:
                self.link.send_command(n, n, False, time.monotonic())
                self.link.close()
        except Exception as e:  # noqa: BLE001 — shutdown must not raise
            rospy.logwarn("controller: shutdown: %s", e)


def main():
    run_node("controller", ControllerNode)
