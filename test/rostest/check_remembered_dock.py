#!/usr/bin/env python3
"""rostest: remembered_dock_node wiring, labels, bad input, services and loopback-only binding."""

import math
import socket
import threading
import unittest
from urllib.parse import urlparse

import rosgraph
import rospy
import rostest
from nav_msgs.msg import Odometry
from std_srvs.srv import Trigger

from usv_docking.geometry import quaternion_from_yaw
from usv_docking.msg import DockPoseEstimate

ODOM = "/camera/odom/sample"
EST = "/remembered_dock/estimate"


def listen_addresses():
    """{port: [local addresses]} of every listening TCP socket, from /proc/net/tcp{,6}."""
    out = {}
    for path, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        try:
            with open(path) as f:
                rows = f.read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            fields = row.split()
            if fields[3] != "0A":  # TCP_LISTEN
                continue
            hexaddr, hexport = fields[1].split(":")
            raw = bytes.fromhex(hexaddr)
            if v6:
                words = b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
                addr = socket.inet_ntop(socket.AF_INET6, words)
                if addr.startswith("::ffff:"):
                    addr = addr[len("::ffff:"):]
            else:
                addr = socket.inet_ntop(socket.AF_INET, raw[::-1])
            out.setdefault(int(hexport, 16), []).append(addr)
    return out


def odometry(x, y, yaw, stamp, q=None):
    m = Odometry()
    m.header.stamp = stamp
    m.header.frame_id = "camera_odom_frame"
    m.child_frame_id = "camera_pose_frame"
    m.pose.pose.position.x, m.pose.pose.position.y = x, y
    (m.pose.pose.orientation.x, m.pose.pose.orientation.y,
     m.pose.pose.orientation.z, m.pose.pose.orientation.w) = q if q is not None else quaternion_from_yaw(yaw)
    m.pose.covariance[0] = 0.01
    m.pose.covariance[35] = 0.002
    return m


class RememberedDockTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rospy.init_node("check_remembered_dock")
        cls.lock = threading.Lock()
        cls.received = []
        cls.sub = rospy.Subscriber(EST, DockPoseEstimate, cls.on_estimate, queue_size=100)
        cls.pub = rospy.Publisher(ODOM, Odometry, queue_size=10)
        # Both directions connected before the first message, or it is lost on a busy machine.
        deadline = rospy.Time.now() + rospy.Duration(30)
        while (cls.pub.get_num_connections() == 0 or cls.sub.get_num_connections() == 0) \
                and rospy.Time.now() < deadline:
            rospy.sleep(0.05)
        rospy.sleep(0.2)

    @classmethod
    def on_estimate(cls, msg):
        with cls.lock:
            cls.received.append(msg)

    def send_and_wait(self, msg, expect=True, timeout=5.0):
        with self.lock:
            n = len(self.received)
        self.pub.publish(msg)
        deadline = rospy.Time.now() + rospy.Duration(timeout if expect else 1.0)
        while rospy.Time.now() < deadline:
            with self.lock:
                if len(self.received) > n:
                    return self.received[-1]
            rospy.sleep(0.02)
        return None

    def test_1_labels_match_hand_computed(self):
        self.assertGreater(self.pub.get_num_connections(), 0, "node never subscribed to odometry")
        t0 = rospy.Time(1000, 0)
        # First odometry: the boat is docked; camera pose at the origin, so the
        # dock (base_link) is at (-0.5, 0, 0).
        first = self.send_and_wait(odometry(0.0, 0.0, 0.0, t0))
        self.assertIsNotNone(first, "no DockPoseEstimate received")
        self.assertAlmostEqual(first.relative.x, 0.0, places=9)
        self.assertAlmostEqual(first.world.x, -0.5, places=9)
        # Camera pose at (2, 1) facing +y: base_link at (2, 0.5); the dock lies
        # 0.5 m behind and 2.5 m to the left, rotated -90 deg (worked by hand).
        t1 = rospy.Time(1001, 500)
        est = self.send_and_wait(odometry(2.0, 1.0, math.pi / 2, t1))
        self.assertIsNotNone(est)
        self.assertAlmostEqual(est.relative.x, -0.5, places=9)
        self.assertAlmostEqual(est.relative.y, 2.5, places=9)
        self.assertAlmostEqual(est.relative.theta, -math.pi / 2, places=9)
        self.assertAlmostEqual(est.world.x, -0.5, places=9)
        self.assertEqual(est.header.stamp, t1, "stamp must be the odometry's, not publication time")
        self.assertEqual(est.header.frame_id, "camera_odom_frame")
        self.assertEqual(est.base_frame, "base_link")
        self.assertEqual(est.model_id, "remembered_dock")
        self.assertAlmostEqual(est.covariance[0], 0.01)
        self.assertAlmostEqual(est.covariance[8], 0.002)

    def test_2_bad_odometry_is_dropped_and_node_survives(self):
        nan = float("nan")
        self.assertIsNone(self.send_and_wait(odometry(nan, 0.0, 0.0, rospy.Time(1002)), expect=False))
        self.assertIsNone(self.send_and_wait(odometry(0.0, 0.0, 0.0, rospy.Time(1003), q=(0, 0, 0, 0)), expect=False))
        est = self.send_and_wait(odometry(1.0, 0.0, 0.0, rospy.Time(1004)))
        self.assertIsNotNone(est, "node stopped publishing after bad odometry")
        self.assertAlmostEqual(est.relative.x, -1.0, places=9)

    def test_3_mark_dock_service(self):
        rospy.wait_for_service("/remembered_dock/mark_dock", timeout=5.0)
        mark = rospy.ServiceProxy("/remembered_dock/mark_dock", Trigger)
        resp = mark()
        self.assertTrue(resp.success, resp.message)
        est = self.send_and_wait(odometry(1.0, 0.0, 0.0, rospy.Time(1005)))
        self.assertAlmostEqual(est.relative.x, 0.0, places=9)
        self.assertAlmostEqual(est.world.x, 0.5, places=9)

    def test_4_everything_on_loopback(self):
        master_uri = rosgraph.get_master_uri()
        self.assertIn(urlparse(master_uri).hostname, ("localhost", "127.0.0.1"), master_uri)
        node_uri = rosgraph.Master("/check").lookupNode("/remembered_dock")
        host, port = urlparse(node_uri).hostname, urlparse(node_uri).port
        self.assertIn(host, ("localhost", "127.0.0.1"), node_uri)
        # The master's and the node's sockets must listen on loopback only
        # (read from the kernel's socket table: no traffic is sent anywhere).
        listening = listen_addresses()
        for p in (urlparse(master_uri).port, port):
            self.assertIn(p, listening, "port %d is not listening" % p)
            for addr in listening[p]:
                self.assertTrue(addr.startswith("127.") or addr == "::1", "port %d listens on %s" % (p, addr))


if __name__ == "__main__":
    rostest.rosrun("usv_docking", "remembered_dock_check", RememberedDockTest)
