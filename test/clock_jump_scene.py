#!/usr/bin/env python3
"""A clock that goes back under a running pbvs_node: what test_pbvs_clock_jump.py drives it with.

Publishes ``/clock`` itself (simulated time from ``T0``, paced on the wall clock), the boat
standing still at the dock's pre-dock side on tf (``camera_odom_frame -> base_link``) and an
estimate of the dock every 0.1 s on ``/estimator/estimate``. After ``JUMP_AFTER`` seconds the
clock jumps back to ``T_BACK`` (a bag looping, ``/clock`` reset) and runs on for ``AFTER``
seconds. Records every ``/pbvs/state`` and the last ``pbvs: dock filter`` status of
``/diagnostics``, and writes them to the JSON file named by its one argument.
"""

from __future__ import annotations

import json
import sys
import threading
import time

import numpy as np
import rospy
import tf2_ros
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TransformStamped
from rosgraph_msgs.msg import Clock

from usv_docking.geometry import Pose2D, Transform3D, relative_pose
from usv_docking.msg import DockingState, DockPoseEstimate

T0, JUMP_AFTER, T_BACK, AFTER = 100.0, 8.0, 20.0, 12.0  # [s]
DOCK = Pose2D.make(5.0, -3.0, 0.7)
BOAT = DOCK.compose(Pose2D.make(-8.0, 1.0, 0.1))  # 8 m out: APPROACH, and the boat never gets closer


def tf_msg(parent, child, p: Pose2D, stamp) -> TransformStamped:
    m = TransformStamped()
    m.header.stamp, m.header.frame_id, m.child_frame_id = stamp, parent, child
    T = Transform3D.from_pose2d(p)
    m.transform.translation.x, m.transform.translation.y, m.transform.translation.z = (float(v) for v in T.t)
    r = m.transform.rotation
    r.x, r.y, r.z, r.w = T.quaternion()
    return m


def main():
    out_path = sys.argv[1]
    rospy.init_node("clock_jump_scene", disable_signals=True)
    clock_pub = rospy.Publisher("/clock", Clock, queue_size=10)
    est_pub = rospy.Publisher("/estimator/estimate", DockPoseEstimate, queue_size=10)
    tf = tf2_ros.TransformBroadcaster()
    lock = threading.Lock()
    states, diag = [], {}
    wall0 = time.monotonic()

    def on_state(m):
        with lock:
            states.append([round(time.monotonic() - wall0, 3), m.header.stamp.to_sec(), m.phase, m.reason])

    def on_diag(m):
        for s in m.status:
            if s.name.endswith("dock filter"):
                with lock:
                    diag.clear()
                    diag.update({kv.key: kv.value for kv in s.values}, message=s.message, level=int(s.level))

    rospy.Subscriber("/pbvs/state", DockingState, on_state, queue_size=100)
    rospy.Subscriber("/diagnostics", DiagnosticArray, on_diag, queue_size=10)
    rng = np.random.default_rng(1)
    sim_t, k, jumped_at = T0, 0, None
    while True:
        wall = time.monotonic() - wall0
        if jumped_at is None and wall >= JUMP_AFTER:
            sim_t, jumped_at = T_BACK, wall
        elif jumped_at is not None and wall >= jumped_at + AFTER:
            break
        stamp = rospy.Time.from_sec(sim_t)
        clock_pub.publish(Clock(clock=stamp))
        if k % 2 == 0:
            tf.sendTransform(tf_msg("camera_odom_frame", "base_link", BOAT, stamp))
        if k % 10 == 5 and sim_t > 0.2:
            rel = relative_pose(BOAT, DOCK)
            noisy = Pose2D.make(rel.x + rng.normal(0, 0.03), rel.y + rng.normal(0, 0.03), rel.yaw + rng.normal(0, 0.01))
            e = DockPoseEstimate()
            e.header.stamp = rospy.Time.from_sec(sim_t - 0.05)
            e.header.frame_id, e.base_frame, e.model_id = "camera_odom_frame", "base_link", "clock_jump_scene"
            e.relative.x, e.relative.y, e.relative.theta = noisy
            e.world.x, e.world.y, e.world.theta = BOAT.compose(noisy)
            e.covariance = [0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.0025]
            est_pub.publish(e)
        k += 1
        sim_t += 0.01
        time.sleep(0.01)
    with lock:
        result = {"jumped_at": jumped_at, "ended_at": time.monotonic() - wall0, "states": list(states),
                  "diagnostics": dict(diag)}
    with open(out_path, "w") as f:
        json.dump(result, f)


if __name__ == "__main__":
    main()
