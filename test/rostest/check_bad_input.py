#!/usr/bin/env python3
"""rostest (bad_input_docking.test): bad input injected into a running docking (issue 21).

The stack is sim.launch's closed loop with the oracle estimator (ground truth + noise), so
what is tested is the dock filter's and the supervisor's bad-input path, not perception.
Once pbvs_node is in APPROACH, this node injects, on the estimate topic pbvs_node listens
to, a burst of ``DockPoseEstimate``s cycling through :data:`KINDS` (covariances with 1e308
entries, NaN/inf fields, a pose at 1e308, ...). Then a huge boat pose, where the supervisor
really gets it from: pbvs_node reads ``camera_odom_frame -> base_link`` from tf, whose
moving edge is the T265's (here the simulator's) ``camera_odom_frame -> camera_pose_frame``;
a VIO that blew up would broadcast it at 1e308 m. (The odometry topic does not reach
pbvs_node.)

Checks: pbvs_node logs no error and no traceback on /rosout (the rostest's driver,
test/test_bad_input_docking.py, also reads the node's stderr); ``~goal`` keeps coming at
the cycle rate through the estimate burst, and again right after the boat-pose burst
(during it the supervisor refuses the pose and commands nothing, by design); every injected
estimate is refused, counted under its reason on ``/diagnostics`` (``pbvs: dock filter``);
the boat docks within ``~timeout`` s of sim time (the trials' rule on ground truth). With
``~result`` set, what was measured is written there as JSON.
"""

import json
import math
import threading
import time
import unittest

import rospy
import rostest
import tf2_ros
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TransformStamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Log

from usv_docking.geometry import pose2d_from_pose_msg
from usv_docking.msg import DockingState, DockPoseEstimate, ThrustCommand
from usv_docking.pbvs.success import docking_success

HUGE, NAN, INF = 1e308, float("nan"), float("inf")
GOOD_COV = [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0025]

#: (name, the reason the filter must give, what to change in a copy of the latest genuine estimate).
KINDS = [
    ("covariance off-diagonals 1e308", "bad_covariance",
     dict(covariance=[0.01, HUGE, HUGE, HUGE, 0.01, HUGE, HUGE, HUGE, 0.0025])),
    ("covariance all 1e308", "bad_covariance", dict(covariance=[HUGE] * 9)),
    ("covariance not positive semi-definite", "bad_covariance",
     dict(covariance=[0.01, 0.5, 0.0, 0.5, 0.01, 0.0, 0.0, 0.0, 0.0025])),
    ("covariance NaN", "not_finite", dict(covariance=[NAN] * 9)),
    ("relative pose inf", "not_finite", dict(relative=(INF, 0.0, 0.0))),
    ("world pose NaN", "not_finite", dict(world=(NAN, NAN, NAN))),
    ("pose 1e308", "implausible", dict(relative=(HUGE, HUGE, 0.0), world=(HUGE, HUGE, 0.0), covariance=GOOD_COV)),
    ("yaw 1e308", "implausible", dict(world_yaw=HUGE)),
]
ESTIMATE_BURST = 2.0  # [s of sim time]
ESTIMATE_RATE = 40.0  # [Hz of sim time]
POSE_BURST = 1.0  # [s of sim time] of a boat at 1e308 m on tf (long enough for pbvs cycles to see it on a loaded host)
POSE_RATE = 50.0  # [Hz]


class BadInputDockingTest(unittest.TestCase):
    def test_bad_input_during_a_docking(self):
        rospy.init_node("check_bad_input")
        timeout = rospy.get_param("~timeout", 120.0)
        result_path = rospy.get_param("~result", "")
        lock = threading.Lock()
        st = {"phases": [], "goals": [], "states": [], "diag": None, "diags": [], "logs": [], "truth": None,
              "dock": None, "estimate": None, "commands": [], "contacts": []}

        def now():
            return rospy.get_time()

        def on_state(m):
            with lock:
                st["states"].append((now(), m.phase, m.reason))
                if not st["phases"] or st["phases"][-1] != m.phase:
                    st["phases"].append(m.phase)

        def on_diag(m):
            for s in m.status:
                if s.name.endswith("dock filter"):
                    d = {kv.key: kv.value for kv in s.values}
                    with lock:
                        st["diag"] = (time.monotonic(), d)
                        st["diags"].append((time.monotonic(), d))

        def on_log(m):
            if m.name.endswith("/pbvs"):
                with lock:
                    st["logs"].append((int(m.level), m.msg))

        def on_estimate(m):
            if m.model_id != "injected":
                with lock:
                    st["estimate"] = m

        rospy.Subscriber("/pbvs/state", DockingState, on_state, queue_size=50)
        rospy.Subscriber("/pbvs/goal", PoseStamped, lambda m: st["goals"].append(now()), queue_size=50)
        rospy.Subscriber("/diagnostics", DiagnosticArray, on_diag, queue_size=20)
        rospy.Subscriber("/rosout", Log, on_log, queue_size=500)
        rospy.Subscriber("/estimator/estimate", DockPoseEstimate, on_estimate, queue_size=10)
        rospy.Subscriber("/controller/command", ThrustCommand,
                         lambda m: st["commands"].append((now(), m.left_effort, m.right_effort, m.reason)),
                         queue_size=50)
        rospy.Subscriber("/sim/ground_truth/odom", Odometry, lambda m: st.update(truth=m), queue_size=5)
        rospy.Subscriber("/sim/ground_truth/dock", PoseStamped, lambda m: st.update(dock=m), queue_size=1)
        inject = rospy.Publisher("/estimator/estimate", DockPoseEstimate, queue_size=100)
        tf = tf2_ros.TransformBroadcaster()

        # -- wait for APPROACH (a belief, not frozen), the oracle's estimates and pbvs_node's diagnostics
        wall0 = time.monotonic()
        while time.monotonic() - wall0 < 180:
            with lock:
                ready = (st["phases"] and st["phases"][-1] == DockingState.PHASE_APPROACH
                         and st["estimate"] is not None and st["diag"] is not None)
            if ready and inject.get_num_connections() > 0:
                break
            time.sleep(0.05)
        self.assertTrue(ready, "no APPROACH within 180 s of wall time: phases %s" % st["phases"])
        t_start = st["truth"].header.stamp.to_sec() if st["truth"] is not None else now()
        base_diag = self._fresh_diag(st, lock)

        # -- the estimate burst
        sent = {}
        t_burst0 = now()
        rate = rospy.Rate(ESTIMATE_RATE)
        k = 0
        while now() - t_burst0 < ESTIMATE_BURST:
            name, reason, change = KINDS[k % len(KINDS)]
            with lock:
                m = self._bad(st["estimate"], change)
            inject.publish(m)
            sent[reason] = sent.get(reason, 0) + 1
            k += 1
            rate.sleep()
        t_burst1 = now()
        phase_after_burst = st["phases"][-1]
        time.sleep(0.5)
        burst_diag = self._fresh_diag(st, lock)

        # -- the boat at 1e308 m on tf, a little ahead of the simulator's stamps (Time(0) look-ups see it)
        t_pose0 = now()
        rate = rospy.Rate(POSE_RATE)
        poses = 0
        while now() - t_pose0 < POSE_BURST:
            tf.sendTransform(self._huge_tf(rospy.Time.from_sec(now() + 0.0213)))
            poses += 1
            rate.sleep()
        t_pose1 = now()

        # -- on to DOCKED (+ 3 s settle) or the timeout
        docked_at = None
        while time.monotonic() - wall0 < 600 and st["truth"] is not None:
            t_sim = st["truth"].header.stamp.to_sec()
            with lock:
                phase = st["phases"][-1]
            if phase == DockingState.PHASE_DOCKED and docked_at is None:
                docked_at = t_sim
            if docked_at is not None and t_sim > docked_at + 3.0:
                break
            if t_sim - t_start > timeout or phase == DockingState.PHASE_ABORTED:
                break
            time.sleep(0.1)
        end_diag = self._fresh_diag(st, lock)

        with lock:
            goals, logs, states = list(st["goals"]), list(st["logs"]), list(st["states"])
            commands = list(st["commands"])

        def count(t0, t1):
            return sum(1 for g in goals if t0 <= g < t1)

        def delta(a, b, key):
            return int(b["rejected " + key]) - int(a["rejected " + key])

        reasons = sorted(set(r for _, r, _ in KINDS))
        # Counted at the end: the diagnostics come at 1 Hz and the burst's last estimates may still be
        # queued when the first one after it is published (no real estimate has these reasons).
        refused = {r: delta(base_diag, end_diag, r) for r in reasons}
        # An injected estimate is a copy of the latest real one, stamp included: when a newer real
        # one got there first, or the stamp is judged against a clock that moved, it is refused on
        # its timing (out_of_order, future, too_old) before its covariance is looked at.
        out_of_order = sum(int(end_diag.get("rejected " + k, 0)) - int(base_diag.get("rejected " + k, 0))
                           for k in ("out_of_order", "future", "too_old"))
        rate_hz = float(rospy.get_param("/pbvs/node/rate_hz", 10.0))
        during_pose = [c for c in commands if t_pose0 <= c[0] <= t_pose1 + 0.5]
        result = {
            "estimates_injected": sum(sent.values()),
            "injected_by_reason": sent,
            "refused_by_reason": refused,
            "refused_on_timing": out_of_order,
            "ignored_during_burst": int(burst_diag["ignored"]) - int(base_diag["ignored"]),
            "estimate_burst_s": round(t_burst1 - t_burst0, 2),
            "goals_during_estimate_burst": count(t_burst0, t_burst1),
            "goals_expected_during_estimate_burst": round(rate_hz * (t_burst1 - t_burst0), 1),
            "boat_poses_injected": poses,
            "pose_burst_s": round(t_pose1 - t_pose0, 2),
            "boat_poses_refused": int(end_diag["boat poses refused"]) - int(base_diag["boat poses refused"]),
            "goals_during_pose_burst": count(t_pose0, t_pose1),
            "goals_in_2s_after_pose_burst": count(t_pose1 + 0.5, t_pose1 + 2.5),
            "implausible_after_pose_burst": delta(burst_diag, end_diag, "implausible"),
            "controller_max_effort_during_pose_burst": max(
                [max(abs(c[1]), abs(c[2])) for c in during_pose if math.isfinite(c[1]) and math.isfinite(c[2])]
                or [0.0]),
            "controller_reasons_during_pose_burst": sorted(set(c[3] for c in during_pose)),
            "pbvs_errors": [m for level, m in logs if level >= Log.ERROR],
            "pbvs_warnings": sorted(set(m.split(":")[0] + ": " + m.split(":")[1][:40]
                                        for level, m in logs if level == Log.WARN and ":" in m)),
            "phases": [int(p) for p in st["phases"]],
            "phase_after_estimate_burst": int(phase_after_burst),
            "docked_after_s": None if docked_at is None else round(docked_at - t_start, 1),
            "wall_s": round(time.monotonic() - wall0, 1),
            "state_reasons_during_pose_burst": sorted(set(r for t, _, r in states if t_pose0 <= t <= t_pose1)),
            "filter_state_resets": int(end_diag["filter state resets"]),
        }
        success = None
        if st["truth"] is not None and st["dock"] is not None:
            judged = docking_success(pose2d_from_pose_msg(st["truth"].pose.pose), pose2d_from_pose_msg(st["dock"].pose))
            success = judged.success
            result["judged"] = judged.reason
        result["success"] = success
        rospy.loginfo("bad input docking: %s", json.dumps(result))
        if result_path:
            with open(result_path, "w") as f:
                json.dump(result, f, indent=1)

        self.assertFalse(result["pbvs_errors"], result["pbvs_errors"][:5])
        self.assertFalse([m for _, m in logs if "Traceback" in m])
        self.assertIn(phase_after_burst, (DockingState.PHASE_APPROACH, DockingState.PHASE_ALIGN,
                                          DockingState.PHASE_FINAL), result)
        self.assertEqual(result["ignored_during_burst"], 0, "the belief was frozen during the burst: %s" % result)
        # The injected estimates are refused under their own reasons (a few on their timing). Not
        # all of them reach the filter: pbvs_node's input queue drops the oldest on a loaded host,
        # so most, not every one, must be counted; none of them can be counted under another reason.
        for r in reasons:
            if r != "implausible":  # a real estimate during the boat-pose burst is implausible too
                self.assertLessEqual(refused[r], sent.get(r, 0), result)
            self.assertGreater(refused[r], 0, result)
        self.assertGreaterEqual(sum(refused.values()) + out_of_order, 0.6 * sum(sent.values()), result)
        self.assertEqual(result["filter_state_resets"], 0, result)
        self.assertGreaterEqual(result["goals_during_estimate_burst"],
                                0.5 * result["goals_expected_during_estimate_burst"], result)
        self.assertGreater(result["boat_poses_refused"], 0, result)
        self.assertGreaterEqual(result["goals_in_2s_after_pose_burst"], 0.5 * 2.0 * rate_hz, result)
        self.assertIsNotNone(docked_at, "not DOCKED within %.0f s of sim time: %s" % (timeout, result))
        self.assertEqual(st["phases"][-1], DockingState.PHASE_DOCKED, result)
        self.assertTrue(success, result)

    @staticmethod
    def _fresh_diag(st, lock, wait=5.0):
        """The first ``pbvs: dock filter`` status published after now (at most ``wait`` s of wall time)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < wait:
            with lock:
                if st["diag"] is not None and st["diag"][0] > t0:
                    return st["diag"][1]
            time.sleep(0.05)
        with lock:
            return st["diag"][1]

    @staticmethod
    def _bad(good, change):
        m = DockPoseEstimate()
        m.header.stamp = rospy.Time.now()
        m.header.frame_id, m.base_frame, m.model_id = good.header.frame_id, good.base_frame, "injected"
        m.relative.x, m.relative.y, m.relative.theta = good.relative.x, good.relative.y, good.relative.theta
        m.world.x, m.world.y, m.world.theta = good.world.x, good.world.y, good.world.theta
        m.covariance = list(good.covariance)
        m.latency = 0.0
        if "covariance" in change:
            m.covariance = list(change["covariance"])
        if "relative" in change:
            m.relative.x, m.relative.y, m.relative.theta = change["relative"]
        if "world" in change:
            m.world.x, m.world.y, m.world.theta = change["world"]
        if "world_yaw" in change:
            m.world.theta = change["world_yaw"]
        return m

    @staticmethod
    def _huge_tf(stamp):
        t = TransformStamped()
        t.header.stamp, t.header.frame_id, t.child_frame_id = stamp, "camera_odom_frame", "camera_pose_frame"
        t.transform.translation.x = t.transform.translation.y = HUGE
        t.transform.rotation.w = 1.0
        return t


if __name__ == "__main__":
    rostest.rosrun("usv_docking", "bad_input_docking", BadInputDockingTest)
