#!/usr/bin/env python3
"""rostest (dock_action.test): pbvs_node's Dock and Undock actions in the simulator.

sim.launch's closed loop (oracle estimates, autostart:=false, so nothing moves until a goal
comes), driven only through actionlib clients of ``/pbvs/dock`` and ``/pbvs/undock``:

1. a Dock goal in FIRST_FRAME mode, cancelled once the boat is approaching and thrusting:
   the result is preempted (outcome PREEMPTED), ``/pbvs/state`` says ABORTED, and
   ``/controller/command`` is neutral PWM within a couple of seconds and stays so; while it
   ran, ``/diagnostics`` counted estimates ignored (the first_estimate filter froze its belief);
2. a Dock goal in EVERY_FRAME mode docks: succeeded, outcome DOCKED, SEARCH and a later phase
   in its feedback, and the trials' rule holds on ground truth;
3. an Undock goal leaves the dock: succeeded, outcome UNDOCKED, the feedback's distance to the
   pre-dock point falls, and on ground truth the boat ends within that point's radius plus 0.2 m
   of the true pre-dock point, more than 1 m outside the dock's mouth, with the hull clear of
   the dock's footprint and no contact over 0.3 m/s; then the controller is neutral.

With ``~result`` set, what was measured is written there as JSON (the pytest driver prints it).
"""

import json
import math
import threading
import time
import unittest

import actionlib
import rospy
import rostest
from actionlib_msgs.msg import GoalStatus
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry

from usv_docking.geometry import Pose2D, pose2d_from_pose_msg
from usv_docking.msg import (
    ContactEvent,
    DockAction,
    DockGoal,
    DockingState,
    DockResult,
    ThrustCommand,
    UndockAction,
    UndockGoal,
    UndockResult,
)
from usv_docking.pbvs.success import DockGeometry, HullGeometry, docking_success, forward_extent

NEUTRAL = 1500.0
DOCK = DockGeometry()
HULL = HullGeometry()


def neutral(m):
    return m.left_pwm == NEUTRAL and m.right_pwm == NEUTRAL


def thrusting(m):
    return abs(m.left_pwm - NEUTRAL) > 20 or abs(m.right_pwm - NEUTRAL) > 20


class DockActionTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rospy.init_node("check_dock_action")
        cls.lock = threading.Lock()
        cls.commands = []
        cls.state, cls.truth, cls.dock, cls.diag = None, None, None, None
        rospy.Subscriber("/controller/command", ThrustCommand, cls._on_command, queue_size=200)
        rospy.Subscriber("/pbvs/state", DockingState, lambda m: setattr(cls, "state", m), queue_size=20)
        rospy.Subscriber("/sim/ground_truth/odom", Odometry, lambda m: setattr(cls, "truth", m.pose.pose), queue_size=5)
        rospy.Subscriber("/sim/ground_truth/dock", PoseStamped, lambda m: setattr(cls, "dock", m.pose), queue_size=1)
        rospy.Subscriber("/diagnostics", DiagnosticArray, cls._on_diag, queue_size=10)
        cls.contacts = []
        rospy.Subscriber("/sim/contact", ContactEvent, lambda m: cls.contacts.append((time.monotonic(), m.impact_speed)),
                         queue_size=50)
        cls.dock_client = actionlib.SimpleActionClient("/pbvs/dock", DockAction)
        cls.undock_client = actionlib.SimpleActionClient("/pbvs/undock", UndockAction)
        for c in (cls.dock_client, cls.undock_client):
            assert c.wait_for_server(rospy.Duration(120.0)), "no action server"
        cls.measured = {}

    @classmethod
    def _on_command(cls, m):
        with cls.lock:
            cls.commands.append((time.monotonic(), m))
            del cls.commands[:-3000]

    @classmethod
    def _on_diag(cls, m):
        for s in m.status:
            if s.name == "pbvs: dock filter":
                cls.diag = {kv.key: kv.value for kv in s.values}

    # -- helpers -----------------------------------------------------------------

    def wait_for(self, pred, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not rospy.is_shutdown():
            v = pred()
            if v:
                return v
            time.sleep(0.02)
        return None

    def command_after(self, since, pred):
        with self.lock:
            return next(((t, m) for t, m in self.commands if t >= since and pred(m)), None)

    def held_neutral(self, s0, s1):
        """Every /controller/command stamped in [s0, s1] s of sim time, once sim time is past s1
        (the load on the host sets how fast sim time goes; the controller's goal_timeout is sim time)."""
        self.wait_for(lambda: rospy.get_time() > s1 + 0.2, 120.0)
        with self.lock:
            seen = [m for _, m in self.commands if s0 <= m.header.stamp.to_sec() <= s1]
        return seen, [m for m in seen if not neutral(m)]

    def phase(self):
        return None if self.state is None else self.state.phase

    def boat_in_dock(self):
        """The true base_link in the true dock frame D."""
        return pose2d_from_pose_msg(self.dock).inverse().compose(pose2d_from_pose_msg(self.truth))

    def send(self, client, goal):
        feedback = []
        client.send_goal(goal, feedback_cb=lambda f: feedback.append((time.monotonic(), f)))
        return feedback

    # -- the scenario ------------------------------------------------------------

    def test_dock_and_undock_actions(self):
        self.assertIsNotNone(self.wait_for(lambda: self.phase() is not None and self.truth and self.dock, 120),
                             "no /pbvs/state or ground truth")
        self.assertEqual(self.phase(), DockingState.PHASE_IDLE, "autostart:=false should leave pbvs_node IDLE")
        try:
            self.cancelled_dock_goal_stops_safely()
            self.dock_goal_docks()
            self.undock_goal_leaves_the_dock()
        finally:
            rospy.loginfo("dock action: %s", json.dumps(self.measured))
            path = rospy.get_param("~result", "")
            if path:
                with open(path, "w") as f:
                    json.dump(self.measured, f, indent=1)

    def cancelled_dock_goal_stops_safely(self):
        m = self.measured.setdefault("cancelled", {})
        fb = self.send(self.dock_client, DockGoal(mode=DockGoal.FIRST_FRAME))
        driving = (DockingState.PHASE_APPROACH, DockingState.PHASE_ALIGN, DockingState.PHASE_FINAL)
        hit = self.wait_for(lambda: any(f.phase in driving for _, f in fb), 120.0)
        self.assertTrue(hit, "no approach in the Dock goal's feedback: %s" % [f.phase_name for _, f in fb[-3:]])
        t_app = time.monotonic()
        self.assertTrue(self.wait_for(lambda: self.command_after(t_app, thrusting), 30.0), "no thrust while approaching")
        # The goal's first_estimate filter froze its belief once initialised: estimates since then are ignored.
        ignored = self.wait_for(lambda: self.diag and int(self.diag.get("ignored", 0)) > 0 and self.diag, 10.0)
        m["ignored_estimates"] = int(ignored["ignored"]) if ignored else 0
        self.assertTrue(ignored, "first_estimate mode: no ignored estimates on /diagnostics: %s" % self.diag)
        t0, s0 = time.monotonic(), rospy.get_time()
        self.dock_client.cancel_goal()
        self.assertTrue(self.dock_client.wait_for_result(rospy.Duration(10.0)), "no result after cancel")
        self.assertEqual(self.dock_client.get_state(), GoalStatus.PREEMPTED)
        self.assertEqual(self.dock_client.get_result().outcome, DockResult.PREEMPTED)
        self.assertTrue(self.wait_for(lambda: self.phase() == DockingState.PHASE_ABORTED, 2.0),
                        "phase after cancel: %s" % self.phase())
        m["aborted_after_s"] = time.monotonic() - t0
        # No goal after the abort: the controller's goal goes stale (goal_timeout, 1 s of sim time) -> neutral.
        hit = self.wait_for(lambda: self.command_after(t0, neutral), 30.0)
        self.assertIsNotNone(hit, "no neutral PWM after the cancel")
        m["neutral_after_sim_s"] = hit[1].header.stamp.to_sec() - s0
        self.assertLess(m["neutral_after_sim_s"], 2.0, "neutral PWM only %.2f s (sim) after the cancel"
                        % m["neutral_after_sim_s"])
        # Held, judged from when the last goal is surely stale (1 s after the cancel, plus a cycle):
        # a small effort inside the ESC deadband also gives a neutral PWM before that.
        seen, thrust = self.held_neutral(s0 + 1.5, s0 + 3.5)
        self.assertTrue(seen and not thrust, "thrust after the cancelled Dock goal: %s"
                        % [(c.left_pwm, c.right_pwm, c.reason) for c in thrust[:3]])
        self.assertEqual(self.phase(), DockingState.PHASE_ABORTED)

    def dock_goal_docks(self):
        m = self.measured.setdefault("dock", {})
        t0 = time.monotonic()
        fb = self.send(self.dock_client, DockGoal(mode=DockGoal.EVERY_FRAME))
        self.assertTrue(self.dock_client.wait_for_result(rospy.Duration(240.0)),
                        "no Dock result within 240 s: phase %s, %s" % (self.phase(), getattr(self.state, "reason", "")))
        r = self.dock_client.get_result()
        m.update(wall_s=time.monotonic() - t0, outcome=r.outcome, reason=r.reason, feedback=len(fb),
                 phases=sorted({f.phase_name for _, f in fb}))
        self.assertEqual(self.dock_client.get_state(), GoalStatus.SUCCEEDED, r.reason)
        self.assertEqual(r.outcome, DockResult.DOCKED)
        phases = [f.phase for _, f in fb]
        self.assertIn(DockingState.PHASE_SEARCH, phases)
        self.assertTrue(any(p in (DockingState.PHASE_APPROACH, DockingState.PHASE_ALIGN, DockingState.PHASE_FINAL)
                            for p in phases), m["phases"])
        self.assertTrue(all(math.isfinite(f.distance_error) for _, f in fb if f.phase != DockingState.PHASE_SEARCH))
        time.sleep(2.0)  # settle, then judge on ground truth
        judged = docking_success(pose2d_from_pose_msg(self.truth), pose2d_from_pose_msg(self.dock))
        self.assertTrue(judged.success, judged.reason)

    def undock_goal_leaves_the_dock(self):
        m = self.measured.setdefault("undock", {})
        t0 = time.monotonic()
        fb = self.send(self.undock_client, UndockGoal())
        self.assertTrue(self.undock_client.wait_for_result(rospy.Duration(150.0)),
                        "no Undock result within 150 s: %s" % (fb[-1][1].reason if fb else "no feedback"))
        s_end = rospy.get_time()
        r = self.undock_client.get_result()
        b = self.boat_in_dock()
        predock_distance = rospy.get_param("/pbvs/supervisor/predock_distance")
        predock_radius = rospy.get_param("/pbvs/supervisor/predock_radius")
        p = pose2d_from_pose_msg(self.dock).compose(Pose2D(DOCK.opening_x - predock_distance, 0.0, 0.0))
        truth = pose2d_from_pose_msg(self.truth)
        m.update(wall_s=time.monotonic() - t0, outcome=r.outcome, reason=r.reason, distance=r.distance,
                 feedback=len(fb), stages=sorted({f.stage for _, f in fb}), true_x_in_dock=b.x, true_y_in_dock=b.y,
                 true_distance_to_predock=math.hypot(truth.x - p.x, truth.y - p.y))
        self.assertEqual(self.undock_client.get_state(), GoalStatus.SUCCEEDED, r.reason)
        self.assertEqual(r.outcome, UndockResult.UNDOCKED)
        dists = [f.distance for _, f in fb if math.isfinite(f.distance)]
        self.assertTrue(dists and dists[0] > r.distance + 1.0, (dists[:1], r.distance))
        self.assertEqual(m["stages"], ["astern", "to_predock"])
        # Out of the dock on ground truth: near the true pre-dock point (supervisor/predock_distance,
        # 2.5 m, outside the opening; within its radius plus what the belief may be off), base_link
        # more than 1 m outside the mouth (where the arms end), and the hull, however it is turned,
        # clear of the dock's footprint; no hard contact on the way out.
        self.assertLess(m["true_distance_to_predock"], predock_radius + 0.2, m)
        self.assertLess(b.x, DOCK.mouth_x - 1.0, m)
        self.assertLess(b.x + forward_extent(b.yaw, HULL), DOCK.mouth_x, m)
        hard = [v for t, v in self.contacts if t >= t0 and v > 0.3]
        self.assertFalse(hard, "contacts over 0.3 m/s while undocking: %s" % hard)
        # Then the goal is withdrawn: neutral once the last one is stale.
        seen, thrust = self.held_neutral(s_end + 1.5, s_end + 3.0)
        self.assertTrue(seen and not thrust, "thrust after the Undock result: %s"
                        % [(c.left_pwm, c.right_pwm, c.reason) for c in thrust[:3]])


if __name__ == "__main__":
    rostest.rosrun("usv_docking", "dock_action_check", DockActionTest)
