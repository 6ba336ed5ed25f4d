#!/usr/bin/env python3
"""End-to-end ndpe_node benchmark: the simulator's 30 Hz fisheye into the real node, per backbone.

Per model, each run starts ``sim.launch dock:=true estimator:=ndpe
controller:=false camera:=true`` (sim_node rendering 848x800 mono8 at 30 Hz
of simulated time, stm32_sim, pbvs_node and ndpe_node as ``/estimator``) under
its own master on a free loopback port. A measuring process (this file,
``--measure`` mode) waits for the first estimate, lets ``--warmup`` seconds
pass, then for ``--seconds`` of wall time records:

* ``estimate_hz``: estimates received per wall second (``estimate_hz_sim``:
  per simulated second; ``image_hz``: fisheye frames published per wall
  second; ``realtime_factor``: simulated / wall seconds over the window);
* ``latency_p50_s`` / ``latency_p99_s``: the estimates' own ``latency`` field
  (the node's clock at publish minus the image stamp, simulated time);
  ``wall_latency_p50_ms`` / ``..._p99_ms``: camera_info arrival here to
  estimate arrival here, wall clock, for the same stamp;
* ``dropped_frames``: frames published in the window that never got an
  estimate (``dropped_fraction`` of those published); ``node_dropped``,
  ``node_no_pose``, ``node_bad_frames``, ``node_frames``, ``node_estimates``:
  the node's own counters (/diagnostics, 1 Hz) over the window, which say
  why (the one-slot mailbox was busy, no tf at the image stamp, bad image);
* ``rss_mb``: the node's resident set (/proc/<pid>/status VmRSS, median of
  1 Hz samples; ``rss_mb_max``; ``hwm_mb`` = VmHWM at the end), the pid from
  the node's XML-RPC ``getPid``; ``cpu_percent``: utime + stime of the node
  over the window, in % of one core.

Models: ``--backbones`` (default vgg19, resnet_lite, mobilenet_lite; random
init at ``--size`` px, default 224 = the paper's: speed does not depend on
the weights), each written as a checkpoint by a child process, plus
``models/ndpe.pt`` when it exists (``--no-shipped`` leaves it out). Each is
run ``--runs`` times (default 3); the JSON reports the median over runs and
every run. ndpe_node runs as sim.launch starts it (``~threads`` 0 = torch's
default, MC samples from the checkpoint). Writes ``bench/results/ndpe_node.json``
(or ``--output``); prints one summary line last. ``make bench-ndpe`` runs it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any, Dict, List, Optional, Tuple

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(_ROOT, "src"))

from usv_docking.nodes.trial import free_port  # noqa: E402

DEFAULT_OUTPUT = os.path.join(_ROOT, "bench", "results", "ndpe_node.json")
SHIPPED = os.path.join(_ROOT, "models", "ndpe.pt")
DEFAULT_BACKBONES = "vgg19,resnet_lite,mobilenet_lite"
NODE = "/estimator"


def _percentile(v: List[float], q: float) -> float:
    s = sorted(v)
    if not s:
        return float("nan")
    k = min(len(s) - 1, max(0, int(round(q / 100.0 * (len(s) - 1)))))
    return s[k]


# ----------------------------------------------------------------------------
# Checkpoints (child process: torch and a vgg19 stay out of the parent)


def make_checkpoint(name: str, path: str, size: int, mc_samples: int) -> Dict[str, Any]:
    """A random-init checkpoint of backbone ``name`` (default kwargs) at ``size`` px input."""
    import torch

    from usv_docking.ndpe.checkpoint import LabelStats, make_checkpoint, save_checkpoint
    from usv_docking.ndpe.model import build_model, count_parameters
    from usv_docking.ndpe.preprocess import PreprocessParams

    torch.manual_seed(0)
    model = build_model(name).eval()
    ck = make_checkpoint(model, name, {}, LabelStats((3.3, 0.0, 0.0), (2.0, 1.0, 0.5)), PreprocessParams(size=size),
                         {"note": "random init, bench/bench_ndpe_node.py"}, uncertainty={"samples": mc_samples})
    save_checkpoint(ck, path)
    return {"model_id": ck["model_id"], "params_m": round(count_parameters(model) / 1e6, 3)}


def describe_checkpoint(path: str) -> Dict[str, Any]:
    from usv_docking.ndpe.checkpoint import load_checkpoint

    ck = load_checkpoint(path)
    return {"model_id": ck["model_id"], "arch": ck["arch"]["name"], "size": ck["preprocess"]["size"],
            "mc_samples": int((ck.get("uncertainty") or {}).get("samples", 16))}


def _child(argv: List[str], env: Optional[Dict[str, str]] = None, timeout: float = 900.0) -> Dict[str, Any]:
    out = subprocess.run([sys.executable, os.path.abspath(__file__)] + argv, capture_output=True, env=env,
                         timeout=timeout, check=False)
    if out.returncode != 0:
        raise RuntimeError("%s failed:\n%s" % (" ".join(argv[:2]), out.stderr.decode("utf-8", "replace")[-3000:]))
    return json.loads(out.stdout.decode("utf-8").strip().splitlines()[-1])


# ----------------------------------------------------------------------------
# Measurement (child process: one rospy node per master)


def _proc_status_kb(pid: int, key: str) -> Optional[int]:
    try:
        with open("/proc/%d/status" % pid) as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process [s], from /proc/<pid>/stat."""
    with open("/proc/%d/stat" % pid) as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def node_pid(node: str, timeout: float) -> int:
    """The pid of a ROS node, from its XML-RPC ``getPid`` (the rosnode API)."""
    import xmlrpc.client

    import rosgraph

    master = rosgraph.Master("/bench_ndpe_node")
    deadline = time.monotonic() + timeout
    while True:
        try:
            uri = master.lookupNode(node)
            code, _msg, pid = xmlrpc.client.ServerProxy(uri).getPid("/bench_ndpe_node")
            if code == 1:
                return int(pid)
        except (rosgraph.MasterError, OSError):
            pass
        if time.monotonic() > deadline:
            raise RuntimeError("node %s never registered" % node)
        time.sleep(0.5)


def measure(seconds: float, warmup: float, start_timeout: float) -> Dict[str, Any]:
    """Connect to the running launch's master, measure one window, return the numbers."""
    import rospy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import CameraInfo

    from usv_docking.msg import DockPoseEstimate

    wall0 = time.monotonic()
    while True:  # the master comes up with roslaunch
        try:
            rospy.init_node("bench_ndpe_node", disable_signals=True)
            break
        except Exception:  # noqa: BLE001 — master not up yet; rospy raises several kinds
            if time.monotonic() - wall0 > 60:
                raise
            time.sleep(0.5)
    lock = threading.Lock()
    images: List[Tuple[float, int]] = []  # (wall arrival, stamp ns) of camera_info = the frames published
    ests: List[Tuple[float, int, float]] = []  # (wall arrival, stamp ns, latency field s)
    diag: List[Tuple[float, Dict[str, str]]] = []

    def on_info(m):
        with lock:
            images.append((time.monotonic(), m.header.stamp.to_nsec()))

    def on_est(m):
        with lock:
            ests.append((time.monotonic(), m.header.stamp.to_nsec(), float(m.latency)))

    def on_diag(m):
        for s in m.status:
            if s.name.startswith(NODE[1:] + ":"):
                with lock:
                    diag.append((time.monotonic(), {kv.key: kv.value for kv in s.values}))

    rospy.Subscriber("/camera/fisheye1/camera_info", CameraInfo, on_info, queue_size=200, tcp_nodelay=True)
    rospy.Subscriber(NODE + "/estimate", DockPoseEstimate, on_est, queue_size=200, tcp_nodelay=True)
    rospy.Subscriber("/diagnostics", DiagnosticArray, on_diag, queue_size=50)
    pid = node_pid(NODE, start_timeout)
    deadline = time.monotonic() + start_timeout
    while not ests:
        if time.monotonic() > deadline:
            raise RuntimeError("no estimate from %s within %.0f s" % (NODE, start_timeout))
        time.sleep(0.1)
    first_estimate_s = time.monotonic() - wall0
    time.sleep(warmup)
    rss: List[int] = []
    t0, sim0, cpu0 = time.monotonic(), rospy.get_rostime().to_sec(), cpu_seconds(pid)
    while time.monotonic() - t0 < seconds:
        kb = _proc_status_kb(pid, "VmRSS")
        if kb is not None:
            rss.append(kb)
        time.sleep(min(1.0, max(0.0, seconds - (time.monotonic() - t0))))
    t1, sim1, cpu1 = time.monotonic(), rospy.get_rostime().to_sec(), cpu_seconds(pid)
    hwm = _proc_status_kb(pid, "VmHWM")
    with lock:
        window_lat = [e[2] for e in ests if t0 <= e[0] < t1]
        n_est = len(window_lat)
    # Frames published in the window may still be in the node: wait for their estimates.
    grace = min(30.0, 2.0 + 3.0 * (_percentile(window_lat, 99) if window_lat else 1.0))
    time.sleep(grace)
    with lock:
        win_images = [(w, s) for w, s in images if t0 <= w < t1]
        est_by_stamp = {s: w for w, s, _ in ests}
        d = list(diag)
    wall_lat = [1e3 * (est_by_stamp[s] - w) for w, s in win_images if s in est_by_stamp]
    dropped = sum(1 for _w, s in win_images if s not in est_by_stamp)

    def diag_at(t: float) -> Optional[Dict[str, str]]:
        before = [v for w, v in d if w <= t]
        return before[-1] if before else (d[0][1] if d else None)

    d0, d1 = diag_at(t0), diag_at(t1)
    counters = {}  # the node's own counters over the window (1 Hz /diagnostics, so +-1 s at each end)
    for k in ("frames", "estimates", "dropped", "bad_frames", "no_pose"):
        counters["node_" + k] = int(d1[k]) - int(d0[k]) if d0 and d1 and k in d0 and k in d1 else None
    wall, sim = t1 - t0, sim1 - sim0
    rospy.signal_shutdown("bench done")
    return {
        "estimate_hz": n_est / wall,
        "estimate_hz_sim": n_est / sim if sim > 0 else float("nan"),
        "image_hz": len(win_images) / wall,
        "realtime_factor": sim / wall,
        "latency_p50_s": _percentile(window_lat, 50),
        "latency_p99_s": _percentile(window_lat, 99),
        "wall_latency_p50_ms": _percentile(wall_lat, 50),
        "wall_latency_p99_ms": _percentile(wall_lat, 99),
        "dropped_frames": dropped,
        "dropped_fraction": dropped / len(win_images) if win_images else float("nan"),
        **counters,
        "rss_mb": statistics.median(rss) / 1024.0 if rss else float("nan"),
        "rss_mb_max": max(rss) / 1024.0 if rss else float("nan"),
        "hwm_mb": hwm / 1024.0 if hwm is not None else float("nan"),
        "cpu_percent": 100.0 * (cpu1 - cpu0) / wall,
        "estimates": n_est,
        "images": len(win_images),
        "window_s": wall,
        "first_estimate_s": first_estimate_s,
        "pid": pid,
    }


# ----------------------------------------------------------------------------
# Orchestration


def one_run(model: str, args: argparse.Namespace, seed: int) -> Dict[str, Any]:
    """sim.launch with ndpe_node on ``model`` under a fresh master; one measured window."""
    port = free_port()
    env = dict(os.environ, ROS_MASTER_URI="http://localhost:%d" % port, ROS_IP="127.0.0.1", ROS_HOSTNAME="localhost")
    home = env.get("ROS_HOME", os.path.expanduser("~/.ros"))
    os.makedirs(home, exist_ok=True)
    cmd = ["roslaunch", "-p", str(port), "usv_docking", "sim.launch", "dock:=true", "estimator:=ndpe",
           "model:=" + model, "camera:=true", "controller:=false", "seed:=%d" % seed,
           "realtime_factor:=1.0", "port:=%s" % os.path.join(home, "bench_ndpe_%d" % port, "tty")]
    log_path = os.path.join(home, "bench_ndpe_%d.log" % port)
    with open(log_path, "w") as log:
        launch = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            return _child(["--measure", "--seconds", str(args.seconds), "--warmup", str(args.warmup),
                           "--start-timeout", str(args.start_timeout)], env=env,
                          timeout=args.start_timeout * 2 + args.warmup + args.seconds + 120)
        except (RuntimeError, subprocess.TimeoutExpired) as e:
            raise RuntimeError("%s (launch log: %s)" % (e, log_path)) from e
        finally:
            launch.send_signal(signal.SIGINT)
            try:
                launch.wait(timeout=30)
            except subprocess.TimeoutExpired:
                launch.kill()
                launch.wait(timeout=10)


def summarise(runs: List[Dict[str, Any]]) -> Dict[str, Any]:
    keys = [k for k in runs[0] if k != "pid" and isinstance(runs[0][k], (int, float))]
    out: Dict[str, Any] = {}
    for k in keys:
        vals = [r[k] for r in runs if isinstance(r.get(k), (int, float))]
        out[k] = statistics.median(vals) if vals else None
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--backbones", default=DEFAULT_BACKBONES, help="random-init backbones [%(default)s]")
    p.add_argument("--no-shipped", action="store_true", help="leave out models/ndpe.pt even if it exists")
    p.add_argument("--size", type=int, default=224, help="input size of the random-init checkpoints [%(default)s]")
    p.add_argument("--mc-samples", type=int, default=16, help="MC-dropout samples in those checkpoints [%(default)s]")
    p.add_argument("--seconds", type=float, default=20.0, help="measured window per run, wall [%(default)s]")
    p.add_argument("--warmup", type=float, default=5.0, help="after the first estimate, before the window [%(default)s]")
    p.add_argument("--runs", type=int, default=3, help="runs per model, medians reported [%(default)s]")
    p.add_argument("--start-timeout", type=float, default=180.0, help="launch to first estimate [%(default)s s]")
    p.add_argument("--seed", type=int, default=1, help="simulator seed of run 1 (run k: seed + k - 1) [%(default)s]")
    p.add_argument("--output", "-o", default=DEFAULT_OUTPUT, help="JSON result [bench/results/ndpe_node.json]")
    if len(sys.argv) > 1 and sys.argv[1] in ("--measure", "--make-checkpoint", "--describe"):
        mode = sys.argv[1]
        if mode == "--make-checkpoint":
            name, path, size, mc = sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
            print(json.dumps(make_checkpoint(name, path, size, mc)))
        elif mode == "--describe":
            print(json.dumps(describe_checkpoint(sys.argv[2])))
        else:
            a = p.parse_args(sys.argv[2:])
            print(json.dumps(measure(a.seconds, a.warmup, a.start_timeout)))
        return 0
    args = p.parse_args()
    if args.seconds <= 0 or args.runs < 1 or args.warmup < 0:
        p.error("--seconds and --runs must be positive, --warmup >= 0")
    tmp = tempfile.mkdtemp(prefix="bench_ndpe_node_")
    results: Dict[str, Any] = {}
    wall0 = time.monotonic()
    try:
        models: List[Tuple[str, str, Dict[str, Any]]] = []
        for name in [b.strip() for b in args.backbones.split(",") if b.strip()]:
            path = os.path.join(tmp, name + ".pt")
            info = _child(["--make-checkpoint", name, path, str(args.size), str(args.mc_samples)])
            info.update(arch=name, size=args.size, mc_samples=args.mc_samples, weights="random init")
            models.append((name, path, info))
        if os.path.exists(SHIPPED) and not args.no_shipped:
            info = _child(["--describe", SHIPPED])
            info.update(weights="models/ndpe.pt")
            models.append(("shipped", SHIPPED, info))
        for label, path, info in models:
            runs = []
            for k in range(args.runs):
                print("bench_ndpe_node: %s run %d/%d ..." % (label, k + 1, args.runs), file=sys.stderr, flush=True)
                r = one_run(path, args, args.seed + k)
                print("  %.1f Hz (images %.1f Hz, rtf %.2f), latency p50 %.3f s p99 %.3f s, dropped %d/%d "
                      "(node: mailbox %s, no tf %s), rss %.0f MB, cpu %.0f %%"
                      % (r["estimate_hz"], r["image_hz"], r["realtime_factor"], r["latency_p50_s"], r["latency_p99_s"],
                         r["dropped_frames"], r["images"], r["node_dropped"], r["node_no_pose"], r["rss_mb"],
                         r["cpu_percent"]),
                      file=sys.stderr, flush=True)
                runs.append(r)
            if path.startswith(tmp):
                os.unlink(path)  # a vgg19 checkpoint is 0.5 GB
            results[label] = dict(summarise(runs), model=info, runs=runs)
    finally:
        for f in os.listdir(tmp):
            os.unlink(os.path.join(tmp, f))
        os.rmdir(tmp)
    doc: Dict[str, Any] = {
        "bench": "ndpe_node",
        "statistic": "median over runs",
        "runs": args.runs,
        "window_s": args.seconds,
        "warmup_s": args.warmup,
        "stack": "sim.launch dock:=true estimator:=ndpe camera:=true controller:=false realtime_factor:=1.0 "
                 "(sim_node 30 Hz 848x800 mono8, stm32_sim, pbvs_node, ndpe_node)",
        "node_threads": "torch default (~threads 0)",
        "latency_clock": "latency_*: simulated time (the node's field); wall_latency_*: wall clock",
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
        "wall_s": round(time.monotonic() - wall0, 1),
        "unix_time": time.time(),
        "models": results,
    }
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    with open(args.output, "w") as f:
        json.dump(doc, f, indent=2, sort_keys=True)
        f.write("\n")
    parts = ["%s %.1f Hz (latency p50 %.3f s p99 %.3f s, dropped %.0f%%, %.0f MB)"
             % (label, r["estimate_hz"], r["latency_p50_s"], r["latency_p99_s"], 100.0 * r["dropped_fraction"],
                r["rss_mb"]) for label, r in results.items()]
    print("bench-ndpe [%d runs x %.0f s, sim 30 Hz]: %s -> %s"
          % (args.runs, args.seconds, "; ".join(parts), os.path.relpath(args.output, _ROOT)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
