#!/usr/bin/env python3
"""make bench-loop: the docking loop as a library (no ROS), over named start sets, per estimate source.

Runs :class:`usv_docking.loop.closed_loop.ClosedLoop` (the nodes' own PbvsCore,
cascade and mixer against the simulator's dynamics and VIO, faster than real
time) on the ``dev`` start set and on ``heldout`` (``--heldout N`` starts, the
boat varied per start), for each method: ``oracle`` (oracle_estimator_node's
noise model) and ``ndpe_model`` (the shipped estimator's measured held-out
statistics, bench/results/ndpe.json). Every method sees the same starts.

Writes the ``library_loop`` section of bench/results/docking.json (the ROS
bench's sections are kept) and bench/results/docking_library_loop.png; the
last line printed is the summary. ``--set section.key=value`` overrides
config/pbvs.yaml for a tuning run (on ``dev`` only: ``--sets dev``), and
``--out NAME`` writes bench/results/NAME.json instead.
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

from usv_docking.hostinfo import machine_description  # noqa: E402
from usv_docking.nodes.trial import percentile  # noqa: E402  (the ROS bench's, numpy's linear rule)

METHODS = ("oracle", "ndpe_model")


def make_model(method):
    from usv_docking.loop.estimates import NdpeErrorModel, OracleModel

    if method == "oracle":
        return OracleModel()
    if method == "ndpe_model":
        return NdpeErrorModel.from_results()
    raise SystemExit("bench-loop: unknown method %r (known: %s)" % (method, ", ".join(METHODS)))


def pbvs_overrides(pairs):
    """config/pbvs.yaml with ``section.key=value`` pairs applied (values parsed as YAML)."""
    import yaml

    from usv_docking.pbvs.supervisor import load_pbvs_config

    with open(os.path.join(ROOT, "config", "pbvs.yaml")) as f:
        d = yaml.safe_load(f) or {}
    for p in pairs or ():
        key, _, value = p.partition("=")
        section, _, name = key.partition(".")
        if not name or section not in d:
            raise SystemExit("bench-loop: --set wants section.key=value, got %r" % p)
        d[section][name] = yaml.safe_load(value)
    return load_pbvs_config(d)


def _one(args):
    start, method, pbvs, ctrl, timeout, commissioned = args
    from usv_docking.loop.closed_loop import run_start

    return run_start(start, make_model(method), pbvs, ctrl, timeout=timeout, commissioned=commissioned)


def summarise(trials, oracle=None):
    """The per-method keys of docking.json (as the ROS bench's), plus contacts, latency and the time ratio."""
    from usv_docking.pbvs.supervisor import RULES

    ok = [t for t in trials if t.get("success")]
    med = lambda xs: statistics.median(xs) if xs else None  # noqa: E731
    lat = [x for t in trials for x in t.get("latency_ms", [])]
    s = {
        "trials": len(trials), "successes": len(ok),
        "final_pos_err_m_median": med([t["final_pos_err_m"] for t in trials]),
        "final_yaw_err_deg_median": med([t["final_yaw_err_deg"] for t in trials]),
        "time_to_dock_s_median": med([t["time_to_dock_s"] for t in ok]),
        "contacts_over_limit": sum(t["contacts_over_limit"] for t in trials),
        "contacts_over_0p3_mps": sum(t.get("contacts_over_0p3_mps", 0) for t in trials),
        "trials_with_contact_before_docked": sum(1 for t in trials if t.get("contact_before_docked")),
        "accepted_estimates": sum(t["accepted_estimates"] for t in trials),
        "rejected_estimates": sum(t["rejected_estimates"] for t in trials),
        "rule_firings": {k: sum(t.get(k, 0) for t in trials) for k in RULES},
        "trials_with": {k: sum(1 for t in trials if t.get(k, 0)) for k in RULES},
        # Image stamp -> estimate fused -> first control cycle with a goal after it (the library has no wire).
        "latency_ms_p50": percentile(lat, 50), "latency_ms_p99": percentile(lat, 99),
        "failed_seeds": [t["seed"] for t in trials if not t.get("success")],
    }
    if oracle is not None:
        both = [(t, o) for t, o in zip(trials, oracle) if t.get("success") and o.get("success")]
        if both:
            s["time_to_dock_ratio_vs_oracle"] = (statistics.median([t["time_to_dock_s"] for t, _ in both])
                                                 / statistics.median([o["time_to_dock_s"] for _, o in both]))
            s["time_ratio_starts"] = len(both)
    return s


def plot(sets, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(sets), figsize=(6 * len(sets), 4.5), squeeze=False)
    for ax, (name, res) in zip(axes[0], sets.items()):
        for m, v in res["methods"].items():
            times = sorted(t["time_to_dock_s"] for t in v["per_trial"] if t.get("success"))
            n = len(v["per_trial"])
            ax.step(times, [100.0 * (k + 1) / n for k in range(len(times))], where="post",
                    label="%s: %d/%d docked" % (m, len(times), n))
        ax.set_title("library loop, %s starts" % name)
        ax.set_xlabel("time to dock [s]")
        ax.set_ylabel("docked by then [% of starts]")
        ax.set_xlim(0, 120)
        ax.set_ylim(0, 101)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=80)


def main(argv=None):
    from usv_docking.loop.starts import start_set

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sets", default="dev,heldout", help="start sets to run [dev,heldout]")
    p.add_argument("--heldout", type=int, default=int(os.environ.get("LOOP_HELDOUT", "200")),
                   help="starts of the heldout set [200]")
    p.add_argument("--dev", type=int, default=None, help="starts of the dev set [20]")
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--jobs", type=int, default=int(os.environ.get("LOOP_JOBS", "2")), help="processes [2]")
    p.add_argument("--timeout", type=float, default=120.0, help="simulated seconds to dock [120]")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override config/pbvs.yaml (tuning, dev only)")
    p.add_argument("--out", default="docking", help="bench/results/NAME.json [docking]")
    p.add_argument("--commissioned", action="store_true",
                   help="give the mixer each varied boat's thrust curve (thrust_expo, reverse_ratio), as the bollard "
                        "test of docs/commissioning.md measures them")
    a = p.parse_args(argv)
    sets = [s for s in a.sets.split(",") if s]
    if a.overrides and a.out == "docking":
        raise SystemExit("bench-loop: --set runs are tuning runs: give them --out NAME (not the shipped docking.json)")
    methods = [m for m in a.methods.split(",") if m]
    for m in methods:
        make_model(m)  # fail before running anything
    import multiprocessing

    from tqdm import tqdm

    # Read once, here: the workers fork from this process with the code and the configs as they are now,
    # so an edit made while the bench runs cannot reach half of its trials.
    from usv_docking.loop.closed_loop import load_stack_configs, run_start  # noqa: F401

    pbvs, ctrl = load_stack_configs()
    if a.overrides:
        pbvs = pbvs_overrides(a.overrides)

    t0 = time.monotonic()
    results = {}
    for name in sets:
        starts = start_set(name, a.heldout if name == "heldout" else a.dev)
        per = {}
        for m in methods:
            jobs = [(s, m, pbvs, ctrl, a.timeout, a.commissioned) for s in starts]
            with multiprocessing.get_context("fork").Pool(max(1, a.jobs)) as pool:
                per[m] = list(tqdm(pool.imap(_one, jobs), total=len(jobs), desc="%s %s" % (name, m), unit="trial"))
        oracle = per.get("oracle")
        results[name] = {"starts": len(starts), "methods": {
            m: dict(summarise(v, oracle if m != "oracle" else None), per_trial=v) for m, v in per.items()}}
    out_json = os.path.join(ROOT, "bench", "results", a.out + ".json")
    doc = {}
    if os.path.isfile(out_json):
        with open(out_json) as f:
            doc = json.load(f)
    for r in results.values():
        for v in r["methods"].values():
            for t in v["per_trial"]:
                t.pop("latency_ms", None)  # summarised; thousands of numbers per trial
    doc["library_loop"] = {
        "what": "usv_docking.loop.closed_loop.ClosedLoop: PbvsCore + CascadeController (mixer) + the simulator's "
                "dynamics and VIO, no ROS, no rendering; estimates from the oracle's noise model or the NDPE's "
                "held-out statistics (bench/results/ndpe.json)",
        "plants": "dev: the shipped boat; heldout: varied per start (mass +-30 %, thrust linear..quadratic in PWM, "
                  "reverse/forward 0.5-0.8, yaw damping x0.5-2, thruster lag 0.05-0.3 s)",
        "starts": {k: v["starts"] for k, v in results.items()},
        "overrides": a.overrides, "commissioned": a.commissioned,
        "start_sets": results, "machine": machine_description(), "wall_s": time.monotonic() - t0,
        "command": "make bench-loop" + (" BENCH_ARGS='%s'" % " ".join(argv) if argv else ""),
    }
    os.makedirs(os.path.dirname(out_json), exist_ok=True)
    with open(out_json, "w") as f:
        json.dump(doc, f, indent=1)
    plot(results, os.path.join(ROOT, "bench", "results", a.out + "_library_loop.png"))
    print("bench-loop: " + "; ".join(
        "%s %s %d/%d docked (median %.0f s%s)" % (
            name, m, v["successes"], v["trials"], v["time_to_dock_s_median"] or float("nan"),
            ", %.2fx oracle" % v["time_to_dock_ratio_vs_oracle"] if v.get("time_to_dock_ratio_vs_oracle") else "")
        for name, r in results.items() for m, v in r["methods"].items()))


if __name__ == "__main__":
    main(sys.argv[1:])
