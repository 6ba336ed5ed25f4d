#!/usr/bin/env python3
"""End-to-end ndpe_node benchmark: a 30 Hz 848x800 fisheye stream into the real node, per backbone.

Per model and feed, each run starts ``sim.launch dock:=true estimator:=ndpe
controller:=false camera:=true`` (sim_node publishing 848x800 mono8 frames,
stm32_sim, pbvs_node and ndpe_node as ``/estimator``) under its own master on
a free loopback port. The feeds (``--feeds``, :data:`FEEDS`): ``replay``, the
headline, 30 frames rendered once and then looped at 30 Hz (``camera_replay:=30``:
each frame costs the publisher a copy, as a camera driver's does, so the 2 cores
are the node's); ``render``, every frame rendered on the same cores (~12 ms of
CPU per frame, as in a simulated docking); ``capacity``, the looped frames at
60 Hz (``camera_rate:=60``), the most the node keeps up with. A measuring process (this file,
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

Models: ``--backbones`` (default vgg19, vgg19:int8, resnet_lite, mobilenet_lite; random
init at ``--size`` px, default 224 = the paper's: speed does not depend on
the weights), each written as a checkpoint by a child process, plus
``models/ndpe_regression.pt`` (the direct-regression baseline) when it exists (``--no-shipped`` leaves it out) and, as
``shipped_int8``, the same calibrated for int8 (``--no-shipped-int8``). A
``NAME:int8`` model (JSON key ``NAME_int8``) carries an int8 calibration on
``--int8-images`` simulator frames (:mod:`usv_docking.ndpe.quantize`), so the
node runs its backbone in int8, and its head (dynamic int8); ``NAME:int8-backbone``
(key ``NAME_int8_backbone``) leaves the head fp32. The JSON says each model's
``precision`` and ``head_precision``. Each is
run ``--runs`` times (default 3); the JSON reports the median over runs and
every run. ndpe_node runs as sim.launch starts it (``~threads`` 0 = torch's
default, MC samples from the checkpoint). Writes ``bench/results/ndpe_node.json``
(or ``--output``); prints one summary line last. ``make bench-ndpe`` runs it.

The JSON's ``backbones`` section (the issue's schema; ``models`` keeps every
number above, per feed under ``feeds``) has per model ``hz`` (median
``estimate_hz`` on the headline feed), ``hz_rendered_feed``, ``capacity_hz``,
``dropped_fraction``,
``latency_ms_p50`` / ``latency_ms_p99`` (median wall-clock latencies),
``peak_rss_mb`` (``hwm_mb``), ``arch``, ``weights``, ``input`` and the
accuracy on the held-out set named under the top-level ``heldout``
(``--heldout``, default: those of data/sim_heldout, data/sim_heldout_new,
data/sim_heldout_dock that exist): ``pos_rmse_m``, ``yaw_rmse_deg``,
``pos_median_m``, ``yaw_median_deg`` and ``bands`` "0-5m" / "5-10m". Accuracy
is measured, after the timing runs and in a child process, with
:func:`usv_docking.ndpe.evaluate.evaluate` (what ``ndpe_eval`` runs) only for
checkpoints with trained weights (models/ndpe_regression.pt); random-init models, or no
held-out folder, or ``--no-accuracy``, give nulls and an ``accuracy`` reason.
"""

from __future__ import annotations

import argparse
import json
import os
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

from usv_docking.hostinfo import machine_description  # noqa: E402
from usv_docking.loopback import free_port, master_env  # noqa: E402

DEFAULT_OUTPUT = os.path.join(_ROOT, "bench", "results", "ndpe_node.json")
#: The direct-regression model (the baseline beside the shipped keypoint estimator, bench/bench_ndpe.py).
SHIPPED = os.path.join(_ROOT, "models", "ndpe_regression.pt")
DEFAULT_BACKBONES = "vgg19,vgg19:int8,resnet_lite,mobilenet_lite"
#: ``--backbones`` variants: NAME (float), NAME:int8 (backbone and head int8), NAME:int8-backbone
#: (the head left fp32); the value is the calibration's ``head``.
VARIANTS = {"": "fp32", "int8": "int8", "int8-backbone": "fp32"}
NODE = "/estimator"
#: Held-out dataset folders (relative to the repo root) evaluated by default, those that exist.
DEFAULT_HELDOUT = ("data/sim_heldout", "data/sim_heldout_new", "data/sim_heldout_dock")
#: The distance bands of ``backbones[*].bands`` (names as usv_docking.ndpe.evaluate.summarize gives them).
BANDS = ("0-5m", "5-10m")
ACCURACY_KEYS = ("pos_rmse_m", "yaw_rmse_deg", "pos_median_m", "yaw_median_deg")
RANDOM_INIT_REASON = "not measured: random-init weights (no trained checkpoint of this backbone)"


def _percentile(v: List[float], q: float) -> float:
    s = sorted(v)
    if not s:
        return float("nan")
    k = min(len(s) - 1, max(0, int(round(q / 100.0 * (len(s) - 1)))))
    return s[k]


# ----------------------------------------------------------------------------
# Checkpoints (child process: torch and a vgg19 stay out of the parent)


def _precision_of(ck: Dict[str, Any]) -> str:
    """What ndpe_node's ``~precision auto`` runs this checkpoint in on this CPU."""
    from usv_docking.ndpe.infer import cpu_has_native_bf16

    return "int8" if ck.get("int8") else ("bf16" if cpu_has_native_bf16() else "fp32")


def _head_precision_of(ck: Dict[str, Any]) -> str:
    """What the node runs this checkpoint's head in: the calibration's ``head`` under int8, else the float type."""
    from usv_docking.ndpe.quantize import head_of

    return head_of(ck["int8"]) if ck.get("int8") else _precision_of(ck)


def make_checkpoint(name: str, path: str, size: int, mc_samples: int, int8_images: int = 0,
                    head: str = "int8") -> Dict[str, Any]:
    """A random-init checkpoint of backbone ``name`` (default kwargs) at ``size`` px input.

    ``int8_images`` > 0: calibrated for int8 on that many simulator frames
    (:func:`usv_docking.ndpe.quantize_cli.simulator_images`), so ndpe_node runs it in int8,
    the head in ``head`` (int8 | fp32).
    """
    import torch

    from usv_docking.ndpe.checkpoint import LabelStats, make_checkpoint, save_checkpoint
    from usv_docking.ndpe.model import build_model, count_parameters
    from usv_docking.ndpe.preprocess import PreprocessParams

    torch.manual_seed(0)
    model = build_model(name).eval()
    ck = make_checkpoint(model, name, {}, LabelStats((3.3, 0.0, 0.0), (2.0, 1.0, 0.5)), PreprocessParams(size=size),
                         {"note": "random init, bench/bench_ndpe_node.py"}, uncertainty={"samples": mc_samples})
    if int8_images > 0:
        ck["int8"] = _simulator_calibration(model, PreprocessParams(size=size), int8_images, head)
    save_checkpoint(ck, path)
    return {"model_id": ck["model_id"], "params_m": round(count_parameters(model) / 1e6, 3),
            "preprocess": dict(ck["preprocess"]), "precision": _precision_of(ck),
            "head_precision": _head_precision_of(ck)}


def _simulator_calibration(model: Any, params: Any, n: int, head: str = "int8") -> Dict[str, Any]:
    from usv_docking.ndpe.infer import _Backbone
    from usv_docking.ndpe.quantize_cli import calibrate_on_simulator

    return calibrate_on_simulator(_Backbone(model), params, n, head=head)


def quantize_checkpoint(src: str, dst: str, n: int) -> Dict[str, Any]:
    """``src`` calibrated for int8 on ``n`` simulator frames (what ``ndpe_quantize --sim`` does), into ``dst``."""
    from usv_docking.ndpe.checkpoint import load_checkpoint, model_from_checkpoint, save_checkpoint

    ck = load_checkpoint(src)
    model, _, params = model_from_checkpoint(ck, src)
    save_checkpoint(dict(ck, int8=_simulator_calibration(model, params, n)), dst)
    return describe_checkpoint(dst)


def describe_checkpoint(path: str) -> Dict[str, Any]:
    from usv_docking.ndpe.checkpoint import load_checkpoint

    ck = load_checkpoint(path)
    return {"model_id": ck["model_id"], "arch": ck["arch"]["name"], "size": ck["preprocess"]["size"],
            "mc_samples": int((ck.get("uncertainty") or {}).get("samples", 16)),
            "preprocess": dict(ck["preprocess"]), "precision": _precision_of(ck),
            "head_precision": _head_precision_of(ck)}


def evaluate_accuracy(path: str, dirs: List[str], precision: str) -> Dict[str, Any]:
    """The held-out accuracy of checkpoint ``path``, with the project's evaluation (``ndpe_eval``'s steps).

    :func:`~usv_docking.ndpe.train.records_from_dataset_dirs`, then
    :meth:`~usv_docking.ndpe.infer.Estimator.load` (MC samples from the checkpoint,
    as ndpe_node loads it), then :func:`~usv_docking.ndpe.evaluate.evaluate`
    (no files written). Returns the summary's ``overall`` and ``bands`` and its provenance.
    """
    from usv_docking.ndpe.evaluate import evaluate
    from usv_docking.ndpe.infer import Estimator
    from usv_docking.ndpe.train import records_from_dataset_dirs

    records, issues = records_from_dataset_dirs(dirs)
    est = Estimator.load(path, device="cpu", precision=precision)
    s = evaluate(est, records, out_dir=None, data=dirs, cache_dir=None, progress=False)
    out = {k: s[k] for k in ("overall", "bands", "n", "model_id", "arch", "precision", "mc_samples",
                             "dataset_fingerprint", "same_data_as_training")}
    out["dataset_issues"] = len(issues)
    return out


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


#: The image feeds a model is measured on (``--feeds``): name -> (sim_node ~camera_replay frames, camera Hz).
#: ``replay``: the simulator renders 30 frames once, then loops them at the camera's 30 Hz, so a frame
#: costs what a camera driver's does (a copy) and the node is measured, not the renderer sharing its
#: two cores. ``render``: every frame rendered (~12 ms each) on the same cores, as in a simulated
#: docking. ``capacity``: the looped frames at 60 Hz, twice the camera rate: the most the node keeps up with.
FEEDS = {"replay": (30, 30.0), "render": (0, 30.0), "capacity": (30, 60.0)}
DEFAULT_FEEDS = "replay,render,capacity"


def one_run(model: str, args: argparse.Namespace, seed: int, feed: str = "replay") -> Dict[str, Any]:
    """sim.launch with ndpe_node on ``model`` under a fresh master, fed by ``feed``; one measured window."""
    replay, rate = FEEDS[feed]
    port = free_port()
    env = master_env(port)
    home = env.get("ROS_HOME", os.path.expanduser("~/.ros"))
    os.makedirs(home, exist_ok=True)
    cmd = ["roslaunch", "-p", str(port), "usv_docking", "sim.launch", "dock:=true", "estimator:=ndpe",
           "model:=" + model, "camera:=true", "controller:=false", "seed:=%d" % seed,
           "realtime_factor:=1.0", "port:=%s" % os.path.join(home, "bench_ndpe_%d" % port, "tty"),
           "camera_replay:=%d" % replay, "camera_rate:=%g" % rate] + list(getattr(args, "launch_args", None) or [])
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



# ----------------------------------------------------------------------------
# The ``backbones`` section (pure: the measured dicts in, JSON-ready dicts out)


def _num(v: Any) -> Optional[float]:
    """A finite number as float, else None (JSON null instead of NaN)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or v != v or v in (float("inf"), float("-inf")):
        return None
    return float(v)


def input_description(preprocess: Optional[Dict[str, Any]]) -> Optional[str]:
    """``"<width>x<height> <crop>"`` of a checkpoint's preprocess dict (``height`` 0 or absent: square)."""
    if not preprocess or "size" not in preprocess:
        return None
    size = int(preprocess["size"])
    height = int(preprocess.get("height") or 0) or size
    return "%dx%d %s" % (size, height, preprocess.get("crop", "center_square"))


def _band(b: Optional[Dict[str, Any]]) -> Optional[Dict[str, Any]]:
    if b is None:
        return None
    out: Dict[str, Any] = {"n": int(b.get("n", 0))}
    for k in ("pos_rmse_m", "pos_median_m", "yaw_rmse_deg", "yaw_median_deg"):
        out[k] = _num(b.get(k))
    return out


def _ms(seconds: Any) -> Optional[float]:
    v = _num(seconds)
    return None if v is None else 1e3 * v


def backbone_entry(summary: Dict[str, Any], info: Dict[str, Any], accuracy: Any,
                   preprocess: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
    """One ``backbones`` entry.

    :param summary: the model's medians over runs (:func:`summarise`: ``estimate_hz``, ``wall_latency_p50_ms``, ...).
    :param info: the model's description (``arch``, ``weights``, ``size``, ``model_id``, ...).
    :param accuracy: :func:`evaluate_accuracy`'s dict, or a string saying why accuracy was not measured.
    :param preprocess: the checkpoint's preprocess dict (``input``); None: square ``info["size"]`` center crop.
    """
    if preprocess is None and info.get("size") is not None:
        preprocess = {"size": info["size"], "crop": "center_square"}
    feeds = summary.get("feeds") or {}
    e: Dict[str, Any] = {
        "hz": _num(summary.get("estimate_hz")),
        "feed": summary.get("feed", "render"),
        "dropped_fraction": _num(summary.get("dropped_fraction")),
        # The same node fed by the renderer on the same two cores, and by looped frames at twice the
        # camera rate (the most it keeps up with); None where that feed was not run.
        "hz_rendered_feed": _num((feeds.get("render") or {}).get("estimate_hz")),
        "capacity_hz": _num((feeds.get("capacity") or {}).get("estimate_hz")),
        # The node's own latency field (its clock at publish minus the image stamp): simulated
        # time, equal to wall time at the real-time factor 1 the bench runs at. The wall-clock
        # pair (camera_info arrival here -> estimate arrival here) is kept in ``models``, but
        # it reads low when this process is late to hear the camera_info.
        "latency_ms_p50": _ms(summary.get("latency_p50_s")),
        "latency_ms_p99": _ms(summary.get("latency_p99_s")),
        "latency_clock": "node latency field, simulated time at realtime factor ~1",
        "peak_rss_mb": _num(summary.get("hwm_mb")),
        "arch": info.get("arch"),
        "weights": info.get("weights"),
        "model_id": info.get("model_id"),
        # What the node ran it in (~precision auto): int8 for a calibrated checkpoint, else bf16 / fp32.
        "precision": info.get("precision"),
        # What the head ran in: int8 (dynamic) for a calibration that says so, fp32 for NAME:int8-backbone.
        "head_precision": info.get("head_precision"),
        "int8_calibration": info.get("int8_calibration"),
        "input": input_description(preprocess),
    }
    if isinstance(accuracy, dict):
        overall = accuracy.get("overall") or {}
        for k in ACCURACY_KEYS:
            e[k] = _num(overall.get(k))
        e["bands"] = {b: _band((accuracy.get("bands") or {}).get(b)) for b in BANDS}
        e["accuracy"] = "measured: usv_docking.ndpe.evaluate.evaluate on heldout (%d pairs), precision %s, %s MC samples" % (
            int(accuracy.get("n", 0)), accuracy.get("precision"), accuracy.get("mc_samples"))
        e["accuracy_n"] = int(accuracy.get("n", 0))
        if accuracy.get("same_data_as_training"):
            e["accuracy_warning"] = "the held-out set is this model's training data"
    else:
        for k in ACCURACY_KEYS:
            e[k] = None
        e["bands"] = None
        e["accuracy"] = str(accuracy)
    return e


def backbones_section(results: Dict[str, Dict[str, Any]], accuracy: Dict[str, Any],
                      preprocess: Optional[Dict[str, Dict[str, Any]]] = None) -> Dict[str, Dict[str, Any]]:
    """``backbones``: :func:`backbone_entry` per key of ``results`` (the ``models`` section: medians + ``model``).

    ``accuracy[label]``: :func:`evaluate_accuracy`'s dict or a reason string (absent: random init's reason).
    """
    preprocess = preprocess or {}
    return {label: backbone_entry(r, r.get("model") or {}, accuracy.get(label, RANDOM_INIT_REASON),
                                  preprocess.get(label))
            for label, r in results.items()}


def heldout_section(dirs: List[str], accuracy: Dict[str, Any], reason: Optional[str] = None) -> Dict[str, Any]:
    """Top-level ``heldout``: the folders (relative to the repo root where inside it) and the pairs evaluated."""
    measured = [a for a in accuracy.values() if isinstance(a, dict)]
    out: Dict[str, Any] = {"dirs": [_rel(d) for d in dirs], "n": int(measured[0]["n"]) if measured else None}
    if measured:
        out["dataset_fingerprint"] = measured[0].get("dataset_fingerprint")
        out["dataset_issues"] = measured[0].get("dataset_issues")
    if reason:
        out["reason"] = reason
    return out


def _rel(path: str) -> str:
    a = os.path.abspath(path)
    r = os.path.relpath(a, _ROOT)
    return a if r == os.pardir or r.startswith(os.pardir + os.sep) else r


def default_heldout() -> List[str]:
    """Those of :data:`DEFAULT_HELDOUT` that exist, as absolute paths."""
    return [os.path.join(_ROOT, d) for d in DEFAULT_HELDOUT if os.path.isdir(os.path.join(_ROOT, d))]


def measure_accuracy(models: List[Tuple[str, str, Dict[str, Any]]], dirs: List[str], enabled: bool,
                     precision: str, timeout: float,
                     looked: Optional[List[str]] = None) -> Tuple[Dict[str, Any], Optional[str]]:
    """Per model label: :func:`evaluate_accuracy` (a child process) for trained checkpoints, else a reason.

    Never raises for a missing set or a failed evaluation: the reason goes into the JSON instead.
    Returns ``(accuracy by label, reason for the heldout section or None)``.
    """
    acc: Dict[str, Any] = {}
    reason: Optional[str] = None
    if not enabled:
        reason = "not measured: --no-accuracy"
    elif not dirs:
        reason = "not measured: no held-out folder found (looked for %s)" % ", ".join(looked or DEFAULT_HELDOUT)
    for label, path, info in models:
        if info.get("weights") == "random init":
            acc[label] = RANDOM_INIT_REASON
        elif reason:
            acc[label] = reason
        else:
            print("bench_ndpe_node: %s accuracy on %s ..." % (label, ", ".join(_rel(d) for d in dirs)),
                  file=sys.stderr, flush=True)
            try:
                acc[label] = _child(["--accuracy", path, precision] + list(dirs), timeout=timeout)
                o = acc[label]["overall"]
                print("  %d pairs: pos RMSE %.3f m, yaw RMSE %.2f deg" % (acc[label]["n"], o["pos_rmse_m"],
                                                                         o["yaw_rmse_deg"]), file=sys.stderr, flush=True)
            except (RuntimeError, subprocess.TimeoutExpired, ValueError) as e:
                msg = str(e).strip().splitlines()
                acc[label] = "not measured: evaluation failed (%s)" % (msg[-1] if msg else type(e).__name__)
                print("  %s" % acc[label], file=sys.stderr, flush=True)
    return acc, reason


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--backbones", default=DEFAULT_BACKBONES,
                   help="random-init backbones; NAME:int8 = calibrated for int8 (JSON key NAME_int8), "
                        "NAME:int8-backbone = the same with the head left fp32 [%(default)s]")
    p.add_argument("--no-shipped", action="store_true", help="leave out models/ndpe_regression.pt even if it exists")
    p.add_argument("--no-shipped-int8", action="store_true",
                   help="leave out shipped_int8 (models/ndpe_regression.pt calibrated for int8 on simulator frames)")
    p.add_argument("--int8-images", type=int, default=64,
                   help="simulator frames the int8 variants are calibrated on [%(default)s]")
    p.add_argument("--size", type=int, default=224, help="input size of the random-init checkpoints [%(default)s]")
    p.add_argument("--mc-samples", type=int, default=16, help="MC-dropout samples in those checkpoints [%(default)s]")
    p.add_argument("--seconds", type=float, default=20.0, help="measured window per run, wall [%(default)s]")
    p.add_argument("--warmup", type=float, default=5.0, help="after the first estimate, before the window [%(default)s]")
    p.add_argument("--runs", type=int, default=3, help="runs per model, medians reported [%(default)s]")
    p.add_argument("--start-timeout", type=float, default=180.0, help="launch to first estimate [%(default)s s]")
    p.add_argument("--seed", type=int, default=1, help="simulator seed of run 1 (run k: seed + k - 1) [%(default)s]")
    p.add_argument("--feeds", default=DEFAULT_FEEDS,
                   help="image feeds per model, the first gives the headline numbers: replay (30 rendered frames "
                        "looped at 30 Hz: the node alone), render (every frame rendered on the same cores), "
                        "capacity (looped at 60 Hz) [%(default)s]")
    p.add_argument("--launch-arg", action="append", dest="launch_args", default=[], metavar="NAME:=VALUE",
                   help="an extra sim.launch argument for every run (e.g. ndpe_track:=false ndpe_threads:=0)")
    p.add_argument("--capacity-runs", type=int, default=1, help="runs of the capacity feed per model [%(default)s]")
    p.add_argument("--output", "-o", default=DEFAULT_OUTPUT, help="JSON result [bench/results/ndpe_node.json]")
    p.add_argument("--heldout", nargs="+", metavar="DIR",
                   help="held-out dataset folders for the accuracy of trained checkpoints "
                        "[those of %s that exist]" % ", ".join(DEFAULT_HELDOUT))
    p.add_argument("--no-accuracy", action="store_true", help="do not evaluate accuracy on the held-out set")
    p.add_argument("--precision", default="auto", choices=["auto", "fp32", "bf16", "int8"],
                   help="inference precision of the accuracy evaluation [%(default)s: as ndpe_node loads a model]")
    p.add_argument("--accuracy-timeout", type=float, default=3600.0,
                   help="limit of one accuracy evaluation [%(default)s s]")
    if len(sys.argv) > 1 and sys.argv[1] in ("--measure", "--make-checkpoint", "--describe", "--accuracy", "--quantize"):
        mode = sys.argv[1]
        if mode == "--accuracy":
            print(json.dumps(evaluate_accuracy(sys.argv[2], sys.argv[4:], sys.argv[3])))
        elif mode == "--make-checkpoint":
            name, path, size, mc, n8 = sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6])
            print(json.dumps(make_checkpoint(name, path, size, mc, n8, sys.argv[7])))
        elif mode == "--quantize":
            print(json.dumps(quantize_checkpoint(sys.argv[2], sys.argv[3], int(sys.argv[4]))))
        elif mode == "--describe":
            print(json.dumps(describe_checkpoint(sys.argv[2])))
        else:
            a = p.parse_args(sys.argv[2:])
            print(json.dumps(measure(a.seconds, a.warmup, a.start_timeout)))
        return 0
    args = p.parse_args()
    if args.seconds <= 0 or args.runs < 1 or args.warmup < 0:
        p.error("--seconds and --runs must be positive, --warmup >= 0")
    specs = []
    for b in [b.strip() for b in args.backbones.split(",") if b.strip()]:
        name, _, variant = b.partition(":")
        if variant not in VARIANTS:
            p.error("--backbones: %r: the variants are NAME:int8 and NAME:int8-backbone" % b)
        specs.append((name, variant))
    feeds = [f.strip() for f in args.feeds.split(",") if f.strip()]
    if not feeds or any(f not in FEEDS for f in feeds):
        p.error("--feeds: a comma-separated list of %s" % ", ".join(FEEDS))
    if args.heldout:
        heldout = [os.path.abspath(d) for d in args.heldout]
        missing = [d for d in heldout if not os.path.isdir(d)]
        if missing:
            print("bench_ndpe_node: held-out folder(s) not found, left out: %s" % ", ".join(missing),
                  file=sys.stderr, flush=True)
        heldout = [d for d in heldout if os.path.isdir(d)]
        looked = [_rel(d) for d in args.heldout]
    else:
        heldout = default_heldout()
        looked = list(DEFAULT_HELDOUT)
    preprocess: Dict[str, Dict[str, Any]] = {}
    accuracy: Dict[str, Any] = {}
    heldout_reason: Optional[str] = None
    tmp = tempfile.mkdtemp(prefix="bench_ndpe_node_")
    results: Dict[str, Any] = {}
    wall0 = time.monotonic()
    try:
        models: List[Tuple[str, str, Dict[str, Any]]] = []
        for spec in specs:
            name, variant = spec
            int8 = variant != ""
            label = name + ("_" + variant.replace("-", "_") if int8 else "")
            path = os.path.join(tmp, label + ".pt")
            info = _child(["--make-checkpoint", name, path, str(args.size), str(args.mc_samples),
                           str(args.int8_images if int8 else 0), VARIANTS[variant]])
            preprocess[label] = info.pop("preprocess", None)
            info.update(arch=name, size=args.size, mc_samples=args.mc_samples, weights="random init")
            if int8:
                info["int8_calibration"] = "%d simulator frames" % args.int8_images
            models.append((label, path, info))
        if os.path.exists(SHIPPED) and not args.no_shipped:
            info = _child(["--describe", SHIPPED])
            preprocess["shipped"] = info.pop("preprocess", None)
            info.update(weights="models/ndpe_regression.pt")
            models.append(("shipped", SHIPPED, info))
            if not args.no_shipped_int8:
                path = os.path.join(tmp, "shipped_int8.pt")
                info = _child(["--quantize", SHIPPED, path, str(args.int8_images)])
                preprocess["shipped_int8"] = info.pop("preprocess", None)
                info.update(weights="models/ndpe_regression.pt", int8_calibration="%d simulator frames" % args.int8_images)
                models.append(("shipped_int8", path, info))
        for label, path, info in models:
            by_feed: Dict[str, Dict[str, Any]] = {}
            for feed in feeds:
                runs = []
                n_runs = args.capacity_runs if feed == "capacity" else args.runs
                for k in range(n_runs):
                    print("bench_ndpe_node: %s, %s feed, run %d/%d ..." % (label, feed, k + 1, n_runs),
                          file=sys.stderr, flush=True)
                    r = one_run(path, args, args.seed + k, feed)
                    print("  %.1f Hz (images %.1f Hz, rtf %.2f), latency p50 %.3f s p99 %.3f s, dropped %d/%d "
                          "(node: mailbox %s, no tf %s), rss %.0f MB, cpu %.0f %%"
                          % (r["estimate_hz"], r["image_hz"], r["realtime_factor"], r["latency_p50_s"],
                             r["latency_p99_s"], r["dropped_frames"], r["images"], r["node_dropped"],
                             r["node_no_pose"], r["rss_mb"], r["cpu_percent"]),
                          file=sys.stderr, flush=True)
                    runs.append(r)
                by_feed[feed] = dict(summarise(runs), runs=runs)
            if path.startswith(tmp) and info.get("weights") == "random init":
                os.unlink(path)  # a vgg19 checkpoint is 0.5 GB; trained ones (shipped_int8) stay for the accuracy
            # The headline numbers are the first feed's; every feed's medians and runs under ``feeds``.
            head = by_feed[feeds[0]]
            results[label] = dict({k: v for k, v in head.items() if k != "runs"}, model=info, runs=head["runs"],
                                  feed=feeds[0], feeds=by_feed)
        # After every timing run, in its own process: the evaluation does not share the CPU with them.
        accuracy, heldout_reason = measure_accuracy(models, heldout, not args.no_accuracy, args.precision,
                                                    args.accuracy_timeout, looked)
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
                 "camera_replay:=N camera_rate:=HZ (sim_node 848x800 mono8, stm32_sim, pbvs_node, ndpe_node)",
        "feeds": {f: {"camera_replay": FEEDS[f][0], "camera_hz": FEEDS[f][1],
                      "runs": args.capacity_runs if f == "capacity" else args.runs} for f in feeds},
        "headline_feed": feeds[0],
        "node_threads": "torch default (~threads 0)",
        "latency_clock": "latency_*: simulated time (the node's field); wall_latency_*: wall clock",
        "machine": machine_description(),
        "wall_s": round(time.monotonic() - wall0, 1),
        "unix_time": time.time(),
        "models": results,
        "backbones": backbones_section(results, accuracy, preprocess),
        "heldout": heldout_section(heldout, accuracy, heldout_reason),
    }
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    with open(args.output, "w") as f:
        json.dump(doc, f, indent=2, sort_keys=True)
        f.write("\n")
    parts = []
    for label, r in results.items():
        a = accuracy.get(label)
        acc = (", pos RMSE %.3f m, yaw RMSE %.2f deg on %d held-out"
               % (a["overall"]["pos_rmse_m"], a["overall"]["yaw_rmse_deg"], a["n"])) if isinstance(a, dict) else ""
        other = "".join(", %s feed %.1f Hz" % (f, r["feeds"][f]["estimate_hz"]) for f in feeds[1:])
        parts.append("%s %.1f Hz (latency p50 %.3f s p99 %.3f s, dropped %.0f%%, %.0f MB%s%s)"
                     % (label, r["estimate_hz"], r["latency_p50_s"], r["latency_p99_s"],
                        100.0 * r["dropped_fraction"], r["rss_mb"], other, acc))
    print("bench-ndpe [%d runs x %.0f s, %s feed at %g Hz]: %s -> %s"
          % (args.runs, args.seconds, feeds[0], FEEDS[feeds[0]][1], "; ".join(parts),
             os.path.relpath(args.output, _ROOT)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
