"""The closed loop's estimate sources (usv_docking.loop.estimates), the start sets and PbvsCore."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from usv_docking.geometry import Pose2D
from usv_docking.loop.estimates import NDPE_RESULTS, NdpeErrorModel, OracleModel, dock_in_view
from usv_docking.loop.starts import SETS, start_set
from usv_docking.pbvs.core import PbvsCore, goal_in_base
from usv_docking.pbvs.dock_filter import DockEstimate
from usv_docking.pbvs.supervisor import APPROACH, IDLE, SEARCH

pytestmark = pytest.mark.py38

BOAT = Pose2D.make(1.0, -2.0, 0.4)


def test_dock_in_view_is_the_bearing_and_range_limit():
    assert dock_in_view(Pose2D(5.0, 0.0, 0.0), math.radians(80), 10.0)
    assert not dock_in_view(Pose2D(-5.0, 0.1, 0.0), math.radians(80), None)  # behind
    assert not dock_in_view(Pose2D(0.5, 5.0, 0.0), math.radians(80), None)  # abeam, 84 deg
    assert not dock_in_view(Pose2D(11.0, 0.0, 0.0), None, 10.0)
    assert dock_in_view(Pose2D(-50.0, 0.0, 0.0), None, None)


def test_oracle_noise_grows_with_distance_and_its_world_pose_uses_the_reported_boat():
    m = OracleModel()
    rng = np.random.RandomState(0)
    for d in (2.0, 10.0):
        rel = Pose2D(d, 0.0, 0.1)
        ests = [m.observe(rng, 1.0, rel, BOAT) for _ in range(2000)]
        ex = np.array([e.relative.x - d for e in ests])
        assert np.std(ex) == pytest.approx(m.sigma(d), rel=0.1)
        assert ests[0].covariance[0] == pytest.approx(m.sigma(d) ** 2)
        w = BOAT.compose(ests[0].relative)
        assert (ests[0].world.x, ests[0].world.y) == pytest.approx((w.x, w.y))


def test_oracle_field_of_view_and_range_are_honoured():
    m = OracleModel(fov_deg=160.0, max_range=8.0)
    rng = np.random.RandomState(1)
    assert m.observe(rng, 0.0, Pose2D(5.0, 0.0, 0.0), BOAT) is not None
    assert m.observe(rng, 0.0, Pose2D(-5.0, 0.0, 0.0), BOAT) is None
    assert m.observe(rng, 0.0, Pose2D(9.0, 0.0, 0.0), BOAT) is None
    with pytest.raises(ValueError):
        OracleModel(sigma_yaw=float("nan"))
    with pytest.raises(ValueError):
        OracleModel(rate_hz=0.0)


def test_ndpe_model_reproduces_the_held_out_bands_it_was_fitted_to():
    with open(NDPE_RESULTS) as f:
        kp = json.load(f)["estimators"]["keypoints"]
    bands = kp["bands"]
    m = NdpeErrorModel.from_results()
    rng = np.random.RandomState(2)
    for name, (lo, hi) in (("0-3", (1.0, 3.0)), ("5-10", (5.0, 10.0))):
        got, lateral, frames = [], [], 4000
        for _ in range(frames):
            d = rng.uniform(lo, hi)
            rel = Pose2D.make(d, 0.0, math.pi)  # the dock d m ahead on its axis, facing the boat
            e = m.observe(rng, 0.0, rel, BOAT)
            if e is None:
                continue
            got.append(e)
            d_T_b, d_T_b_hat = rel.inverse(), e.relative.inverse()
            lateral.append(abs(d_T_b_hat.y - d_T_b.y))
        assert len(got) / frames == pytest.approx(bands[name]["answered"], abs=0.03)
        assert np.median(lateral) == pytest.approx(bands[name]["lateral_median_m"], rel=0.25)
        assert np.percentile(lateral, 95) == pytest.approx(bands[name]["lateral_p95_m"], rel=0.35)
    far = [m.observe(rng, 0.0, Pose2D(7.0, 0.0, math.pi), BOAT) for _ in range(200)]
    far = [e for e in far if e is not None]
    # The estimator's range term dominates far out: a10 (7/10)^3, a10 as bench-ndpe ran the estimator.
    a10 = kp.get("pnp", {}).get("range_sigma_10m", 3.0)
    assert m.range_sigma_10m == a10
    assert math.sqrt(far[0].covariance[0]) == pytest.approx(math.hypot(a10 * 0.343, m.bands[2].reported_sigma), abs=0.01)
    assert m.observe(rng, 0.0, Pose2D(12.5, 0.0, math.pi), BOAT) is None  # beyond the farthest band measured
    assert all(m.observe(rng, 0.0, Pose2D(-4.0, 0.0, 0.0), BOAT) is None for _ in range(50))  # behind


def test_ndpe_model_answers_as_far_as_the_held_out_bands_go(tmp_path):
    with open(NDPE_RESULTS) as f:
        d = json.load(f)
    kp = d["estimators"]["keypoints"]
    kp["bands"].pop("10-12", None)
    kp["pnp"] = {"range_sigma_10m": 2.0}
    p = tmp_path / "ndpe.json"
    p.write_text(json.dumps(d))
    m = NdpeErrorModel.from_results(str(p))
    assert m.range_sigma_10m == 2.0 and m.bands[-1].hi == 10.0
    rng = np.random.RandomState(3)
    assert all(m.observe(rng, 0.0, Pose2D(11.0, 0.0, math.pi), BOAT) is None for _ in range(50))
    # A 10-12 m band measured: answers there, as often as it says.
    kp["bands"]["10-12"] = dict(kp["bands"]["5-10"], answered=0.5)
    p.write_text(json.dumps(d))
    m = NdpeErrorModel.from_results(str(p))
    assert m.bands[-1].hi == 12.0
    got = sum(m.observe(rng, 0.0, Pose2D(11.0, 0.0, math.pi), BOAT) is not None for _ in range(2000))
    assert got / 2000 == pytest.approx(0.5, abs=0.04)


def test_ndpe_model_refuses_a_broken_results_file(tmp_path):
    p = tmp_path / "ndpe.json"
    p.write_text('{"estimators": {"keypoints": {"bands": {}}}}')
    with pytest.raises(ValueError, match="cannot fit"):
        NdpeErrorModel.from_results(str(p))
    p.write_text("{not json")
    with pytest.raises(ValueError, match="cannot fit"):
        NdpeErrorModel.from_results(str(p))


def test_start_sets_are_stable_named_and_within_their_ranges():
    dev = start_set("dev")
    assert len(dev) == 20 and [s["seed"] for s in dev] == list(range(100, 120))
    assert start_set("dev", 5) == dev[:5]  # the first n never change
    held = start_set("heldout", 60)
    assert start_set("heldout")[:40] == held[:40]
    assert not {s["seed"] for s in dev} & {s["seed"] for s in held}
    spec = SETS["heldout"]
    for s in held:
        assert spec.distance[0] <= s["distance"] <= spec.distance[1]
        assert abs(s["bearing_deg"]) <= spec.bearing_deg and abs(s["heading_error_deg"]) <= spec.heading_deg + 1e-9
        assert 0.0 <= s["wind"] <= 7.0 and 0.0 <= s["current"][0] <= 0.3
        assert s["variation"] is not None
        rel = Pose2D.make(*s["start"])  # the dock seen from the boat is at the drawn distance
        assert math.hypot(rel.x, rel.y) == pytest.approx(s["distance"])
    assert max(abs(s["heading_error_deg"]) for s in held) > 100.0  # the set reaches its corners
    assert all(s["variation"] is None and s["current"] is None for s in dev)
    with pytest.raises(ValueError):
        start_set("nope")


def test_pbvs_core_runs_filter_and_supervisor_like_the_node():
    core = PbvsCore()
    assert core.phase == IDLE
    assert core.start(0.0)
    assert not core.start(0.1)  # already docking: the belief is kept
    boat = Pose2D(0.0, 0.0, 0.0)
    rel = Pose2D(6.0, 0.5, math.pi)
    cov = (0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.001)
    phases = []
    for k in range(40):
        t = 0.1 * k
        core.on_estimate(t, DockEstimate(t, rel, boat.compose(rel), cov))
        c = core.cycle(t, boat)
        phases.append(c.output.phase)
    assert phases[0] == SEARCH and APPROACH in phases
    assert c.filter_state.initialised and c.output.goal is not None
    g = goal_in_base(boat, c.output.goal)
    assert (g.x, g.y) == pytest.approx((c.output.goal.x, c.output.goal.y))  # the boat sits at W's origin
    assert goal_in_base(None, c.output.goal) is None and goal_in_base(boat, None) is None
    moved = Pose2D.make(1.0, 2.0, 0.5)
    g = goal_in_base(moved, c.output.goal)
    back = moved.compose(g)
    assert (back.x, back.y, back.yaw) == pytest.approx(tuple(c.output.goal))
    assert core.abort(5.0) and not core.abort(5.1)
