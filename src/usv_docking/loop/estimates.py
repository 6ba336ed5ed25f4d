"""Where the closed loop's dock estimates come from: the oracle, or the NDPE's measured error statistics.

Both turn the true dock seen from the true boat (``B_T_D``) into a
:class:`~usv_docking.pbvs.dock_filter.DockEstimate` the way the ROS estimators
do: the noisy relative pose dT^ and ``W_T_D^ = W_T_B(stamp) * dT^`` with the
boat's *reported* (VIO, drifting) pose at the image stamp, and a covariance.

* :class:`OracleModel` is oracle_estimator_node's noise model (the node uses
  this class): Gaussian, position sigma ``sigma_position + sigma_position_per_m *
  distance``, yaw sigma ``sigma_yaw``, at ``rate_hz``; optionally only within a
  field of view and a range.
* :class:`NdpeErrorModel` stands in for the shipped estimator without rendering
  or running it: per distance band, the fraction of frames it answers, a
  Gaussian core and a heavy tail fitted to the held-out figures in
  ``bench/results/ndpe.json`` (lateral/along/yaw medians, p95 and RMSE), the
  estimator's reported covariance (a core plus its range term
  ``range_sigma_10m * (d / 10)^3``), its rate and its latency.

No rospy; time and randomness are passed in.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from usv_docking.geometry import Pose2D
from usv_docking.pbvs.dock_filter import DockEstimate

__all__ = ["Band", "EstimateModel", "NdpeErrorModel", "OracleModel", "dock_in_view", "NDPE_RESULTS"]

#: The held-out figures the NDPE model is fitted to (``make bench-ndpe``).
NDPE_RESULTS = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__))))), "bench", "results", "ndpe.json")

_MEDIAN_TO_SIGMA = 1.0 / 0.6745  # |N(0, s)| has median 0.6745 s


def dock_in_view(relative: Pose2D, half_fov: Optional[float], max_range: Optional[float]) -> bool:
    """Whether the dock origin, at ``relative`` (B_T_D), is within ``half_fov`` [rad] of the bow and ``max_range`` [m].

    None for either means no limit. The camera looks along base_link's +x.
    """
    if max_range is not None and math.hypot(relative.x, relative.y) > max_range:
        return False
    if half_fov is not None and abs(math.atan2(relative.y, relative.x)) > half_fov:
        return False
    return True


def _estimate(stamp: float, noisy: Pose2D, world_T_base: Pose2D, sx: float, sy: float, syaw: float,
              model_id: str, latency: float) -> DockEstimate:
    return DockEstimate(stamp, noisy, world_T_base.compose(noisy),
                        (sx * sx, 0.0, 0.0, 0.0, sy * sy, 0.0, 0.0, 0.0, syaw * syaw), latency, model_id)


class EstimateModel:
    """What the closed loop asks of an estimate source (duck-typed; these two classes implement it).

    ``rate_hz``: estimates per second it tries; ``latency``: image stamp to arrival [s];
    :meth:`observe`: one frame's estimate or None.
    """

    rate_hz: float = 10.0
    latency: float = 0.0
    name: str = "model"

    def observe(self, rng: np.random.RandomState, stamp: float, relative: Pose2D,
                world_T_base: Pose2D) -> Optional[DockEstimate]:
        raise NotImplementedError


@dataclasses.dataclass
class OracleModel(EstimateModel):
    """oracle_estimator_node's estimates: the true relative pose plus Gaussian noise.

    ``fov_deg``: the full horizontal field of view it sees the dock in (None: all
    around); ``max_range`` [m] (None: any distance).
    """

    sigma_position: float = 0.03
    sigma_position_per_m: float = 0.01
    sigma_yaw: float = 0.02
    rate_hz: float = 10.0
    fov_deg: Optional[float] = None
    max_range: Optional[float] = None
    latency: float = 0.0
    name: str = "oracle"

    def __post_init__(self):
        for k in ("sigma_position", "sigma_position_per_m", "sigma_yaw"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError("%s must be finite and >= 0, got %r" % (k, v))
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ValueError("rate_hz must be finite and > 0, got %r" % (self.rate_hz,))
        if self.fov_deg is not None and not 0.0 < self.fov_deg <= 360.0:
            raise ValueError("fov_deg must be in (0, 360], got %r" % (self.fov_deg,))
        if self.max_range is not None and not self.max_range > 0.0:
            raise ValueError("max_range must be > 0, got %r" % (self.max_range,))

    def sigma(self, distance: float) -> float:
        """Position sigma [m] per axis at ``distance`` [m]."""
        return self.sigma_position + self.sigma_position_per_m * distance

    def observe(self, rng, stamp, relative, world_T_base):
        half = None if self.fov_deg is None or self.fov_deg >= 360.0 else math.radians(self.fov_deg) / 2.0
        if not dock_in_view(relative, half, self.max_range):
            return None
        sp = self.sigma(relative.distance())
        noisy = Pose2D.make(relative.x + rng.normal(0.0, sp), relative.y + rng.normal(0.0, sp),
                            relative.yaw + rng.normal(0.0, self.sigma_yaw))
        return _estimate(stamp, noisy, world_T_base, sp, sp, self.sigma_yaw, self.name, self.latency)


@dataclasses.dataclass(frozen=True)
class Band:
    """The NDPE's errors in one distance band [lo, hi) m (the dock frame's axes: along x, lateral y)."""

    lo: float
    hi: float
    answered: float  #: fraction of frames with the dock in view that get an estimate
    along_sigma: float  #: [m] core
    lateral_sigma: float  #: [m] core
    yaw_sigma: float  #: [rad] core
    tail_fraction: float  #: share of estimates drawn from the tail instead
    tail_sigma: float  #: [m] per axis, in the tail (yaw scales with it, see NdpeErrorModel)
    reported_sigma: float  #: [m] the core the estimator reports, before its range term
    reported_yaw_sigma: float  #: [rad]


def _tail(core_sigma: float, p95: float, rmse: float) -> Tuple[float, float]:
    """(fraction, sigma) of a Gaussian tail that, mixed with the core, gives this p95 (one axis) and 2-D RMSE."""
    var_axis = rmse * rmse / 2.0
    if p95 <= 2.5 * core_sigma or var_axis <= core_sigma * core_sigma:
        return 0.0, core_sigma
    from math import erf

    best = (0.0, core_sigma)
    for q in np.linspace(0.01, 0.5, 50):
        s2 = (var_axis - (1.0 - q) * core_sigma * core_sigma) / q
        if s2 <= core_sigma * core_sigma:
            continue
        st = math.sqrt(s2)
        beyond = q * (1.0 - erf(p95 / (st * math.sqrt(2.0))))  # P(|e| > p95) from the tail
        best = (float(q), st)
        if beyond >= 0.05:
            break
    return best


def _bands_from_results(figures: Mapping) -> List[Band]:
    """Bands 0–3, 3–5, 5–10 and (where measured) 10–12 m from ndpe.json's ``estimators.keypoints.bands``
    (3–5 from 0–5 less 0–3)."""
    b03, b05, b510 = figures["0-3"], figures["0-5"], figures["5-10"]

    def pooled(key):  # the 3-5 m band's RMSE from the 0-5 and 0-3 ones, by their counts
        n05, n03 = b05["n"], b03["n"]
        if n05 <= n03:
            return b05[key]
        return math.sqrt(max(0.0, (b05[key] ** 2 * n05 - b03[key] ** 2 * n03) / (n05 - n03)))

    f35 = b05["frames"] - b03["frames"]
    answered35 = (b05["n"] - b03["n"]) / f35 if f35 > 0 else b05["answered"]
    rows = [(0.0, 3.0, b03, b03["answered"], b03["pos_rmse_m"], b03["yaw_rmse_deg"]),
            (3.0, 5.0, b05, answered35, pooled("pos_rmse_m"), pooled("yaw_rmse_deg")),
            (5.0, 10.0, b510, b510["answered"], b510["pos_rmse_m"], b510["yaw_rmse_deg"])]
    b1012 = figures.get("10-12")
    if b1012 and b1012.get("n"):  # measured out there: the model answers out there
        rows.append((10.0, 12.0, b1012, b1012["answered"], b1012["pos_rmse_m"], b1012["yaw_rmse_deg"]))
    out = []
    for lo, hi, b, answered, rmse, yaw_rmse in rows:
        along = max(b["along_median_m"] * _MEDIAN_TO_SIGMA, 1e-3)
        lateral = max(b["lateral_median_m"] * _MEDIAN_TO_SIGMA, 1e-3)
        yaw = max(math.radians(b["yaw_median_deg"]) * _MEDIAN_TO_SIGMA, 1e-4)
        q, st = _tail(max(along, lateral), b["lateral_p95_m"], rmse)
        out.append(Band(lo, hi, float(min(max(answered, 0.0), 1.0)), along, lateral, yaw, q, st,
                        reported_sigma=max(rmse / math.sqrt(2.0) if q == 0.0 else max(along, lateral), 1e-3),
                        reported_yaw_sigma=max(math.radians(yaw_rmse) if q == 0.0 else yaw, 1e-4)))
    return out


@dataclasses.dataclass
class NdpeErrorModel(EstimateModel):
    """The shipped estimator's behaviour as statistics: answers, errors and reported covariance by distance.

    ``bands`` (:class:`Band`, from :meth:`from_results`); beyond the last band's
    ``hi`` no estimate (the estimator's ``max_range``). The dock must be within
    ``fov_deg`` of the bow. A tail draw's yaw error is the core's scaled by
    ``tail_sigma / core sigma`` (a wrong keypoint fit is wrong in both).
    Reported covariance per axis: ``reported_sigma^2 + (range_sigma_10m * (d / 10)^range_power)^2``
    on x and y (the estimator's range term: ndpe.json's ``pnp`` where it has one), ``reported_yaw_sigma^2`` on yaw.
    """

    bands: Sequence[Band] = ()
    rate_hz: float = 8.4
    latency: float = 0.092
    fov_deg: float = 150.0
    range_sigma_10m: float = 3.0
    range_power: float = 3.0
    name: str = "ndpe_model"

    @classmethod
    def from_results(cls, path: str = NDPE_RESULTS, **kw) -> "NdpeErrorModel":
        """Fitted to ``bench/results/ndpe.json`` (the keypoint estimator's held-out bands, rate, latency and range term)."""
        try:
            with open(path) as f:
                d = json.load(f)
            kp = d["estimators"]["keypoints"]
            bands = _bands_from_results(kp["bands"])
            kw.setdefault("rate_hz", float(kp["hz"]))
            kw.setdefault("latency", float(kp["latency_ms_p50"]) / 1000.0)
            pnp = kp.get("pnp") or {}  # the estimator's range term, as bench-ndpe ran it
            if "range_sigma_10m" in pnp:
                kw.setdefault("range_sigma_10m", float(pnp["range_sigma_10m"]))
        except (OSError, ValueError, KeyError, TypeError, ZeroDivisionError) as e:
            raise ValueError("cannot fit the NDPE error model to %s: %s: %s" % (path, type(e).__name__, e)) from e
        return cls(bands=bands, **kw)

    def band(self, distance: float) -> Optional[Band]:
        for b in self.bands:
            if b.lo <= distance < b.hi:
                return b
        return None

    def observe(self, rng, stamp, relative, world_T_base):
        d = relative.distance()
        b = self.band(d)
        if b is None or not dock_in_view(relative, math.radians(self.fov_deg) / 2.0, None):
            return None
        if rng.uniform() >= b.answered:
            return None
        # Errors in the dock's own axes (along its x axis, across it), as the bands measure them.
        if rng.uniform() < b.tail_fraction:
            k = b.tail_sigma / max(b.along_sigma, b.lateral_sigma)
            ea, el, ey = rng.normal(0.0, b.tail_sigma), rng.normal(0.0, b.tail_sigma), rng.normal(0.0, b.yaw_sigma * k)
        else:
            ea, el, ey = rng.normal(0.0, b.along_sigma), rng.normal(0.0, b.lateral_sigma), rng.normal(0.0, b.yaw_sigma)
        # The boat in D moves by (ea, el); seen from the boat, the dock moves the other way.
        d_T_b = relative.inverse()
        d_T_b_noisy = Pose2D.make(d_T_b.x + ea, d_T_b.y + el, d_T_b.yaw - ey)
        noisy = d_T_b_noisy.inverse()
        s_range = self.range_sigma_10m * (d / 10.0) ** self.range_power
        s = math.sqrt(b.reported_sigma ** 2 + s_range ** 2)
        return _estimate(stamp, noisy, world_T_base, s, s, b.reported_yaw_sigma, self.name, self.latency)

    def describe(self) -> Dict:
        """The fitted model, for a results file."""
        return {"rate_hz": self.rate_hz, "latency_s": self.latency, "fov_deg": self.fov_deg,
                "range_sigma_10m": self.range_sigma_10m, "range_power": self.range_power,
                "bands": [dataclasses.asdict(b) for b in self.bands]}
