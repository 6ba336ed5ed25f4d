"""The docking report: one PNG per run, from its rosbag.

``docking_report BAG [--out PNG]`` reads the topics of :data:`REPORT_TOPICS`
that the bag has (a run recorded with ``docking_trial --report`` or
``rosbag record`` on the boat; only ``/pbvs/state`` is required) and draws:

* top-down, in the world frame W: the boat's path (VIO odometry through the
  camera mount), the dock model's blocks at the final filtered belief (orange)
  and, in the simulator, at the truth (magenta), the estimates (dots, the dock's
  position each put it at), and the hull at every change of phase and at the end;
* the phase timeline;
* the distance and the heading error to the goal over time;
* the estimates accepted and rejected per second (from pbvs_node's counters);
* the thrust commands (PWM, left and right);
* the outcome in the title: the last phase and its reason, the recovery
  counters and, in the simulator, the trials' success rule on the ground truth.

:func:`read_bag` turns a bag into a :class:`RunRecord` (plain arrays);
:func:`plot_report` draws it; both are usable on their own. matplotlib (Agg).
"""

from __future__ import annotations

import argparse
import math
import os
from typing import Any, Dict, Iterable, List, Optional, Tuple

import numpy as np

from usv_docking.dock_model import DockModel, load_dock_model
from usv_docking.geometry import GeometryError, Pose2D, pose2d_from_pose_msg, transform3d_from_pose_msg
from usv_docking.pbvs.success import HullGeometry, docking_success, hull_corners
from usv_docking.pbvs.supervisor import PHASE_NAMES, RULES

__all__ = ["REPORT_TOPICS", "RunRecord", "record_from_messages", "read_bag", "plot_report", "write_report", "main"]

#: What a docking run's bag should hold for the report (``docking_trial --report`` records these).
REPORT_TOPICS = ("/pbvs/state", "/estimator/estimate", "/ndpe/estimate", "/camera/odom/sample",
                 "/controller/command", "/sim/ground_truth/odom", "/sim/ground_truth/dock", "/sim/contact",
                 "/tf_static")

#: base_link in camera_pose_frame when the bag has no /tf_static (config/frames.yaml's base_in_pose_frame).
DEFAULT_BASE_IN_POSE = Pose2D(-0.45, 0.0, 0.0)

_PHASE_COLOURS = {"IDLE": "0.8", "SEARCH": "tab:purple", "APPROACH": "tab:blue", "ALIGN": "tab:cyan",
                  "FINAL": "tab:orange", "DOCKED": "tab:green", "ABORTED": "tab:red"}


class RunRecord:
    """One run as arrays (times [s] since the first DockingState)."""

    def __init__(self):
        self.t0: Optional[float] = None
        self.state: Dict[str, List[Any]] = {k: [] for k in (
            "t", "phase", "distance", "heading", "accepted", "rejected", "dock", "goal", "reason")}
        self.rules: Dict[str, int] = {k: 0 for k in RULES}
        self.odom: List[Tuple[float, Pose2D]] = []  # camera_pose_frame in W
        self.base_in_pose: Pose2D = DEFAULT_BASE_IN_POSE
        self.estimates: List[Tuple[float, float, float]] = []  # t, world x, y
        self.thrust: List[Tuple[float, float, float]] = []  # t, left, right PWM [us]
        self.truth_boat: List[Tuple[float, Pose2D]] = []  # base_link in the simulator's frame
        self.truth_dock: Optional[Pose2D] = None
        self.contacts: List[Tuple[float, float]] = []  # t, impact speed [m/s]

    # -- derived -----------------------------------------------------------------

    @property
    def has_state(self) -> bool:
        return bool(self.state["t"])

    def boat_path(self) -> List[Tuple[float, Pose2D]]:
        """base_link in W over time (VIO through the mount)."""
        return [(t, p.compose(self.base_in_pose)) for t, p in self.odom]

    def boat_at(self, t: float) -> Optional[Pose2D]:
        path = self.boat_path()
        if not path:
            return None
        i = int(np.argmin([abs(tt - t) for tt, _ in path]))
        return path[i][1]

    def final_belief(self) -> Optional[Pose2D]:
        for d in reversed(self.state["dock"]):
            if d is not None:
                return d
        return None

    def truth_in_world(self) -> Optional[Pose2D]:
        """The true dock put into W through the last time both the VIO and the true boat pose are known."""
        if self.truth_dock is None or not self.truth_boat or not self.odom:
            return None
        t, true_boat = self.truth_boat[-1]
        boat = self.boat_at(t)
        if boat is None:
            return None
        return boat.compose(true_boat.inverse().compose(self.truth_dock))

    def phase_changes(self) -> List[Tuple[float, str]]:
        out: List[Tuple[float, str]] = []
        for t, p in zip(self.state["t"], self.state["phase"]):
            if not out or out[-1][1] != p:
                out.append((t, p))
        return out

    def success(self):
        """The trials' rule on the ground truth at the end (None without ground truth)."""
        if self.truth_dock is None or not self.truth_boat:
            return None
        return docking_success(self.truth_boat[-1][1], self.truth_dock)


def _stamp(msg, t_bag) -> float:
    h = getattr(msg, "header", None)
    if h is not None and (h.stamp.secs or h.stamp.nsecs):
        return h.stamp.to_sec()
    return t_bag.to_sec() if hasattr(t_bag, "to_sec") else float(t_bag)


def _pose2d(p) -> Optional[Pose2D]:
    if p is None or not all(math.isfinite(v) for v in (p.x, p.y, p.theta)):
        return None
    return Pose2D(p.x, p.y, p.theta)


def record_from_messages(messages: Iterable[Tuple[str, Any, Any]]) -> RunRecord:
    """A :class:`RunRecord` from ``(topic, message, bag time)`` tuples (what ``rosbag.Bag.read_messages`` yields)."""
    r = RunRecord()
    raw: List[Tuple[str, float, Any]] = []
    for topic, msg, t_bag in messages:
        raw.append((topic, _stamp(msg, t_bag), msg))
    states = [(t, m) for topic, t, m in raw if topic.endswith("/pbvs/state") or topic == "pbvs/state"]
    if not states:
        raise ValueError("the bag has no /pbvs/state: nothing to report")
    r.t0 = min(t for t, _ in states)
    for t, m in sorted(states, key=lambda x: x[0]):
        s = r.state
        s["t"].append(t - r.t0)
        s["phase"].append(PHASE_NAMES.get(int(m.phase), str(m.phase)))
        s["distance"].append(float(m.distance_error))
        s["heading"].append(float(m.heading_error))
        s["accepted"].append(int(m.accepted_estimates))
        s["rejected"].append(int(m.rejected_estimates))
        s["dock"].append(_pose2d(m.dock))
        s["goal"].append(_pose2d(m.goal))
        s["reason"].append(str(m.reason))
        for k in RULES:
            r.rules[k] = int(getattr(m, k, 0))
    for topic, t, m in raw:
        t_rel = t - r.t0
        try:
            if topic.endswith("/camera/odom/sample"):
                r.odom.append((t_rel, pose2d_from_pose_msg(m.pose.pose)))
            elif topic.endswith("estimate") and hasattr(m, "world"):
                r.estimates.append((t_rel, float(m.world.x), float(m.world.y)))
            elif topic.endswith("/controller/command"):
                r.thrust.append((t_rel, float(m.left_pwm), float(m.right_pwm)))
            elif topic.endswith("/sim/ground_truth/odom"):
                r.truth_boat.append((t_rel, pose2d_from_pose_msg(m.pose.pose)))
            elif topic.endswith("/sim/ground_truth/dock"):
                r.truth_dock = pose2d_from_pose_msg(m.pose)
            elif topic.endswith("/sim/contact"):
                r.contacts.append((t_rel, float(m.impact_speed)))
            elif topic.endswith("/tf_static"):
                for tf in m.transforms:
                    if tf.child_frame_id.endswith("base_link") and tf.header.frame_id.endswith("camera_pose_frame"):
                        r.base_in_pose = transform3d_from_pose_msg(tf.transform).to_pose2d()
        except GeometryError:
            continue  # a NaN burst of the VIO: skipped, as the stack skips it
    for lst in (r.odom, r.estimates, r.thrust, r.truth_boat, r.contacts):
        lst.sort(key=lambda x: x[0])
    return r


def read_bag(path: str) -> RunRecord:
    """Read a run's bag (the :data:`REPORT_TOPICS` it has)."""
    import rosbag  # heavy (and pulls in rospy): only for reading bags

    with rosbag.Bag(path) as bag:
        have = set(bag.get_type_and_topic_info().topics)
        topics = [t for t in have if any(t.endswith(x) for x in REPORT_TOPICS)]
        return record_from_messages(bag.read_messages(topics=topics))


# --------------------------------------------------------------------------- drawing


def _draw_dock(ax, dock: DockModel, pose: Pose2D, colour: str, fill: bool, label: str) -> None:
    from matplotlib.patches import Polygon

    for k, (x0, x1, y0, y1) in enumerate(dock.contact_rectangles()):
        pts = [pose.transform_point(x, y) for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]
        ax.add_patch(Polygon(pts, closed=True, fc=colour if fill else "none", ec=colour, alpha=0.8 if fill else 1.0,
                             lw=1.5, label=label if k == 0 else None))
    x0, x1, y0, y1 = dock.docking_area()
    pts = [pose.transform_point(x, y) for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]
    ax.add_patch(Polygon(pts, closed=True, fc="tab:green" if fill else "none", ec=colour if not fill else "tab:green",
                         alpha=0.15 if fill else 0.6, lw=1, ls="-" if fill else "--"))


def _draw_hull(ax, hull: HullGeometry, pose: Pose2D, colour, label: Optional[str]) -> None:
    from matplotlib.patches import Polygon

    ax.add_patch(Polygon(hull_corners(pose, hull), closed=True, fc=colour, ec="k", alpha=0.45, lw=0.8))
    if label:
        ax.annotate(label, (pose.x, pose.y), fontsize=7, ha="center", va="center")


def outcome_text(run: RunRecord) -> str:
    """The title line: how the run ended."""
    last = run.state["phase"][-1]
    s = "%s after %.1f s: %s" % (last, run.state["t"][-1], run.state["reason"][-1])
    judged = run.success()
    if judged is not None:
        s += "\nground truth: %s (%s); %d hull contacts%s" % (
            "SUCCESS" if judged.success else "FAILURE", judged.reason, len(run.contacts),
            " (max %.2f m/s)" % max(c for _, c in run.contacts) if run.contacts else "")
    return s


def plot_report(run: RunRecord, dock: Optional[DockModel] = None, hull: Optional[HullGeometry] = None,
                title: str = ""):
    """The report's figure (matplotlib Figure) for one run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dock = dock or load_dock_model()
    hull = hull or HullGeometry()
    fig = plt.figure(figsize=(15, 9.5))
    gs = fig.add_gridspec(4, 2, width_ratios=(1.05, 1.0), height_ratios=(0.55, 1, 1, 1), hspace=0.45, wspace=0.18)
    top = fig.add_subplot(gs[:, 0])
    ax_phase = fig.add_subplot(gs[0, 1])
    ax_err = fig.add_subplot(gs[1, 1], sharex=ax_phase)
    ax_est = fig.add_subplot(gs[2, 1], sharex=ax_phase)
    ax_thr = fig.add_subplot(gs[3, 1], sharex=ax_phase)
    st = run.state
    t = np.asarray(st["t"])

    # Top-down.
    top.set_title("top-down, world frame W (VIO odometry)")
    belief = run.final_belief()
    if belief is not None:
        _draw_dock(top, dock, belief, "tab:orange", True, "dock at the final belief")
    truth = run.truth_in_world()
    if truth is not None:
        _draw_dock(top, dock, truth, "m", False, "dock, ground truth")
    if run.estimates:
        e = np.asarray(run.estimates)
        top.scatter(e[:, 1], e[:, 2], s=9, c="k", alpha=0.5, lw=0, label="estimates (dock position)", zorder=5)
    path = run.boat_path()
    if path:
        xy = np.array([(p.x, p.y) for _, p in path])
        top.plot(xy[:, 0], xy[:, 1], "-", color="tab:blue", lw=1.2, label="boat path", zorder=3)
        cmap = plt.get_cmap("viridis")
        changes = run.phase_changes()
        for k, (tc, phase) in enumerate(changes):
            p = run.boat_at(tc)
            if p is not None:
                _draw_hull(top, hull, p, cmap(k / max(1, len(changes))), "%s\n%.0fs" % (phase[:5], tc))
        end = path[-1][1]
        _draw_hull(top, hull, end, "tab:blue", None)
    top.set_aspect("equal", adjustable="datalim")
    top.autoscale_view()
    top.grid(alpha=0.3)
    top.set_xlabel("x [m]")
    top.set_ylabel("y [m]")
    top.legend(loc="best", fontsize=8)

    # Phase timeline.
    changes = run.phase_changes() + [(float(t[-1]), None)]
    for (t_a, ph), (t_b, _) in zip(changes[:-1], changes[1:]):
        ax_phase.barh(0, max(t_b - t_a, 1e-3), left=t_a, color=_PHASE_COLOURS.get(ph, "0.5"), edgecolor="k", lw=0.5)
        if t_b - t_a > 0.04 * max(1.0, t[-1]):
            ax_phase.text(0.5 * (t_a + t_b), 0, ph, ha="center", va="center", fontsize=7)
    ax_phase.set_yticks([])
    ax_phase.set_title("phase")

    # Distance and heading error.
    ax_err.plot(t, st["distance"], color="tab:blue", lw=1)
    ax_err.set_ylabel("distance to goal [m]", color="tab:blue")
    ax_err.set_title("distance and heading error to the goal")
    ax_h = ax_err.twinx()
    ax_h.plot(t, np.degrees(np.asarray(st["heading"], dtype=float)), color="tab:red", lw=0.8)
    ax_h.set_ylabel("heading error [deg]", color="tab:red")
    ax_err.grid(alpha=0.3)

    # Estimates accepted / rejected per second.
    acc, rej = np.diff(st["accepted"], prepend=0), np.diff(st["rejected"], prepend=0)
    acc, rej = np.clip(acc, 0, None), np.clip(rej, 0, None)  # counters restart on ~start
    bins = np.arange(0.0, float(t[-1]) + 1.0, 1.0)
    idx = np.clip(np.digitize(t, bins) - 1, 0, len(bins) - 1)
    a_s, r_s = np.bincount(idx, acc, len(bins)), np.bincount(idx, rej, len(bins))
    ax_est.bar(bins, a_s, width=1.0, align="edge", color="tab:green", label="accepted (%d)" % int(acc.sum()))
    ax_est.bar(bins, r_s, width=1.0, align="edge", bottom=a_s, color="tab:red",
               label="rejected (%d)" % int(rej.sum()))
    ax_est.set_ylabel("estimates / s")
    ax_est.set_title("estimates accepted and rejected by the dock filter")
    ax_est.legend(loc="upper right", fontsize=8)

    # Thrust.
    if run.thrust:
        th = np.asarray(run.thrust)
        ax_thr.plot(th[:, 0], th[:, 1], lw=0.8, label="left")
        ax_thr.plot(th[:, 0], th[:, 2], lw=0.8, label="right")
        ax_thr.legend(loc="upper right", fontsize=8)
    else:
        ax_thr.text(0.5, 0.5, "no /controller/command in the bag", transform=ax_thr.transAxes, ha="center")
    ax_thr.set_ylabel("PWM [us]")
    ax_thr.set_title("thrust commands (controller)")
    ax_thr.set_xlabel("time since the first DockingState [s]")
    ax_thr.grid(alpha=0.3)

    rules = ", ".join("%s %d" % (k.replace("_", "-"), v) for k, v in run.rules.items())
    fig.suptitle((title + "\n" if title else "") + outcome_text(run) + "\nrecovery rules: " + rules, fontsize=10)
    return fig


def write_report(bag: str, out: Optional[str] = None, title: str = "") -> str:
    """Read ``bag``, write its report PNG (``out``, default the bag's path with ``.png``); returns the path."""
    import matplotlib.pyplot as plt

    out = out or os.path.splitext(bag)[0] + ".png"
    fig = plot_report(read_bag(bag), title=title or os.path.basename(bag))
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="docking_report", description=__doc__.split("\n\n")[0])
    p.add_argument("bag", help="a docking run's rosbag (docking_trial --report, or rosbag record on the boat)")
    p.add_argument("--out", help="the PNG to write [BAG with .png]")
    p.add_argument("--title", default="", help="first title line [the bag's name]")
    a = p.parse_args(argv)
    from rosbag.bag import ROSBagException

    try:
        path = write_report(a.bag, a.out, a.title)
    except (OSError, ValueError, ROSBagException) as e:
        p.error("%s: %s" % (a.bag, e))
    print("docking_report: %s" % path)
    return 0
