"""oracle_estimator_node: dock estimates from the simulator's ground truth (oracle, open loop).

Stands in for the NDPE to separate perception from control in the closed-loop
trials: the true dock pose relative to the boat, plus Gaussian noise whose
position sigma grows with distance, expressed in the (drifting) VIO world
frame exactly as ndpe_node does: W_T_D^ = W_T_B(stamp) * dT^. Simulator only.
The noise model and field of view are :class:`usv_docking.loop.estimates.OracleModel`,
which the closed-loop library (``make bench-loop``) runs too.

With ``~mode: open_loop`` it is instead the baseline the paper argues visual
servoing beats: the dock pose is remembered once in the VIO frame, carrying the
drift VIO accumulated since the boat left the dock (``~excursion`` metres
travelled, at the simulated T265's ``vio.distance_drift`` per metre and
``vio.yaw_random_walk``), then followed through the drifting odometry with no
look at the dock again: dT^ = (W_T_B)^-1 * W_T_D(remembered).

Subscribes
    ``sim/ground_truth/odom`` (nav_msgs/Odometry), ``sim/ground_truth/dock``
    (geometry_msgs/PoseStamped).
tf2
    ``~world_frame`` → ``~base_frame`` at the truth's stamp.
Publishes
    ``~estimate`` (usv_docking/DockPoseEstimate), ``model_id`` "oracle".
Parameters
    ``~rate`` (Hz, 10), ``~sigma_position`` (m, 0.03), ``~sigma_position_per_m``
    (m per m of distance, 0.01), ``~sigma_yaw`` (rad, 0.02), ``~fov_deg`` (deg, 0: sees all
    around), ``~max_range`` (m, 0: any distance), ``~seed`` (int, 0),
    ``~mode`` (oracle | open_loop), ``~excursion`` (m, 60), ``~boat_config``
    (the simulator's boat YAML, for its VIO drift rates),
    ``~world_frame``, ``~base_frame`` (frames.yaml).
"""

from __future__ import annotations

import math
import threading

import numpy as np
import rospy
import tf2_ros
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry

from usv_docking.geometry import GeometryError, Pose2D, pose2d_from_pose_msg, relative_pose, transform3d_from_pose_msg
from usv_docking.loop.estimates import OracleModel
from usv_docking.msg import DockPoseEstimate
from usv_docking.nodes.common import TF_ERRORS, ConfigError, param, run_node
from usv_docking.sim.config import load_boat_config


class OracleNode:
    def __init__(self):
        self.world_frame = param("world_frame", "camera_odom_frame", str)
        self.base_frame = param("base_frame", "base_link", str)
        fov, max_range = param("fov_deg", 0.0, float), param("max_range", 0.0, float)
        try:
            self.model = OracleModel(param("sigma_position", 0.03, float), param("sigma_position_per_m", 0.01, float),
                                     param("sigma_yaw", 0.02, float), param("rate", 10.0, float),
                                     fov if fov > 0.0 else None, max_range if max_range > 0.0 else None)
        except ValueError as e:
            raise ConfigError("oracle: %s" % e) from e
        self.rng = np.random.RandomState(param("seed", 0, int))
        self.mode = param("mode", "oracle", str)
        if self.mode not in ("oracle", "open_loop"):
            raise ConfigError("~mode must be oracle or open_loop, got %r" % self.mode)
        self.remembered = None
        if self.mode == "open_loop":
            vio = load_boat_config(param("boat_config", "") or None).vio
            excursion = param("excursion", 60.0, float)
            # 1-sigma drift after `excursion` m at ~0.24 m/s (the paper's mean speed).
            self.drift_pos = vio.distance_drift * excursion
            self.drift_yaw = vio.yaw_random_walk * math.sqrt(excursion / 0.24)
        self.lock = threading.Lock()
        self.truth = None
        self.dock = None
        self.tf_buffer = tf2_ros.Buffer(cache_time=rospy.Duration(10.0))
        self.tf_listener = tf2_ros.TransformListener(self.tf_buffer)
        self.pub = rospy.Publisher("~estimate", DockPoseEstimate, queue_size=10)
        rospy.Subscriber("sim/ground_truth/odom", Odometry, self.on_truth, queue_size=5)
        rospy.Subscriber("sim/ground_truth/dock", PoseStamped, self.on_dock, queue_size=1)
        rospy.Timer(rospy.Duration(1.0 / self.model.rate_hz), self.cycle, reset=True)

    def on_truth(self, msg):
        with self.lock:
            self.truth = msg

    def on_dock(self, msg):
        with self.lock:
            self.dock = pose2d_from_pose_msg(msg.pose)

    def cycle(self, _event):
        with self.lock:
            truth, dock = self.truth, self.dock
        if truth is None or dock is None:
            return
        stamp = truth.header.stamp
        try:
            rel = relative_pose(pose2d_from_pose_msg(truth.pose.pose), dock)
            tf = self.tf_buffer.lookup_transform(self.world_frame, self.base_frame, stamp, rospy.Duration(0.05))
            world_T_base = transform3d_from_pose_msg(tf.transform).to_pose2d()
        except TF_ERRORS as e:
            rospy.logwarn_throttle(5.0, "oracle: no %s at the truth's stamp: %s" % (self.base_frame, e))
            return
        except GeometryError as e:
            rospy.logwarn_throttle(5.0, "oracle: bad pose: %s" % e)
            return
        if self.mode == "open_loop":
            if self.remembered is None:
                true_dock = world_T_base.compose(rel)  # where the dock is in the VIO frame now
                self.remembered = Pose2D.make(true_dock.x + self.rng.normal(0, self.drift_pos),
                                              true_dock.y + self.rng.normal(0, self.drift_pos),
                                              true_dock.yaw + self.rng.normal(0, self.drift_yaw))
                rospy.loginfo("oracle: open loop, dock remembered with %.2f m / %.2f deg of drift",
                              math.hypot(self.remembered.x - true_dock.x, self.remembered.y - true_dock.y),
                              math.degrees(self.remembered.yaw - true_dock.yaw))
            world = self.remembered
            noisy = relative_pose(world_T_base, world)
            cov = [0.02 ** 2, 0, 0, 0, 0.02 ** 2, 0, 0, 0, self.model.sigma_yaw ** 2]
        else:
            est = self.model.observe(self.rng, stamp.to_sec(), rel, world_T_base)
            if est is None:  # out of the field of view or range
                return
            noisy, world, cov = est.relative, est.world, list(est.covariance)
        m = DockPoseEstimate()
        m.header.stamp = stamp
        m.header.frame_id = self.world_frame
        m.base_frame = self.base_frame
        m.relative.x, m.relative.y, m.relative.theta = noisy
        m.world.x, m.world.y, m.world.theta = world
        m.covariance = cov
        m.latency = max(0.0, (rospy.Time.now() - stamp).to_sec())
        m.model_id = self.mode
        self.pub.publish(m)


def main():
    run_node("oracle_estimator", OracleNode)
