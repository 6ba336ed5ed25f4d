#!/usr/bin/env python3
"""make bench-docking: closed-loop docking trials through ROS, per start set and method, side by side.

Start sets (:mod:`usv_docking.loop.starts`): ``dev`` (20 starts, 3–10 m from
the dock, bearing within ±60° of its axis, heading error up to ±90°, wind 0–4
m/s with gusts, the shipped boat: what gains and rules are tuned on) and
``heldout`` (``--heldout N``, 40 by default, from another seed: 3–12 m, ±75°,
±120°, wind 0–7 m/s, a current up to 0.3 m/s, and the boat varied per start:
mass ±30 %, thrust linear to quadratic in PWM, reverse/forward 0.5–0.8, yaw
damping ×0.5–2, thruster lag 0.05–0.3 s). VIO drift on in both. Each trial is
``usv_docking.nodes.trial.run_trial``: ``sim.launch dock:=true`` in a fresh
master. Success: hull footprint fully inside the 1.5 × 1.5 m docking area,
heading error ≤ 20°, within 120 s, no hull contact faster than 0.5 m/s (judged
on the simulator's ground truth). Methods: ``ndpe`` (the shipped model, when it
exists, in real time), ``oracle`` (true relative pose + noise: control without
perception error), ``open_loop`` (the dock remembered in drifting VIO). Every
method sees the same starts of a set.

Per set and method: the trials' keys as before, plus ``time_to_dock_ratio_vs_oracle``
(median time to dock over the starts both it and the oracle docked, over the
oracle's median on those starts), ``contacts_over_0p3_mps``,
``trials_with_contact_before_docked`` and ``latency_ms_p50`` / ``latency_ms_p99``:
image stamp → estimate → goal → PWM on the wire, over every estimate of every
trial (:func:`usv_docking.nodes.trial.image_to_pwm_latencies`: the first AUTO
controller command after the first pbvs cycle after the estimate was published,
minus the image stamp; sim time).

Writes ``start_sets`` of bench/results/docking.json (its ``library_loop``, from
``make bench-loop``, is kept) and bench/results/docking_trajectories.png (a row
per set, a column per method); the last line printed is the summary. Progress
after every trial goes to bench/results/NAME.partial.json. Each trial's belief
trace (every 0.5 s) and its events (every change of phase or of what FINAL is
doing, with the supervisor's reason and the true pose) go to
build/bench/NAME_SET_METHOD_traces.json; ``--record-estimates`` also keeps every
dock estimate and the true dock in build/bench/NAME_SET_METHOD_estimates.json.
Every trial is recorded (build/bench/NAME_SET_METHOD_seedN.bag); a failed one
keeps its bag and gets its docking report beside it (``docking_report``,
NAME_SET_METHOD_seedN.png, its path in the trial's ``report``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "src"))

from usv_docking.geometry import Pose2D  # noqa: E402
from usv_docking.hostinfo import machine_description  # noqa: E402
from usv_docking.nodes.trial import RULE_COUNTS, outcome_record, percentile  # noqa: E402


def for_json(trial):
    """A trial's record without its path, belief trace and latency samples (those go to the plot, build/bench/
    and the summary)."""
    return outcome_record(trial)


def summarise(trials):
    """A method's figures over its trials (full records: the latency samples are pooled here)."""
    ok = [t for t in trials if t.get("success")]
    med = lambda xs: statistics.median(xs) if xs else None  # noqa: E731
    lat = [x for t in trials for x in t.get("latency_ms", [])]
    return {
        "trials": len(trials),
        "successes": len(ok),
        "final_pos_err_m_median": med([t["final_pos_err_m"] for t in trials if "final_pos_err_m" in t]),
        "final_yaw_err_deg_median": med([t["final_yaw_err_deg"] for t in trials if "final_yaw_err_deg" in t]),
        "time_to_dock_s_median": med([t["time_to_dock_s"] for t in ok if t.get("time_to_dock_s") is not None]),
        "contacts_over_limit": sum(t.get("contacts_over_limit", 0) for t in trials),
        "contacts_over_0p3_mps": sum(t.get("contacts_over_0p3_mps", 0) for t in trials),
        "trials_with_contact_before_docked": sum(1 for t in trials if t.get("contact_before_docked")),
        "accepted_estimates": sum(t.get("accepted_estimates", 0) for t in trials),
        "rejected_estimates": sum(t.get("rejected_estimates", 0) for t in trials),
        # How often the recovery rules fired, and in how many trials (from each trial's events).
        "rule_firings": {k: sum(t.get(k, 0) for t in trials) for k in RULE_COUNTS},
        "trials_with": {k: sum(1 for t in trials if t.get(k, 0)) for k in RULE_COUNTS},
        # Image stamp -> estimate -> goal -> PWM on the wire, every estimate of every trial [ms, sim time].
        "latency_ms_p50": percentile(lat, 50),
        "latency_ms_p99": percentile(lat, 99),
        "latency_samples": len(lat),
        "failed_seeds": [t["seed"] for t in trials if not t.get("success")],
    }


def add_time_ratios(methods):
    """``time_to_dock_ratio_vs_oracle`` (and ``time_ratio_starts``) of every method beside an oracle in the set:
    its median time to dock over the starts both docked, over the oracle's median on those starts."""
    if "oracle" not in methods:
        return
    oracle = {t["seed"]: t for t in methods["oracle"]["per_trial"] if t.get("success")}
    for m, v in methods.items():
        if m == "oracle":
            continue
        both = [(t, oracle[t["seed"]]) for t in v["per_trial"] if t.get("success") and t["seed"] in oracle]
        v["time_ratio_starts"] = len(both)
        v["time_to_dock_ratio_vs_oracle"] = (
            statistics.median([t["time_to_dock_s"] for t, _ in both])
            / statistics.median([o["time_to_dock_s"] for _, o in both]) if both else None)


def plot(results, path):
    """The true paths in the dock frame: a row per start set, a column per method (green docked, red not)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from usv_docking.pbvs.success import dock_wall_polygons, docking_area_polygon

    sets = list(results)
    methods = list(dict.fromkeys(m for name in sets for m in results[name]))
    fig, axes = plt.subplots(len(sets), len(methods), figsize=(6 * len(methods), 6 * len(sets)), squeeze=False)
    for row, name in zip(axes, sets):
        for ax, m in zip(row, methods):
            if m not in results[name]:
                ax.set_visible(False)
                continue
            for poly in dock_wall_polygons():
                xs, ys = zip(*(list(poly) + [poly[0]]))
                ax.fill(xs, ys, color="0.6")
            area = docking_area_polygon()
            xs, ys = zip(*(list(area) + [area[0]]))
            ax.plot(xs, ys, "g--", lw=1)
            for t in results[name][m]["per_trial"]:
                if not t.get("path") or "dock" not in t:
                    continue
                dock = Pose2D.make(*t["dock"]).inverse()
                pts = [dock.transform_point(x, y) for _t, x, y, _yaw in t["path"]]
                px, py = zip(*pts)
                ax.plot(px, py, "-", color="tab:green" if t["success"] else "tab:red", lw=1, alpha=0.8)
                ax.plot(px[0], py[0], "o", color="k", ms=3)
            s = results[name][m]["summary"]
            ax.set_title("%s, %s starts: %d/%d docked" % (m, name, s["successes"], s["trials"]))
            ax.set_aspect("equal")
            ax.set_xlim(-13, 3)
            ax.set_ylim(-11, 11)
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


def run_set(a, name, starts, methods, pool_ctx, out_json):
    """Every method of ``methods`` on every start of the set: {method: {"summary", "per_trial"}} (full records)."""
    from usv_docking.nodes.trial import run_trial

    results = {}
    for method in methods:
        per = []
        # The NDPE runs on camera images in real time; the others can go faster than real time.
        rtf = min(a.realtime_factor, 1.0) if method == "ndpe" else a.realtime_factor
        label = "%s_%s_%s" % (a.out, name, method)
        for k, s in enumerate(starts):
            # Every trial is recorded; a failed one keeps its bag and gets its docking report.
            bag = os.path.join(ROOT, "build", "bench", "%s_seed%d.bag" % (label, s["seed"]))
            # A fresh process per trial: rospy talks to one master per process.
            with pool_ctx.Pool(1, maxtasksperchild=1) as pool:
                r = pool.apply(run_trial, (s["seed"], s["start"]), dict(
                    estimator=method, timeout=120.0, realtime_factor=rtf, record_estimates=a.record_estimates,
                    bag=bag, wind=s["wind"], current=s["current"], variation=s["variation"],
                    extra_args=["model:=" + os.path.abspath(a.model)] if (a.model and method == "ndpe") else []))
            r.update(wind=s["wind"], current=s["current"], variation=s["variation"], start_distance=s["distance"],
                     start_bearing_deg=s["bearing_deg"], start_heading_error_deg=s["heading_error_deg"])
            report_failure(r, bag, "%s %s %s seed %d" % (a.out, name, method, s["seed"]))
            per.append(r)
            # Progress on disk after every trial (NAME.partial.json), so a stopped run keeps its trials.
            partial = {"partial": True, "set": name, "method": method, "done": len(per), "of": len(starts),
                       "summary": summarise(per), "per_trial": [for_json(t) for t in per]}
            os.makedirs(os.path.dirname(out_json), exist_ok=True)
            with open(out_json[:-len(".json")] + ".partial.json", "w") as f:
                json.dump(partial, f, indent=1)
            print("%s %s %2d/%d: %s, %s, final %.2f m / %.1f deg, contacts over limit %d, latency p50 %s ms "
                  "(start %.1f m, bearing %.0f, heading %.0f deg, wind %.1f m/s%s%s)" % (
                      name, method, k + 1, len(starts), "SUCCESS" if r["success"] else "FAILURE", r["outcome"],
                      r.get("final_pos_err_m", float("nan")), r.get("final_yaw_err_deg", float("nan")),
                      r.get("contacts_over_limit", 0), "%.0f" % r["latency_ms_p50"]
                      if r.get("latency_ms_p50") is not None else "-", s["distance"], s["bearing_deg"],
                      s["heading_error_deg"], s["wind"],
                      ", current %.2f m/s" % s["current"][0] if s["current"] else "",
                      ", varied plant" if s["variation"] else ""), flush=True)
        results[method] = {"summary": summarise(per), "per_trial": per}
        # What the stack believed next to the truth, every 0.5 s of every trial, for failure analysis:
        # too big for bench/results/, so under build/ (git-ignored).
        trace_dir = os.path.join(ROOT, "build", "bench")
        os.makedirs(trace_dir, exist_ok=True)
        with open(os.path.join(trace_dir, "%s_traces.json" % label), "w") as f:
            json.dump({"format": "per seed: trace = [t, phase, believed heading error deg, true heading error "
                                 "deg, true x, y in the dock frame, reason] every 0.5 s; events = [t, phase, "
                                 "reason, true x, y, heading error deg] at every change of phase or of the "
                                 "reason's wording (numbers aside); latency_ms = image -> PWM per estimate",
                       "trials": {str(t["seed"]): {"trace": t.get("trace", []), "events": t.get("events", []),
                                                   "latency_ms": t.get("latency_ms", [])}
                                  for t in per}}, f)
        if a.record_estimates:
            with open(os.path.join(trace_dir, "%s_estimates.json" % label), "w") as f:
                json.dump({"format": "per seed: estimates = [stamp, world x, y, yaw, relative x, y, yaw, "
                                     "covariance x9 (row-major, x y yaw)]; path = [t, x, y, yaw] of the true "
                                     "boat every 0.5 s and true_dock = [x, y, yaw], both in the simulator's frame",
                           "trials": {str(t["seed"]): {"estimates": t.get("estimates", []),
                                                       "true_dock": t.get("true_dock"),
                                                       "path": t.get("path", [])} for t in per}}, f)
    return results


def main(argv=None):
    import multiprocessing

    from usv_docking.loop.starts import SETS, start_set

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sets", default=os.environ.get("BENCH_SETS", "dev,heldout"),
                   help="start sets to run, of %s [dev,heldout]" % ", ".join(sorted(SETS)))
    p.add_argument("--dev", type=int, default=None, help="the first N starts of the dev set [20]")
    p.add_argument("--heldout", type=int, default=int(os.environ.get("BENCH_HELDOUT", "40")),
                   help="the first N starts of the heldout set [40]")
    shipped = os.path.isfile(os.path.join(ROOT, "models", "ndpe.pt"))
    p.add_argument("--methods", default=os.environ.get("BENCH_METHODS", ("ndpe," if shipped else "") + "oracle,open_loop"))
    p.add_argument("--realtime-factor", type=float, default=float(os.environ.get("BENCH_RTF", "3")))
    p.add_argument("--out", default=os.environ.get("BENCH_OUT", "docking"),
                   help="result name under bench/results/: NAME.json and NAME_trajectories.png [docking]")
    p.add_argument("--model", default=os.environ.get("BENCH_MODEL"),
                   help="NDPE checkpoint for the ndpe method [models/ndpe.pt]")
    p.add_argument("--merge", action="store_true",
                   help="keep what bench/results/NAME.json already has: per set run, its other methods (same "
                        "starts required), and the sets not run, so that methods and sets run in separate "
                        "invocations end up side by side in one file")
    p.add_argument("--record-estimates", action="store_true",
                   help="also keep every dock estimate of every trial, and the true dock, in "
                        "build/bench/NAME_SET_METHOD_estimates.json (for replaying the DockFilter offline)")
    a = p.parse_args(argv)
    names = [n for n in a.sets.split(",") if n]
    methods = [m for m in a.methods.split(",") if m]
    try:
        sets = {n: start_set(n, {"dev": a.dev, "heldout": a.heldout}.get(n)) for n in names}
    except ValueError as e:
        raise SystemExit("bench-docking: %s" % e) from None
    out_json = os.path.join(ROOT, "bench", "results", a.out + ".json")
    doc = {}
    if os.path.isfile(out_json):
        with open(out_json) as f:
            doc = json.load(f)
    old_sets = doc.get("start_sets", {}) if a.merge else {}
    kept = {}  # --merge: set -> the methods of the earlier invocation that this one does not run
    for n, starts in sets.items():
        if n in old_sets:
            if old_sets[n].get("starts") != json.loads(json.dumps(starts)):
                raise SystemExit("bench-docking: --merge: %s has other %s starts; run all methods again"
                                 % (out_json, n))
            kept[n] = {m: v for m, v in old_sets[n].get("methods", {}).items() if m not in methods}
    ctx = multiprocessing.get_context("spawn")
    t0 = time.monotonic()
    results = {n: run_set(a, n, starts, methods, ctx, out_json) for n, starts in sets.items()}
    os.makedirs(os.path.join(ROOT, "bench", "results"), exist_ok=True)
    start_sets = {n: v for n, v in old_sets.items() if n not in sets}  # --merge: the sets not run now
    for n, starts in sets.items():
        ms = {m: dict(r["summary"], per_trial=[for_json(t) for t in r["per_trial"]]) for m, r in results[n].items()}
        for m, v in kept.get(n, {}).items():  # --merge: methods from the earlier invocation, in the file's order
            ms.setdefault(m, v)
        add_time_ratios(ms)
        start_sets[n] = {"starts": starts, "methods": ms}
        if kept.get(n):
            start_sets[n]["merged"] = sorted(kept[n])
    merged = any(kept.values()) or any(n not in sets for n in start_sets)
    # The paths are not kept in the JSON: with --merge this invocation's sets and methods get their own plot.
    plot(results, os.path.join(ROOT, "bench", "results", a.out + (
        "_" + "_".join(list(results) + methods) if merged else "") + "_trajectories.png"))
    doc.pop("methods", None)  # the single-set layout this file had before start sets
    for k in ("trials", "starts", "merged"):
        doc.pop(k, None)
    doc.update({
        "start_sets": start_sets, "machine": machine_description(), "wall_s": time.monotonic() - t0,
        "command": "make bench-docking" + (" BENCH_ARGS='%s'" % " ".join(argv) if argv else ""),
        "ndpe_model": (_model_info(a.model or os.path.join(ROOT, "models", "ndpe.pt"))
                       if any("ndpe" in r for r in results.values()) else doc.get("ndpe_model") if merged else None),
        "success_rule": "footprint inside 1.5x1.5 m area, heading error <= 20 deg, <= 120 s, no contact > 0.5 m/s",
        "latency_rule": "image stamp to the first AUTO /controller/command after the first pbvs cycle after the "
                        "estimate was published (its stamp + latency), every estimate, sim time"})
    with open(out_json, "w") as f:
        json.dump(doc, f, indent=1)
    try:
        os.remove(out_json[:-len(".json")] + ".partial.json")
    except OSError:
        pass
    fmt = lambda x, f: f % x if x is not None else "-"  # noqa: E731
    print("bench-docking: " + "; ".join(
        "%s %s %d/%d docked (median %s m, %s deg, %s s%s; latency p50/p99 %s/%s ms)" % (
            n, m, v["successes"], v["trials"], fmt(v["final_pos_err_m_median"], "%.2f"),
            fmt(v["final_yaw_err_deg_median"], "%.1f"), fmt(v["time_to_dock_s_median"], "%.0f"),
            ", %.2fx oracle" % v["time_to_dock_ratio_vs_oracle"] if v.get("time_to_dock_ratio_vs_oracle") else "",
            fmt(v.get("latency_ms_p50"), "%.0f"), fmt(v.get("latency_ms_p99"), "%.0f"))
        for n in sets for m, v in start_sets[n]["methods"].items()))


if __name__ == "__main__":
    main(sys.argv[1:])
