"""docking_trial / bench-docking's trial runner: one real simulated docking (sim.launch, oracle
estimator, 3x real time) with ``record_estimates``, which keeps every DockPoseEstimate for
replaying the DockFilter offline."""

from __future__ import annotations

import bisect
import math
import multiprocessing
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "src"))

from usv_docking.geometry import Pose2D  # noqa: E402
from usv_docking.nodes.trial import outcome_record, run_trial  # noqa: E402


def test_trial_records_every_estimate_with_the_true_dock():
    # A fresh process: rospy talks to one master per process (as bench-docking does it).
    with multiprocessing.get_context("spawn").Pool(1, maxtasksperchild=1) as pool:
        r = pool.apply(run_trial, (3, [5.0, 0.5, 0.2]), dict(
            estimator="oracle", timeout=60.0, realtime_factor=3.0, record_estimates=True))
    assert r["success"], outcome_record(r)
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
    assert set(outcome_record(r)).isdisjoint(("path", "trace", "estimates", "true_dock"))
    assert outcome_record(r)["accepted_estimates"] == r["accepted_estimates"]
