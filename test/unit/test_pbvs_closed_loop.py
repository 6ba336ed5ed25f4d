"""The docking loop library (usv_docking.loop.closed_loop.ClosedLoop) on hard starts, outliers and faults.

Each trial is the stack the nodes run (PbvsCore with config/pbvs.yaml,
CascadeController and mixer with config/controller.yaml) against the
simulator's dynamics, solid dock walls and drifting VIO (no rendering), from a
synthetic NDPE written here: it sees the dock only within the fisheye's field
of view, returns the true relative pose plus Gaussian noise growing with
distance, with injected 1 m / 30 deg outliers, and garbage when the dock is out
of view. Success is the trials' rule on TRUE poses: hull footprint inside the
1.5 x 1.5 m area, heading error <= 20 deg, within 120 s, no contact faster
than 0.5 m/s.
"""

from __future__ import annotations

import dataclasses
import math
from typing import List, Optional, Tuple

import numpy as np
import pytest

from usv_docking.geometry import Pose2D
from usv_docking.loop.closed_loop import ClosedLoop, SimPlant, build_simulation, load_stack_configs
from usv_docking.loop.estimates import EstimateModel, dock_in_view
from usv_docking.pbvs.dock_filter import DockEstimate
from usv_docking.pbvs.supervisor import ABORTED, ALIGN, ALLOWED_TRANSITIONS, APPROACH, DOCKED, FINAL, SEARCH, TABLE
from usv_docking.sim.config import load_boat_config

T_MAX = 120.0  # [s] the trials' limit
FOV_HALF = math.radians(80.0)  # the T265 fisheye sees about +-80 deg


@dataclasses.dataclass
class NoisyNdpe(EstimateModel):
    """A synthetic NDPE: noise growing with distance, a share of 1 m / 30 deg outliers, garbage out of view.

    Each estimate's ``model_id`` says what it is ("inlier", "outlier", "garbage"), so the
    loop's per-estimate outcomes show what the filter did with each kind.
    """

    p_outlier: float = 0.1
    p_garbage: float = 0.3
    rate_hz: float = 6.7  # about the paper's 6 Hz rollout
    latency: float = 0.1
    name: str = "noisy_ndpe"

    def observe(self, rng, stamp, relative, world_T_base):
        dist = relative.distance()
        back = relative.transform_point(1.0, 0.0)  # the back wall's centre, seen from the boat
        if dock_in_view(Pose2D(back[0], back[1], 0.0), FOV_HALF, 15.0):
            sp, sy = 0.05 + 0.02 * dist, 0.03 + 0.005 * dist
            noisy = Pose2D.make(relative.x + rng.normal(0, sp), relative.y + rng.normal(0, sp),
                                relative.yaw + rng.normal(0, sy))
            kind = "inlier"
            if rng.rand() < self.p_outlier:
                kind = "outlier"
                which = rng.randint(3)  # 1 m, 30 deg, or both
                a = rng.uniform(-math.pi, math.pi)
                dx, dy = (math.cos(a), math.sin(a)) if which != 1 else (0.0, 0.0)
                dyaw = math.radians(30.0) * rng.choice([-1.0, 1.0]) if which != 0 else 0.0
                noisy = Pose2D.make(noisy.x + dx, noisy.y + dy, noisy.yaw + dyaw)
            cov = (sp * sp, 0, 0, 0, sp * sp, 0, 0, 0, sy * sy)
        elif rng.rand() < self.p_garbage:  # out of view the network still answers something
            noisy = Pose2D.make(rng.uniform(0.5, 10.0), rng.uniform(-5.0, 5.0), rng.uniform(-3.0, 3.0))
            kind, cov = "garbage", (0.04, 0, 0, 0, 0.04, 0, 0, 0, 0.01)
        else:
            return None
        return DockEstimate(stamp, noisy, world_T_base.compose(noisy), cov, self.latency, kind)


def start_of(distance: float, bearing_deg: float, heading_deg: float, ref: str) -> List[float]:
    """The dock seen from the boat for a start ``distance`` m out at ``bearing_deg`` off the dock axis.

    ``ref``: the heading error is relative to the dock's yaw ("dock") or to the line of sight ("los").
    """
    b = math.radians(bearing_deg)
    bx, by = -distance * math.cos(b), distance * math.sin(b)
    yaw = math.radians(heading_deg) + (math.atan2(-by, -bx) if ref == "los" else 0.0)
    return list(Pose2D.make(bx, by, yaw).inverse())


def run_trial(seed: int, distance: float, bearing: float, heading: float, ref: str = "dock",
              p_outlier: float = 0.1, p_garbage: float = 0.3, wind: float = 2.0,
              jump: Optional[Tuple[float, Tuple[float, float, float]]] = None, mode: Optional[str] = None,
              lag: Optional[float] = None, abort_at_approach: Optional[float] = None, settle: float = 3.0):
    """One trial through ClosedLoop; (result, transitions, beliefs) with the shipped configs unless changed."""
    boat = load_boat_config(None)
    if jump is not None:  # a VIO relocalisation: the reported pose steps and stays there
        t, (dx, dy, dyaw) = jump
        boat = dataclasses.replace(boat, vio=dataclasses.replace(boat.vio, schedule=(
            {"kind": "jump", "time": t, "duration": 0.0, "dx": dx, "dy": dy, "dyaw": dyaw},)))
    if lag is not None:
        boat = dataclasses.replace(boat, thrusters=dataclasses.replace(boat.thrusters, time_constant=lag))
    pbvs, ctrl = load_stack_configs()
    if mode is not None:
        pbvs = pbvs._replace(filter=dataclasses.replace(pbvs.filter, mode=mode))
    sim = build_simulation({"seed": seed, "start": start_of(distance, bearing, heading, ref), "wind": wind}, boat)
    beliefs: List[Pose2D] = []
    approach = []

    def on_cycle(t, cyc, loop):
        if cyc.filter_state.belief is not None:
            beliefs.append(cyc.filter_state.belief)
        if cyc.output.phase == APPROACH and not approach:
            approach.append(t)
        if abort_at_approach is not None and approach and t >= approach[0] + abort_at_approach:
            loop.core.abort(loop.plant.t, "test abort")

    loop = ClosedLoop(SimPlant(sim), NoisyNdpe(p_outlier=p_outlier, p_garbage=p_garbage), pbvs, ctrl, seed=seed,
                      timeout=T_MAX, settle=settle, on_cycle=on_cycle)
    result = loop.run()
    transitions = list(loop.core.supervisor.transitions)
    return result, transitions, beliefs


def assert_docked_in_order(r, transitions) -> None:
    info = "%s, %s" % (r["phases"], r["reason"])
    assert r["phases"][0] == "SEARCH" and "APPROACH" in r["phases"], info
    assert r["phases"][-1] == "DOCKED", info
    assert "ABORTED" not in r["phases"], info
    rows = {(src, r.target) for r in TABLE for src in r.sources}
    for tr in transitions:
        a, b = tr.from_phase, tr.to_phase
        if a == b:  # between FINAL's behaviours (TRACK, HOLD, PUSH, BACK_OUT): a row of the table
            assert (tr.from_state, tr.to_state) in rows, info
            continue
        assert (a, b) in ALLOWED_TRANSITIONS, info
        # Forward one phase at a time, or a documented fall-back to APPROACH (or SEARCH).
        assert b == a + 1 or b in (APPROACH, SEARCH) and a in (APPROACH, ALIGN, FINAL), info
    assert r["time_to_dock_s"] is not None and r["time_to_dock_s"] <= T_MAX, info
    assert r["success"], "not docked: %.2f m off, yaw error %.1f deg; %s" % (r["final_pos_err_m"],
                                                                          r["final_yaw_err_deg"], info)
    assert r["contacts_over_limit"] == 0, "hit the dock faster than 0.5 m/s; " + info


def assert_outliers_rejected(r) -> None:
    used = ("accepted", "initialised")
    outliers = [(d, o) for kind, d, o in r["outcomes"] if kind == "outlier"]
    assert outliers, "no outliers were injected"
    # Within 4 m (estimate noise <= 0.13 m, a 1 m outlier is 7 sigma) no 1 m / 30 deg outlier
    # enters the belief. Further out the noise (0.25 m at 10 m) can carry one inside the gates now and then.
    near = [o for d, o in outliers if d < 4.0 and o != "ignored"]
    assert not any(o in used for o in near), near
    n_used = sum(o in used for _, o in outliers)
    assert n_used <= max(2.0, 0.05 * len(outliers)), outliers
    garbage = [o for kind, _d, o in r["outcomes"] if kind == "garbage"]
    assert sum(o in used for o in garbage) <= max(2.0, 0.05 * len(garbage)), garbage
    inliers = [o for kind, _d, o in r["outcomes"] if kind == "inlier" and o != "ignored"]
    assert sum(o in used for o in inliers) >= 0.8 * len(inliers)  # and the good ones were used


# The cases the paper failed on and the corners of the start sets: (distance m, bearing deg,
# heading error deg, heading reference).
HARD_STARTS = [
    (3.0, 0.0, 90.0, "dock"),     # close, on the axis, broadside
    (3.0, 60.0, 90.0, "dock"),    # close, at the edge of the bearing range, broadside
    (3.0, -60.0, -90.0, "dock"),
    (3.0, 60.0, -90.0, "los"),    # close, dock abeam: not even in view at the start
    (3.0, -60.0, 90.0, "los"),
    (10.0, 60.0, 90.0, "dock"),   # far, at an angle
    (10.0, -60.0, -90.0, "los"),
    (6.0, 30.0, 0.0, "los"),      # a plain one: pointing at the dock
]


@pytest.mark.parametrize("distance, bearing, heading, ref", HARD_STARTS)
def test_hard_starts_dock(distance, bearing, heading, ref):
    r, transitions, _ = run_trial(int(distance * 1000 + bearing * 10 + heading) % 100000, distance, bearing,
                                  heading, ref)
    assert_docked_in_order(r, transitions)
    assert_outliers_rejected(r)


def _seeded_starts(n: int, seed: int = 7):
    rng = np.random.RandomState(seed)
    return [(i, rng.uniform(3.0, 10.0), rng.uniform(-60.0, 60.0), rng.uniform(-90.0, 90.0),
             "dock" if i % 2 else "los") for i in range(n)]


@pytest.mark.parametrize("seed, distance, bearing, heading, ref", _seeded_starts(8))
def test_seeded_random_starts_dock(seed, distance, bearing, heading, ref):
    r, transitions, _ = run_trial(300 + seed, distance, bearing, heading, ref, p_outlier=0.15)
    assert_docked_in_order(r, transitions)
    assert_outliers_rejected(r)


@pytest.mark.parametrize("seed, t_jump, jump", [
    (1, 8.0, (1.0, -0.8, 0.2)),   # while approaching
    (2, 14.0, (-0.7, 0.9, -0.15)),  # around ALIGN / early FINAL
])
def test_vio_pose_jump_is_recovered_and_the_boat_docks(seed, t_jump, jump):
    r, transitions, _ = run_trial(seed, 6.0, 20.0, 45.0, jump=(t_jump, jump))
    assert_docked_in_order(r, transitions)
    assert r["rejected_by_reason"].get("jump", 0) > 0


def test_docks_with_a_slow_thruster():
    r, transitions, _ = run_trial(5, 7.0, -40.0, 80.0, lag=0.3)
    assert_docked_in_order(r, transitions)


def test_first_estimate_mode_freezes_the_goal_in_the_loop():
    r, _, beliefs = run_trial(3, 5.0, 10.0, 20.0, mode="first_estimate", p_outlier=0.0, p_garbage=0.0, settle=0.0)
    assert beliefs and all(bl == beliefs[0] for bl in beliefs)
    used = [o for _k, _d, o in r["outcomes"] if o in ("accepted", "initialised")]
    assert 1 <= len(used) <= 5  # the initialising ones; everything later is ignored
    _, _, every = run_trial(3, 5.0, 10.0, 20.0, p_outlier=0.0, p_garbage=0.0, settle=0.0)
    assert len(set(every)) > 10


def test_abort_mid_approach_stops_the_boat():
    r, _, _ = run_trial(4, 8.0, 30.0, 60.0, abort_at_approach=3.0)
    assert r["phases"][-1] == "ABORTED" and "DOCKED" not in r["phases"], r["phases"]
    assert r["reason"] == "aborted: test abort"
    assert r["outcome"] == "aborted" and not r["success"]


def test_the_loop_docks_a_plain_start_with_the_image_to_pwm_latency_recorded():
    r, _, _ = run_trial(9, 5.0, 0.0, 0.0, p_outlier=0.0, p_garbage=0.0, settle=0.0)
    assert r["success"], r["phases"]
    assert r["sim_s"] > r["time_to_dock_s"] >= 5.0 / 0.6  # no faster than full speed allows
    assert r["latency_ms"] and min(r["latency_ms"]) >= 100.0 - 1e-6  # the model's 0.1 s latency comes first


def test_phases_are_visited_in_the_documented_order():
    r, transitions, _ = run_trial(11, 6.0, 0.0, 30.0, p_outlier=0.0, p_garbage=0.0, settle=0.0)
    firsts = [p for p in ("SEARCH", "APPROACH", "ALIGN", "FINAL", "DOCKED") if p in r["phases"]]
    assert firsts == ["SEARCH", "APPROACH", "ALIGN", "FINAL", "DOCKED"], r["phases"]
    phases = [(tr.from_phase, tr.to_phase) for tr in transitions]
    assert (FINAL, DOCKED) in phases and (SEARCH, APPROACH) in phases
    assert all(b != ABORTED for _a, b in phases)
