"""pbvs_node: position-based visual servo — a filtered dock pose and the goal, through tf2.

Each ``DockPoseEstimate`` is gated and fused into a filtered W_T_D
(:class:`usv_docking.pbvs.dock_filter.DockFilter`: its uncertainty, a χ²
test against the belief, a jump bound; hold when estimates go stale or are
rejected repeatedly; recovery on consistent evidence). At ``node/rate_hz`` the
:class:`usv_docking.pbvs.supervisor.DockingSupervisor` turns the belief and
the boat's pose into a phase and a goal, published through tf2 as
``world → dock`` and ``world → dock_goal`` (what controller_node follows).
No goal (IDLE, SEARCH before a belief, ABORTED) means no ``dock_goal``
broadcast: the controller's goal goes stale and it holds neutral.

The estimate callback and the cycle timer are :func:`~usv_docking.nodes.common.guarded`:
an exception in either is logged (throttled) and the node goes to its safe
state (no goal this cycle, a DockingState saying why) and keeps running; an
exception escaping a rospy.Timer would end the cycle for good. A filter state
that became non-finite (it resets itself, uninitialised) is logged as an error.
The cycle timer survives the clock going back (``reset=True``: a plain rospy.Timer's
thread ends when simulated time jumps back, a bag looping or ``/clock`` reset), and the
supervisor's phase timers move with a jump (logged, and counted on ``/diagnostics``).

Subscribes
    ``estimate`` (usv_docking/DockPoseEstimate): ndpe_node's, or an oracle's.
tf2
    looks up ``~world_frame`` → ``~base_frame``; broadcasts ``~world_frame`` →
    ``node/dock_frame`` and → ``node/goal_frame``.
Publishes
    ``~state`` (usv_docking/DockingState), ``~goal`` (geometry_msgs/PoseStamped),
    ``~dock`` (geometry_msgs/PoseStamped, the filtered dock, for rviz);
    ``/diagnostics`` (status ``pbvs: dock filter``, about once a second of wall time): the
    phase, estimates accepted and rejected with every rejection reason's count (``rejected
    <reason>``, 0 included), ignored, state and clock resets of the filter, boat poses
    refused as implausible, the supervisor's clock jumps and the last one;
    ``~markers`` (visualization_msgs/MarkerArray, :mod:`usv_docking.viz.markers`):
    built only while someone subscribes, at the cycle rate: the dock model's
    blocks and docking area at the belief (and, in the simulator, at the truth
    from ``sim/ground_truth/odom`` and ``sim/ground_truth/dock``, subscribed
    only while the markers are), the hull, the pre-dock point and the goal, the
    estimates of the last ``MARKER_ESTIMATE_AGE`` seconds with the filter's
    verdict, and a status text.
Services
    ``~start``, ``~abort`` (std_srvs/Trigger).
Parameters
    ``config/pbvs.yaml`` (sections ``filter``, ``supervisor``, ``geometry``,
    ``node``; every value with its unit) and ``~world_frame``/``~base_frame``
    from ``config/frames.yaml``.
"""

from __future__ import annotations

import collections
import math
import threading
import time

import rospy
import tf2_ros
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_updater import Updater
from geometry_msgs.msg import PoseStamped, TransformStamped
from nav_msgs.msg import Odometry
from std_srvs.srv import Trigger, TriggerResponse
from visualization_msgs.msg import MarkerArray

from usv_docking.dock_model import load_dock_model
from usv_docking.geometry import (
    GeometryError,
    Pose2D,
    pose2d_from_pose_msg,
    quaternion_from_yaw,
    transform3d_from_pose_msg,
)
from usv_docking.msg import DockingState, DockPoseEstimate
from usv_docking.nodes.common import TF_ERRORS, guarded, param, run_node
from usv_docking.pbvs.core import PbvsCore
from usv_docking.pbvs.dock_filter import REJECT_REASONS, estimate_from_msg
from usv_docking.pbvs.supervisor import PHASE_NAMES, load_pbvs_config
from usv_docking.viz.markers import MarkerScene, build_markers, estimate_view, status_text

#: Estimates drawn on ``~markers``: those received in the last this many seconds [s] (at most 30).
MARKER_ESTIMATE_AGE = 3.0


def pose_msg(pose: Pose2D, frame: str, stamp) -> PoseStamped:
    m = PoseStamped()
    m.header.stamp = stamp
    m.header.frame_id = frame
    m.pose.position.x, m.pose.position.y = pose.x, pose.y
    o = m.pose.orientation
    o.x, o.y, o.z, o.w = quaternion_from_yaw(pose.yaw)
    return m


def transform_msg(pose: Pose2D, parent: str, child: str, stamp) -> TransformStamped:
    t = TransformStamped()
    t.header.stamp = stamp
    t.header.frame_id = parent
    t.child_frame_id = child
    t.transform.translation.x, t.transform.translation.y = pose.x, pose.y
    r = t.transform.rotation
    r.x, r.y, r.z, r.w = quaternion_from_yaw(pose.yaw)
    return t


class PbvsNode:
    def __init__(self):
        self.cfg = load_pbvs_config(rospy.get_param("~", {}))
        self.world_frame = param("world_frame", "camera_odom_frame", str)
        self.base_frame = param("base_frame", "base_link", str)
        self.lock = threading.Lock()
        self.core = PbvsCore(self.cfg)  # the same object the closed-loop library runs (usv_docking.loop)
        self.filter, self.supervisor = self.core.filter, self.core.supervisor
        self.tf_buffer = tf2_ros.Buffer(cache_time=rospy.Duration(10.0))
        self.tf_listener = tf2_ros.TransformListener(self.tf_buffer)
        self.tf = tf2_ros.TransformBroadcaster()
        self.state_pub = rospy.Publisher("~state", DockingState, queue_size=10)
        self.goal_pub = rospy.Publisher("~goal", PoseStamped, queue_size=10)
        self.dock_pub = rospy.Publisher("~dock", PoseStamped, queue_size=10)
        self.marker_pub = rospy.Publisher("~markers", MarkerArray, queue_size=1)
        self.dock_model = load_dock_model()
        self.recent = collections.deque(maxlen=30)  # (receipt time, EstimateView): drawn once, on arrival
        self.truth_subs = None  # the simulator's ground truth, subscribed while ~markers is
        self.truth = {}
        self.draw = guarded("pbvs", self.markers)  # a drawing bug never fails the cycle (no safe state)
        self.keep = guarded("pbvs", self.keep_estimate)  # ... nor the estimate's filter update
        self.last_phase = None
        self.state_resets = 0  # the filter's, as last logged
        self.clock_jumps = 0  # the supervisor's, as last logged
        self.diag = Updater()
        self.diag.setHardwareID("pbvs")
        self.diag.add("dock filter", self.diagnose)  # published as "pbvs: dock filter"
        self.diag_wall = time.monotonic()
        self.last_fs = None
        rospy.Subscriber("estimate", DockPoseEstimate, guarded("pbvs", self.on_estimate), queue_size=10)
        rospy.Service("~start", Trigger, self.on_start)
        rospy.Service("~abort", Trigger, self.on_abort)
        if self.cfg.node.autostart:
            self.core.start(rospy.get_time())
        # reset=True: a plain rospy.Timer's thread ends (ROSTimeMovedBackwardsException) when the clock goes back.
        self.timer = rospy.Timer(rospy.Duration(1.0 / self.cfg.node.rate_hz),
                                 guarded("pbvs", self.cycle, self.safe_state), reset=True)
        rospy.loginfo("pbvs: %s mode, goal frame %s in %s, %s", self.cfg.filter.mode, self.cfg.node.goal_frame,
                      self.world_frame, "started" if self.cfg.node.autostart else "waiting for ~start")

    def on_estimate(self, msg):
        est = estimate_from_msg(msg)
        with self.lock:
            t = rospy.get_time()
            r = self.core.on_estimate(t, est)
        if self.marker_pub.get_num_connections() > 0:  # drawn once, on arrival; nothing kept for nobody
            self.keep(t, est, r)
        # A "reset" (the filter's state went non-finite) is logged by the cycle, from the counter.
        if not r.accepted and r.outcome not in ("pending", "ignored", "reset"):
            rospy.logwarn_throttle(2.0, "pbvs: estimate rejected (%s): %s" % (r.outcome, r.detail))

    def on_start(self, _req):
        with self.lock:
            ok = self.core.start(rospy.get_time())
        return TriggerResponse(success=bool(ok), message="docking started" if ok else "already docking")

    def on_abort(self, _req):
        with self.lock:
            ok = self.core.abort(rospy.get_time(), "abort requested")
        return TriggerResponse(success=bool(ok), message="aborted" if ok else "not docking")

    def boat_pose(self):
        try:
            tf = self.tf_buffer.lookup_transform(self.world_frame, self.base_frame, rospy.Time(0), rospy.Duration(0.02))
            return transform3d_from_pose_msg(tf.transform).to_pose2d()
        except TF_ERRORS as e:
            rospy.logwarn_throttle(5.0, "pbvs: no %s in %s: %s" % (self.base_frame, self.world_frame, e))
        except GeometryError as e:
            rospy.logwarn_throttle(5.0, "pbvs: bad boat transform: %s" % e)
        return None

    def cycle(self, _event):
        t = rospy.get_time()
        world_T_base = self.boat_pose()
        with self.lock:
            out, fs, done = self.core.cycle(t, world_T_base)
            self.last_fs = fs
        for what in done:
            rospy.loginfo("pbvs: %s", what)
        if self.supervisor.clock_jumps > self.clock_jumps:
            self.clock_jumps = self.supervisor.clock_jumps
            rospy.logwarn_throttle(2.0, "pbvs: %s" % self.supervisor.last_clock_jump)
        if fs.state_resets > self.state_resets:
            self.state_resets = fs.state_resets
            rospy.logerr_throttle(2.0, "pbvs: the dock filter's state became non-finite, belief forgotten (%d so far); "
                                  "filter: %s" % (fs.state_resets, fs.last_reason))
        now = rospy.Time.now()
        if out.phase != self.last_phase:
            rospy.loginfo("pbvs: phase %s: %s", PHASE_NAMES[out.phase], out.reason)
            self.last_phase = out.phase
        transforms = []
        if fs.belief is not None:
            transforms.append(transform_msg(fs.belief, self.world_frame, self.cfg.node.dock_frame, now))
            self.dock_pub.publish(pose_msg(fs.belief, self.world_frame, now))
        if out.goal is not None:
            transforms.append(transform_msg(out.goal, self.world_frame, self.cfg.node.goal_frame, now))
            self.goal_pub.publish(pose_msg(out.goal, self.world_frame, now))
        if transforms:
            self.tf.sendTransform(transforms)
        s = DockingState()
        s.header.stamp = now
        s.header.frame_id = self.world_frame
        s.phase = out.phase
        nan = Pose2D(math.nan, math.nan, math.nan)
        s.dock.x, s.dock.y, s.dock.theta = fs.belief if fs.belief is not None else nan
        s.goal.x, s.goal.y, s.goal.theta = out.goal if out.goal is not None else nan
        s.distance_error, s.heading_error = out.distance_error, out.heading_error
        s.accepted_estimates, s.rejected_estimates = fs.accepted, fs.rejected
        for rule, n in self.supervisor.rule_counts.items():
            setattr(s, rule, n)
        s.reason = out.reason
        self.state_pub.publish(s)
        self.draw(t, now, world_T_base, fs, out)
        # On wall time: diagnostic_updater's own period is on ROS time and stops after a jump back.
        if time.monotonic() - self.diag_wall >= 1.0:
            self.diag_wall = time.monotonic()
            self.diag.force_update()

    def diagnose(self, stat):
        fs, sup = self.last_fs, self.supervisor
        if fs is None:
            stat.summary(DiagnosticStatus.WARN, "no cycle yet")
            return stat
        level = DiagnosticStatus.OK
        if fs.state_resets or sup.refused_poses or sup.clock_jumps or fs.clock_resets:
            level = DiagnosticStatus.WARN
        stat.summary(level, "%s: %s" % (PHASE_NAMES[sup.phase], sup.reason))
        stat.add("phase", PHASE_NAMES[sup.phase])
        stat.add("accepted", str(fs.accepted))
        stat.add("rejected", str(fs.rejected))
        for reason in REJECT_REASONS:
            stat.add("rejected " + reason, str(fs.rejected_by_reason.get(reason, 0)))
        stat.add("ignored", str(fs.ignored))
        stat.add("filter last", fs.last_reason)
        stat.add("filter state resets", str(fs.state_resets))
        stat.add("filter clock resets", str(fs.clock_resets))
        stat.add("boat poses refused", str(sup.refused_poses))
        stat.add("clock jumps", str(sup.clock_jumps))
        stat.add("last clock jump", sup.last_clock_jump)
        return stat

    def markers(self, t, now, world_T_base, fs, out):
        """``~markers``, only while someone subscribes (and the truth's subscriptions only then)."""
        if self.marker_pub.get_num_connections() == 0:
            if self.truth_subs is not None:
                for sub in self.truth_subs:
                    sub.unregister()
                self.truth_subs = None
                self.truth = {}
            return
        if self.truth_subs is None:
            self.truth_subs = [
                rospy.Subscriber("sim/ground_truth/odom", Odometry, guarded("pbvs", self.on_truth_odom),
                                 queue_size=1),
                rospy.Subscriber("sim/ground_truth/dock", PoseStamped, guarded("pbvs", self.on_truth_dock),
                                 queue_size=1)]
        with self.lock:
            recent = [v for tr, v in self.recent if t - tr <= MARKER_ESTIMATE_AGE]
        truth = None
        boat_true, dock_true = self.truth.get("boat"), self.truth.get("dock")
        if world_T_base is not None and boat_true is not None and dock_true is not None:
            # The true dock seen from the true boat, put at the boat's pose in W: where the dock is
            # in the frame the stack works in (the simulator's own frame is not W: VIO drifts).
            truth = world_T_base.compose(boat_true.inverse().compose(dock_true))
        belief = fs.belief
        scene = MarkerScene(
            frame=self.world_frame, stamp=now, dock=self.dock_model, hull=self.cfg.geometry.hull,
            belief=belief, truth=truth, boat=world_T_base,
            predock=belief.compose(Pose2D(self.supervisor.predock_x, 0.0, 0.0)) if belief is not None else None,
            goal=out.goal, estimates=recent,
            status=status_text(PHASE_NAMES[out.phase], out.distance_error, out.heading_error, fs.accepted,
                               fs.rejected, self.supervisor.rule_counts, out.reason))
        self.marker_pub.publish(build_markers(scene))

    def keep_estimate(self, t, est, r):
        view = estimate_view(est, r)
        with self.lock:
            self.recent.append((t, view))

    def on_truth_odom(self, msg):
        self.truth["boat"] = pose2d_from_pose_msg(msg.pose.pose)

    def on_truth_dock(self, msg):
        self.truth["dock"] = pose2d_from_pose_msg(msg.pose)

    def safe_state(self):
        """After a failed cycle: no goal was broadcast (the controller's goal goes stale: neutral);
        say so on ``~state``."""
        s = DockingState()
        s.header.stamp = rospy.Time.now()
        s.header.frame_id = self.world_frame
        s.phase = self.supervisor.phase
        s.dock.x = s.dock.y = s.dock.theta = math.nan
        s.goal.x = s.goal.y = s.goal.theta = math.nan
        s.distance_error = s.heading_error = math.nan
        s.accepted_estimates, s.rejected_estimates = self.filter.accepted, self.filter.rejected
        s.reason = "pbvs: cycle failed (see the log): no goal this cycle"
        self.state_pub.publish(s)


def main():
    run_node("pbvs", PbvsNode)
