#!/usr/bin/env python3
"""rostest: one docking in the simulator; phases in order, judged on ground truth."""

import math
import threading
import time
import unittest

import rospy
import rostest
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry

from usv_docking.geometry import pose2d_from_pose_msg, relative_pose, wrap_angle
from usv_docking.msg import ContactEvent, DockingState
from usv_docking.pbvs.success import inside_docking_area

ORDER = [DockingState.PHASE_SEARCH, DockingState.PHASE_APPROACH, DockingState.PHASE_ALIGN,
         DockingState.PHASE_FINAL, DockingState.PHASE_DOCKED]


class DockingTest(unittest.TestCase):
    def test_docks_once(self):
        rospy.init_node("check_docking")
        timeout = rospy.get_param("~timeout", 120.0)
        lock = threading.Lock()
        phases, contacts, truth, dock = [], [], {}, {}

        def on_state(m):
            with lock:
                if not phases or phases[-1] != m.phase:
                    phases.append(m.phase)

        rospy.Subscriber("/pbvs/state", DockingState, on_state, queue_size=50)
        rospy.Subscriber("/sim/contact", ContactEvent, lambda m: contacts.append(m.impact_speed), queue_size=50)
        rospy.Subscriber("/sim/ground_truth/odom", Odometry, lambda m: truth.update(p=m.pose.pose, t=m.header.stamp),
                         queue_size=5)
        rospy.Subscriber("/sim/ground_truth/dock", PoseStamped, lambda m: dock.update(p=m.pose), queue_size=1)
        deadline = time.monotonic() + 200
        while time.monotonic() < deadline and "t" not in truth:
            time.sleep(0.1)
        self.assertIn("t", truth, "no simulator ground truth")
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
            seen = list(phases)
        names = [p for p in seen]
        rospy.loginfo("phases %s, docked at %s s, contacts %s", names, docked_at, contacts)
        self.assertIsNotNone(docked_at, "not DOCKED within %.0f s of sim time: phases %s" % (timeout, names))
        self.assertEqual(seen[-1], DockingState.PHASE_DOCKED, names)
        # Phases in order (no fall-back needed from this start).
        self.assertEqual([p for p in seen if p in ORDER], [p for p in ORDER if p in seen], names)
        boat, d = pose2d_from_pose_msg(truth["p"]), pose2d_from_pose_msg(dock["p"])
        rel = relative_pose(d, boat)
        rospy.loginfo("final (truth): %.2f m, %.2f m off the axis, heading error %.1f deg",
                      rel.x, rel.y, math.degrees(rel.yaw))
        self.assertTrue(inside_docking_area(boat, d), "hull footprint not inside the docking area: %s" % (rel,))
        self.assertLess(abs(wrap_angle(rel.yaw)), math.radians(20))
        self.assertFalse([c for c in contacts if c > 0.5], "hull contact faster than 0.5 m/s: %s" % contacts)


if __name__ == "__main__":
    rostest.rosrun("usv_docking", "dock_check", DockingTest)
