"""docking_trial / bench-docking's trial runner: one real simulated docking (sim.launch, oracle
estimator, 3x real time) with ``record_estimates``, which keeps every DockPoseEstimate for
replaying the DockFilter offline."""

from __future__ import annotations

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
    # The oracle's relative pose is the truth plus noise: the first one is near the start pose.
    first = Pose2D.make(*est[0][4:7])
    assert math.hypot(first.x - 5.0, first.y - 0.5) < 0.5 and abs(first.yaw - 0.2) < 0.2
    # The true dock is in the simulator's frame, the path's: the boat ends in the dock.
    dock = Pose2D.make(*r["true_dock"])
    end = Pose2D.make(*r["path"][-1][1:4])
    assert math.hypot(end.x - dock.x, end.y - dock.y) < 1.5
    # The covariance is that of `relative`: positive on the diagonal.
    assert est[0][7] > 0 and est[0][11] > 0 and est[0][15] > 0
    # The belief trace keeps the supervisor's whole reason.
    assert r["trace"] and all(isinstance(t[-1], str) for t in r["trace"])
    assert set(outcome_record(r)).isdisjoint(("path", "trace", "estimates", "true_dock"))
    assert outcome_record(r)["accepted_estimates"] == r["accepted_estimates"]
