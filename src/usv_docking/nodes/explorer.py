"""explorer_node: the simulator's teleoperator for data collection.

Drives the simulated boat around the pre-docking area by itself
(:class:`usv_docking.sim.explorer.Explorer`: random waypoints on the open side
of the dock out to 10 m, speeds like the paper's 0.24 ± 0.16 m/s, the dock
kept in the fisheye's view, astern when a waypoint lies away from the dock),
publishing ``cmd_vel`` for controller_node in MANUAL mode. It steers by the
simulator's ground truth — it plays the human at the joystick, and the data
logger still labels from the VIO odometry alone.

Subscribes
    ``sim/ground_truth/odom`` (nav_msgs/Odometry), ``sim/ground_truth/dock``
    (geometry_msgs/PoseStamped).
Publishes
    ``cmd_vel`` (geometry_msgs/Twist) at ``~rate``.
Parameters
    ``~rate`` (Hz, 10), ``~seed`` (int, 0), ``~max_distance`` (m, 10),
    ``~min_distance`` (m, 1), ``~speed_mean`` / ``~speed_std`` (m/s, 0.24 / 0.16).
"""

from __future__ import annotations

import threading

import rospy
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry

from usv_docking.geometry import GeometryError, pose2d_from_pose_msg
from usv_docking.nodes.common import param, run_node
from usv_docking.sim.explorer import Explorer, ExplorerConfig


class ExplorerNode:
    def __init__(self):
        self.config = ExplorerConfig(min_distance=param("min_distance", 1.0, float),
                                     max_distance=param("max_distance", 10.0, float),
                                     speed_mean=param("speed_mean", 0.24, float),
                                     speed_std=param("speed_std", 0.16, float))
        self.seed = param("seed", 0, int)
        self.lock = threading.Lock()
        self.pose = None
        self.explorer = None
        self.pub = rospy.Publisher("cmd_vel", Twist, queue_size=1)
        rospy.Subscriber("sim/ground_truth/odom", Odometry, self.on_truth, queue_size=5)
        rospy.Subscriber("sim/ground_truth/dock", PoseStamped, self.on_dock, queue_size=1)
        rospy.Timer(rospy.Duration(1.0 / param("rate", 10.0, float)), self.cycle, reset=True)

    def on_truth(self, msg):
        try:
            pose = pose2d_from_pose_msg(msg.pose.pose)
        except GeometryError:
            return
        with self.lock:
            self.pose = pose

    def on_dock(self, msg):
        with self.lock:
            self.explorer = Explorer(pose2d_from_pose_msg(msg.pose), self.seed, self.config)

    def cycle(self, _event):
        with self.lock:
            pose, explorer = self.pose, self.explorer
        if pose is None or explorer is None:
            return
        v, w = explorer.command(rospy.get_time(), pose)
        cmd = Twist()
        cmd.linear.x, cmd.angular.z = v, w
        self.pub.publish(cmd)


def main():
    run_node("explorer", ExplorerNode)
