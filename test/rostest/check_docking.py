#!/usr/bin/env python3
"""rostest: one docking in the simulator; phases in order, judged on ground truth.

``~boats``: a list of [namespace, frame_prefix] pairs (default one boat, [["", ""]]):
each docks on its own, judged on its own ground truth, and its tf tree stays
apart from the others' (its world frame reaches its own dock frame, never
another boat's base_link).
"""

import math
import threading
import time
import unittest

import rospy
import rostest
import tf2_ros
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry

from usv_docking.geometry import pose2d_from_pose_msg, relative_pose
from usv_docking.msg import ContactEvent, DockingState
from usv_docking.pbvs.success import docking_success

ORDER = [DockingState.PHASE_SEARCH, DockingState.PHASE_APPROACH, DockingState.PHASE_ALIGN,
         DockingState.PHASE_FINAL, DockingState.PHASE_DOCKED]


class DockingTest(unittest.TestCase):
    def test_docks_once(self):
        rospy.init_node("check_docking")
        timeout = rospy.get_param("~timeout", 120.0)
        boats = [tuple(b) for b in rospy.get_param("~boats", [["", ""]])]
        tf_buffer = tf2_ros.Buffer()
        self.tf_listener = tf2_ros.TransformListener(tf_buffer)
        results = {}
        threads = [threading.Thread(target=self._watch, args=(ns, timeout, results)) for ns, _ in boats]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        for ns, _prefix in boats:
            self._judge(ns, *results[ns])
        if len(boats) > 1:
            for ns, prefix in boats:
                world, own_dock = prefix + "camera_odom_frame", prefix + "dock"
                self.assertTrue(tf_buffer.can_transform(world, own_dock, rospy.Time(0), rospy.Duration(2.0)),
                                "%s: no tf %s -> %s" % (ns, world, own_dock))
                for other_ns, other_prefix in boats:
                    if other_prefix != prefix:
                        self.assertFalse(tf_buffer.can_transform(world, other_prefix + "base_link", rospy.Time(0)),
                                         "%s's tf tree reaches %s's base_link" % (ns, other_ns))

    def _watch(self, ns, timeout, results):
        base = "/" + ns.strip("/") + "/" if ns.strip("/") else "/"
        lock = threading.Lock()
        phases, contacts, truth, dock = [], [], {}, {}

        def on_state(m):
            with lock:
                if not phases or phases[-1] != m.phase:
                    phases.append(m.phase)

        rospy.Subscriber(base + "pbvs/state", DockingState, on_state, queue_size=50)
        rospy.Subscriber(base + "sim/contact", ContactEvent, lambda m: contacts.append(m.impact_speed), queue_size=50)
        rospy.Subscriber(base + "sim/ground_truth/odom", Odometry,
                         lambda m: truth.update(p=m.pose.pose, t=m.header.stamp), queue_size=5)
        rospy.Subscriber(base + "sim/ground_truth/dock", PoseStamped, lambda m: dock.update(p=m.pose), queue_size=1)
        results[ns] = (phases, contacts, truth, dock, None)
        deadline = time.monotonic() + 200
        while time.monotonic() < deadline and "t" not in truth:
            time.sleep(0.1)
        if "t" not in truth:
            return
        t0 = truth["t"].to_sec()
        docked_at = None
        while time.monotonic() < deadline:
            with lock:
                done = bool(phases) and phases[-1] in (DockingState.PHASE_DOCKED, DockingState.PHASE_ABORTED)
            sim_t = truth["t"].to_sec() - t0
            if done and docked_at is None:
                docked_at = sim_t
            if docked_at is not None and sim_t > docked_at + 3.0:  # settle, then judge
                break
            if sim_t > timeout:
                break
            time.sleep(0.1)
        with lock:
            results[ns] = (list(phases), list(contacts), dict(truth), dict(dock), docked_at)

    def _judge(self, ns, seen, contacts, truth, dock, docked_at):
        timeout = rospy.get_param("~timeout", 120.0)
        self.assertIn("t", truth, "%s: no simulator ground truth" % (ns or "/"))
        names = [p for p in seen]
        rospy.loginfo("%s: phases %s, docked at %s s, contacts %s", ns or "/", names, docked_at, contacts)
        self.assertIsNotNone(docked_at, "not DOCKED within %.0f s of sim time: phases %s" % (timeout, names))
        self.assertEqual(seen[-1], DockingState.PHASE_DOCKED, names)
        # Phases in order (no fall-back needed from this start).
        self.assertEqual([p for p in seen if p in ORDER], [p for p in ORDER if p in seen], names)
        boat, d = pose2d_from_pose_msg(truth["p"]), pose2d_from_pose_msg(dock["p"])
        rel = relative_pose(d, boat)
        rospy.loginfo("final (truth): %.2f m, %.2f m off the axis, heading error %.1f deg",
                      rel.x, rel.y, math.degrees(rel.yaw))
        judged = docking_success(boat, d)  # the trials' rule: footprint inside the area, heading <= 20 deg
        self.assertTrue(judged.inside, "hull footprint not inside the docking area: %s" % (rel,))
        self.assertTrue(judged.success, judged.reason)
        self.assertFalse([c for c in contacts if c > 0.5], "hull contact faster than 0.5 m/s: %s" % contacts)


if __name__ == "__main__":
    rostest.rosrun("usv_docking", "dock_check", DockingTest)
