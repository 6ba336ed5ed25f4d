"""DockFilter: gating, initialisation, hold, recovery and the two modes, driven with synthetic estimates."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest

from usv_docking.geometry import Pose2D, relative_pose
from usv_docking.pbvs.dock_filter import (
    REJECT_REASONS,
    DockEstimate,
    DockFilter,
    FilterConfig,
    PbvsConfigError,
    estimate_from_msg,
    world_covariance,
)

pytestmark = pytest.mark.py38

DOCK = Pose2D.make(5.0, -3.0, 0.7)  # true W_T_D
SIGMA_POS = 0.05  # [m] noise of the synthetic NDPE
SIGMA_YAW = math.radians(1.0)
COV = (SIGMA_POS ** 2, 0.0, 0.0, 0.0, SIGMA_POS ** 2, 0.0, 0.0, 0.0, SIGMA_YAW ** 2)
DT = 0.1  # [s] 10 Hz estimates


def boat_at(t: float) -> Pose2D:
    """A boat circling slowly 4 m in front of the dock, so the covariance rotation matters."""
    return DOCK.compose(Pose2D.make(-4.0 + 0.5 * math.cos(0.1 * t), 0.5 * math.sin(0.1 * t), 0.3 * math.sin(0.2 * t)))


def estimate(t, rng=None, dock=DOCK, offset=(0.0, 0.0, 0.0), cov=COV, boat=None):
    """An NDPE-like estimate at stamp ``t``: relative pose with noise and an optional offset in W."""
    boat = boat if boat is not None else boat_at(t)
    target = Pose2D.make(dock.x + offset[0], dock.y + offset[1], dock.yaw + offset[2])
    rel = relative_pose(boat, target)
    if rng is not None:
        rel = Pose2D.make(rel.x + rng.normal(0, SIGMA_POS), rel.y + rng.normal(0, SIGMA_POS),
                          rel.yaw + rng.normal(0, SIGMA_YAW))
    return DockEstimate(t, rel, boat.compose(rel), cov)


def initialised_filter(config=None, seed=0, t0=0.0, n=3):
    f = DockFilter(config)
    rng = np.random.RandomState(seed)
    for i in range(n):
        f.update(t0 + i * DT, estimate(t0 + i * DT, rng))
    assert f.initialised
    return f, rng, t0 + n * DT


def test_outliers_rejected_while_consistent_estimates_are_accepted():
    f, rng, t = initialised_filter()
    outliers = []
    inliers = 0
    for i in range(300):
        t += DT
        if i % 10 == 5:
            kind = (i // 10) % 3  # 1 m jump, 30 deg jump, both
            a = rng.uniform(-math.pi, math.pi)
            dx, dy = (math.cos(a), math.sin(a)) if kind != 1 else (0.0, 0.0)
            dyaw = math.radians(30.0) * (1 if i % 20 == 5 else -1) if kind != 0 else 0.0
            r = f.update(t, estimate(t, rng, offset=(dx, dy, dyaw)))
            outliers.append(r)
        else:
            r = f.update(t, estimate(t, rng))
            inliers += 1
    assert len(outliers) == 30
    assert all(not r.accepted and r.outcome in ("jump", "chi2") for r in outliers), [r.detail for r in outliers]
    s = f.state(t)
    assert s.rejected_by_reason["jump"] + s.rejected_by_reason["chi2"] >= 30
    assert s.accepted >= 3 + inliers - 3  # at most 3 noise tails lost, out of 270
    assert s.rejected <= 33
    assert s.reinitialisations == 0
    assert not s.holding
    assert math.hypot(s.belief.x - DOCK.x, s.belief.y - DOCK.y) < 0.03
    assert abs(s.belief.yaw - DOCK.yaw) < math.radians(1.0)
    assert "accepted" in s.last_reason


def test_first_agreeing_estimates_initialise_and_an_early_outlier_is_ignored():
    f = DockFilter()
    rng = np.random.RandomState(1)
    first = f.update(0.0, estimate(0.0, rng, offset=(1.0, 0.0, 0.0)))  # the very first one is an outlier
    assert first.outcome == "pending" and not f.initialised
    assert f.update(0.1, estimate(0.1, rng)).outcome == "pending"
    assert f.update(0.2, estimate(0.2, rng)).outcome == "pending"  # 2 agree, 3 needed
    r = f.update(0.3, estimate(0.3, rng))
    assert r.outcome == "initialised" and r.accepted
    s = f.state(0.3)
    assert s.accepted == 3
    assert s.rejected_by_reason["init_outlier"] == 1
    assert math.hypot(s.belief.x - DOCK.x, s.belief.y - DOCK.y) < 0.1
    assert "initialised from 3" in s.last_reason


def test_initialisation_is_robust_to_a_median_breaking_outlier():
    # Two outliers that agree with each other cannot seed the belief: 3 are needed.
    f = DockFilter()
    f.update(0.0, estimate(0.0, offset=(1.5, 0.0, 0.0)))
    f.update(0.1, estimate(0.1, offset=(1.55, 0.0, 0.0)))
    assert not f.initialised
    for i in range(3):
        f.update(0.2 + 0.1 * i, estimate(0.2 + 0.1 * i))
    assert f.initialised
    assert f.belief.x == pytest.approx(DOCK.x, abs=1e-6)
    assert f.state(0.5).rejected_by_reason["init_outlier"] == 2


def test_estimates_that_never_agree_expire_from_the_initialisation_window():
    f = DockFilter(FilterConfig(init_window=1.0))
    rng = np.random.RandomState(2)
    for i in range(30):  # garbage: the dock anywhere within 5 m
        t = 0.1 * i
        f.update(t, estimate(t, offset=(rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-3, 3))))
    s = f.state(3.0)
    assert not s.initialised and s.belief is None
    assert s.rejected_by_reason["init_expired"] > 0
    assert s.pending <= 11


def test_stale_estimates_put_the_belief_on_hold_and_a_fresh_one_releases_it():
    cfg = FilterConfig(stale_timeout=2.0)
    f, rng, t = initialised_filter(cfg)
    last = t - DT
    assert not f.state(last + 1.9).holding
    s = f.state(last + 2.5)
    assert s.holding and s.hold_reason.startswith("stale")
    assert s.hold_since == pytest.approx(last + 2.0)
    assert s.belief == f.belief  # held, not changed
    # The belief's covariance grows with the process noise while nothing arrives.
    assert s.covariance[0] > f.state(last).covariance[0]
    r = f.update(last + 3.0, estimate(last + 3.0, rng))
    assert r.accepted
    assert not f.state(last + 3.0).holding


def test_consecutive_rejections_put_the_belief_on_hold():
    cfg = FilterConfig(hold_after_rejections=5, recover_count=50)
    f, rng, t = initialised_filter(cfg)
    for i in range(5):
        assert not f.state(t).holding
        r = f.update(t, estimate(t, rng, offset=(0.0, 0.0, math.radians(30.0 * (-1) ** i))))
        assert r.outcome == "jump"
        t += DT
    s = f.state(t)
    assert s.holding and "5 consecutive rejections" in s.hold_reason and "jump" in s.hold_reason
    assert s.consecutive_rejections == 5
    assert f.update(t, estimate(t, rng)).accepted
    assert not f.state(t).holding and f.state(t).consecutive_rejections == 0


def test_recovery_after_a_persistent_consistent_shift():
    # The world jumps by 1 m and 10 deg (a VIO pose jump): every estimate now disagrees with
    # the belief, but they all agree with each other, so the belief is re-initialised.
    cfg = FilterConfig()
    f, rng, t = initialised_filter(cfg)
    shift = (0.8, -0.6, math.radians(10.0))
    outcomes = []
    for _ in range(20):
        outcomes.append(f.update(t, estimate(t, rng, offset=shift)).outcome)
        t += DT
    n = cfg.recover_count
    assert outcomes[:n - 1] == ["jump"] * (n - 1)
    assert outcomes[n - 1] == "reinitialised"
    assert all(o == "accepted" for o in outcomes[n:])
    s = f.state(t)
    assert s.reinitialisations == 1
    assert math.hypot(s.belief.x - DOCK.x - shift[0], s.belief.y - DOCK.y - shift[1]) < 0.05
    assert abs(s.belief.yaw - DOCK.yaw - shift[2]) < math.radians(1.5)
    assert not s.holding


def test_vague_consistent_estimates_never_reinitialise():
    # A network consistently 2 m / 30 deg wrong while the dock is at the edge of its view, and
    # unsure of it (sigma 0.6 m, 17 deg: inside the uncertainty gate, over the recovery bound):
    # the estimates agree with each other under their own covariance, but must not move the belief.
    cfg = FilterConfig()
    f, rng, t = initialised_filter(cfg)
    before = f.belief
    vague = (0.6 ** 2, 0.0, 0.0, 0.0, 0.6 ** 2, 0.0, 0.0, 0.0, math.radians(17.0) ** 2)
    for _ in range(60):
        u = f.update(t, estimate(t, rng, offset=(2.0, -0.5, math.radians(30.0)), cov=vague))
        assert not u.accepted and u.outcome != "reinitialised", u
        t += DT
    s = f.state(t)
    assert s.reinitialisations == 0 and s.belief == before
    assert cfg.recover_max_sigma_position < 0.6 < cfg.max_sigma_position


def test_scattered_outliers_never_reinitialise_a_right_belief():
    f, rng, t = initialised_filter()
    before = f.belief
    for _ in range(60):
        a = rng.uniform(-math.pi, math.pi)
        assert not f.update(t, estimate(t, rng, offset=(math.cos(a), math.sin(a), 0.0))).accepted
        t += DT
    s = f.state(t)
    assert s.reinitialisations == 0
    assert s.belief == before
    assert s.holding and "consecutive rejections" in s.hold_reason


def test_belief_follows_slow_vio_drift():
    # W drifts 1 cm/s and 0.05 deg/s: over 100 s the dock moves 1 m and 5 deg in W.
    f = DockFilter()
    rng = np.random.RandomState(3)
    worst = 0.0
    for i in range(1000):
        t = i * DT
        drifting = Pose2D.make(DOCK.x + 0.01 * t, DOCK.y, DOCK.yaw + math.radians(0.05) * t)
        f.update(t, estimate(t, rng, dock=drifting))
        if f.initialised and t > 10.0:
            b = f.belief
            worst = max(worst, math.hypot(b.x - drifting.x, b.y - drifting.y))
    s = f.state(t)
    assert worst < 0.1
    assert s.rejected <= 15


def test_first_estimate_mode_freezes_the_belief():
    f, rng, t = initialised_filter(FilterConfig(mode="first_estimate"))
    frozen = f.belief
    for _ in range(50):
        r = f.update(t, estimate(t, rng, offset=(0.3, 0.0, 0.0)))
        assert r.outcome == "ignored" and not r.accepted
        t += DT
    s = f.state(t + 100.0)
    assert s.frozen and s.belief == frozen
    assert s.ignored == 50 and s.accepted == 3 and s.rejected == 0
    assert not s.holding  # a frozen goal does not need estimates
    # every_frame, same stream: the belief moves to the new dock.
    g, rng, t = initialised_filter()
    for _ in range(50):
        g.update(t, estimate(t, rng, offset=(0.3, 0.0, 0.0)))
        t += DT
    assert g.belief.x - DOCK.x == pytest.approx(0.3, abs=0.05)
    assert not g.state(t).frozen


@pytest.mark.parametrize("mutate, reason", [
    (lambda e: e._replace(relative=Pose2D(float("nan"), 0.0, 0.0)), "not_finite"),
    (lambda e: e._replace(world=Pose2D(0.0, float("inf"), 0.0)), "not_finite"),
    (lambda e: e._replace(covariance=(float("nan"),) + COV[1:]), "not_finite"),
    (lambda e: e._replace(stamp=float("nan")), "not_finite"),
    (lambda e: e._replace(covariance=(1.0, 2.0)), "not_finite"),  # malformed
    (lambda e: e._replace(stamp=e.stamp - 0.5), "out_of_order"),
    (lambda e: e._replace(stamp=e.stamp + 5.0), "future"),
    (lambda e: e._replace(covariance=(0.01, 0.005, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.001)), "bad_covariance"),
    (lambda e: e._replace(covariance=(0.01, 0.0, 0.0, 0.0, -0.01, 0.0, 0.0, 0.0, 0.001)), "bad_covariance"),
    (lambda e: e._replace(covariance=(49.0, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.001)), "uncertain"),
    (lambda e: e._replace(covariance=(0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.5)), "uncertain"),
    (lambda e: e._replace(relative=Pose2D(20.0, 0.0, 0.0)), "out_of_range"),
])
def test_bad_estimates_are_counted_by_reason(mutate, reason):
    f, rng, t = initialised_filter()
    belief = f.belief
    r = f.update(t, mutate(estimate(t, rng)))
    assert not r.accepted and r.outcome == reason
    s = f.state(t)
    assert s.rejected_by_reason[reason] == 1 and s.rejected == 1
    assert set(s.rejected_by_reason) == set(REJECT_REASONS)
    assert s.last_reason.startswith("rejected (%s)" % reason)
    assert f.belief == belief


def test_too_old_estimate():
    f, rng, t = initialised_filter()
    r = f.update(t + 2.0, estimate(t, rng))
    assert r.outcome == "too_old"


def test_zero_covariance_means_unknown_not_certain():
    f = DockFilter()
    for i in range(3):
        f.update(0.1 * i, estimate(0.1 * i, cov=(0.0,) * 9))
    s = f.state(0.2)
    assert s.initialised
    # The default sigma (0.3 m) over 3 estimates, not a zero covariance.
    assert s.covariance[0] == pytest.approx(0.3 ** 2 / 3 + 0.03 ** 2 / 3, rel=0.05)
    # A 0.5 m offset passes the chi2 test under that covariance (and the 0.75 m jump bound).
    assert f.update(0.3, estimate(0.3, offset=(0.5, 0.0, 0.0), cov=(0.0,) * 9)).accepted


def test_covariance_is_rotated_into_the_world_by_the_boat_yaw():
    rel = np.diag([0.25, 0.0025, 1e-4])  # 0.5 m along the boat's x, 5 cm across
    w = world_covariance(rel, math.pi / 2)  # boat facing +y
    assert w[0, 0] == pytest.approx(0.0025) and w[1, 1] == pytest.approx(0.25)
    assert w[2, 2] == pytest.approx(1e-4)
    w45 = world_covariance(rel, math.pi / 4)
    assert w45[0, 1] == pytest.approx((0.25 - 0.0025) / 2)
    # In the filter: facing +y, an offset along world y (the boat's x) is plausible, along world x is not.
    cov = tuple(rel.reshape(9))
    facing_y = Pose2D.make(DOCK.x, DOCK.y - 4.0, math.pi / 2)
    cfg = FilterConfig(max_jump_position=2.0)
    f = DockFilter(cfg)
    for i in range(3):
        f.update(0.1 * i, estimate(0.1 * i, boat=facing_y, cov=cov))
    assert f.update(0.3, estimate(0.3, boat=facing_y, offset=(0.0, 0.6, 0.0), cov=cov)).accepted
    assert f.update(0.4, estimate(0.4, boat=facing_y, offset=(0.6, 0.0, 0.0), cov=cov)).outcome == "chi2"


def test_yaw_residual_is_wrapped_at_plus_minus_pi():
    dock = Pose2D.make(2.0, 1.0, math.pi - 0.01)
    f = DockFilter()
    for i in range(40):
        yaw_off = 0.02 if i % 2 else 0.0  # alternates between pi - 0.01 and -pi + 0.01
        f.update(0.1 * i, estimate(0.1 * i, dock=dock, offset=(0.0, 0.0, yaw_off)))
    s = f.state(4.0)
    assert s.rejected == 0
    assert abs(abs(s.belief.yaw) - math.pi) < 0.02


def test_reset_forgets_everything():
    f, rng, t = initialised_filter()
    f.update(t, estimate(t, offset=(1.0, 0.0, 0.0)))
    f.reset()
    s = f.state(t)
    assert not s.initialised and s.accepted == 0 and s.rejected == 0 and s.last_reason == "no estimate yet"
    assert f.update(t - 1.0, estimate(t - 1.0)).outcome == "pending"  # no memory of the last stamp


def test_estimate_from_msg_duck_typed():
    ns = types.SimpleNamespace
    stamp = ns(secs=12, nsecs=500000000)
    msg = ns(header=ns(stamp=stamp), relative=ns(x=3.0, y=0.5, theta=0.1), world=ns(x=4.0, y=1.0, theta=0.2),
             covariance=list(COV), latency=0.05, model_id="ndpe-abc")
    e = estimate_from_msg(msg)
    assert e.stamp == pytest.approx(12.5)
    assert e.relative == (3.0, 0.5, 0.1) and e.world == (4.0, 1.0, 0.2)
    assert e.covariance == COV and e.latency == 0.05 and e.model_id == "ndpe-abc"
    msg.header.stamp = ns(to_sec=lambda: 7.25)
    assert estimate_from_msg(msg).stamp == 7.25


def test_configuration_errors_are_clear():
    with pytest.raises(PbvsConfigError, match="did you mean 'chi2_threshold'"):
        DockFilter.from_params({"chi2_treshold": 9.0})
    with pytest.raises(PbvsConfigError, match="filter/mode must be one of"):
        DockFilter.from_params({"mode": "last_frame"})
    with pytest.raises(PbvsConfigError, match="filter/init_count must be an integer"):
        DockFilter.from_params({"init_count": 2.5})
    with pytest.raises(PbvsConfigError, match="filter/chi2_threshold .* below its range"):
        DockFilter.from_params({"chi2_threshold": 0.0})
    with pytest.raises(PbvsConfigError, match="must be a number"):
        DockFilter.from_params({"stale_timeout": "2"})
    with pytest.raises(PbvsConfigError, match="default_sigma"):
        DockFilter.from_params({"default_sigma_position": 2.0, "max_sigma_position": 1.0})
    f = DockFilter.from_params({"mode": "first_estimate", "init_count": 1, "chi2_threshold": 7})
    assert f.config.chi2_threshold == 7.0 and isinstance(f.config.chi2_threshold, float)
    assert f.config.mode == "first_estimate"


def test_frozen_by_the_caller_ignores_estimates_and_never_goes_stale():
    f, rng, t = initialised_filter()
    before = f.belief
    f.set_frozen(True, t)
    for _ in range(50):  # 5 s of estimates 1 m off, and NaN ones: all ignored, nothing held
        assert f.update(t, estimate(t, rng, offset=(1.0, 0.0, 0.0))).outcome == "ignored"
        t += DT
    s = f.state(t)
    assert s.frozen and not s.holding and s.belief == before and s.consecutive_rejections == 0
    f.set_frozen(False, t)
    s = f.state(t + 0.5)
    assert not s.frozen and not s.holding  # the staleness clock restarted at the thaw
    assert f.update(t + 0.6, estimate(t + 0.6, rng)).accepted


def test_first_estimate_mode_freezes_with_the_same_flag_and_a_thaw_does_not_undo_it():
    f = DockFilter(FilterConfig(mode="first_estimate", init_count=1))
    rng = np.random.RandomState(2)
    assert f.update(0.0, estimate(0.0, rng)).outcome == "initialised"
    first = f.belief
    assert f.state(0.0).frozen
    f.set_frozen(False, 0.1)  # what the supervisor asks outside its final approach
    t = 0.1
    for _ in range(40):  # 4 s of estimates 1 m off: ignored, never stale, never held
        assert f.update(t, estimate(t, rng, offset=(1.0, 0.0, 0.0))).outcome == "ignored"
        t += DT
    s = f.state(t)
    assert s.frozen and not s.holding and s.belief == first


# --------------------------------------------------------------------- bad input never poisons the filter


def assert_finite_state(s):
    """Every number a FilterState carries is finite (or absent before initialisation)."""
    if s.belief is not None:
        assert all(math.isfinite(v) for v in s.belief)
    if s.covariance is not None:
        assert all(math.isfinite(v) for v in s.covariance)


def with_cov(c):
    """COV with the entries of ``c`` ({(row, col): value}) replaced, symmetrically."""
    m = np.array(COV, dtype=float).reshape(3, 3)
    for (i, j), v in c.items():
        m[i, j] = m[j, i] = v
    return tuple(m.reshape(9))


HUGE_COVARIANCES = [
    with_cov({(0, 1): 1e308}),  # the poisoning one: PSD check saw NaN eigenvalues and passed it
    with_cov({(0, 2): -1e308, (1, 2): 1e308}),
    with_cov({(0, 0): 1e308}),
    with_cov({(0, 0): 101.0 ** 2}),  # sigma beyond 100 m
    with_cov({(2, 2): (math.pi + 0.1) ** 2}),  # yaw sigma beyond pi
    with_cov({(0, 1): 1.0}),  # |c_xy| beyond sqrt(c_xx c_yy): not PSD
]


@pytest.mark.parametrize("cov", HUGE_COVARIANCES)
def test_huge_finite_covariance_is_refused_before_initialisation(cov):
    f = DockFilter()
    for i in range(5):
        r = f.update(i * DT, estimate(i * DT, cov=cov))
        assert not r.accepted and r.outcome == "bad_covariance"
    s = f.state(5 * DT)
    assert not s.initialised and s.rejected_by_reason["bad_covariance"] == 5 and s.pending == 0
    assert_finite_state(s)
    # Good estimates still initialise and update it, nothing raises.
    rng = np.random.RandomState(0)
    for i in range(5, 20):
        f.update(i * DT, estimate(i * DT, rng))
    s = f.state(20 * DT)
    assert s.initialised and s.state_resets == 0
    assert_finite_state(s)
    assert math.hypot(s.belief.x - DOCK.x, s.belief.y - DOCK.y) < 0.1


def test_huge_covariances_interleaved_never_move_an_initialised_belief():
    f, rng, t = initialised_filter()
    for k in range(60):
        t += DT
        if k % 3:
            r = f.update(t, estimate(t, rng, cov=HUGE_COVARIANCES[k % len(HUGE_COVARIANCES)]))
            assert r.outcome == "bad_covariance"
        else:
            f.update(t, estimate(t, rng))
        assert_finite_state(f.state(t))
    s = f.state(t)
    assert s.rejected_by_reason["bad_covariance"] == 40 and s.accepted >= 3 + 19
    assert math.hypot(s.belief.x - DOCK.x, s.belief.y - DOCK.y) < 0.05


@pytest.mark.parametrize("mutate", [
    lambda e: e._replace(world=Pose2D(1e308, e.world.y, e.world.yaw)),
    lambda e: e._replace(world=Pose2D(e.world.x, -2e4, e.world.yaw)),
    lambda e: e._replace(world=Pose2D(e.world.x, e.world.y, 1e308)),
    lambda e: e._replace(relative=Pose2D(1e308, 0.0, 0.0)),
    lambda e: e._replace(relative=Pose2D(1.0, 0.0, -1e300)),
])
def test_implausible_pose_values_are_refused(mutate):
    f = DockFilter()
    for i in range(4):
        r = f.update(i * DT, mutate(estimate(i * DT)))
        assert not r.accepted and r.outcome == "implausible"
    s = f.state(4 * DT)
    assert not s.initialised and s.rejected_by_reason["implausible"] == 4
    g, rng, t = initialised_filter()
    belief = g.belief
    assert g.update(t, mutate(estimate(t, rng))).outcome == "implausible"
    assert g.belief == belief


def test_a_state_gone_non_finite_is_reset_and_reported():
    # A clock jump to 1.7e308 s times a process noise of 10 m^2/s overflows the prediction.
    cfg = FilterConfig(process_noise_position=10.0)
    f, rng, t = initialised_filter(cfg)
    T = 1.7e308
    r = f.update(T, estimate(T - 0.01, boat=boat_at(t)))
    assert not r.accepted and r.outcome == "reset"
    s = f.state(T)
    assert not s.initialised and s.belief is None and s.covariance is None
    assert s.state_resets == 1 and s.last_reason.startswith("reset")
    # It recovers on ordinary estimates (the stamp of the jump does not block them).
    for i in range(5):
        f.update(t + i * DT, estimate(t + i * DT, rng))
    s = f.state(t + 5 * DT)
    assert s.initialised and s.state_resets == 1
    assert_finite_state(s)
    # state() at such a time resets too, rather than returning an infinite covariance.
    g, _rng, _t = initialised_filter(cfg)
    s = g.state(T)
    assert not s.initialised and s.state_resets == 1
    assert_finite_state(s)
    g.reset()
    assert g.state(0.0).state_resets == 1  # a safety counter: reset() keeps it


def test_a_clock_that_goes_back_forgets_the_belief_instead_of_refusing_every_later_estimate():
    # Issue 21, found by the filter fuzz target: one estimate taken while the clock read 1e15 (a glitch)
    # made every later estimate "out_of_order" for good.
    f, rng, t = initialised_filter(t0=1000.0)
    glitch = 1e15
    assert f.update(glitch, estimate(glitch - 0.05, rng)).outcome in ("accepted", "jump", "chi2")
    outcomes = [f.update(t + i * DT, estimate(t + i * DT, rng)).outcome for i in range(1, 5)]
    s = f.state(t + 4 * DT)
    assert s.clock_resets == 1 and outcomes == ["pending", "pending", "initialised", "accepted"]
    # Simulated time restarting at 0 (a bag looping): the same, and the counter survives reset().
    f.reset()
    assert f.update(0.5, estimate(0.5, rng)).outcome == "pending" and f.clock_resets == 2


def test_a_clock_a_little_behind_is_no_jump():
    # The estimate callback and the supervisor cycle read the clock on two threads; state() is a query.
    f, rng, t = initialised_filter(t0=1000.0)
    assert f.update(t + 0.5, estimate(t + 0.40, rng)).outcome == "accepted"
    assert f.update(t + 0.45, estimate(t + 0.42, rng)).outcome == "accepted"
    f.state(t + 100.0)
    assert f.update(t + 0.6, estimate(t + 0.55, rng)).outcome == "accepted"
    assert f.clock_resets == 0 and f.initialised


# -- far, honestly vague estimates are weighed, not refused ---------------------------------------

WIDE_GATES = dict(max_sigma_position=6.0, max_sigma_yaw=0.35, max_position_trace=72.0)


def far_estimate(t, rng, sigma, dist=8.0):
    """The dock ``dist`` m ahead with Gaussian noise of ``sigma`` m that the estimate honestly reports."""
    boat = DOCK.compose(Pose2D.make(-dist, 0.3, 0.0))
    rel = relative_pose(boat, DOCK)
    rel = Pose2D.make(rel.x + rng.normal(0, sigma), rel.y + rng.normal(0, sigma), rel.yaw + rng.normal(0, 0.02))
    cov = (sigma ** 2, 0.0, 0.0, 0.0, sigma ** 2, 0.0, 0.0, 0.0, 0.02 ** 2)
    return DockEstimate(t, rel, boat.compose(rel), cov)


def test_the_shipped_gates_take_the_estimators_honest_sigma_from_the_farthest_start():
    # models/ndpe.pt's range term, 3 m (d / 10 m)^3: 5.2 m at 12 m, the farthest docking start
    # (loop/starts.py heldout). Refused, the boat there never sees the dock.
    sigma = 3.0 * (12.0 / 10.0) ** 3
    rng = np.random.RandomState(7)
    f = DockFilter(FilterConfig())
    outcomes = [f.update(i * DT, far_estimate(i * DT, rng, sigma, dist=12.0)).outcome for i in range(10)]
    assert f.rejected_by_reason["uncertain"] == 0 and f.initialised, outcomes


def test_far_vague_estimates_start_a_coarse_belief_at_once_with_wide_gates_and_init_chi2():
    rng = np.random.RandomState(4)
    ests = [far_estimate(i * DT, rng, 1.0) for i in range(20)]
    narrow = DockFilter(FilterConfig(max_sigma_position=1.0, max_position_trace=1.0, init_chi2=0.0))  # trace 2 m^2
    coarse = DockFilter(FilterConfig(init_chi2=7.81, **WIDE_GATES))  # the shipped gates
    assert coarse.config == FilterConfig()
    first = None
    for i, e in enumerate(ests):
        narrow.update(i * DT, e)
        if coarse.update(i * DT, e).outcome == "initialised" and first is None:
            first = i
    assert not narrow.initialised and narrow.rejected_by_reason["uncertain"] == 20
    assert first is not None and first <= 4  # three estimates that agree within their own sigmas
    s = coarse.state(2.0)
    err = math.hypot(s.belief.x - DOCK.x, s.belief.y - DOCK.y)
    sigma_belief = math.sqrt(s.covariance[0] + s.covariance[4])
    assert err < 3.0 * sigma_belief  # coarse, and it says so


def test_a_coarse_belief_is_refined_by_near_estimates_when_the_jump_bound_scales():
    results = {}
    for sig in (0.0, 3.0):
        f = DockFilter(FilterConfig(init_chi2=7.81, jump_sigmas=sig, **WIDE_GATES))
        rng = np.random.RandomState(5)
        t = 0.0
        # Far estimates 1.2 m off, honestly vague (1.5 m), start the belief there...
        for _ in range(10):
            e = far_estimate(t, rng, 0.05)
            wrong = Pose2D.make(e.world.x + 1.2, e.world.y, e.world.yaw)
            f.update(t, DockEstimate(t, e.relative, wrong, (1.5 ** 2, 0, 0, 0, 1.5 ** 2, 0, 0, 0, 0.02 ** 2)))
            t += DT
        assert f.initialised
        # ...then sure, right ones from close up.
        first = None
        for _ in range(30):
            r = f.update(t, estimate(t, rng))
            first = first or r.outcome
            t += DT
        s = f.state(t)
        results[sig] = (first, math.hypot(s.belief.x - DOCK.x, s.belief.y - DOCK.y))
    assert results[0.0][0] == "jump"  # fixed bounds: 1.2 m from the belief is refused, whatever P says
    assert results[3.0][0] == "accepted" and results[3.0][1] < 0.1  # weighed in by the Kalman gain


def test_jump_sigmas_still_refuses_a_sure_outlier_against_a_sure_belief():
    f, rng, t = initialised_filter(FilterConfig(jump_sigmas=3.0))
    for _ in range(10):
        f.update(t, estimate(t, rng))
        t += DT
    r = f.update(t, estimate(t, rng, offset=(1.0, 0.0, 0.0)))
    assert r.outcome == "jump"


def test_a_dock_hint_seeds_a_coarse_belief_that_estimates_refine():
    f = DockFilter()
    hint = Pose2D.make(DOCK.x + 0.8, DOCK.y - 0.5, DOCK.yaw + 0.1)  # marked by hand, a metre out
    assert f.seed(0.0, hint)
    s = f.state(0.0)
    assert s.initialised and s.belief == pytest.approx(hint) and not s.holding
    assert "seeded" in s.last_reason
    assert not f.seed(0.1, DOCK)  # only an empty filter takes a hint
    assert not DockFilter().seed(0.0, Pose2D(float("nan"), 0.0, 0.0))
    rng = np.random.RandomState(4)
    t = 0.1
    for _ in range(30):  # exact-ish estimates of the true dock: weighed in, not refused as a jump
        f.update(t, estimate(t, rng))
        t += DT
    b = f.state(t).belief
    assert math.hypot(b.x - DOCK.x, b.y - DOCK.y) < 0.1 and abs(b.yaw - DOCK.yaw) < 0.03
    assert f.state(t).rejected_by_reason["jump"] == 0
