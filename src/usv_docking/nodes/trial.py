"""docking_trial: one simulated docking, start to outcome, judged on ground truth.

Starts ``sim.launch dock:=true`` (its own master on a free loopback port, so
trials never share state), watches ``/pbvs/state``, the ground truth and the
hull contacts, and ends at DOCKED + a settle time, ABORTED, or the timeout.
Success is the trials' rule: the hull footprint fully inside the 1.5 × 1.5 m
docking area with heading error ≤ 20°, within the timeout, with no hull contact
faster than 0.5 m/s. It also measures the image → PWM latency of every
estimate (:func:`image_to_pwm_latencies`). ``--wind``, ``--current`` and
``--variation`` set the water and the boat; ``--from-set heldout K`` runs start
K of a bench start set as ``make bench-docking`` does. Prints the outcome (and,
with ``--json``, a JSON line).
With ``--report PNG`` the run is recorded to a rosbag beside it (the topics of
:data:`usv_docking.viz.report.REPORT_TOPICS`) and its docking report is written.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

import yaml

from usv_docking.geometry import pose2d_from_pose_msg, relative_pose
from usv_docking.loop.starts import start_set
from usv_docking.loopback import free_port, master_env
from usv_docking.pbvs.success import docking_success
from usv_docking.pbvs.supervisor import RULES
from usv_docking.viz.report import REPORT_TOPICS, write_report

CONTACT_LIMIT = 0.5  # [m/s]


#: The bulky fields of a trial's result, left out of its one-line record (:func:`outcome_record`).
BULKY_FIELDS = ("path", "trace", "events", "estimates", "true_dock", "latency_ms")

#: Hull contacts faster than this [m/s] are counted apart (``contacts_over_0p3_mps``), as the library loop does.
HARD_CONTACT = 0.3


def image_to_pwm_latencies(estimates: Iterable[Tuple[float, float]], cycles: Iterable[Tuple[float, bool]],
                           commands: Iterable[Tuple[float, bool]]) -> List[float]:
    """Image stamp → estimate → goal → PWM on the wire, one latency [s] per estimate.

    ``estimates``: ``(image stamp, published)`` per DockPoseEstimate: its ``header.stamp``
    and ``header.stamp + latency`` (the estimator's own time of publication).
    ``cycles``: ``(stamp, goal sent)`` per pbvs_node cycle (its DockingState; the goal
    on ``/pbvs/goal`` and tf2 carries the same stamp). ``commands``: ``(stamp, auto)``
    per controller cycle (``/controller/command``, stamped right after the frame went
    out on the serial line; ``auto``: mode AUTO). All sim time [s]. A cycle or command
    may carry its ``header.seq`` third: then one that follows a gap in the sequence
    (messages the recording lost) is not taken as the first after anything, and the
    estimates it would answer have no latency.

    An estimate's latency is the stamp of the first AUTO command after the first
    pbvs cycle after the estimate was published, minus the image stamp: the PWM
    that first carries a goal computed with the estimate in the filter. "After" is
    strict (a cycle stamped in the same clock tick may have run before the estimate
    arrived), so the figure errs long by at most a tick. An estimate whose next
    cycle sent no goal (SEARCH, DOCKED, ABORTED), or whose next command after that
    goal is not AUTO, or that came too late in the trial for either, has none; nor
    has one published before the first cycle and the first command heard (the
    recording had not begun: its "next" command would be the first one heard, not
    the first one sent). Accepted and rejected estimates alike: the nodes' path is
    the same for both.
    """
    cycles = sorted(cycles)
    commands = sorted(commands)
    if not cycles or not commands:
        return []
    cycle_t = [c[0] for c in cycles]
    command_t = [c[0] for c in commands]
    heard = max(cycle_t[0], command_t[0])

    def follows_a_gap(xs, k):
        return k > 0 and len(xs[k]) > 2 and len(xs[k - 1]) > 2 and xs[k][2] != xs[k - 1][2] + 1

    out = []
    for image, published in estimates:
        if published < heard:
            continue
        i = bisect.bisect_right(cycle_t, published)
        if i == len(cycles) or not cycles[i][1] or follows_a_gap(cycles, i):
            continue
        j = bisect.bisect_right(command_t, cycle_t[i])
        if j == len(commands) or not commands[j][1] or follows_a_gap(commands, j):
            continue
        out.append(command_t[j] - image)
    return out


def percentile(xs: Sequence[float], q: float) -> Optional[float]:
    """The ``q``-th percentile of ``xs`` (linear between ranks, as numpy's default); None when empty."""
    xs = sorted(xs)
    if not xs:
        return None
    k = (len(xs) - 1) * q / 100.0
    lo, hi = int(math.floor(k)), int(math.ceil(k))
    return xs[lo] + (xs[hi] - xs[lo]) * (k - lo)


def variation_arg(variation: Optional[Dict]) -> str:
    """A PlantVariation dict as sim.launch's ``variation:=`` (a YAML flow mapping; None fields left out)."""
    items = sorted((k, v) for k, v in (variation or {}).items() if v is not None)
    return "{%s}" % ", ".join("%s: %.10f" % (k, float(v)) for k, v in items)


def condition_args(wind: Optional[float] = None, current: Optional[Sequence[float]] = None,
                   variation: Optional[Dict] = None) -> List[str]:
    """sim.launch arguments for a trial's wind [m/s], current ([m/s, toward rad]) and plant variation."""
    args = []
    if wind is not None:
        args.append("wind_speed:=%.4f" % float(wind))
    if current is not None:
        args += ["current_speed:=%.4f" % float(current[0]), "current_direction:=%.4f" % float(current[1])]
    if variation:
        args.append("variation:=" + variation_arg(variation))
    return args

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
              record_estimates: bool = False, bag: Optional[str] = None, wind: Optional[float] = None,
              current: Optional[Sequence[float]] = None, variation: Optional[Dict] = None) -> Dict:
    """Run one docking trial in a fresh master; returns the outcome as a dict.

    ``wind`` (mean [m/s]), ``current`` ([speed m/s, direction it flows toward, rad in the
    simulator's world]) and ``variation`` (a :class:`usv_docking.sim.variation.PlantVariation`
    as a dict) set the trial's water and boat (None: the world file's, the shipped boat),
    as a start of :func:`usv_docking.loop.starts.start_set` gives them. The result's
    ``sim_conditions`` is what the simulator says it ran (its ``~conditions``).

    The result also has ``latency_ms``, image stamp → PWM on the wire per estimate
    (:func:`image_to_pwm_latencies`), with its ``latency_ms_p50`` / ``latency_ms_p99``;
    ``contacts_over_0p3_mps``; and ``contact_before_docked`` (any hull contact before
    DOCKED, or at all in a trial that never docked).

    ``record_estimates``: the result also has ``estimates``, every DockPoseEstimate the
    estimator published, as ``[stamp, world x, y, yaw, relative x, y, yaw, 9 covariance
    terms]`` (the dock in W and in B, row-major 3x3 over x, y, yaw), and ``true_dock``,
    the dock's true pose in the simulator's frame (that of ``path``): with the path, enough
    to replay the DockFilter offline and score it against the truth.

    ``bag``: record the run there (``rosbag record`` of the report's topics, lz4), for
    :func:`usv_docking.viz.report.write_report`.
    """
    port = free_port()
    env = master_env(port)
    home = env.get("ROS_HOME", os.path.expanduser("~/.ros"))
    os.makedirs(home, exist_ok=True)
    if camera is None:
        camera = estimator == "ndpe"  # only the NDPE looks at images; rendering them for the others costs CPU
    args = ["roslaunch", "-p", str(port), "usv_docking", "sim.launch", "dock:=true", "estimator:=" + estimator,
            "seed:=%d" % seed, "start:=[%s]" % ", ".join("%.4f" % v for v in start),
            "camera:=%s" % ("true" if camera else "false"), "realtime_factor:=%g" % realtime_factor,
            "port:=%s" % os.path.join(home, "trial_%d" % port, "tty")] + condition_args(wind, current, variation) \
        + list(extra_args or [])
    log = open(os.path.join(home, "trial_%d.log" % port), "w")
    launch = subprocess.Popen(args, env=env, stdout=log, stderr=subprocess.STDOUT)
    recorder = None
    if bag:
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
    # rospy and the messages here: only the watch needs a ROS install; the helpers above also run
    # on the boat's Python 3.8 without one (test_trial_latency).
    import rosgraph
    import rospy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry

    from usv_docking.msg import ContactEvent, DockingState, DockPoseEstimate, ThrustCommand

    names = {DockingState.PHASE_IDLE: "IDLE", DockingState.PHASE_SEARCH: "SEARCH",
             DockingState.PHASE_APPROACH: "APPROACH", DockingState.PHASE_ALIGN: "ALIGN",
             DockingState.PHASE_FINAL: "FINAL", DockingState.PHASE_DOCKED: "DOCKED",
             DockingState.PHASE_ABORTED: "ABORTED"}
    lock = threading.Lock()
    st: Dict = {"phases": [], "contacts": [], "path": [], "trace": [], "events": [], "state": None,
                "estimates": [], "estimate_times": [], "cycles": [], "commands": [], "docked_at": None}
    wall0 = time.monotonic()
    # The master comes up with roslaunch: wait for it quietly, so rospy does not print "Unable to
    # register with master node ... Will keep trying" on a run that goes on to succeed.
    while not rosgraph.is_master_online(env["ROS_MASTER_URI"]):
        if time.monotonic() - wall0 > 60:
            break  # init_node below then says what is wrong
        time.sleep(0.25)
    while True:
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
            st["cycles"].append((m.header.stamp.to_sec(), math.isfinite(m.goal.x), m.header.seq))
            if m.phase == DockingState.PHASE_DOCKED and st["docked_at"] is None:
                st["docked_at"] = m.header.stamp.to_sec()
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
            st["estimate_times"].append((m.header.stamp.to_sec(), m.header.stamp.to_sec() + max(0.0, m.latency)))
            if record_estimates:
                st["estimates"].append([m.header.stamp.to_sec(), m.world.x, m.world.y, m.world.theta,
                                        m.relative.x, m.relative.y, m.relative.theta] + list(m.covariance))

    def on_command(m):
        with lock:
            st["commands"].append((m.header.stamp.to_sec(), m.mode == ThrustCommand.MODE_AUTO, m.header.seq))

    def on_contact(m):
        with lock:
            st["contacts"].append((m.header.stamp.to_sec(), m.impact_speed))

    subs = [rospy.Subscriber("/pbvs/state", DockingState, on_state, queue_size=50),
            rospy.Subscriber("/sim/contact", ContactEvent, on_contact, queue_size=50),
            rospy.Subscriber("/estimator/estimate", DockPoseEstimate, on_estimate, queue_size=100),
            rospy.Subscriber("/controller/command", ThrustCommand, on_command, queue_size=200),
            rospy.Subscriber("/sim/ground_truth/odom", Odometry, on_truth, queue_size=5),
            rospy.Subscriber("/sim/ground_truth/dock", PoseStamped,
                             lambda m: st.update(dock=pose2d_from_pose_msg(m.pose)), queue_size=1)]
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
    try:
        conditions = rospy.get_param("/sim/conditions", None)  # what the simulator ran: wind, current, plant
    except (OSError, KeyError, rospy.ROSException):  # the master went with the simulator
        conditions = None
    with lock:
        truth, dock, state = st.get("truth"), st.get("dock"), st["state"]
        contacts, docked_at = list(st["contacts"]), st["docked_at"]
        latency = image_to_pwm_latencies(st["estimate_times"], st["cycles"], st["commands"])
    speeds = [c[1] for c in contacts]
    latency_ms = [round(1000.0 * x, 2) for x in latency]
    result = {"seed": seed, "start": list(start), "estimator": estimator, "outcome": outcome,
              "phases": st["phases"], "time_to_dock_s": end_at if outcome == "docked" else None,
              "contacts": len(contacts), "max_contact_speed": max(speeds, default=0.0),
              "contacts_over_limit": sum(1 for c in speeds if c > CONTACT_LIMIT),
              "contacts_over_0p3_mps": sum(1 for c in speeds if c > HARD_CONTACT),
              "contact_before_docked": any(docked_at is None or c[0] < docked_at for c in contacts),
              "accepted_estimates": state.accepted_estimates if state else 0,
              "rejected_estimates": state.rejected_estimates if state else 0,
              "latency_ms": latency_ms, "latency_ms_p50": percentile(latency_ms, 50),
              "latency_ms_p99": percentile(latency_ms, 99), "sim_conditions": conditions,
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
    p.add_argument("--current", type=float, nargs=2, metavar=("SPEED", "TOWARD"),
                   help="a steady current [m/s] flowing toward TOWARD [rad in the simulator's world] "
                        "[config/sim_world.yaml]")
    p.add_argument("--variation", metavar="YAML",
                   help="the boat varied, e.g. '{mass_scale: 1.2, thrust_expo: 0.6}' (fields of "
                        "usv_docking.sim.variation.PlantVariation) [the shipped boat]")
    p.add_argument("--from-set", nargs=2, metavar=("SET", "K"),
                   help="run start K (0-based) of a bench start set (dev, heldout: usv_docking.loop.starts): "
                        "its seed, start, wind, current and plant; --seed/--start/--wind/--current/--variation "
                        "are then ignored")
    p.add_argument("--rviz", action="store_true", help="watch it: sim.launch's rviz:=true (config/docking.rviz)")
    p.add_argument("--json", action="store_true", help="also print the outcome as one JSON line")
    p.add_argument("--report", metavar="PNG", help="record the run (rosbag beside PNG, .bag) and write its "
                   "docking report there")
    a = p.parse_args(argv)
    extra = []
    if a.model:
        extra.append("model:=" + os.path.abspath(a.model))
    if a.rviz:
        extra.append("rviz:=true")
    seed, start, wind, current, variation = a.seed, a.start, a.wind, a.current, None
    if a.variation:
        try:
            variation = yaml.safe_load(a.variation)
        except yaml.YAMLError as e:
            p.error("--variation: not YAML: %s" % e)
        if not isinstance(variation, dict):
            p.error("--variation wants a mapping, e.g. '{mass_scale: 1.2}', got %r" % a.variation)
    if a.from_set:
        try:
            k = int(a.from_set[1])
            s = start_set(a.from_set[0], k + 1)[k]
        except (ValueError, IndexError) as e:
            p.error("--from-set %s: %s" % (" ".join(a.from_set), e))
        seed, start, wind, current, variation = s["seed"], s["start"], s["wind"], s["current"], s["variation"]
        print("docking_trial: %s start %d: seed %d, %.1f m out, bearing %.0f deg, heading error %.0f deg, wind "
              "%.1f m/s, current %s, plant %s" % (
                  a.from_set[0], k, seed, s["distance"], s["bearing_deg"], s["heading_error_deg"], wind,
                  "%.2f m/s toward %.2f rad" % tuple(current) if current else "as in the world file",
                  variation_arg(variation) if variation else "as shipped"))
    bag = os.path.splitext(a.report)[0] + ".bag" if a.report else None
    r = run_trial(seed, start, a.estimator, a.timeout, a.realtime_factor, extra_args=extra, bag=bag, wind=wind,
                  current=current, variation=variation)
    if "final_pos_err_m" in r:
        print("docking_trial: %s — %s in %s s; final %.2f m from the dock pose (%.2f m off the axis), "
              "heading error %.1f deg; %d contacts (max %.2f m/s); estimates %d accepted, %d rejected"
              % ("SUCCESS" if r["success"] else "FAILURE", r["outcome"],
                 "%.1f" % r["time_to_dock_s"] if r["time_to_dock_s"] is not None else "-",
                 r["final_pos_err_m"], r["final_y_m"], r["final_yaw_err_deg"], r["contacts"],
                 r["max_contact_speed"], r["accepted_estimates"], r["rejected_estimates"]))
        if r["latency_ms_p50"] is not None:
            print("docking_trial: image -> PWM latency p50 %.0f ms, p99 %.0f ms over %d estimates"
                  % (r["latency_ms_p50"], r["latency_ms_p99"], len(r["latency_ms"])))
    else:
        print("docking_trial: FAILURE — no ground truth received (%s)" % r["outcome"])
    if a.json:
        print(json.dumps(outcome_record(r)))
    if a.report:
        print("docking_trial: report %s (bag %s)" % (write_report(bag, a.report, title="docking_trial seed %d, %s"
                                                                   % (seed, a.estimator)), bag))
    return 0 if r["success"] else 1


if __name__ == "__main__":
    sys.exit(main())
