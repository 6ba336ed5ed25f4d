#!/usr/bin/env python3
"""make bench-docking: N seeded closed-loop docking trials per method, side by side.

Like the paper's 20 field trials: starts 3–10 m from the dock, bearing within
±60° of its axis, heading error up to ±90°, wind 0–4 m/s with gusts, VIO drift
on. Success: hull footprint fully inside the 1.5 × 1.5 m docking area, heading
error ≤ 20°, within 120 s, no hull contact faster than 0.5 m/s (judged on the
simulator's ground truth). Methods: ``ndpe`` (the shipped model, when it
exists), ``oracle`` (true relative pose + noise: control without perception
error), ``open_loop`` (the dock remembered in drifting VIO). Every method sees
the same N starts, seeds and winds.

Writes bench/results/docking.json and bench/results/docking_trajectories.png;
the last line printed is the summary. Each trial's belief trace (every 0.5 s)
and its events (every change of phase or of what FINAL is doing, with the
supervisor's reason and the true pose) go to build/bench/NAME_METHOD_traces.json; ``--record-estimates`` also keeps
every dock estimate and the true dock in build/bench/NAME_METHOD_estimates.json. Every trial is recorded
(build/bench/NAME_METHOD_seedN.bag); a failed one keeps its bag and gets its docking report beside it
(``docking_report``, NAME_METHOD_seedN.png, its path in the trial's ``report``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "src"))

from usv_docking.geometry import Pose2D  # noqa: E402
from usv_docking.hostinfo import machine_description  # noqa: E402
from usv_docking.nodes.trial import RULE_COUNTS, outcome_record  # noqa: E402


def trial_starts(n: int, seed: int = 2026):
    """N (seed, start_dock_relative [x, y, yaw], wind m/s) drawn once, shared by every method."""
    rng = np.random.RandomState(seed)
    out = []
    for k in range(n):
        r = rng.uniform(3.0, 10.0)
        b = rng.uniform(-math.radians(60), math.radians(60))
        boat_in_dock = (-r * math.cos(b), r * math.sin(b))
        facing = math.atan2(-boat_in_dock[1], -boat_in_dock[0])  # towards the dock origin
        yaw = facing + rng.uniform(-math.radians(90), math.radians(90))
        start = Pose2D.make(boat_in_dock[0], boat_in_dock[1], yaw).inverse()  # the dock seen from the boat
        out.append({"seed": 100 + k, "start": [start.x, start.y, start.yaw], "wind": float(rng.uniform(0.0, 4.0)),
                    "distance": r, "bearing_deg": math.degrees(b), "heading_error_deg": math.degrees(
                        math.atan2(math.sin(yaw - facing), math.cos(yaw - facing)))})
    return out


def for_json(trial):
    """A trial's record without its path and belief trace (those go to the plot and build/bench/)."""
    return outcome_record(trial)


def summarise(trials):
    ok = [t for t in trials if t.get("success")]
    med = lambda xs: statistics.median(xs) if xs else None  # noqa: E731
    return {
        "trials": len(trials),
        "successes": len(ok),
        "final_pos_err_m_median": med([t["final_pos_err_m"] for t in trials if "final_pos_err_m" in t]),
        "final_yaw_err_deg_median": med([t["final_yaw_err_deg"] for t in trials if "final_yaw_err_deg" in t]),
        "time_to_dock_s_median": med([t["time_to_dock_s"] for t in ok if t.get("time_to_dock_s") is not None]),
        "contacts_over_limit": sum(t.get("contacts_over_limit", 0) for t in trials),
        "accepted_estimates": sum(t.get("accepted_estimates", 0) for t in trials),
        "rejected_estimates": sum(t.get("rejected_estimates", 0) for t in trials),
        # How often the recovery rules fired, and in how many trials (from each trial's events).
        "rule_firings": {k: sum(t.get(k, 0) for t in trials) for k in RULE_COUNTS},
        "trials_with": {k: sum(1 for t in trials if t.get(k, 0)) for k in RULE_COUNTS},
    }


def plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from usv_docking.pbvs.success import dock_wall_polygons, docking_area_polygon

    methods = list(results)
    fig, axes = plt.subplots(1, len(methods), figsize=(6 * len(methods), 6), squeeze=False)
    for ax, m in zip(axes[0], methods):
        for poly in dock_wall_polygons():
            xs, ys = zip(*(list(poly) + [poly[0]]))
            ax.fill(xs, ys, color="0.6")
        area = docking_area_polygon()
        xs, ys = zip(*(list(area) + [area[0]]))
        ax.plot(xs, ys, "g--", lw=1)
        for t in results[m]["per_trial"]:
            if not t.get("path") or "dock" not in t:
                continue
            dock = Pose2D.make(*t["dock"]).inverse()
            pts = [dock.transform_point(x, y) for _t, x, y, _yaw in t["path"]]
            px, py = zip(*pts)
            ax.plot(px, py, "-", color="tab:green" if t["success"] else "tab:red", lw=1, alpha=0.8)
            ax.plot(px[0], py[0], "o", color="k", ms=3)
        s = results[m]["summary"]
        ax.set_title("%s: %d/%d docked" % (m, s["successes"], s["trials"]))
        ax.set_aspect("equal")
        ax.set_xlim(-11, 3)
        ax.set_ylim(-9, 9)
        ax.set_xlabel("x in the dock frame [m] (into the dock)")
        ax.set_ylabel("y [m]")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=80)


def _model_info(path):
    """Which checkpoint the ndpe method ran (path and model id), for the record."""
    from usv_docking.ndpe.checkpoint import read_checkpoint_file
    from usv_docking.ndpe.preprocess import NdpeError

    try:
        ck = read_checkpoint_file(path)
        return {"path": os.path.relpath(os.path.abspath(path), ROOT), "model_id": ck["model_id"],
                "format": ck.get("format")}
    except (NdpeError, OSError, KeyError) as e:  # the trials already ran; never lose them over the label
        return {"path": path, "error": str(e)}


def report_failure(trial, bag, title):
    """A failed trial's docking report beside its bag (build/bench/, the path in ``report``); a docked one's
    bag is deleted."""
    if trial["success"]:
        if os.path.exists(bag):
            os.remove(bag)
        return
    from rosbag.bag import ROSBagException

    from usv_docking.viz.report import write_report

    try:
        trial["report"] = os.path.relpath(write_report(bag, title=title), ROOT)
        print("  docking report: %s" % trial["report"], flush=True)
    except (OSError, ValueError, ROSBagException) as e:  # a trial that never published a DockingState has nothing to report
        print("  no docking report: %s" % e, flush=True)


def main(argv=None):
    import multiprocessing

    from usv_docking.nodes.trial import run_trial

    ctx = multiprocessing.get_context("spawn")

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=int(os.environ.get("BENCH_TRIALS", "20")))
    shipped = os.path.isfile(os.path.join(ROOT, "models", "ndpe.pt"))
    p.add_argument("--methods", default=os.environ.get("BENCH_METHODS", ("ndpe," if shipped else "") + "oracle,open_loop"))
    p.add_argument("--realtime-factor", type=float, default=float(os.environ.get("BENCH_RTF", "3")))
    p.add_argument("--out", default=os.environ.get("BENCH_OUT", "docking"),
                   help="result name under bench/results/: NAME.json and NAME_trajectories.png [docking]")
    p.add_argument("--model", default=os.environ.get("BENCH_MODEL"),
                   help="NDPE checkpoint for the ndpe method [models/ndpe.pt]")
    p.add_argument("--merge", action="store_true",
                   help="keep the other methods already in bench/results/NAME.json (same starts required), so "
                        "methods run in separate invocations end up side by side in one file")
    p.add_argument("--record-estimates", action="store_true",
                   help="also keep every dock estimate of every trial, and the true dock, in "
                        "build/bench/NAME_METHOD_estimates.json (for replaying the DockFilter offline)")
    a = p.parse_args(argv)
    starts = trial_starts(a.trials)
    out_json = os.path.join(ROOT, "bench", "results", a.out + ".json")
    kept = {}
    if a.merge and os.path.isfile(out_json):
        with open(out_json) as f:
            old = json.load(f)
        if old.get("starts") != json.loads(json.dumps(starts)):
            raise SystemExit("bench-docking: --merge: %s has other starts; run all methods again" % out_json)
        kept = {m: v for m, v in old.get("methods", {}).items() if m not in a.methods.split(",")}
    results = {}
    t0 = time.monotonic()
    for method in a.methods.split(","):
        per = []
        # The NDPE runs on camera images in real time; the others can go faster than real time.
        rtf = min(a.realtime_factor, 1.0) if method == "ndpe" else a.realtime_factor
        for k, s in enumerate(starts):
            # Every trial is recorded; a failed one keeps its bag and gets its docking report.
            bag = os.path.join(ROOT, "build", "bench", "%s_%s_seed%d.bag" % (a.out, method, s["seed"]))
            # A fresh process per trial: rospy talks to one master per process.
            with ctx.Pool(1, maxtasksperchild=1) as pool:
                r = pool.apply(run_trial, (s["seed"], s["start"]), dict(
                    estimator=method, timeout=120.0, realtime_factor=rtf, record_estimates=a.record_estimates,
                    bag=bag,
                    extra_args=["wind_speed:=%.3f" % s["wind"]] + (
                        ["model:=" + os.path.abspath(a.model)] if (a.model and method == "ndpe") else [])))
            r.update(wind=s["wind"], start_distance=s["distance"], start_bearing_deg=s["bearing_deg"],
                     start_heading_error_deg=s["heading_error_deg"])
            report_failure(r, bag, "%s %s seed %d" % (a.out, method, s["seed"]))
            per.append(r)
            # Progress on disk after every trial (NAME.partial.json), so a stopped run keeps its trials.
            partial = {"partial": True, "method": method, "done": len(per), "of": len(starts),
                       "summary": summarise(per), "per_trial": [for_json(t) for t in per]}
            os.makedirs(os.path.dirname(out_json), exist_ok=True)
            with open(out_json[:-len(".json")] + ".partial.json", "w") as f:
                json.dump(partial, f, indent=1)
            print("%s %2d/%d: %s, %s, final %.2f m / %.1f deg, contacts over limit %d (start %.1f m, bearing %.0f, "
                  "heading %.0f deg, wind %.1f m/s)" % (
                      method, k + 1, len(starts), "SUCCESS" if r["success"] else "FAILURE", r["outcome"],
                      r.get("final_pos_err_m", float("nan")), r.get("final_yaw_err_deg", float("nan")),
                      r.get("contacts_over_limit", 0), s["distance"], s["bearing_deg"], s["heading_error_deg"],
                      s["wind"]), flush=True)
        results[method] = {"summary": summarise(per), "per_trial": per}
        # What the stack believed next to the truth, every 0.5 s of every trial, for failure analysis:
        # too big for bench/results/, so under build/ (git-ignored).
        trace_dir = os.path.join(ROOT, "build", "bench")
        os.makedirs(trace_dir, exist_ok=True)
        with open(os.path.join(trace_dir, "%s_%s_traces.json" % (a.out, method)), "w") as f:
            json.dump({"format": "per seed: trace = [t, phase, believed heading error deg, true heading error "
                                 "deg, true x, y in the dock frame, reason] every 0.5 s; events = [t, phase, "
                                 "reason, true x, y, heading error deg] at every change of phase or of the "
                                 "reason's wording (numbers aside)",
                       "trials": {str(t["seed"]): {"trace": t.get("trace", []), "events": t.get("events", [])}
                                  for t in per}}, f)
        if a.record_estimates:
            with open(os.path.join(trace_dir, "%s_%s_estimates.json" % (a.out, method)), "w") as f:
                json.dump({"format": "per seed: estimates = [stamp, world x, y, yaw, relative x, y, yaw, "
                                     "covariance x9 (row-major, x y yaw)]; path = [t, x, y, yaw] of the true "
                                     "boat every 0.5 s and true_dock = [x, y, yaw], both in the simulator's frame",
                           "trials": {str(t["seed"]): {"estimates": t.get("estimates", []),
                                                       "true_dock": t.get("true_dock"),
                                                       "path": t.get("path", [])} for t in per}}, f)
    os.makedirs(os.path.join(ROOT, "bench", "results"), exist_ok=True)
    methods = {m: dict(results[m]["summary"], per_trial=[for_json(t) for t in results[m]["per_trial"]])
               for m in results}
    for m, v in kept.items():  # --merge: methods from the earlier invocation, in the file's order
        methods.setdefault(m, v)
    # The paths are not kept in the JSON: with --merge this invocation's methods get their own plot.
    plot(results, os.path.join(ROOT, "bench", "results", a.out + ("_" + "_".join(results) if kept else "")
                               + "_trajectories.png"))
    out = {"methods": methods, "machine": machine_description(),
           "trials": a.trials, "starts": starts, "wall_s": time.monotonic() - t0,
           "ndpe_model": _model_info(a.model or os.path.join(ROOT, "models", "ndpe.pt")) if "ndpe" in results else None,
           "success_rule": "footprint inside 1.5x1.5 m area, heading error <= 20 deg, <= 120 s, no contact > 0.5 m/s"}
    if kept:
        out["merged"] = sorted(kept)
    with open(out_json, "w") as f:
        json.dump(out, f, indent=1)
    try:
        os.remove(out_json[:-len(".json")] + ".partial.json")
    except OSError:
        pass
    print("bench-docking: " + "; ".join("%s %d/%d docked (median %.2f m, %.1f deg, %.0f s)" % (
        m, s["successes"], s["trials"], s["final_pos_err_m_median"] or float("nan"),
        s["final_yaw_err_deg_median"] or float("nan"), s["time_to_dock_s_median"] or float("nan"))
        for m, s in ((m, methods[m]) for m in methods)))


if __name__ == "__main__":
    main()
