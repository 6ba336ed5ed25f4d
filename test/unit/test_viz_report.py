"""docking_report: the figure's axes and content on a short bag written here, message by message."""

from __future__ import annotations

import math

import numpy as np
import pytest

rosbag = pytest.importorskip("rosbag")

import genpy  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402

from usv_docking.geometry import Pose2D, quaternion_from_yaw  # noqa: E402
from usv_docking.msg import DockingState, DockPoseEstimate, ThrustCommand  # noqa: E402
from usv_docking.viz.report import main, plot_report, read_bag  # noqa: E402

DOCK = Pose2D(6.0, 2.0, 0.5)
PHASES = [(0.0, DockingState.PHASE_SEARCH), (1.0, DockingState.PHASE_APPROACH), (4.0, DockingState.PHASE_ALIGN),
          (5.0, DockingState.PHASE_FINAL), (8.0, DockingState.PHASE_DOCKED)]
T_END = 10.0


def boat_at(t):
    s = min(1.0, t / 9.0)
    return DOCK.compose(Pose2D(-4.0 + 4.0 * s, 0.3 * (1 - s), 0.2 * (1 - s)))


def phase_at(t):
    return [p for t0, p in PHASES if t >= t0][-1]


def write_bag(path, t0=100.0):
    accepted = rejected = 0
    with rosbag.Bag(path, "w") as bag:
        for k in range(int(T_END * 10) + 1):
            t = k / 10.0
            stamp = genpy.Time.from_sec(t0 + t)
            b = boat_at(t)
            # VIO: camera_pose_frame (0.45 m ahead of base_link, frames.yaml) in W.
            cam = b.compose(Pose2D(0.45, 0.0, 0.0))
            o = Odometry()
            o.header.stamp, o.header.frame_id = stamp, "camera_odom_frame"
            o.pose.pose.position.x, o.pose.pose.position.y = cam.x, cam.y
            q = o.pose.pose.orientation
            q.x, q.y, q.z, q.w = quaternion_from_yaw(cam.yaw)
            bag.write("/camera/odom/sample", o, stamp)
            if k % 2 == 0:
                e = DockPoseEstimate()
                e.header.stamp = stamp
                e.world.x, e.world.y, e.world.theta = DOCK.x + (1.5 if k % 10 == 0 else 0.0), DOCK.y, DOCK.yaw
                bag.write("/estimator/estimate", e, stamp)
                if k % 10 == 0:
                    rejected += 1
                else:
                    accepted += 1
            s = DockingState()
            s.header.stamp = stamp
            s.phase = phase_at(t)
            s.dock.x, s.dock.y, s.dock.theta = DOCK
            s.goal.x, s.goal.y, s.goal.theta = DOCK
            s.distance_error = math.hypot(b.x - DOCK.x, b.y - DOCK.y)
            s.heading_error = DOCK.yaw - b.yaw
            s.accepted_estimates, s.rejected_estimates = accepted, rejected
            s.searches, s.back_outs = 1, 2
            s.reason = "docked: footprint 0.1 m inside the area" if s.phase == DockingState.PHASE_DOCKED else "going"
            bag.write("/pbvs/state", s, stamp)
            c = ThrustCommand()
            c.header.stamp = stamp
            c.left_pwm, c.right_pwm = 1600.0 + 10 * math.sin(t), 1580.0
            bag.write("/controller/command", c, stamp)
            g = Odometry()
            g.header.stamp = stamp
            g.pose.pose = o.pose.pose  # the simulator's frame is W here: truth = base_link's pose
            g.pose.pose.position.x, g.pose.pose.position.y = b.x, b.y
            g.pose.pose.orientation.x, g.pose.pose.orientation.y, g.pose.pose.orientation.z, \
                g.pose.pose.orientation.w = quaternion_from_yaw(b.yaw)
            bag.write("/sim/ground_truth/odom", g, stamp)
        d = PoseStamped()
        d.header.stamp = genpy.Time.from_sec(t0)
        d.pose.position.x, d.pose.position.y = DOCK.x, DOCK.y
        d.pose.orientation.x, d.pose.orientation.y, d.pose.orientation.z, d.pose.orientation.w = \
            quaternion_from_yaw(DOCK.yaw)
        bag.write("/sim/ground_truth/dock", d, d.header.stamp)
    return accepted, rejected


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("report") / "run.bag")
    counts = write_bag(path)
    return path, counts


def axes_by_title(fig):
    return {ax.get_title(): ax for ax in fig.axes if ax.get_title()}


def test_record_reads_the_run(recorded):
    path, (acc, rej) = recorded
    run = read_bag(path)
    assert run.state["t"][0] == 0.0 and run.state["t"][-1] == pytest.approx(T_END)
    assert [p for _, p in run.phase_changes()] == ["SEARCH", "APPROACH", "ALIGN", "FINAL", "DOCKED"]
    # base_link from the VIO through the default mount: the scripted boat.
    t, p = run.boat_path()[-1]
    assert (p.x, p.y) == pytest.approx(boat_at(t)[:2], abs=1e-6)
    assert run.rules["back_outs"] == 2 and len(run.thrust) == len(run.state["t"])
    truth = run.truth_in_world()
    assert truth[:2] == pytest.approx(DOCK[:2], abs=1e-6)


def test_figure_axes_and_content(recorded):
    path, (acc, rej) = recorded
    fig = plot_report(read_bag(path))
    ax = axes_by_title(fig)
    for title in ("top-down, world frame W (VIO odometry)", "phase", "distance and heading error to the goal",
                  "estimates accepted and rejected by the dock filter", "thrust commands (controller)"):
        assert title in ax, sorted(ax)
    top = ax["top-down, world frame W (VIO odometry)"]
    (path_line,) = [ln for ln in top.get_lines() if ln.get_label() == "boat path"]
    assert len(path_line.get_xdata()) == int(T_END * 10) + 1
    labels = {h.get_label() for h in top.patches}
    assert {"dock at the final belief", "dock, ground truth"} <= labels
    # The hull drawn once per phase change and once at the end, labelled with the phase.
    texts = [t.get_text() for t in top.texts]
    assert sum(1 for t in texts if t.split("\n")[0] in ("SEARC", "APPRO", "ALIGN", "FINAL", "DOCKE")) == 5
    # The phase timeline names the phases it shows, in order of time.
    names = [t.get_text() for t in sorted(ax["phase"].texts, key=lambda t: t.get_position()[0])]
    assert names[:2] == ["SEARCH", "APPROACH"] and names[-1] == "DOCKED"
    # Accepted and rejected per second add up to pbvs_node's counters.
    bars = ax["estimates accepted and rejected by the dock filter"].patches
    heights = np.array([b.get_height() for b in bars])
    half = len(bars) // 2
    assert heights[:half].sum() == acc and heights[half:].sum() == rej
    thrust = ax["thrust commands (controller)"].get_lines()
    assert {ln.get_label() for ln in thrust} == {"left", "right"}
    title = fig._suptitle.get_text()
    assert "DOCKED after 10.0 s" in title and "SUCCESS" in title and "back-outs 2" in title


def test_main_writes_the_png_and_refuses_a_bag_without_state(recorded, tmp_path, capsys):
    path, _ = recorded
    out = tmp_path / "r.png"
    assert main([path, "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert str(out) in capsys.readouterr().out
    empty = str(tmp_path / "empty.bag")
    with rosbag.Bag(empty, "w") as bag:
        bag.write("/controller/command", ThrustCommand(), genpy.Time(1, 0))
    with pytest.raises(SystemExit) as e:
        main([empty])
    assert e.value.code == 2
