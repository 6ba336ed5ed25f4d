"""docking_trial / bench-docking's trial runner: one real simulated docking (sim.launch, oracle
estimator, 3x real time) with ``record_estimates``, which keeps every DockPoseEstimate for
replaying the DockFilter offline, and one in a current on a varied plant (sim.launch current_speed,
current_direction, variation) with its image -> PWM latency."""

from __future__ import annotations

import bisect
import math
import multiprocessing
import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "src"))

from usv_docking.geometry import Pose2D  # noqa: E402
from usv_docking.nodes.trial import RULE_COUNTS, outcome_record, reason_kind, rule_counts, run_trial  # noqa: E402
from usv_docking.pbvs.supervisor import ALLOWED_TRANSITIONS, PHASE_NAMES  # noqa: E402


def test_reason_kind_blanks_the_numbers_only():
    assert reason_kind("FINAL: 1.20 m to go, -0.05 m off the axis, heading error 3.1 deg") == \
        reason_kind("FINAL: 0.90 m to go, 0.10 m off the axis, heading error -12.0 deg")
    assert reason_kind("FINAL: 1.20 m to go, 0.05 m off the axis, heading error 3.1 deg (committed)") != \
        reason_kind("FINAL: 1.20 m to go, 0.05 m off the axis, heading error 3.1 deg")
    assert reason_kind("") == "" and reason_kind(None) == ""


def test_rule_counts_come_from_the_last_docking_state():
    from usv_docking.msg import DockingState

    st = DockingState(back_outs=1, holds=2, pushes=0, reapproaches=1, searches=3)
    assert rule_counts(st) == {"back_outs": 1, "holds": 2, "pushes": 0, "reapproaches": 1, "searches": 3}
    assert rule_counts(None) == dict.fromkeys(RULE_COUNTS, 0)  # no state heard: nothing fired that we know of


def test_trial_records_every_estimate_with_the_true_dock(capfd):
    # A fresh process: rospy talks to one master per process (as bench-docking does it).
    with multiprocessing.get_context("spawn").Pool(1, maxtasksperchild=1) as pool:
        r = pool.apply(run_trial, (3, [5.0, 0.5, 0.2]), dict(
            estimator="oracle", timeout=60.0, realtime_factor=3.0, record_estimates=True))
    assert r["success"], outcome_record(r)
    # A run that succeeds says nothing about a master that was not up yet.
    out, err = capfd.readouterr()
    assert "Unable to register with master" not in out + err
    est = r["estimates"]
    # Every estimate the filter took in was recorded (some may still be in flight at the end).
    assert len(est) >= r["accepted_estimates"] > 0
    assert all(len(e) == 16 and all(math.isfinite(v) for v in e) for e in est)
    stamps = [e[0] for e in est]
    assert stamps == sorted(stamps)
    # The recording is enough to score estimates against the truth: the true boat at an estimate's
    # stamp (the path, interpolated) and the true dock give the true relative pose, and the
    # oracle's is that plus noise. (When the recording starts depends on the machine's load.)
    dock = Pose2D.make(*r["true_dock"])
    path = r["path"]
    times = [p[0] for p in path]
    errors = []
    for e in est:
        i = bisect.bisect_left(times, e[0])
        if 0 < i < len(path):
            a, b = path[i - 1], path[i]
            f = (e[0] - a[0]) / (b[0] - a[0])
            boat = Pose2D.make(a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2]),
                               a[3] + f * math.atan2(math.sin(b[3] - a[3]), math.cos(b[3] - a[3])))
            truth = boat.inverse().compose(dock)
            errors.append(math.hypot(e[4] - truth.x, e[5] - truth.y))
    assert len(errors) > 0.5 * len(est)
    print("median relative-pose error %.3f m over %d estimates" % (sorted(errors)[len(errors) // 2], len(errors)))
    assert sorted(errors)[len(errors) // 2] < 0.3, sorted(errors)[len(errors) // 2]
    # The boat ends in the dock (the simulator's frame, the path's).
    end = Pose2D.make(*path[-1][1:4])
    assert math.hypot(end.x - dock.x, end.y - dock.y) < 1.5
    # The covariance is that of `relative`: positive on the diagonal.
    assert est[0][7] > 0 and est[0][11] > 0 and est[0][15] > 0
    # The belief trace keeps the supervisor's whole reason.
    assert r["trace"] and all(isinstance(t[-1], str) for t in r["trace"])
    # The events: every phase change with the reason it was made for and the true pose then.
    ev = r["events"]
    # The trial's subscriber may join after the start (SEARCH lasts 0.2 s with the oracle), so the
    # first event is wherever the docking was by then; from there every change is one the supervisor makes.
    names = {v: k for k, v in PHASE_NAMES.items()}
    seen = [p for i, p in enumerate(e[1] for e in ev) if i == 0 or p != ev[i - 1][1]]
    assert all((names[a], names[b]) in ALLOWED_TRANSITIONS for a, b in zip(seen, seen[1:])), seen
    assert "DOCKED" in [e[1] for e in ev]
    assert [p for i, p in enumerate(e[1] for e in ev) if i == 0 or p != ev[i - 1][1]] == r["phases"]
    assert all(len(e) == 6 and e[0] > 0 for e in ev)
    docked = next(e for e in ev if e[1] == "DOCKED")
    assert docked[2].startswith("docked:") and abs(docked[4]) < 0.75, docked
    assert all(isinstance(r[k], int) for k in RULE_COUNTS)
    assert r["searches"] >= 1  # the supervisor's own count, through DockingState: every docking starts searching
    assert set(outcome_record(r)).isdisjoint(("path", "trace", "events", "estimates", "true_dock"))
    assert outcome_record(r)["accepted_estimates"] == r["accepted_estimates"]


def test_trial_in_a_current_on_a_varied_plant_runs_that_plant_and_measures_latency():
    from usv_docking.sim.config import load_boat_config

    variation = {"mass_scale": 1.25, "thrust_expo": 0.5, "reverse_ratio": 0.6, "yaw_damping_scale": 1.5,
                 "thruster_time_constant": 0.2}
    with multiprocessing.get_context("spawn").Pool(1, maxtasksperchild=1) as pool:
        r = pool.apply(run_trial, (7, [5.0, -0.4, -0.1]), dict(
            estimator="oracle", timeout=60.0, realtime_factor=3.0, wind=1.0, current=[0.15, 1.0],
            variation=variation))
    # The simulator ran this water and this boat (its ~conditions, through sim.launch's args).
    c = r["sim_conditions"]
    shipped = load_boat_config(None)
    assert c["mass"] == pytest.approx(1.25 * shipped.hull.mass)
    assert c["damping_yaw_linear"] == pytest.approx(1.5 * shipped.hull.damping_yaw_linear)
    assert (c["thrust_expo"], c["reverse_ratio"], c["thruster_time_constant"]) == pytest.approx((0.5, 0.6, 0.2))
    assert (c["wind_speed"], c["current_speed"], c["current_direction"]) == pytest.approx((1.0, 0.15, 1.0))
    assert c["variation"] == pytest.approx(variation)
    assert r["success"], outcome_record(r)
    # Image -> PWM: one latency for most estimates the filter took in, each after its image.
    lat = r["latency_ms"]
    assert len(lat) > 0.5 * r["accepted_estimates"] > 0
    assert all(x > 0 for x in lat)
    assert 0 < r["latency_ms_p50"] <= r["latency_ms_p99"] <= max(lat)
    assert "latency_ms" not in outcome_record(r) and outcome_record(r)["latency_ms_p99"] == r["latency_ms_p99"]
    assert isinstance(r["contact_before_docked"], bool) and r["contacts_over_0p3_mps"] <= r["contacts"]
