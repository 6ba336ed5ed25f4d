#!/usr/bin/env python3
"""data_logger benchmark: 30 Hz 848x800 mono8 images + 200 Hz odometry into the real node.

Each repeat starts the real ``data_logger_node`` (config/frames.yaml +
config/data_logger.yaml as on the boat: per-image fsync, PNG level 1, with the
minimum-motion filter off so every pair is written) under a private master,
and a publisher in a separate process (this file, ``publish`` mode) that
streams for ``--duration`` seconds like the T265: odometry stamped on a 200 Hz
grid and published 1 ms later, images stamped at 30 Hz on their own clock
(not aligned with the odometry grid) and published ``--image-latency`` later.

Per repeat, from the publisher's log and the dataset on disk:

* ``kept_ratio``: of the images that have a published odometry sample within
  the slop, the fraction written (bar >= 0.99);
* ``skew_ms_p99``: 99th percentile of |image stamp - odometry stamp| of the
  written pairs [ms] (bar <= 5 ms);
* ``image_hz_in``: images that reached the node per second of streaming;
* ``pairs_per_s_written``: rows written per second of streaming;
* ``cpu_percent``: CPU of the logger process (utime + stime from
  /proc/<pid>/stat) over the streaming window, in % of one core;
* ``queue_drops``: pairs the node dropped because its worker was behind.

The reported numbers are medians over ``--repeats`` (the machine is shared).
Writes JSON to ``bench/results/logger.json`` (or ``--output``); prints one
summary line last. ``make bench-logger`` runs it.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import os
import platform
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any, Dict, List

import yaml

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(_ROOT, "test"))

DEFAULT_OUTPUT = os.path.join(_ROOT, "bench", "results", "logger.json")
IMAGE_TOPIC = "/camera/fisheye1/image_raw"
ODOM_TOPIC = "/camera/odom/sample"
W, H = 848, 800
ODOM_HZ = 200.0
IMAGE_HZ = 30.0
BARS = {"kept_ratio": 0.99, "skew_ms_p99": 5.0}


# ----------------------------------------------------------------------------
# Publisher process


def publish(log_path: str, duration: float, image_latency: float) -> None:
    """Stream like the T265 for ``duration`` s; write the published stamps to ``log_path`` (JSON)."""
    import numpy as np
    import rospy
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import Image

    rospy.init_node("bench_logger_publisher", disable_signals=True)
    ipub = rospy.Publisher(IMAGE_TOPIC, Image, queue_size=60)
    opub = rospy.Publisher(ODOM_TOPIC, Odometry, queue_size=400)
    deadline = time.monotonic() + 60
    while not (ipub.get_num_connections() and opub.get_num_connections()):
        if time.monotonic() > deadline:
            raise SystemExit("bench publisher: the logger never subscribed")
        time.sleep(0.05)
    time.sleep(0.5)  # let both connections settle before the clock starts
    # Fisheye-like content (smooth vignette, texture, noise) so PNG costs what it costs on the boat.
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    r = np.hypot(xx - W / 2, yy - H / 2) / (0.5 * math.hypot(W, H))
    base = 180 * np.clip(1.1 - r, 0, 1) + 30 * np.sin(xx / 23.0) * np.cos(yy / 31.0)
    frames = [np.clip(base + rng.normal(0, 6, (H, W)), 0, 255).astype(np.uint8).tobytes() for _ in range(8)]
    img = Image(height=H, width=W, encoding="mono8", step=W)
    img.header.frame_id = "camera_fisheye1_optical_frame"
    odom = Odometry()
    odom.header.frame_id = "camera_odom_frame"
    odom.child_frame_id = "camera_pose_frame"
    odom.pose.covariance[0] = odom.pose.covariance[7] = odom.pose.covariance[35] = 0.01
    odom.pose.pose.orientation.w = 1.0

    t0_ros = rospy.Time.now().to_nsec()
    t0 = time.monotonic()
    odom_stamps: List[int] = []
    image_stamps: List[int] = []
    k = i = 0
    image_phase = 0.0017  # [s] the two clocks are not aligned
    print("START", flush=True)
    while True:
        t_odom = k / ODOM_HZ + 0.001  # published 1 ms after its stamp
        t_img = image_phase + i / IMAGE_HZ + image_latency
        t_next = min(t_odom, t_img)
        if t_next > duration:
            break
        delay = t0 + t_next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        if t_odom <= t_img:
            ns = t0_ros + int(round(k * 1e9 / ODOM_HZ))
            odom.header.stamp = rospy.Time(ns // 10**9, ns % 10**9)
            x = 0.2 * k / ODOM_HZ
            odom.pose.pose.position.x = x
            odom.twist.twist.linear.x = 0.2
            opub.publish(odom)
            odom_stamps.append(ns)
            k += 1
        else:
            ns = t0_ros + int(round((image_phase + i / IMAGE_HZ) * 1e9))
            img.header.stamp = rospy.Time(ns // 10**9, ns % 10**9)
            img.data = frames[i % len(frames)]
            ipub.publish(img)
            image_stamps.append(ns)
            i += 1
    wall = time.monotonic() - t0
    with open(log_path, "w") as f:
        json.dump({"odom": odom_stamps, "images": image_stamps, "wall_s": wall}, f)
    print("DONE", flush=True)
    time.sleep(0.5)  # let the last messages leave the publisher queues


# ----------------------------------------------------------------------------
# Measurement


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process [s], from /proc/<pid>/stat."""
    with open("/proc/%d/stat" % pid) as f:
        fields = f.read().rsplit(")", 1)[1].split()
    # After the ")" of the command name: field 3 is state, so utime (14) and stime (15) are [11], [12].
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _rows(table: str) -> int:
    try:
        with open(table) as f:
            return max(0, sum(1 for _ in f) - 1)
    except OSError:
        return 0


def one_run(env: Dict[str, str], duration: float, image_latency: float, workdir: str) -> Dict[str, Any]:
    import rosgraph

    from usv_docking.dataset.store import load_scene

    out = os.path.join(workdir, "data")
    shutil.rmtree(out, ignore_errors=True)
    master = rosgraph.Master("/bench_logger", master_uri=env["ROS_MASTER_URI"])
    params: Dict[str, Any] = {}
    for name in ("frames.yaml", "data_logger.yaml"):
        with open(os.path.join(_ROOT, "config", name)) as f:
            params.update(yaml.safe_load(f))
    params.update(
        output_dir=out,
        dock_source="param",
        dock_pose=[5.0, 0.0, 0.0],
        filters=dict(params["filters"], min_translation=0.0, min_yaw=0.0),
    )
    for k, v in params.items():
        master.setParam("/data_logger/" + k, v)
    slop = float(params["slop"])
    log_path = os.path.join(workdir, "published.json")
    node_log = open(os.path.join(workdir, "logger.log"), "w")
    node = subprocess.Popen(
        [
            "rosrun",
            "usv_docking",
            "data_logger_node",
            "__name:=data_logger",
            "image:=" + IMAGE_TOPIC,
            "odom:=" + ODOM_TOPIC,
        ],
        env=env,
        stdout=node_log,
        stderr=subprocess.STDOUT,
    )
    pub = subprocess.Popen(
        [
            sys.executable,
            os.path.abspath(__file__),
            "publish",
            log_path,
            "--duration",
            str(duration),
            "--image-latency",
            str(image_latency),
        ],
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert pub.stdout is not None
        line = pub.stdout.readline().strip()
        if line != "START":
            raise RuntimeError("publisher did not start: %r" % line)
        cpu0, wall0 = cpu_seconds(node.pid), time.monotonic()
        line = pub.stdout.readline().strip()
        cpu1, wall1 = cpu_seconds(node.pid), time.monotonic()
        if line != "DONE":
            raise RuntimeError("publisher failed: %r" % line)
        pub.wait(timeout=30)
        # Drain: the node writes what it already has, then stops growing.
        table = os.path.join(out, "scene_000", "labels.csv")
        last, stable_since = -1, time.monotonic()
        while time.monotonic() - stable_since < 1.0:
            n = _rows(table)
            if n != last:
                last, stable_since = n, time.monotonic()
            time.sleep(0.1)
    finally:
        if pub.poll() is None:
            pub.kill()
        node.send_signal(signal.SIGINT)
        node.wait(timeout=60)
        node_log.close()
    with open(log_path) as f:
        published = json.load(f)
    scene = load_scene(os.path.join(out, "scene_000"), check_images=False)
    odom = sorted(published["odom"])

    def has_odometry(ns: int) -> bool:
        j = bisect.bisect_left(odom, ns)
        near = [abs(odom[q] - ns) for q in (j - 1, j) if 0 <= q < len(odom)]
        return bool(near) and min(near) < slop * 1e9

    eligible = {ns for ns in published["images"] if has_odometry(ns)}
    written = {r.stamp_ns for r in scene.records}
    skews = sorted(abs(r.skew) * 1e3 for r in scene.records)
    counts = scene.meta.counts if scene.meta is not None else {}
    stream_s = published["wall_s"]
    p99 = skews[min(len(skews) - 1, int(math.ceil(0.99 * len(skews))) - 1)] if skews else float("nan")
    return {
        "kept_ratio": len(eligible & written) / len(eligible) if eligible else 0.0,
        "skew_ms_p99": p99,
        "skew_ms_max": skews[-1] if skews else float("nan"),
        "image_hz_in": counts.get("images_in", 0) / stream_s,
        "image_hz_published": len(published["images"]) / stream_s,
        "odom_hz_in": counts.get("odometry_in", 0) / stream_s,
        "pairs_per_s_written": len(scene.records) / stream_s,
        "cpu_percent": 100.0 * (cpu1 - cpu0) / (wall1 - wall0),
        "images_published": len(published["images"]),
        "images_eligible": len(eligible),
        "rows_written": len(scene.records),
        "queue_drops": counts.get("queue_drops", 0),
        "stream_s": stream_s,
        "issues": len(scene.issues),
    }


def run_bench(args: argparse.Namespace) -> Dict[str, Any]:
    from rosmaster import rosmaster

    runs = []
    workdir = tempfile.mkdtemp(prefix="bench_logger_")
    try:
        with rosmaster() as env:
            for rep in range(args.repeats):
                r = one_run(env, args.duration, args.image_latency, workdir)
                print(
                    "repeat %d: kept_ratio %.4f, skew p99 %.2f ms, images in %.1f Hz, written %.1f /s, cpu %.0f %%, drops %d"
                    % (
                        rep + 1,
                        r["kept_ratio"],
                        r["skew_ms_p99"],
                        r["image_hz_in"],
                        r["pairs_per_s_written"],
                        r["cpu_percent"],
                        r["queue_drops"],
                    ),
                    flush=True,
                )
                runs.append(r)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    keys = [k for k in runs[0] if isinstance(runs[0][k], (int, float))]
    med = {k: statistics.median(r[k] for r in runs) for k in keys}
    result: Dict[str, Any] = dict(med)
    result.update(
        {
            "bench": "logger",
            "statistic": "median over repeats",
            "repeats": args.repeats,
            "duration_s": args.duration,
            "image_latency_s": args.image_latency,
            "config": "config/frames.yaml + config/data_logger.yaml, filters min_translation=min_yaw=0",
            "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
            "bars": BARS,
            "pass": bool(med["kept_ratio"] >= BARS["kept_ratio"] and med["skew_ms_p99"] <= BARS["skew_ms_p99"]),
            "runs": runs,
        }
    )
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="mode")
    p = sub.add_parser("publish", help="(internal) the publisher process")
    p.add_argument("log")
    p.add_argument("--duration", type=float, required=True)
    p.add_argument("--image-latency", type=float, required=True)
    parser.add_argument("--duration", type=float, default=20.0, help="streaming seconds per repeat (%(default)s)")
    parser.add_argument("--repeats", type=int, default=3, help="repeats, medians reported (%(default)s)")
    parser.add_argument(
        "--image-latency", type=float, default=0.015, help="image publish delay after its stamp [s] (%(default)s)"
    )
    parser.add_argument("--output", default=DEFAULT_OUTPUT, help="JSON result (%(default)s)")
    args = parser.parse_args()
    if args.mode == "publish":
        publish(args.log, args.duration, args.image_latency)
        return 0
    result = run_bench(args)
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    with open(args.output, "w") as f:
        json.dump(result, f, indent=2, sort_keys=False)
        f.write("\n")
    print(
        "bench-logger: kept_ratio %.4f (>= %.2f) skew_ms_p99 %.2f (<= %.1f) image_hz_in %.1f pairs_per_s_written %.1f "
        "cpu %.0f%% drops %d -> %s [%s]"
        % (
            result["kept_ratio"],
            BARS["kept_ratio"],
            result["skew_ms_p99"],
            BARS["skew_ms_p99"],
            result["image_hz_in"],
            result["pairs_per_s_written"],
            result["cpu_percent"],
            result["queue_drops"],
            os.path.relpath(args.output, _ROOT),
            "PASS" if result["pass"] else "FAIL",
        )
    )
    return 0 if result["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
