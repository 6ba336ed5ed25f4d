"""docking_trial: one simulated docking, start to outcome, judged on ground truth.

Starts ``sim.launch dock:=true`` (its own master on a free loopback port, so
trials never share state), watches ``/pbvs/state``, the ground truth and the
hull contacts, and ends at DOCKED + a settle time, ABORTED, or the timeout.
Success is the trials' rule: the hull footprint fully inside the 1.5 × 1.5 m
docking area with heading error ≤ 20°, within the timeout, with no hull contact
faster than 0.5 m/s. Prints the outcome (and, with ``--json``, a JSON line).
With ``--report PNG`` the run is recorded to a rosbag beside it (the topics of
:data:`usv_docking.viz.report.REPORT_TOPICS`) and its docking report is written.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from typing import Dict, List, Optional

from usv_docking.pbvs.supervisor import RULES

CONTACT_LIMIT = 0.5  # [m/s]


def free_port() -> int:
    """A free TCP port on loopback (for a private ROS master); the one helper tests and benches use."""
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


#: The bulky fields of a trial's result, left out of its one-line record (:func:`outcome_record`).
BULKY_FIELDS = ("path", "trace", "events", "estimates", "true_dock")

_NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?")


def reason_kind(reason: str) -> str:
    """The supervisor's reason with its numbers blanked: what it says, not how far.

    ``"FINAL: 1.20 m to go, ..."`` and ``"FINAL: 0.90 m to go, ..."`` are one kind;
    a new kind is a transition or a change of what FINAL is doing (backing out, pushing in).
    """
    return _NUMBER.sub("#", reason or "")


#: How often each recovery rule fired in a trial (each a key of the trial's result): the
#: supervisor's own counts, from the last ``/pbvs/state`` (DockingState's fields of these names).
RULE_COUNTS = RULES


def rule_counts(state) -> Dict[str, int]:
    """The recovery rules' counts from a DockingState (all 0 without one)."""
    return {k: int(getattr(state, k)) if state is not None else 0 for k in RULE_COUNTS}


def outcome_record(result: Dict) -> Dict:
    """A trial's result without its path, belief trace and recorded estimates (the JSON line, bench rows)."""
    return {k: v for k, v in result.items() if k not in BULKY_FIELDS}


def run_trial(seed: int, start: List[float], estimator: str = "oracle", timeout: float = 120.0,
              realtime_factor: float = 1.0, camera: Optional[bool] = None, settle: float = 3.0,
              extra_args: Optional[List[str]] = None, wall_limit: float = 600.0,
              record_estimates: bool = False, bag: Optional[str] = None) -> Dict:
    """Run one docking trial in a fresh master; returns the outcome as a dict.

    ``record_estimates``: the result also has ``estimates``, every DockPoseEstimate the
    estimator published, as ``[stamp, world x, y, yaw, relative x, y, yaw, 9 covariance
    terms]`` (the dock in W and in B, row-major 3x3 over x, y, yaw), and ``true_dock``,
    the dock's true pose in the simulator's frame (that of ``path``): with the path, enough
    to replay the DockFilter offline and score it against the truth.

    ``bag``: record the run there (``rosbag record`` of the report's topics, lz4), for
    :func:`usv_docking.viz.report.write_report`.
    """
    port = free_port()
    env = dict(os.environ, ROS_MASTER_URI="http://localhost:%d" % port, ROS_IP="127.0.0.1", ROS_HOSTNAME="localhost")
    home = env.get("ROS_HOME", os.path.expanduser("~/.ros"))
    os.makedirs(home, exist_ok=True)
    if camera is None:
        camera = estimator == "ndpe"  # only the NDPE looks at images; rendering them for the others costs CPU
    args = ["roslaunch", "-p", str(port), "usv_docking", "sim.launch", "dock:=true", "estimator:=" + estimator,
            "seed:=%d" % seed, "start:=[%s]" % ", ".join("%.4f" % v for v in start),
            "camera:=%s" % ("true" if camera else "false"), "realtime_factor:=%g" % realtime_factor,
            "port:=%s" % os.path.join(home, "trial_%d" % port, "tty")] + list(extra_args or [])
    log = open(os.path.join(home, "trial_%d.log" % port), "w")
    launch = subprocess.Popen(args, env=env, stdout=log, stderr=subprocess.STDOUT)
    recorder = None
    if bag:
        from usv_docking.viz.report import REPORT_TOPICS

        os.makedirs(os.path.dirname(os.path.abspath(bag)), exist_ok=True)
        recorder = subprocess.Popen(["rosbag", "record", "--lz4", "-O", bag, "__name:=trial_record"]
                                    + list(REPORT_TOPICS), env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        return _watch(env, timeout, settle, wall_limit, seed, start, estimator, record_estimates)
    finally:
        if recorder is not None:
            recorder.send_signal(signal.SIGINT)  # rosbag closes the bag (index written) on SIGINT
            try:
                recorder.wait(timeout=30)
            except subprocess.TimeoutExpired:
                recorder.kill()
        launch.terminate()
        try:
            launch.wait(timeout=30)
        except subprocess.TimeoutExpired:
            launch.kill()
        log.close()


def _watch(env, timeout, settle, wall_limit, seed, start, estimator, record_estimates=False) -> Dict:
    os.environ.update({k: env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOSTNAME")})
    import rospy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry

    from usv_docking.geometry import pose2d_from_pose_msg, relative_pose
    from usv_docking.msg import ContactEvent, DockingState, DockPoseEstimate
    from usv_docking.pbvs.success import docking_success

    names = {DockingState.PHASE_IDLE: "IDLE", DockingState.PHASE_SEARCH: "SEARCH",
             DockingState.PHASE_APPROACH: "APPROACH", DockingState.PHASE_ALIGN: "ALIGN",
             DockingState.PHASE_FINAL: "FINAL", DockingState.PHASE_DOCKED: "DOCKED",
             DockingState.PHASE_ABORTED: "ABORTED"}
    lock = threading.Lock()
    st: Dict = {"phases": [], "contacts": [], "path": [], "trace": [], "events": [], "state": None,
                "estimates": []}
    wall0 = time.monotonic()
    while True:  # the master comes up with roslaunch
        try:
            rospy.init_node("docking_trial", anonymous=True, disable_signals=True)
            break
        except Exception:  # noqa: BLE001 — master not up yet; rospy raises several kinds
            if time.monotonic() - wall0 > 60:
                raise
            time.sleep(0.5)

    def on_state(m):
        with lock:
            st["state"] = m
            if not st["phases"] or st["phases"][-1] != names[m.phase]:
                st["phases"].append(names[m.phase])
            # Every change of phase or of what the phase is doing, with its reason (published in the
            # cycle it happened) and where the boat truly was in the dock frame.
            kind = (m.phase, reason_kind(m.reason))
            if st.get("kind") != kind:
                st["kind"] = kind
                truth, dock = st.get("truth"), st.get("dock")
                where = [None, None, None]
                if truth is not None and dock is not None:
                    rel = relative_pose(dock, truth[1])
                    where = [round(rel.x, 2), round(rel.y, 2), round(math.degrees(-rel.yaw), 1)]
                st["events"].append([round(m.header.stamp.to_sec(), 2), names[m.phase], m.reason] + where)

    def on_truth(m):
        with lock:
            st["truth"] = (m.header.stamp.to_sec(), pose2d_from_pose_msg(m.pose.pose))
            if not st["path"] or m.header.stamp.to_sec() - st["path"][-1][0] >= 0.5:
                p = st["truth"][1]
                st["path"].append((m.header.stamp.to_sec(), p.x, p.y, p.yaw))
                s, dock = st["state"], st.get("dock")
                if s is not None and dock is not None:
                    # What the stack believes next to the truth: its heading error to the goal
                    # (the belief's yaw in FINAL) against the true one, and the boat in D.
                    rel = relative_pose(dock, p)
                    st["trace"].append((round(m.header.stamp.to_sec(), 2), names[s.phase],
                                        round(math.degrees(s.heading_error), 1) if math.isfinite(s.heading_error)
                                        else None, round(math.degrees(-rel.yaw), 1), round(rel.x, 2),
                                        round(rel.y, 2), s.reason))

    def on_estimate(m):
        with lock:
            st["estimates"].append([m.header.stamp.to_sec(), m.world.x, m.world.y, m.world.theta,
                                    m.relative.x, m.relative.y, m.relative.theta] + list(m.covariance))

    subs = [rospy.Subscriber("/pbvs/state", DockingState, on_state, queue_size=50),
            rospy.Subscriber("/sim/contact", ContactEvent, lambda m: st["contacts"].append(m.impact_speed),
                             queue_size=50),
            rospy.Subscriber("/sim/ground_truth/odom", Odometry, on_truth, queue_size=5),
            rospy.Subscriber("/sim/ground_truth/dock", PoseStamped,
                             lambda m: st.update(dock=pose2d_from_pose_msg(m.pose)), queue_size=1)]
    if record_estimates:
        subs.append(rospy.Subscriber("/estimator/estimate", DockPoseEstimate, on_estimate, queue_size=100))
    t0 = None
    end_at = None
    outcome = "timeout"
    while time.monotonic() - wall0 < wall_limit:
        time.sleep(0.1)
        with lock:
            truth = st.get("truth")
            phase = st["phases"][-1] if st["phases"] else None
        if truth is None:
            continue
        if t0 is None:
            t0 = truth[0]
        t = truth[0] - t0
        if end_at is None and phase in ("DOCKED", "ABORTED"):
            end_at = t
            outcome = phase.lower()
        if end_at is not None and t >= end_at + settle:
            break
        if end_at is None and t > timeout:
            break
    for s in subs:
        s.unregister()
    with lock:
        truth, dock, state = st.get("truth"), st.get("dock"), st["state"]
    result = {"seed": seed, "start": list(start), "estimator": estimator, "outcome": outcome,
              "phases": st["phases"], "time_to_dock_s": end_at if outcome == "docked" else None,
              "contacts": len(st["contacts"]), "max_contact_speed": max(st["contacts"], default=0.0),
              "contacts_over_limit": sum(1 for c in st["contacts"] if c > CONTACT_LIMIT),
              "accepted_estimates": state.accepted_estimates if state else 0,
              "rejected_estimates": state.rejected_estimates if state else 0,
              "path": st["path"], "trace": st["trace"], "events": st["events"], "wall_s": time.monotonic() - wall0}
    result.update(rule_counts(state))
    if record_estimates:
        result.update(estimates=st["estimates"], true_dock=list(dock) if dock is not None else None)
    if truth is not None and dock is not None:
        rel = relative_pose(dock, truth[1])  # the boat in the dock frame
        judged = docking_success(truth[1], dock)  # the trials' rule: footprint inside, heading <= 20 deg
        result.update(final_pos_err_m=judged.position_error, final_x_m=rel.x, final_y_m=rel.y,
                      final_yaw_err_deg=math.degrees(abs(judged.yaw_error)), inside_area=bool(judged.inside),
                      dock=list(dock))
        result["success"] = bool(judged.success and end_at is not None and end_at <= timeout
                                 and result["contacts_over_limit"] == 0)
    else:
        result["success"] = False
    rospy.signal_shutdown("trial done")
    return result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="docking_trial", description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=0, help="simulator seed (scene, dock, gusts, VIO) [0]")
    p.add_argument("--start", type=float, nargs=3, default=[6.0, 1.0, 0.4], metavar=("X", "Y", "YAW"),
                   help="the dock seen from base_link at start [m m rad] [6 1 0.4]")
    p.add_argument("--estimator", default="oracle", help="dock estimates: ndpe (models/ndpe.pt) | oracle | open_loop [oracle]")
    p.add_argument("--timeout", type=float, default=120.0, help="simulated seconds to dock [120]")
    p.add_argument("--realtime-factor", type=float, default=1.0, help="simulator pacing [1]")
    p.add_argument("--model", help="NDPE checkpoint for --estimator ndpe [models/ndpe.pt]")
    p.add_argument("--wind", type=float, help="mean wind speed [m/s] [config/sim_world.yaml]")
    p.add_argument("--rviz", action="store_true", help="watch it: sim.launch's rviz:=true (config/docking.rviz)")
    p.add_argument("--json", action="store_true", help="also print the outcome as one JSON line")
    p.add_argument("--report", metavar="PNG", help="record the run (rosbag beside PNG, .bag) and write its "
                   "docking report there")
    a = p.parse_args(argv)
    extra = []
    if a.model:
        extra.append("model:=" + os.path.abspath(a.model))
    if a.wind is not None:
        extra.append("wind_speed:=%.3f" % a.wind)
    if a.rviz:
        extra.append("rviz:=true")
    bag = os.path.splitext(a.report)[0] + ".bag" if a.report else None
    r = run_trial(a.seed, a.start, a.estimator, a.timeout, a.realtime_factor, extra_args=extra, bag=bag)
    if "final_pos_err_m" in r:
        print("docking_trial: %s — %s in %s s; final %.2f m from the dock pose (%.2f m off the axis), "
              "heading error %.1f deg; %d contacts (max %.2f m/s); estimates %d accepted, %d rejected"
              % ("SUCCESS" if r["success"] else "FAILURE", r["outcome"],
                 "%.1f" % r["time_to_dock_s"] if r["time_to_dock_s"] is not None else "-",
                 r["final_pos_err_m"], r["final_y_m"], r["final_yaw_err_deg"], r["contacts"],
                 r["max_contact_speed"], r["accepted_estimates"], r["rejected_estimates"]))
    else:
        print("docking_trial: FAILURE — no ground truth received (%s)" % r["outcome"])
    if a.json:
        print(json.dumps(outcome_record(r)))
    if a.report:
        from usv_docking.viz.report import write_report

        print("docking_trial: report %s (bag %s)" % (write_report(bag, a.report, title="docking_trial seed %d, %s"
                                                                   % (a.seed, a.estimator)), bag))
    return 0 if r["success"] else 1


if __name__ == "__main__":
    sys.exit(main())
