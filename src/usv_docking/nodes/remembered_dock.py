"""remembered_dock_node: dock estimates from odometry alone (the open-loop baseline).

Publishes, for each odometry sample (decimated to ``~rate``), where the dock
remembered in the world frame lies relative to the boat, in the same
``DockPoseEstimate`` the NDPE publishes. With VIO drift this is what the paper
argues visual servoing beats; it is also how a dock pose is marked.

Subscribes
    ``odom`` (nav_msgs/Odometry): the T265's ``/camera/odom/sample``.
Publishes
    ``~estimate`` (usv_docking/DockPoseEstimate), stamp = the odometry stamp.
Services
    ``~mark_dock`` (std_srvs/Trigger): "the boat is docked now".
Parameters (see config/remembered_dock.yaml)
    ``~world_frame`` (str, camera_odom_frame), ``~base_frame`` (str, base_link),
    ``~dock_source`` (first_odometry | param | service, first_odometry),
    ``~dock_pose`` ([x m, y m, yaw rad], required for source param),
    ``~base_in_pose_frame`` ([x m, y m, yaw rad], base_link in camera_pose_frame),
    ``~rate`` (Hz, 10; 0 = every odometry message).
"""

from __future__ import annotations

import math

import rospy
from nav_msgs.msg import Odometry
from std_srvs.srv import Trigger, TriggerResponse

from usv_docking.dock_memory import DockMemory, DockMemoryError, pose_from_param
from usv_docking.geometry import GeometryError, pose2d_from_odometry
from usv_docking.msg import DockPoseEstimate
from usv_docking.nodes.common import ConfigError, param, run_node


class RememberedDockNode:
    def __init__(self):
        self.world_frame = param("world_frame", "camera_odom_frame", str)
        self.base_frame = param("base_frame", "base_link", str)
        source = param("dock_source", "first_odometry", str)
        mount = pose_from_param(param("base_in_pose_frame", [0.0, 0.0, 0.0]), "base_in_pose_frame")
        dock = pose_from_param(param("dock_pose"), "dock_pose") if source == "param" else None
        rate = param("rate", 10.0, float)
        if not (rate >= 0.0 and math.isfinite(rate)):
            raise ConfigError("~rate must be >= 0 Hz, got %r" % rate)
        self.period = 1.0 / rate if rate > 0 else 0.0
        self.memory = DockMemory(mount, source, dock)
        self.bad_odometry = 0
        self.last_stamp = None
        self.pub = rospy.Publisher("~estimate", DockPoseEstimate, queue_size=10)
        rospy.Service("~mark_dock", Trigger, self.on_mark)
        rospy.Subscriber("odom", Odometry, self.on_odom, queue_size=50)
        rospy.loginfo("remembered_dock: dock source %s, world frame %s", source, self.world_frame)

    def on_mark(self, _req):
        try:
            d = self.memory.mark()
        except DockMemoryError as e:
            return TriggerResponse(success=False, message=str(e))
        msg = "dock marked at x=%.3f y=%.3f yaw=%.3f (scene %d)" % (d.x, d.y, d.yaw, self.memory.scene)
        rospy.loginfo("remembered_dock: %s", msg)
        return TriggerResponse(success=True, message=msg)

    def on_odom(self, odom):
        try:
            fix = self.memory.update(pose2d_from_odometry(odom))
        except GeometryError as e:
            self.bad_odometry += 1
            rospy.logwarn_throttle(2.0, "remembered_dock: dropped bad odometry (%d so far): %s" % (self.bad_odometry, e))
            return
        t = odom.header.stamp.to_sec()
        if fix is None or (self.last_stamp is not None and t - self.last_stamp < self.period):
            return
        self.last_stamp = t
        cov = odom.pose.covariance  # 6x6 row-major over (x, y, z, roll, pitch, yaw)
        out = DockPoseEstimate()
        out.header.stamp = odom.header.stamp
        out.header.frame_id = self.world_frame
        out.base_frame = self.base_frame
        out.relative.x, out.relative.y, out.relative.theta = fix.relative
        out.world.x, out.world.y, out.world.theta = fix.world_T_dock
        # VIO's own reported uncertainty only; its drift is not in it.
        out.covariance = [cov[0], cov[1], cov[5], cov[6], cov[7], cov[11], cov[30], cov[31], cov[35]]
        out.latency = max(0.0, (rospy.Time.now() - odom.header.stamp).to_sec())
        out.model_id = "remembered_dock"
        self.pub.publish(out)


def main():
    run_node("remembered_dock", RememberedDockNode)
