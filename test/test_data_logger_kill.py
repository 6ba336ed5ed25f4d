"""kill -9 the data_logger mid-stream, restart it with ~resume:=true: the dataset stays valid.

A master (test/rosmaster.py), the real data_logger_node as a subprocess, and a
publisher subprocess (this file run as a script) streaming 848x800 mono8 images
at 30 Hz and odometry at 200 Hz while the logger is killed and restarted.
Checked on disk: no visible image is ever half-written, the scene reopens
with no issues, numbering continues, the dock pose is the scene's own (the
restart uses dock_source first_odometry, which would otherwise mark a new
dock: every label is re-derived from meta.yaml's dock by load_scene), and the
kill loses only the worker's backlog: no hole before the first run's last row.
"""

from __future__ import annotations

import argparse
import glob
import math
import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from rosmaster import rosmaster  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
IMAGE_TOPIC = "/camera/fisheye1/image_raw"
ODOM_TOPIC = "/camera/odom/sample"
T0_NS = 1_700_000_000 * 10**9
W, H = 848, 800


# ----------------------------------------------------------------------------
# Publisher (python test/test_data_logger_kill.py --publish LOG --stop FILE --seconds S)


def publish(log_path: str, seconds: float, stop_path: str = "") -> None:
    """Stream images + odometry in real time; append "image_stamp_ns monotonic_time" per image to LOG.

    Stops after ``seconds`` or as soon as ``stop_path`` exists, whichever comes first.
    """
    import numpy as np
    import rospy
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import Image

    rospy.init_node("kill_test_publisher", disable_signals=True)
    ipub = rospy.Publisher(IMAGE_TOPIC, Image, queue_size=60)
    opub = rospy.Publisher(ODOM_TOPIC, Odometry, queue_size=400)
    deadline = time.monotonic() + 30
    while not (ipub.get_num_connections() and opub.get_num_connections()) and time.monotonic() < deadline:
        time.sleep(0.05)
    rng = np.random.default_rng(1)
    frames = [(np.linspace(0, 200, W)[None, :] + rng.integers(0, 40, (H, W))).astype(np.uint8).tobytes()
              for _ in range(4)]
    img = Image(height=H, width=W, encoding="mono8", step=W)
    img.header.frame_id = "camera_fisheye1_optical_frame"
    odom = Odometry()
    odom.header.frame_id = "camera_odom_frame"
    odom.child_frame_id = "camera_pose_frame"
    odom.pose.covariance[0] = odom.pose.covariance[7] = odom.pose.covariance[35] = 0.01
    n = int(seconds * 200)
    start = time.monotonic()
    with open(log_path, "a") as log:
        for k in range(n):
            ns = T0_NS + k * 5_000_000
            t = k * 0.005
            # A slow circle, r = 2 m at 0.5 m/s: moving, so a re-marked dock would show.
            yaw = 0.25 * t
            odom.header.stamp = rospy.Time(ns // 10**9, ns % 10**9)
            odom.pose.pose.position.x, odom.pose.pose.position.y = 2.0 * math.sin(yaw), 2.0 * (1 - math.cos(yaw))
            odom.pose.pose.orientation.z, odom.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
            odom.twist.twist.linear.x, odom.twist.twist.angular.z = 0.5, 0.25
            opub.publish(odom)
            if k == 0 or (k * 30) // 200 != ((k - 1) * 30) // 200:
                if stop_path and os.path.exists(stop_path):
                    break
                ins = ns + 1_000_000
                img.header.stamp = rospy.Time(ins // 10**9, ins % 10**9)
                img.data = frames[k % 4]
                ipub.publish(img)
                log.write("%d %.6f\n" % (ins, time.monotonic()))
                log.flush()
            delay = start + (k + 1) * 0.005 - time.monotonic()
            if delay > 0:
                time.sleep(delay)


# ----------------------------------------------------------------------------
# The test


def _lines(path):
    try:
        with open(path) as f:
            return sum(1 for _ in f)
    except OSError:
        return 0


def _rows(table):
    return max(0, _lines(table) - 1)  # less the header


def _start_logger(env, log_file):
    return subprocess.Popen(
        ["rosrun", "usv_docking", "data_logger_node", "__name:=data_logger", "image:=" + IMAGE_TOPIC,
         "odom:=" + ODOM_TOPIC],
        env=env, stdout=log_file, stderr=subprocess.STDOUT)


def _wait(cond, timeout, what):
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("timed out waiting for " + what)
        time.sleep(0.05)


@pytest.mark.slow
def test_kill9_then_resume_keeps_a_valid_scene(tmp_path):
    from usv_docking.dataset.store import load_scene, read_png

    out = str(tmp_path / "data")
    scene_dir = os.path.join(out, "scene_000")
    table = os.path.join(scene_dir, "labels.csv")
    pub_log = str(tmp_path / "published.txt")
    pub_stop = str(tmp_path / "stop_publishing")
    node_log = open(str(tmp_path / "logger.log"), "w")
    with rosmaster() as env:
        import rosgraph

        master = rosgraph.Master("/test_kill", master_uri=env["ROS_MASTER_URI"])
        params = {}
        for name in ("frames.yaml", "data_logger.yaml"):
            params.update(yaml.safe_load(open(os.path.join(ROOT, "config", name))))
        # Every frame kept (min-motion off), so any loss shows in the stamps.
        # A worker queue of 20 s (queue_size 600 pairs), so nothing is dropped: this test is about
        # what a kill loses, not throughput (bench-logger's subject). Right after `make setup`
        # the disk is still flushing and the per-image fsync stalls; the default 1 s queue turns
        # that into counted drops, holes that would read here as crash loss.
        params.update(output_dir=out, dock_source="param", dock_pose=[1.0, 0.5, 0.2], queue_size=600,
                      filters=dict(params["filters"], min_translation=0.0, min_yaw=0.0))
        for k, v in params.items():
            master.setParam("/data_logger/" + k, v)

        logger = _start_logger(env, node_log)
        # The publisher streams until told to stop (a 120 s cap), so a slow start or restart
        # on a busy machine cannot outlast the stream.
        publisher = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--publish", pub_log,
                                      "--stop", pub_stop, "--seconds", "120"], env=env)
        try:
            _wait(lambda: _rows(table) >= 45, 30, "the first run to write 1.5 s of rows")
            time.sleep(0.3)
            os.kill(logger.pid, signal.SIGKILL)
            t_kill = time.monotonic()
            logger.wait(timeout=10)
            # No visible image is half-written (temp files are hidden ".NNNNNN.png.tmp").
            visible = sorted(glob.glob(os.path.join(scene_dir, "images", "[0-9]*.png")))
            assert len(visible) >= 45
            for path in visible:
                assert read_png(path).shape == (H, W), path
            rows_at_kill = _rows(table)

            # The restart must take the dock from meta.yaml, not mark the moving boat's pose.
            master.setParam("/data_logger/resume", True)
            master.setParam("/data_logger/dock_source", "first_odometry")
            logger = _start_logger(env, node_log)
            _wait(lambda: _rows(table) >= rows_at_kill + 45, 30, "the resumed run to write 1.5 s of rows")
            t_second = time.monotonic()
            open(pub_stop, "w").close()
            assert publisher.wait(timeout=30) == 0
            time.sleep(1.0)
        finally:
            if publisher.poll() is None:
                publisher.kill()
            logger.send_signal(signal.SIGINT)
            logger.wait(timeout=30)
            node_log.close()
    assert logger.returncode == 0, open(str(tmp_path / "logger.log")).read()

    assert sorted(os.listdir(out)) == ["scene_000"], "resume must not start a new scene"
    scene = load_scene(scene_dir, check_images=True, verify_images=True)
    assert scene.issues == [], [str(i) for i in scene.issues]
    meta = scene.meta
    assert meta.closed
    assert tuple(meta.dock_pose) == pytest.approx((1.0, 0.5, 0.2)), "the dock is the scene's own"
    assert meta.dock_source == "parameter"
    assert not glob.glob(os.path.join(scene_dir, "images", ".*.tmp")), "repair removes temp files"

    published = []
    for line in open(pub_log):
        ns, wall = line.split()
        published.append((int(ns), float(wall)))
    stamps = [r.stamp_ns for r in scene.records]
    indices = [r.index for r in scene.records]
    assert indices == sorted(indices) and len(set(indices)) == len(indices)
    assert stamps == sorted(stamps)
    first_run = [r for r in scene.records if r.index < rows_at_kill]
    second_run = [r for r in scene.records if r.index >= rows_at_kill]
    assert first_run and second_run
    # Numbering continued after everything the first run left (rows and orphan images alike).
    assert second_run[0].index >= rows_at_kill
    # A kill loses only the worker's backlog: every image published from the first row up to
    # the first run's last row is on disk (no hole), and what is missing before the kill is the
    # tail after that row, no more than the queue held (under 1 s while the worker keeps up).
    kept = set(stamps)
    first, last_first = stamps[0], first_run[-1].stamp_ns
    assert len([ns for ns in kept if ns <= last_first]) > 20
    holes = [ns for ns, wall in published if first <= ns <= last_first and ns not in kept]
    assert holes == [], "%d images inside the first run's rows are missing" % len(holes)
    tail = [ns for ns, wall in published if ns > last_first and wall < t_kill and ns not in kept]
    assert len(tail) <= params["queue_size"] + 2, "%d images lost at the kill" % len(tail)
    # While the second run was up, nothing was lost.
    resumed = second_run[0].stamp_ns
    during = [ns for ns, wall in published if resumed <= ns and wall < t_second]
    assert during and all(ns in kept for ns in during)
    repairs = meta.repairs
    assert all("rows_kept" in r for r in repairs)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="publisher helper of the kill -9 test")
    parser.add_argument("--publish", required=True)
    parser.add_argument("--stop", default="", help="stop as soon as this file exists")
    parser.add_argument("--seconds", type=float, default=9.0)
    a = parser.parse_args()
    publish(a.publish, a.seconds, a.stop)
