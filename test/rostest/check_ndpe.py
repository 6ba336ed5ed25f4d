#!/usr/bin/env python3
"""rostest: ndpe_node on the simulator's fisheye, judged message by message.

``/estimator`` (sim.launch's ndpe_node): every estimate carries the stamp of a
fisheye image the simulator really published, is in the world frame, its
``world`` is tf world->base_link at that stamp (looked up here) composed with
its ``relative``, its covariance is finite with a positive diagonal, latency
>= 0, and its model_id is the checkpoint's. ``/ndpe_probe`` (a second
instance fed only from here) drops an rgb8 and a truncated mono8 image
without an estimate or a crash, then estimates on a good image.
"""

from __future__ import annotations

import copy
import math
import threading
import time
import unittest

import rosnode
import rospy
import rostest
import tf2_ros
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import Image

from usv_docking.msg import DockPoseEstimate

TOL = 1e-3  # [m], [rad]
IMAGE_TOPIC = "/camera/fisheye1/image_raw"
PROBE_IMAGE = "/ndpe_probe/image"


def wait_for(pred, timeout, step=0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())


def wrap(a):
    return math.atan2(math.sin(a), math.cos(a))


def compose(tf, rel):
    """(x, y, yaw) of W_T_B (a geometry_msgs/Transform, projected on the plane) * rel (Pose2D msg)."""
    t, q = tf.translation, tf.rotation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    c, s = math.cos(yaw), math.sin(yaw)
    return t.x + c * rel.x - s * rel.y, t.y + s * rel.x + c * rel.y, wrap(yaw + rel.theta)


class Collector:
    """Thread-safe list of messages from one topic."""

    def __init__(self, topic, kind, **kw):
        self.lock = threading.Lock()
        self.msgs = []
        self.sub = rospy.Subscriber(topic, kind, self.on, **kw)

    def on(self, msg):
        with self.lock:
            self.msgs.append(msg)

    def snapshot(self):
        with self.lock:
            return list(self.msgs)


class NdpeTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rospy.init_node("check_ndpe")
        cls.timeout = float(rospy.get_param("~timeout", 150.0))
        cls.n_estimates = int(rospy.get_param("~estimates", 8))
        model = rospy.get_param("~model")
        # The checkpoint's own id, whichever estimator it holds (torch is imported here only for that).
        from usv_docking.ndpe.checkpoint import read_checkpoint_file

        cls.model_id = str(read_checkpoint_file(model)["model_id"])
        cls.tf = tf2_ros.Buffer(cache_time=rospy.Duration(300.0))
        cls.tfl = tf2_ros.TransformListener(cls.tf)
        cls.lock = threading.Lock()
        cls.image_stamps = set()  # nanoseconds of every published fisheye image seen here
        cls.last_image = None
        rospy.Subscriber(IMAGE_TOPIC, Image, cls.on_image, queue_size=200, buff_size=2 ** 24, tcp_nodelay=True)
        cls.estimates = Collector("/estimator/estimate", DockPoseEstimate, queue_size=100)
        cls.probe_estimates = Collector("/ndpe_probe/estimate", DockPoseEstimate, queue_size=100)
        cls.diag = {}
        rospy.Subscriber("/diagnostics", DiagnosticArray, cls.on_diag, queue_size=50)
        cls.probe_pub = rospy.Publisher(PROBE_IMAGE, Image, queue_size=5)

    @classmethod
    def on_image(cls, msg):
        with cls.lock:
            cls.image_stamps.add(msg.header.stamp.to_nsec())
            cls.last_image = msg

    @classmethod
    def on_diag(cls, msg):
        with cls.lock:
            for s in msg.status:
                cls.diag[s.name] = {kv.key: kv.value for kv in s.values}

    def diag_of(self, node):
        with self.lock:
            for name, values in self.diag.items():
                if name.startswith(node + ":"):
                    return dict(values)
        return None

    def test_1_estimates_from_published_images(self):
        self.assertTrue(wait_for(lambda: self.last_image is not None, self.timeout), "no fisheye image")
        with self.lock:
            first = min(self.image_stamps)

        def fresh():  # estimates of images this checker was subscribed for
            return [e for e in self.estimates.snapshot() if e.header.stamp.to_nsec() >= first]

        ok = wait_for(lambda: len(fresh()) >= self.n_estimates, self.timeout, 0.1)
        self.assertTrue(ok, "%d of %d estimates from /estimator within %.0f s"
                        % (len(fresh()), self.n_estimates, self.timeout))
        world_frame = rospy.get_param("/estimator/world_frame")
        base_frame = rospy.get_param("/estimator/base_frame")
        self.assertEqual(world_frame, "camera_odom_frame")
        ests = fresh()
        # The node can publish an estimate before this checker has taken in the same image (its
        # own 848x800 subscription is slower on a busy machine): wait for it to catch up.
        newest = max(e.header.stamp.to_nsec() for e in ests)

        def caught_up():
            with self.lock:
                return max(self.image_stamps) >= newest

        self.assertTrue(wait_for(caught_up, 30.0, 0.05), "this checker never saw an image as new as the estimates")
        with self.lock:
            stamps = set(self.image_stamps)
        self.assertEqual(len({e.header.stamp.to_nsec() for e in ests}), len(ests), "one estimate per image")
        for e in ests:
            ns = e.header.stamp.to_nsec()
            self.assertIn(ns, stamps, "estimate stamp %d.%09d is no published image's" % (ns // 10 ** 9, ns % 10 ** 9))
            self.assertEqual(e.header.frame_id, world_frame)
            self.assertEqual(e.base_frame, base_frame)
            self.assertEqual(e.model_id, self.model_id)
            tf = self.tf.lookup_transform(world_frame, base_frame, e.header.stamp, rospy.Duration(5.0))
            x, y, th = compose(tf.transform, e.relative)
            self.assertAlmostEqual(e.world.x, x, delta=TOL)
            self.assertAlmostEqual(e.world.y, y, delta=TOL)
            self.assertLess(abs(wrap(e.world.theta - th)), TOL)
            vals = (e.relative.x, e.relative.y, e.relative.theta, e.world.x, e.world.y, e.world.theta)
            self.assertTrue(all(math.isfinite(v) for v in vals), vals)
            self.assertEqual(len(e.covariance), 9)
            self.assertTrue(all(math.isfinite(v) for v in e.covariance), list(e.covariance))
            self.assertTrue(all(e.covariance[4 * i] > 0.0 for i in range(3)), list(e.covariance))
            self.assertGreaterEqual(e.latency, 0.0)
            self.assertLess(e.latency, 10.0)
        # The boat drifts in the wind: the checks above ran at several different poses.
        d = ests[-1]
        rospy.loginfo("ndpe: %d estimates checked, last relative (%.2f, %.2f, %.2f) latency %.3f s, model %s",
                      len(ests), d.relative.x, d.relative.y, d.relative.theta, d.latency, d.model_id)
        self.assertTrue(wait_for(lambda: self.diag_of("estimator") is not None, 15.0), "no /diagnostics from ndpe")
        self.assertEqual(self.diag_of("estimator").get("model"), self.model_id)
        want = str(rospy.get_param("~precision", "") or "")
        if want:
            self.assertEqual(self.diag_of("estimator").get("precision"), want)

    def test_2_bad_images_are_dropped_not_fatal(self):
        self.assertTrue(wait_for(lambda: self.last_image is not None, self.timeout), "no fisheye image")
        self.assertTrue(wait_for(lambda: self.probe_pub.get_num_connections() > 0, self.timeout),
                        "ndpe_probe never subscribed to %s" % PROBE_IMAGE)
        self.assertTrue(wait_for(lambda: self.diag_of("ndpe_probe") is not None, 30.0), "no diagnostics from probe")
        time.sleep(0.5)  # the connection is up on both ends

        def recent():
            with self.lock:
                return copy.deepcopy(self.last_image)

        def bad_frames():
            return int((self.diag_of("ndpe_probe") or {}).get("bad_frames", "0"))

        # rgb8 at a real image stamp (tf exists there): only the encoding is wrong.
        good = recent()
        rgb = Image(header=good.header, height=good.height, width=good.width, encoding="rgb8",
                    step=3 * good.width, data=bytes(3 * good.width * good.height))
        self.probe_pub.publish(rgb)
        self.assertTrue(wait_for(lambda: bad_frames() >= 1, 20.0), "probe did not count the rgb8 frame")
        # mono8 whose data is shorter than step * height.
        short = recent()
        short.data = bytes(short.data[: len(short.data) // 2])
        self.probe_pub.publish(short)
        self.assertTrue(wait_for(lambda: bad_frames() >= 2, 20.0), "probe did not count the truncated frame")
        time.sleep(0.5)
        self.assertEqual(self.probe_estimates.snapshot(), [], "a bad image produced an estimate")
        self.assertTrue(rosnode.rosnode_ping("/ndpe_probe", max_count=1), "ndpe_probe died on bad images")
        # Still alive and working: good frames give their estimates. A keypoint estimator may decline a
        # frame in which it sees too little of the dock (counted as not_visible, no warning): then the
        # frames must have been processed without error, and still none counted bad.
        def counter(name):
            return int((self.diag_of("ndpe_probe") or {}).get(name, "0"))

        sent = []
        for _ in range(15):
            good = recent()
            sent.append(good.header.stamp)
            self.probe_pub.publish(good)
            if wait_for(lambda: len(self.probe_estimates.snapshot()) >= 1, 2.0):
                break
        ests = self.probe_estimates.snapshot()
        if ests:
            self.assertIn(ests[0].header.stamp, sent)
            self.assertEqual(ests[0].model_id, self.model_id)
        else:
            ok = wait_for(lambda: counter("not_visible") >= len(sent), 10.0)
            self.assertTrue(ok, "no estimate from ndpe_probe on %d good images, and not all declined as not visible"
                            % len(sent))
        self.assertEqual(counter("errors"), 0)
        self.assertEqual(bad_frames(), 2)


if __name__ == "__main__":
    rostest.rosrun("usv_docking", "ndpe_check", NdpeTest)
