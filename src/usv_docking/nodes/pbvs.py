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

Subscribes
    ``estimate`` (usv_docking/DockPoseEstimate): ndpe_node's, or an oracle's.
tf2
    looks up ``~world_frame`` → ``~base_frame``; broadcasts ``~world_frame`` →
    ``node/dock_frame`` and → ``node/goal_frame``.
Publishes
    ``~state`` (usv_docking/DockingState), ``~goal`` (geometry_msgs/PoseStamped),
    ``~dock`` (geometry_msgs/PoseStamped, the filtered dock, for rviz).
Services
    ``~start``, ``~abort`` (std_srvs/Trigger).
Parameters
    ``config/pbvs.yaml`` (sections ``filter``, ``supervisor``, ``geometry``,
    ``node``; every value with its unit) and ``~world_frame``/``~base_frame``
    from ``config/frames.yaml``.
"""

from __future__ import annotations

import math
import threading

import rospy
import tf2_ros
from geometry_msgs.msg import PoseStamped, TransformStamped
from std_srvs.srv import Trigger, TriggerResponse

from usv_docking.geometry import GeometryError, Pose2D, quaternion_from_yaw, transform3d_from_pose_msg
from usv_docking.msg import DockingState, DockPoseEstimate
from usv_docking.nodes.common import TF_ERRORS, guarded, param, run_node
from usv_docking.pbvs.dock_filter import DockFilter, estimate_from_msg
from usv_docking.pbvs.supervisor import PHASE_NAMES, DockingSupervisor, load_pbvs_config, sync_filter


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
        self.filter = DockFilter(self.cfg.filter)
        self.supervisor = DockingSupervisor(self.cfg.supervisor, self.cfg.geometry)
        self.tf_buffer = tf2_ros.Buffer(cache_time=rospy.Duration(10.0))
        self.tf_listener = tf2_ros.TransformListener(self.tf_buffer)
        self.tf = tf2_ros.TransformBroadcaster()
        self.state_pub = rospy.Publisher("~state", DockingState, queue_size=10)
        self.goal_pub = rospy.Publisher("~goal", PoseStamped, queue_size=10)
        self.dock_pub = rospy.Publisher("~dock", PoseStamped, queue_size=10)
        self.last_phase = None
        self.state_resets = 0  # the filter's, as last logged
        rospy.Subscriber("estimate", DockPoseEstimate, guarded("pbvs", self.on_estimate), queue_size=10)
        rospy.Service("~start", Trigger, self.on_start)
        rospy.Service("~abort", Trigger, self.on_abort)
        if self.cfg.node.autostart:
            self.supervisor.start(rospy.get_time())
        self.timer = rospy.Timer(rospy.Duration(1.0 / self.cfg.node.rate_hz),
                                 guarded("pbvs", self.cycle, self.safe_state))
        rospy.loginfo("pbvs: %s mode, goal frame %s in %s, %s", self.cfg.filter.mode, self.cfg.node.goal_frame,
                      self.world_frame, "started" if self.cfg.node.autostart else "waiting for ~start")

    def on_estimate(self, msg):
        with self.lock:
            r = self.filter.update(rospy.get_time(), estimate_from_msg(msg))
        # A "reset" (the filter's state went non-finite) is logged by the cycle, from the counter.
        if not r.accepted and r.outcome not in ("pending", "ignored", "reset"):
            rospy.logwarn_throttle(2.0, "pbvs: estimate rejected (%s): %s" % (r.outcome, r.detail))

    def on_start(self, _req):
        with self.lock:
            if self.cfg.node.reset_filter_on_start:
                self.filter.reset()
            ok = self.supervisor.start(rospy.get_time())
        return TriggerResponse(success=bool(ok), message="docking started" if ok else "already docking")

    def on_abort(self, _req):
        with self.lock:
            ok = self.supervisor.abort(rospy.get_time(), "abort requested")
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
            fs = self.filter.state(t)
            out = self.supervisor.update(t, world_T_base, fs)
            done = sync_filter(self.supervisor, self.filter, t)
            if done:
                fs = self.filter.state(t)
        for what in done:
            rospy.loginfo("pbvs: %s", what)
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
