#!/usr/bin/env python3
"""Single-frame dock pose estimators side by side on the fixed held-out set: accuracy, uncertainty, node speed.

Writes ``bench/results/ndpe.json`` (``make bench-ndpe``)::

    {"heldout": {"fingerprint", "pairs", "scenes", "command", "seeds", "dock_absent_frames"},
     "shipped": NAME,
     "estimators": {NAME: {"method", "model", "model_id", "hz", "latency_ms_p50", "latency_ms_p99",
                           "cpu_cores", "peak_rss_mb", "bands": {"0-3": B, "0-5": B, "5-10": B},
                           "coverage_1sigma", "coverage_2sigma", "dock_absent_frames", "confident_wrong",
                           "conditions": {COND: B}, ...}}}
    B = {"n", "lateral_median_m", "lateral_p95_m", "along_median_m", "pos_rmse_m",
         "yaw_median_deg", "yaw_p95_deg", "yaw_rmse_deg", "frames", "answered"}

* **Accuracy** (:mod:`usv_docking.ndpe.scoring`) on the held-out frame set
  (``ndpe_keypoint_data heldout``: 56 scenes never trained or tuned on, seeds
  900000-900055, each with its own T265-like lens and the harder world's
  conditions; its fingerprint names it). A keypoint estimator reads each
  frame's own lens, as the node reads camera_info; a direct regressor gets the
  frame upsampled back to 848 x 800 (the set stores 424 x 400).
* **Tracked look** (``tracked``, keypoint estimators): the node looks at a frame
  that follows an answer around that answer's detections
  (:meth:`~usv_docking.ndpe.keypoint_estimator.KeypointEstimator.tracked`).
  Held-out frames have no predecessor, so each frame's own full-look answer,
  shifted by a random 8 px, stands in for it
  (:func:`~usv_docking.ndpe.keypoint_tuning.run_tracked_on_frames`): the
  same figures for the tracked look's answers, how many full-look answers it
  followed and lost, and its offline time per frame.
* **Speed** (``hz``, latencies, ``cpu_cores``, ``peak_rss_mb``): the real
  ndpe_node in ``sim.launch`` on the ``render`` feed (every frame rendered on
  the same two cores, 30 Hz), ``--runs`` runs, medians, with
  ``bench/bench_ndpe_node.py``'s measurement. ``replay_feed``: the same on
  30 rendered frames looped at 30 Hz (the cores are the node's, as on the
  boat, where no renderer runs). ``--no-speed`` skips both.

Estimators: ``--models NAME=PATH ...``; the default is the shipped model and
the direct-regression baseline (``models/ndpe.pt``, ``models/ndpe_regression.pt``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from typing import Any, Dict, List

import cv2
import numpy as np

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(_ROOT, "src"))
sys.path.insert(0, os.path.join(_ROOT, "bench"))

from usv_docking.hostinfo import machine_description  # noqa: E402
from usv_docking.ndpe.scoring import score  # noqa: E402
from usv_docking.sim.keypoint_data import CONDITIONS, HELDOUT_SEED_BASE, fingerprint  # noqa: E402

DEFAULT_OUTPUT = os.path.join(_ROOT, "bench", "results", "ndpe.json")
DEFAULT_HELDOUT = os.path.join(_ROOT, "build", "ndpe_heldout.npz")
HELDOUT_COMMAND = "ndpe_keypoint_data heldout build/ndpe_heldout.npz"
DEFAULT_MODELS = ["keypoints=models/ndpe.pt", "regression=models/ndpe_regression.pt"]


def run_estimator(path: str, frames: Dict[str, np.ndarray], limit: int = 0) -> Dict[str, Any]:
    """Every held-out frame through the estimator in ``path``: estimates (or None) and timing."""
    from usv_docking.ndpe.estimators import load_estimator
    from usv_docking.ndpe.keypoint_estimator import KeypointEstimator
    from usv_docking.ndpe.keypoint_tuning import run_on_frames, run_tracked_on_frames

    est = load_estimator(path, num_threads=2)
    n = len(frames["image"]) if not limit else min(limit, len(frames["image"]))
    t0 = time.perf_counter()
    tracked = None
    if isinstance(est, KeypointEstimator):
        outs = run_on_frames(est, frames, n, progress=True)
        method = "keypoints+fisheye_pnp"
        per = (time.perf_counter() - t0) / max(1, n)
        tracked = run_tracked_on_frames(est, frames, n, progress=True)
    else:
        from tqdm import tqdm

        outs = []
        for i in tqdm(range(n), mininterval=5.0, desc="frames"):
            img = cv2.resize(frames["image"][i], (848, 800), interpolation=cv2.INTER_LINEAR)
            outs.append(est.predict(img, encoding="mono8"))
        method = "direct_regression(%s)" % est.arch
        per = (time.perf_counter() - t0) / max(1, n)
    return {"estimates": outs, "method": method, "model_id": est.model_id, "offline_s_per_frame": per,
            "tracked": tracked, "pnp": dict(est.pnp) if isinstance(est, KeypointEstimator) else None}


def error_vs_distance(estimates: List[Any], truth: np.ndarray, visible: np.ndarray) -> Dict[str, Any]:
    """The paper's error-against-distance figure's data: per-frame errors and least-squares slopes."""
    from usv_docking.ndpe.scoring import frame_errors

    has = np.array([e is not None for e in estimates]) & visible
    if has.sum() < 3:
        return {"n": int(has.sum())}
    est = np.array([[e[0], e[1], e[2]] for e, h in zip(estimates, has) if h])
    t = truth[has]
    err = frame_errors(est, t)
    d = np.hypot(t[:, 0], t[:, 1])
    out: Dict[str, Any] = {"n": int(has.sum()), "distance_m": d, "pos_m": err["pos"], "lateral_m": err["lateral"],
                           "yaw_deg": np.degrees(err["yaw"])}
    for k in ("pos_m", "lateral_m", "yaw_deg"):
        slope, icpt = np.polyfit(d, out[k], 1)
        out[k + "_slope_per_m"] = float(slope)
        out[k + "_intercept"] = float(icpt)
    return out


def plot_error_vs_distance(curves: Dict[str, Dict[str, Any]], path: str) -> None:
    import matplotlib  # heavy optional import, only for the figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    bins = np.arange(0.0, 12.5, 1.0)
    for name, c in curves.items():
        if c.get("n", 0) < 3:
            continue
        for ax, key, unit in zip(axes, ("pos_m", "lateral_m", "yaw_deg"), ("m", "m", "deg")):
            d, v = c["distance_m"], c[key]
            ax.scatter(d, v, s=2, alpha=0.15)
            mid, med = [], []
            for lo in bins[:-1]:
                m = (d >= lo) & (d < lo + 1.0)
                if m.sum() >= 5:
                    mid.append(lo + 0.5)
                    med.append(np.median(v[m]))
            ax.plot(mid, med, "-o", ms=3, label="%s: median per metre; LSQ slope %.3f %s/m"
                    % (name, c[key + "_slope_per_m"], unit))
            ax.set_yscale("log")
            ax.set_xlabel("true distance to the dock [m]")
            ax.set_ylabel({"pos_m": "position error [m]", "lateral_m": "lateral error (dock frame) [m]",
                           "yaw_deg": "yaw error [deg]"}[key])
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle("Single-frame error against distance, held-out frames")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def node_speed(path: str, runs: int, seconds: float, feed: str = "render") -> Dict[str, Any]:
    """ndpe_node on the ``feed`` (bench_ndpe_node's measurement: ``render`` or ``replay``), medians over runs."""
    import bench_ndpe_node as bn

    args = argparse.Namespace(seconds=seconds, warmup=5.0, start_timeout=180.0)
    res = []
    for k in range(runs):
        try:
            res.append(bn.one_run(path, args, seed=1 + k, feed=feed))
        except RuntimeError as e:
            print("bench_ndpe: speed run failed: %s" % e, file=sys.stderr)
    if not res:
        return {"hz": None, "speed_runs": []}

    def med(key):
        v = [r[key] for r in res if isinstance(r.get(key), (int, float))]
        return statistics.median(v) if v else None

    cpu = med("cpu_percent")
    return {"hz": med("estimate_hz"), "latency_ms_p50": med("wall_latency_p50_ms"),
            "latency_ms_p99": med("wall_latency_p99_ms"), "cpu_cores": cpu / 100.0 if cpu is not None else None,
            "peak_rss_mb": med("hwm_mb"), "image_hz": med("image_hz"), "dropped_fraction": med("dropped_fraction"),
            "speed_runs": res}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--heldout", default=DEFAULT_HELDOUT, help="held-out frame set [%(default)s]")
    p.add_argument("--models", nargs="+", default=DEFAULT_MODELS, metavar="NAME=PATH")
    p.add_argument("--shipped", default="keypoints", help="which NAME is the shipped estimator")
    p.add_argument("--limit", type=int, default=0, help="only the first N held-out frames (0: all)")
    p.add_argument("--no-speed", action="store_true", help="skip the ndpe_node runs")
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--output", "-o", default=DEFAULT_OUTPUT)
    a = p.parse_args()
    if not os.path.exists(a.heldout):
        print("bench_ndpe: no held-out set at %s; make it with: %s" % (a.heldout, HELDOUT_COMMAND), file=sys.stderr)
        return 2
    with np.load(a.heldout) as z:
        frames = {k: z[k] for k in ("image", "keypoints", "visible", "pose", "condition", "lens", "scene")}
    n = len(frames["image"]) if not a.limit else min(a.limit, len(frames["image"]))
    visible = frames["visible"][:n].any(axis=1)
    conds = [CONDITIONS[int(c)] for c in frames["condition"][:n]]
    scenes = np.unique(frames["scene"][:n])
    out: Dict[str, Any] = {
        "heldout": {"fingerprint": fingerprint(frames), "pairs": int(n), "scenes": int(len(scenes)),
                    "command": HELDOUT_COMMAND, "seeds": [int(scenes.min()), int(scenes.max())],
                    "seed_base": HELDOUT_SEED_BASE, "dock_absent_frames": int((~visible).sum()),
                    "conditions": {c: conds.count(c) for c in sorted(set(conds))}},
        "shipped": a.shipped,
        "machine": machine_description(),
        "estimators": {},
    }
    curves: Dict[str, Dict[str, Any]] = {}
    for spec in a.models:
        name, _, path = spec.partition("=")
        path = path if os.path.isabs(path) else os.path.join(_ROOT, path)
        r = run_estimator(path, frames, n)
        s = score(r["estimates"], frames["pose"][:n], visible, conds)
        entry: Dict[str, Any] = {"method": r["method"], "model": os.path.relpath(path, _ROOT),
                                 "model_id": r["model_id"], "offline_ms_per_frame": 1e3 * r["offline_s_per_frame"]}
        if r.get("pnp") is not None:  # its gates and covariance model (the library loop's estimator model reads them)
            entry["pnp"] = r["pnp"]
        entry.update(s)
        if r.get("tracked") is not None:
            t = r["tracked"]
            ts = score(t["estimates"], frames["pose"][:n], visible)
            entry["tracked"] = {"bands": ts["bands"], "coverage_1sigma": ts["coverage_1sigma"],
                                "coverage_2sigma": ts["coverage_2sigma"], "confident_wrong": ts["confident_wrong"],
                                "followed": t["followed"], "lost": t["lost"], "looks": t["looks"],
                                "shift_px": t["shift_px"], "ms_per_frame": t["ms_per_frame"]}
        if not a.no_speed:
            entry.update(node_speed(path, a.runs, a.seconds))
            rp = node_speed(path, a.runs, a.seconds, feed="replay")
            entry["replay_feed"] = {k: rp[k] for k in ("hz", "latency_ms_p50", "latency_ms_p99", "cpu_cores",
                                                        "image_hz", "dropped_fraction", "speed_runs") if k in rp}
        ed = error_vs_distance(r["estimates"], frames["pose"][:n], visible)
        curves[name] = ed
        entry["error_vs_distance"] = {k: v for k, v in ed.items() if not isinstance(v, np.ndarray)}
        out["estimators"][name] = entry
        b = s["bands"]
        print("bench_ndpe: %s: 0-3 m lateral median %.3f m p95 %.3f m, yaw median %.2f deg; 0-5 m pos RMSE %.3f m; "
              "5-10 m pos RMSE %.3f m; 2sigma %.2f; confident wrong %d; %s Hz"
              % (name, b["0-3"]["lateral_median_m"] or float("nan"), b["0-3"]["lateral_p95_m"] or float("nan"),
                 b["0-3"]["yaw_median_deg"] or float("nan"), b["0-5"]["pos_rmse_m"] or float("nan"),
                 b["5-10"]["pos_rmse_m"] or float("nan"), s["coverage_2sigma"] or float("nan"),
                 s["confident_wrong"], entry.get("hz")), flush=True)
    os.makedirs(os.path.dirname(a.output), exist_ok=True)
    fig = os.path.splitext(a.output)[0] + "_error_vs_distance.png"
    plot_error_vs_distance(curves, fig)
    out["figures"] = {"error_vs_distance": os.path.relpath(fig, _ROOT)}
    with open(a.output, "w") as f:
        json.dump(out, f, indent=1, sort_keys=True)
        f.write("\n")
    print("bench_ndpe: wrote %s" % a.output)
    return 0


if __name__ == "__main__":
    sys.exit(main())
