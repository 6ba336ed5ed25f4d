#!/usr/bin/env python3
"""rostest: the simulator speaks the T265's topics on sim time, and MANUAL drives the boat."""

import math
import threading
import time
import unittest

import rospy
import rostest
import tf2_ros
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image

from usv_docking.srv import SetMode


class Recorder:
    def __init__(self, topic, kind):
        self.lock = threading.Lock()
        self.msgs = []
        rospy.Subscriber(topic, kind, self.on, queue_size=500, buff_size=2 ** 24)

    def on(self, msg):
        with self.lock:
            self.msgs.append(msg)

    def stamps(self):
        with self.lock:
            return [m.header.stamp.to_sec() for m in self.msgs]

    def last(self):
        with self.lock:
            return self.msgs[-1] if self.msgs else None


def wait_for(pred, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return False


def rate(stamps, t0, t1):
    """Messages per simulated second with stamps in [t0, t1)."""
    return sum(1 for s in stamps if t0 <= s < t1) / (t1 - t0)


class SimTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rospy.init_node("check_sim")
        cls.images = Recorder("/camera/fisheye1/image_raw", Image)
        cls.infos = Recorder("/camera/fisheye1/camera_info", CameraInfo)
        cls.odom = Recorder("/camera/odom/sample", Odometry)
        cls.truth = Recorder("/sim/ground_truth/odom", Odometry)
        cls.clock = []
        rospy.Subscriber("/clock", Clock, lambda m: cls.clock.append((time.monotonic(), m.clock.to_sec())))
        cls.tf = tf2_ros.Buffer()
        cls.tfl = tf2_ros.TransformListener(cls.tf)
        assert wait_for(lambda: len(cls.odom.msgs) > 400 and len(cls.images.msgs) > 30, 90), "no sim data"

    def test_1_topics_types_frames(self):
        self.assertTrue(rospy.get_param("/use_sim_time"))
        img = self.images.last()
        self.assertEqual((img.encoding, img.width, img.height), ("mono8", 848, 800))
        self.assertEqual(img.header.frame_id, "camera_fisheye1_optical_frame")
        self.assertEqual(len(img.data), 848 * 800)
        self.assertGreater(len(set(img.data[::97])), 10, "image looks blank")
        info = self.infos.last()
        self.assertEqual(info.distortion_model, "equidistant")
        self.assertEqual((info.width, info.height), (848, 800))
        self.assertGreater(info.K[0], 100.0)
        od = self.odom.last()
        self.assertEqual((od.header.frame_id, od.child_frame_id), ("camera_odom_frame", "camera_pose_frame"))
        self.assertGreater(od.pose.covariance[0], 0.0)

    def test_2_rates_on_sim_time(self):
        s = self.odom.stamps()
        t1 = s[-1]
        t0 = t1 - 1.5
        self.assertAlmostEqual(rate(s, t0, t1), 200.0, delta=10.0)
        si = self.images.stamps()
        t1 = si[-1]
        self.assertAlmostEqual(rate(si, t1 - 1.5, t1), 30.0, delta=3.0)
        # /clock advances and is the time base of the stamps.
        (w0, c0), (w1, c1) = self.clock[0], self.clock[-1]
        self.assertGreater(c1, c0)
        rospy.loginfo("sim realtime factor over the test: %.2f", (c1 - c0) / max(1e-6, w1 - w0))
        self.assertLess(abs(s[-1] - c1), 1.0)

    def test_3_tf_tree(self):
        for parent, child in (("camera_odom_frame", "camera_pose_frame"), ("camera_pose_frame", "base_link"),
                              ("base_link", "camera_fisheye1_optical_frame")):
            tf = self.tf.lookup_transform(parent, child, rospy.Time(0), rospy.Duration(5.0))
            self.assertEqual(tf.child_frame_id, child)
        mount = self.tf.lookup_transform("camera_pose_frame", "base_link", rospy.Time(0), rospy.Duration(5.0))
        # Same mount as config/frames.yaml's base_in_pose_frame (x -0.45 m).
        self.assertAlmostEqual(mount.transform.translation.x, rospy.get_param("/controller/base_in_pose_frame")[0],
                               places=6)

    def test_4_manual_mode_drives_the_boat(self):
        rospy.wait_for_service("/controller/set_mode", timeout=20)
        self.assertTrue(rospy.ServiceProxy("/controller/set_mode", SetMode)("MANUAL").success)
        start = self.truth.last()
        t_start = start.header.stamp.to_sec()
        pub = rospy.Publisher("/cmd_vel", Twist, queue_size=1)
        cmd = Twist()
        cmd.linear.x = 0.3
        deadline = time.monotonic() + 60
        moved = 0.0
        while time.monotonic() < deadline:
            pub.publish(cmd)
            time.sleep(0.1)
            now = self.truth.last()
            p0, p1 = start.pose.pose.position, now.pose.pose.position
            moved = math.hypot(p1.x - p0.x, p1.y - p0.y)
            if now.header.stamp.to_sec() - t_start > 6.0:
                break
        rospy.loginfo("MANUAL cmd_vel 0.3 m/s moved the simulated boat %.2f m", moved)
        self.assertGreater(moved, 0.8, "boat did not move under cmd_vel")
        # Forward, not backward: along the boat's heading.
        q = start.pose.pose.orientation
        yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
        p0, p1 = start.pose.pose.position, self.truth.last().pose.pose.position
        along = (p1.x - p0.x) * math.cos(yaw) + (p1.y - p0.y) * math.sin(yaw)
        self.assertGreater(along, 0.6)
        self.assertTrue(rospy.ServiceProxy("/controller/set_mode", SetMode)("STOP").success)


if __name__ == "__main__":
    rostest.rosrun("usv_docking", "sim_check", SimTest)
