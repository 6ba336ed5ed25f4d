"""Scoring single-frame dock estimates against the truth: the figures of ``bench/results/ndpe.json``.

Errors are measured where docking feels them, in the dock frame D: the
boat's estimated pose in D (``(B_T_D)^-1``) against its true one, split into
``lateral`` (across the dock's axis, |dy| in D: the hull has +-0.36 m of room
in the mouth) and ``along`` (|dx| in D); ``pos`` is the planar distance
between the two and ``yaw`` the wrapped heading error. Bands are by the true
distance |(x, y)| of the dock in base_link.

Frames whose dock is absent (no keypoint visible) count separately: an
estimate there is a false detection. A **confident wrong** answer is an
estimate with a position sigma (sqrt of the larger eigenvalue of the x-y
covariance) below 0.5 m while the dock is absent or the position error is
over 1 m. Coverage is per axis: the share of (x, y, yaw) errors in base_link
within 1 and 2 sigma of the estimate's own covariance (0.683 and 0.954 for a
calibrated Gaussian).

Pure numpy.
"""

from __future__ import annotations

import math
from typing import Any, Dict, Optional, Sequence

import numpy as np

__all__ = ["BANDS", "frame_errors", "score"]

#: Distance bands [m] of the true dock distance: the issue's three, and the held-out set's farthest
#: frames (docking starts up to 12 m out, ``loop/starts.py``), which the library loop's estimator model needs.
BANDS = {"0-3": (0.0, 3.0), "0-5": (0.0, 5.0), "5-10": (5.0, 10.0), "10-12": (10.0, 12.0)}


def _boat_in_dock(p: np.ndarray) -> np.ndarray:
    """(x, y, yaw) of base_link in D from B_T_D rows (N, 3)."""
    x, y, th = p[:, 0], p[:, 1], p[:, 2]
    c, s = np.cos(th), np.sin(th)
    return np.stack([-(c * x + s * y), -(-s * x + c * y), -th], axis=1)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2 * math.pi) - math.pi


def frame_errors(est: np.ndarray, truth: np.ndarray) -> Dict[str, np.ndarray]:
    """Per-frame errors of estimates (N, 3) against the truth (N, 3), both B_T_D."""
    be, bt = _boat_in_dock(est), _boat_in_dock(truth)
    d = be - bt
    return {"lateral": np.abs(d[:, 1]), "along": np.abs(d[:, 0]), "pos": np.hypot(d[:, 0], d[:, 1]),
            "yaw": np.abs(_wrap(d[:, 2])),
            "base": np.column_stack([est[:, :2] - truth[:, :2], _wrap(est[:, 2] - truth[:, 2])])}


def _band(err: Dict[str, np.ndarray], sel: np.ndarray, frames: int) -> Dict[str, Any]:
    n = int(sel.sum())
    out: Dict[str, Any] = {"n": n, "frames": int(frames), "answered": (n / frames) if frames else None}
    if n == 0:
        out.update({k: None for k in ("lateral_median_m", "lateral_p95_m", "along_median_m", "pos_rmse_m",
                                      "yaw_median_deg", "yaw_p95_deg", "yaw_rmse_deg")})
        return out
    lat, alo, pos, yaw = (err[k][sel] for k in ("lateral", "along", "pos", "yaw"))
    out.update({
        "lateral_median_m": float(np.median(lat)), "lateral_p95_m": float(np.percentile(lat, 95)),
        "along_median_m": float(np.median(alo)), "pos_rmse_m": float(math.sqrt(np.mean(pos ** 2))),
        "yaw_median_deg": float(np.degrees(np.median(yaw))), "yaw_p95_deg": float(np.degrees(np.percentile(yaw, 95))),
        "yaw_rmse_deg": float(np.degrees(math.sqrt(np.mean(yaw ** 2)))),
    })
    return out


def score(estimates: Sequence[Optional[Any]], truth: np.ndarray, dock_visible: np.ndarray,
          conditions: Optional[Sequence[str]] = None) -> Dict[str, Any]:
    """The figures for one estimator on one frame set.

    :param estimates: per frame an ``Estimate`` (x, y, yaw, cov, info) or None (no estimate).
    :param truth: (N, 3) true B_T_D.
    :param dock_visible: (N,) bool, whether the dock is in the frame at all.
    :param conditions: (N,) condition names, for the per-condition table.
    """
    truth = np.asarray(truth, dtype=float)
    vis = np.asarray(dock_visible, dtype=bool)
    n = len(truth)
    has = np.array([e is not None for e in estimates])
    est = np.array([[e[0], e[1], e[2]] if e is not None else [np.nan] * 3 for e in estimates], dtype=float)
    cov = np.array([np.asarray(e[3], float) if e is not None else np.full((3, 3), np.nan) for e in estimates])
    err = frame_errors(np.where(has[:, None], est, truth), truth)
    dist = np.hypot(truth[:, 0], truth[:, 1])
    answered = has & vis
    bands = {}
    for name, (lo, hi) in BANDS.items():
        in_band = vis & (dist >= lo) & (dist < hi)
        bands[name] = _band(err, answered & in_band, int(in_band.sum()))
    # Coverage, per axis in base_link, of the estimates on frames with the dock in them.
    sig = np.sqrt(np.maximum(np.diagonal(cov, axis1=1, axis2=2), 0.0))
    a = answered & np.all(sig > 0, axis=1)
    z = np.abs(err["base"][a]) / sig[a]
    cov_xy = cov[:, :2, :2]
    sigma_pos = np.full(n, np.inf)
    ok = has & np.all(np.isfinite(cov_xy.reshape(n, -1)), axis=1)
    if ok.any():
        sigma_pos[ok] = np.sqrt(np.maximum(np.linalg.eigvalsh(cov_xy[ok])[:, -1], 0.0))
    confident = sigma_pos < 0.5
    wrong_absent = has & ~vis & confident
    wrong_far = answered & confident & (err["pos"] > 1.0)
    out = {
        "frames": n,
        "dock_frames": int(vis.sum()),
        "answered_dock_frames": int(answered.sum()),
        "bands": bands,
        "overall": _band(err, answered, int(vis.sum())),
        "coverage_1sigma": float(np.mean(z <= 1.0)) if len(z) else None,
        "coverage_2sigma": float(np.mean(z <= 2.0)) if len(z) else None,
        "dock_absent_frames": int((~vis).sum()),
        "estimates_on_absent_frames": int((has & ~vis).sum()),
        "confident_wrong": int(wrong_absent.sum() + wrong_far.sum()),
        "confident_wrong_absent": int(wrong_absent.sum()),
        "confident_wrong_over_1m": int(wrong_far.sum()),
    }
    if conditions is not None:
        conds = np.asarray(conditions)
        per: Dict[str, Any] = {}
        for c in sorted(set(conds.tolist())):
            m = conds == c
            b = _band(err, answered & m, int((vis & m).sum()))
            b["absent_frames"] = int((~vis & m).sum())
            b["estimates_on_absent_frames"] = int((has & ~vis & m).sum())
            per[c] = b
        out["conditions"] = per
    return out
