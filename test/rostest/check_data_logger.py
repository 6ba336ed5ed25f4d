#!/usr/bin/env python3
"""rostest: data_logger_node end to end, checked on disk.

The test publishes synthetic 848x800 mono8 images at 30 Hz and odometry at
200 Hz with synthetic stamps: odometry k at T0 + k * 5 ms, each image 1 ms
after the odometry sample of its tick (within the 5 ms slop). The camera pose
of every odometry sample is known, so every label row is checked against dT
computed by hand from the row's odometry stamp.

Phases (one continuous stream):
  A  0.6 s docked and still at the origin: the first odometry marks the dock,
     one pair is kept, the rest are the min-motion filter's duplicates;
  B  2 s on an arc at 1 m/s, 0.5 rad/s (3.3 cm per frame: every frame kept),
     with one rgb8 image, one 640x480 image and one image whose odometry is NaN;
  C  0.5 s still at the arc's end, then ~mark_dock: a new scene with that dock;
  D  1 s straight on from there, ~stop, ~start, 0.3 s more, ~stop.
"""

from __future__ import annotations

import math
import os
import shutil
import threading
import time
import unittest

import numpy as np
import rospy
import rostest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger

from usv_docking.dataset.store import load_scene

IMAGE_TOPIC = "/camera/fisheye1/image_raw"
ODOM_TOPIC = "/camera/odom/sample"
NODE = "/data_logger"
T0_NS = 1_700_000_000 * 10**9
ODOM_DT_NS = 5_000_000  # 200 Hz
IMAGE_OFFSET_NS = 1_000_000  # image stamp = odometry stamp + 1 ms
SLOP = 0.005
MOUNT_X = -0.5  # base_in_pose_frame in the .test: base_link 0.5 m behind camera_pose_frame
MIN_MOTION = 0.02  # filters/min_translation [m] and filters/min_yaw [rad] in the .test
W, H = 848, 800


def base_of(p):
    """base_link pose from the camera pose (x, y, yaw): the mount is (-0.5, 0, 0)."""
    x, y, yaw = p
    return (x + math.cos(yaw) * MOUNT_X, y + math.sin(yaw) * MOUNT_X, yaw)


def hand_label(camera_pose, dock):
    """dT = (W_T_B)^-1 W_T_D written out: rotate the offset into base_link, subtract the headings."""
    bx, by, byaw = base_of(camera_pose)
    dx, dy = dock[0] - bx, dock[1] - by
    c, s = math.cos(byaw), math.sin(byaw)
    yaw = math.atan2(math.sin(dock[2] - byaw), math.cos(dock[2] - byaw))
    return (c * dx + s * dy, -s * dx + c * dy, yaw)


def quaternion(yaw):
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def stamp(ns):
    return rospy.Time(ns // 10**9, ns % 10**9)


class Stream:
    """One continuous synthetic T265 stream; remembers every pose and image it published."""

    def __init__(self):
        self.image_pub = rospy.Publisher(IMAGE_TOPIC, Image, queue_size=60)
        self.odom_pub = rospy.Publisher(ODOM_TOPIC, Odometry, queue_size=400)
        self.k = 0
        self.pose = (0.0, 0.0, 0.0)
        self.poses = {}  # odom stamp_ns -> (x, y, yaw, vx, wz)
        self.images = []  # (stamp_ns, kind, wall time published)
        rng = np.random.default_rng(0)
        ramp = np.linspace(0, 200, W)[None, :] + rng.integers(0, 40, (H, W))
        self.frame = ramp.astype(np.uint8).tobytes()

    def wait_connected(self, timeout=20.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.image_pub.get_num_connections() and self.odom_pub.get_num_connections():
                return True
            time.sleep(0.05)
        return False

    def image(self, ns, kind):
        m = Image()
        m.header.stamp = stamp(ns)
        m.header.frame_id = "camera_fisheye1_optical_frame"
        if kind == "rgb8":
            m.height, m.width, m.encoding, m.step = H, W, "rgb8", 3 * W
            m.data = bytes(3 * W * H)
        elif kind == "small":
            m.height, m.width, m.encoding, m.step = 480, 640, "mono8", 640
            m.data = bytes(640 * 480)
        else:
            m.height, m.width, m.encoding, m.step = H, W, "mono8", W
            m.data = self.frame
        return m

    def odometry(self, ns, pose, vx, wz, nan=False):
        m = Odometry()
        m.header.stamp = stamp(ns)
        m.header.frame_id = "camera_odom_frame"
        m.child_frame_id = "camera_pose_frame"
        x, y, yaw = pose
        if nan:
            x = float("nan")
        m.pose.pose.position.x, m.pose.pose.position.y = x, y
        o = m.pose.pose.orientation
        o.x, o.y, o.z, o.w = quaternion(yaw)
        m.pose.covariance[0] = m.pose.covariance[7] = 0.01  # T265 high confidence
        m.pose.covariance[35] = 0.01
        m.twist.twist.linear.x = vx
        m.twist.twist.angular.z = wz
        return m

    @staticmethod
    def is_image_tick(k):
        # 30 images per 200 odometry ticks, as evenly as integer ticks allow (every 6 or 7 ticks).
        return k == 0 or (k * 30) // 200 != ((k - 1) * 30) // 200

    def run(self, seconds, vx=0.0, wz=0.0, bad=None):
        """Drive at body speed vx [m/s] and yaw rate wz [rad/s] for ``seconds``, in real time.

        ``bad``: {image number in this run: "rgb8" | "small" | "nan"}; "nan" makes the
        odometry of the image's tick and of both neighbours NaN. Returns the images published
        as (image stamp_ns, odometry stamp_ns, kind, wall time).
        """
        bad = bad or {}
        n = int(round(seconds * 200))
        image_ticks = [k for k in range(self.k, self.k + n) if self.is_image_tick(k)]
        nan_ticks = set()
        for j, kind in bad.items():
            if kind == "nan":
                nan_ticks.update((image_ticks[j] - 1, image_ticks[j], image_ticks[j] + 1))
        dt = ODOM_DT_NS / 1e9
        start = time.monotonic()
        published = []
        for i in range(n):
            k = self.k
            x, y, yaw = self.pose
            # Exact integration of a constant body twist over one tick (an arc, or a line).
            if abs(wz) > 0.0:
                r = vx / wz
                x += r * (math.sin(yaw + wz * dt) - math.sin(yaw))
                y -= r * (math.cos(yaw + wz * dt) - math.cos(yaw))
            else:
                x += vx * dt * math.cos(yaw)
                y += vx * dt * math.sin(yaw)
            yaw = math.atan2(math.sin(yaw + wz * dt), math.cos(yaw + wz * dt))
            self.pose = (x, y, yaw)
            ns = T0_NS + k * ODOM_DT_NS
            nan = k in nan_ticks
            self.odom_pub.publish(self.odometry(ns, self.pose, vx, wz, nan=nan))
            if not nan:
                self.poses[ns] = (x, y, yaw, vx, wz)
            if self.is_image_tick(k):
                kind = bad.get(len(published), "ok")
                ins = ns + IMAGE_OFFSET_NS
                self.image_pub.publish(self.image(ins, "ok" if kind == "nan" else kind))
                entry = (ins, ns, kind, time.monotonic())
                self.images.append(entry)
                published.append(entry)
            self.k += 1
            delay = start + (i + 1) * dt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        return published


def expected_kept(images, poses, min_motion=MIN_MOTION):
    """The min-motion filter worked by hand: keep a good image if base_link moved or turned
    ``min_motion`` (m or rad) since the last kept one (the first of a scene is always kept)."""
    kept, last = [], None
    for ins, ons, kind, _wall in images:
        if kind != "ok":
            continue
        x, y, yaw = poses[ons][:3]
        b = base_of((x, y, yaw))
        if last is not None:
            moved = math.hypot(b[0] - last[0], b[1] - last[1])
            turned = abs(math.atan2(math.sin(b[2] - last[2]), math.cos(b[2] - last[2])))
            if moved < min_motion and turned < min_motion:
                continue
        kept.append(ins)
        last = b
    return kept


class TableWatcher(threading.Thread):
    """Polls labels.csv files and records when each image stamp's row first became visible."""

    def __init__(self, root):
        super().__init__(daemon=True)
        self.root = root
        self.seen = {}
        self.stop = threading.Event()

    def run(self):
        while not self.stop.is_set():
            for scene in sorted(os.listdir(self.root)) if os.path.isdir(self.root) else []:
                path = os.path.join(self.root, scene, "labels.csv")
                try:
                    with open(path) as f:
                        lines = f.read().split("\n")[1:-1]
                except OSError:
                    continue
                now = time.monotonic()
                for line in lines:
                    fields = line.split(",")
                    if len(fields) > 2:
                        self.seen.setdefault(int(fields[2]), now)
            time.sleep(0.02)


class DataLoggerTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rospy.init_node("check_data_logger")
        cls.root = rospy.get_param("~output_dir")
        # Nothing is written before the first odometry, so this is safe while the node starts.
        shutil.rmtree(cls.root, ignore_errors=True)
        cls.diag_lock = threading.Lock()
        cls.diag = []
        rospy.Subscriber("/diagnostics", DiagnosticArray, cls.on_diag, queue_size=50)
        cls.stream = Stream()
        cls.connected = cls.stream.wait_connected()
        for name in ("mark_dock", "start", "stop"):
            rospy.wait_for_service(NODE + "/" + name, timeout=20.0)
        cls.srv = {n: rospy.ServiceProxy(NODE + "/" + n, Trigger) for n in ("mark_dock", "start", "stop")}
        cls.watcher = TableWatcher(cls.root)
        cls.watcher.start()
        s = cls.stream
        cls.A = s.run(0.6)
        cls.B = s.run(2.0, vx=1.0, wz=0.45, bad={5: "rgb8", 10: "small", 15: "nan"})
        cls.C = s.run(0.5)
        time.sleep(0.3)  # let the last messages of C arrive before the request does
        cls.end_pose = s.pose
        cls.mark_called = time.monotonic()
        cls.mark = cls.srv["mark_dock"]()
        cls.D = s.run(1.0, vx=0.9)
        time.sleep(0.3)
        cls.stop1 = cls.srv["stop"]()
        cls.start2 = cls.srv["start"]()
        cls.E = s.run(0.3, vx=0.9)
        time.sleep(0.3)
        cls.stop2 = cls.srv["stop"]()
        time.sleep(1.5)  # a diagnostics period after the last pair
        cls.watcher.stop.set()

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.root, ignore_errors=True)

    @classmethod
    def on_diag(cls, msg):
        for st in msg.status:
            if st.name.startswith("data_logger"):
                with cls.diag_lock:
                    cls.diag.append(st)

    def scene(self, name):
        path = os.path.join(self.root, name)
        self.assertTrue(os.path.isdir(path), "%s missing; have %s" % (path, os.listdir(self.root)))
        scene = load_scene(path, check_images=True, verify_images=True)
        self.assertEqual(scene.issues, [], [str(i) for i in scene.issues])
        return scene

    def check_rows(self, scene, dock):
        for r in scene.records:
            self.assertIn(r.odom_stamp_ns, self.stream.poses, "row %d paired with an unknown odometry" % r.index)
            x, y, yaw, vx, wz = self.stream.poses[r.odom_stamp_ns]
            lx, ly, lyaw = hand_label((x, y, yaw), dock)
            self.assertAlmostEqual(r.label_x, lx, places=9)
            self.assertAlmostEqual(r.label_y, ly, places=9)
            self.assertAlmostEqual(r.label_yaw, lyaw, places=9)
            self.assertAlmostEqual(r.odom_x, x, places=12)
            self.assertAlmostEqual(r.odom_yaw, yaw, places=9)
            # base_link speed from the twist: v_B = v_P + w x r with r = (-0.5, 0).
            self.assertAlmostEqual(r.speed, math.hypot(vx, wz * MOUNT_X), places=9)
            self.assertAlmostEqual(r.yaw_rate, wz, places=12)
            self.assertAlmostEqual(r.distance, math.hypot(lx, ly), places=9)
            self.assertEqual(r.stamp_ns - r.odom_stamp_ns, IMAGE_OFFSET_NS, "paired with the nearest odometry")
            self.assertLess(abs(r.skew), SLOP)
            self.assertEqual(r.image, "images/%06d.png" % r.index)
        self.assertEqual([r.index for r in scene.records], list(range(len(scene.records))))

    def test_1_wiring(self):
        self.assertTrue(self.connected, "data_logger never subscribed to both topics")

    def test_2_first_scene_labels_and_filters(self):
        s0 = self.scene("scene_000")
        dock = base_of((0.0, 0.0, 0.0))  # the first odometry: the boat starts docked at the origin
        m = s0.meta
        self.assertEqual(m.dock_source, "first_pose")
        self.assertAlmostEqual(m.dock_pose.x, dock[0], places=12)
        self.assertAlmostEqual(m.dock_pose.y, dock[1], places=12)
        self.assertAlmostEqual(m.camera_T_base.x, MOUNT_X)
        self.assertEqual(m.topics, {"image": IMAGE_TOPIC, "odometry": ODOM_TOPIC})
        self.assertEqual((m.image_width, m.image_height, m.image_encoding), (W, H, "mono8"))
        self.assertTrue(m.closed)
        self.check_rows(s0, dock)
        stamps = [r.stamp_ns for r in s0.records]
        images = self.A + self.B + self.C
        self.assertEqual(stamps, expected_kept(images, self.stream.poses))
        # Docked and still: only the first pair of A is kept (the filter drops the duplicates).
        self.assertEqual([t for t in stamps if t in {e[0] for e in self.A}], [self.A[0][0]])
        self.assertGreater(len(stamps), 50)

        counts = m.counts
        self.assertEqual(counts["rows"], len(stamps))
        self.assertEqual(counts["kept"], len(stamps))
        self.assertEqual(counts["bad_encoding"], 1)
        self.assertEqual(counts["bad_image_size"], 1)
        self.assertEqual(counts["odom_nonfinite"], 1)
        self.assertEqual(counts["received"], len(images), "every image pairs")
        self.assertEqual(counts["too_little_motion"], len(images) - 3 - len(stamps))
        self.assertGreaterEqual(counts["too_little_motion"], len(self.A) - 1 + len(self.C) - 1)
        self.assertEqual(counts["queue_drops"], 0)
        self.assertEqual(counts["write_errors"], 0)

    def test_3_mark_dock_starts_a_new_scene(self):
        self.assertTrue(self.mark.success, self.mark.message)
        self.assertIn("scene_001", self.mark.message)
        s1 = self.scene("scene_001")
        dock = base_of(self.end_pose)
        self.assertEqual(s1.meta.dock_source, "service")
        self.assertAlmostEqual(s1.meta.dock_pose.x, dock[0], places=9)
        self.assertAlmostEqual(s1.meta.dock_pose.y, dock[1], places=9)
        self.assertAlmostEqual(s1.meta.dock_pose.yaw, dock[2], places=9)
        self.check_rows(s1, dock)
        stamps = [r.stamp_ns for r in s1.records]
        # The motion filter restarts with the scene; ~stop/~start does not restart it.
        self.assertEqual(stamps, expected_kept(self.D + self.E, self.stream.poses))
        self.assertEqual(stamps[0], self.D[0][0])
        self.assertGreater(len(stamps), 30)
        self.assertFalse(os.path.exists(os.path.join(self.root, "scene_002")), "start must continue the scene")
        self.assertTrue(s1.meta.closed)
        self.assertEqual(s1.meta.counts["rows"], len(stamps))

    def test_4_stop_and_start(self):
        for r in (self.stop1, self.start2, self.stop2):
            self.assertTrue(r.success, r.message)
        self.assertIn("scene_001", self.stop1.message)
        self.assertIn("scene_001", self.start2.message)

    def test_5_rows_stream_to_the_table(self):
        # Rows go to the table one write() at a time while recording, not in a batch at
        # close (SceneWriter's fsync cadence, at most flush_interval, has its own unit test
        # with an injected clock). How long a row waits in the deep worker queue depends on
        # how busy the machine is, so it is printed, not bounded: speed lives in bench/.
        latencies, seen_at = [], set()
        for ins, _ons, _kind, wall in self.B + self.D:
            if ins in self.watcher.seen:
                latencies.append(self.watcher.seen[ins] - wall)
                seen_at.add(self.watcher.seen[ins])
        self.assertGreater(len(latencies), 50)
        latencies.sort()
        print("publish -> table: median %.3f s, max %.3f s over %d rows, seen in %d polls"
              % (latencies[len(latencies) // 2], latencies[-1], len(latencies), len(seen_at)))
        self.assertGreaterEqual(len(seen_at), 10, "rows reached the table in %d batches" % len(seen_at))
        before_mark = [ins for ins, _o, _k, _w in self.B if self.watcher.seen.get(ins, math.inf) < self.mark_called]
        self.assertTrue(before_mark, "no row of scene_000 was in its table before ~mark_dock closed it")

    def test_6_diagnostics(self):
        with self.diag_lock:
            statuses = list(self.diag)
        self.assertTrue(statuses, "nothing on /diagnostics")
        self.assertEqual(statuses[-1].name, "data_logger: pairs")
        last = {kv.key: kv.value for kv in statuses[-1].values}
        for key in ("received", "kept", "bad_encoding", "bad_image_size", "odom_nonfinite", "too_little_motion",
                    "queue_drops", "rows", "scene"):
            self.assertIn(key, last)
        self.assertEqual(last["bad_encoding"], "1")
        self.assertEqual(last["odom_nonfinite"], "1")
        self.assertEqual(last["queue_drops"], "0")
        self.assertEqual(last["recording"], "False")
        self.assertTrue(last["scene"].endswith("scene_001"), last["scene"])
        self.assertEqual(int(last["kept"]), len(self.scene("scene_000")) + len(self.scene("scene_001")))


if __name__ == "__main__":
    rostest.rosrun("usv_docking", "data_logger_check", DataLoggerTest)
