#!/usr/bin/env python3
"""A scripted docking for the rviz test: what the T265, an estimator and the simulator would publish.

The boat (``camera_odom_frame -> base_link`` on tf) waits at the pre-dock point,
then drives straight in along the dock's axis and stops inside the docking area,
so that a real pbvs_node goes SEARCH -> APPROACH -> ALIGN -> FINAL -> DOCKED on
it; the fisheye frames are rendered by the simulator's renderer at the boat's
pose (for a real ndpe_node's overlay). Estimates on ``/estimator/estimate``:
the true dock plus noise, every seventh one a metre off (the filter rejects it).
Ground truth on ``/sim/ground_truth/*`` as sim_node publishes it. Runs until
killed. Wall clock; no /clock. ``~image_rate`` [Hz, 5]: how often a frame is rendered and sent.
"""

from __future__ import annotations

import numpy as np
import rospy
import tf2_ros
from geometry_msgs.msg import PoseStamped, TransformStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import CameraInfo, Image

from usv_docking.geometry import Pose2D, Transform3D, relative_pose
from usv_docking.msg import DockPoseEstimate
from usv_docking.sim.render import Renderer
from usv_docking.sim.simulation import Simulation

WAIT, SPEED, X0, X1 = 4.0, 0.4, -3.25, -0.05  # [s] at the pre-dock point, [m/s] in, [m] along the axis in D


def boat_in_dock(t: float) -> Pose2D:
    """The boat in D at ``t`` [s] since start."""
    s = min(1.0, max(0.0, (t - WAIT) * SPEED / (X1 - X0)))
    return Pose2D(X0 + s * (X1 - X0), 0.12 * (1 - s) + 0.03 * s, 0.06 * (1 - s) + 0.02 * s)


def tf_msg(parent, child, T: Transform3D, stamp) -> TransformStamped:
    m = TransformStamped()
    m.header.stamp, m.header.frame_id, m.child_frame_id = stamp, parent, child
    m.transform.translation.x, m.transform.translation.y, m.transform.translation.z = (float(v) for v in T.t)
    r = m.transform.rotation
    r.x, r.y, r.z, r.w = T.quaternion()
    return m


def pose_msg(p: Pose2D, frame: str, stamp) -> PoseStamped:
    m = PoseStamped()
    m.header.stamp, m.header.frame_id = stamp, frame
    m.pose.position.x, m.pose.position.y = p.x, p.y
    o = m.pose.orientation
    o.x, o.y, o.z, o.w = Transform3D.from_pose2d(p).quaternion()
    return m


def main():
    rospy.init_node("rviz_scene")
    sim = Simulation.from_files(seed=5, render=False)
    renderer = Renderer(sim.scene, sim.camera, sim.mount, sim.world_config.render)
    dock = sim.dock_pose
    info = sim.camera_info()
    rng = np.random.default_rng(0)
    tf = tf2_ros.TransformBroadcaster()
    static = tf2_ros.StaticTransformBroadcaster()
    static.sendTransform([tf_msg("base_link", "camera_fisheye1_optical_frame", sim.mount.base_T_optical,
                                 rospy.Time.now())])
    image_pub = rospy.Publisher("/camera/fisheye1/image_raw", Image, queue_size=1)
    info_pub = rospy.Publisher("/camera/fisheye1/camera_info", CameraInfo, queue_size=1)
    est_pub = rospy.Publisher("/estimator/estimate", DockPoseEstimate, queue_size=10)
    odom_pub = rospy.Publisher("/sim/ground_truth/odom", Odometry, queue_size=1)
    dock_pub = rospy.Publisher("/sim/ground_truth/dock", PoseStamped, queue_size=1, latch=True)
    every = max(1, int(round(30.0 / rospy.get_param("~image_rate", 5.0))))
    t0 = rospy.get_time()
    rate = rospy.Rate(30)
    k = 0
    while not rospy.is_shutdown():
        now = rospy.Time.now()
        boat = dock.compose(boat_in_dock(rospy.get_time() - t0))
        tf.sendTransform(tf_msg("camera_odom_frame", "base_link", Transform3D.from_pose2d(boat), now))
        if k % 3 == 0:
            rel = relative_pose(boat, dock)
            noisy = Pose2D.make(rel.x + rng.normal(0, 0.04) + (1.2 if k % 21 == 0 else 0.0),
                                rel.y + rng.normal(0, 0.04), rel.yaw + rng.normal(0, 0.02))
            e = DockPoseEstimate()
            e.header.stamp, e.header.frame_id, e.base_frame = now, "camera_odom_frame", "base_link"
            e.relative.x, e.relative.y, e.relative.theta = noisy
            e.world.x, e.world.y, e.world.theta = boat.compose(noisy)
            e.covariance = [0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.0025]
            e.model_id = "rviz_scene"
            est_pub.publish(e)
            o = Odometry()
            o.header.stamp, o.header.frame_id, o.child_frame_id = now, "sim_world", "base_link"
            o.pose.pose = pose_msg(boat, "sim_world", now).pose
            odom_pub.publish(o)
            dock_pub.publish(pose_msg(dock, "sim_world", now))
        if k % every == 0 and image_pub.get_num_connections() > 0:
            img = renderer.render(boat, t=rospy.get_time() - t0)
            m = Image()
            m.header.stamp, m.header.frame_id = now, "camera_fisheye1_optical_frame"
            m.height, m.width = img.shape
            m.encoding, m.step, m.data = "mono8", img.shape[1], img.tobytes()
            image_pub.publish(m)
            ci = CameraInfo()
            ci.header = m.header
            ci.width, ci.height, ci.distortion_model = info.width, info.height, info.distortion_model
            ci.D, ci.K, ci.R, ci.P = info.D, info.K, info.R, info.P
            info_pub.publish(ci)
        k += 1
        rate.sleep()



if __name__ == "__main__":
    main()
