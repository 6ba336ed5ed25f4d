"""The keypoint estimator on labelled frame sets: its figures, the tracked look's, and the tuning of its gates.

Development and held-out sets (``ndpe_keypoint_data``) store each frame with its own lens;
these functions run the rollout of :class:`~usv_docking.ndpe.keypoint_estimator.KeypointEstimator`
on them (``make bench-ndpe``) and tune its gates and covariance model on development frames
(:func:`calibrate`, ``ndpe_train_keypoints --tune``). Nothing here runs on the boat.
"""

from __future__ import annotations

import itertools
import math
import time
from typing import Any, Dict, Mapping, Optional

import numpy as np

from usv_docking.fisheye import T265_CALIBRATION, FisheyeCamera
from usv_docking.ndpe.dock_pnp import MIN_KEYPOINTS, solve_dock_pose
from usv_docking.ndpe.infer import Estimate
from usv_docking.ndpe.keypoint_estimator import KeypointEstimator, _detection_box
from usv_docking.ndpe.preprocess import PreprocessError
from usv_docking.ndpe.scoring import frame_errors

__all__ = ["run_on_frames", "run_tracked_on_frames", "calibrate", "choose_gates", "TUNE_GRID"]


def _frame_camera(lens_row: np.ndarray) -> FisheyeCamera:
    fx, fy, cx, cy, k1, k2, k3, k4, fov = (float(v) for v in lens_row)
    return FisheyeCamera(T265_CALIBRATION["width"], T265_CALIBRATION["height"], fx, fy, cx, cy, (k1, k2, k3, k4),
                         fov=fov)


def _estimate(res, info: Dict[str, Any]) -> Optional[Estimate]:
    """An Estimate from a PnP fit (None for none), with ``info`` and the fit's RMS residual."""
    if res is None:
        return None
    return Estimate(float(res.pose[0]), float(res.pose[1]), float(res.pose[2]), res.cov, dict(info, rms_px=res.rms_px))


def run_on_frames(est: KeypointEstimator, frames: Mapping[str, np.ndarray], limit: Optional[int] = None,
                  progress: bool = False):
    """Estimates for labelled frames (each with its own lens): list of Estimate-or-None, in order.

    Full-resolution frames go through the full look of :meth:`KeypointEstimator.predict` (the
    node's path for a frame that follows no answer: resize, network, zoom, PnP); frames stored at
    the network's input size skip the resize and the zoomed second look.
    """
    from tqdm import tqdm  # heavy optional import, only for the progress bar

    n = len(frames["image"]) if limit is None else min(limit, len(frames["image"]))
    out = []
    for i in tqdm(range(n), disable=not progress, mininterval=5.0, desc="frames"):
        det = _detections(est, frames, i)
        res = None if det is None else est.solve(*det)
        out.append(_estimate(res, {"scores": det[1]}))
    est.camera = est.trained_camera
    return out


def run_tracked_on_frames(est: KeypointEstimator, frames: Mapping[str, np.ndarray], limit: Optional[int] = None,
                          shift_px: float = 8.0, seed: int = 0, progress: bool = False) -> Dict[str, Any]:
    """The tracked look on labelled full-resolution frames, each following an answer of its own full look.

    A held-out frame has no previous frame, so the track it would follow is made from the same
    frame: the full look's detections, when they gave an answer, shifted by a random offset
    (``shift_px`` standard deviation per axis, about what a turning boat moves the dock between
    frames at 30 Hz), are the region :meth:`KeypointEstimator.tracked` looks at. Returns
    ``estimates`` (the tracked look's answer, None where the full look had none or the tracked
    look lost it), ``followed`` (frames with a full-look answer), ``lost``, ``looks`` (count per
    look) and ``ms_per_frame`` (median time of the tracked look and its fit).
    """
    from tqdm import tqdm  # heavy optional import, only for the progress bar

    rng = np.random.default_rng(seed)
    thr = est.pnp["score_threshold"]
    n = len(frames["image"]) if limit is None else min(limit, len(frames["image"]))
    out, times, looks = [], [], {}
    followed = lost = 0
    for i in tqdm(range(n), disable=not progress, mininterval=5.0, desc="tracked frames"):
        det = _detections(est, frames, i)
        first = None if det is None else est.solve(*det)
        if first is None:
            out.append(None)
            continue
        followed += 1
        lo, hi = _detection_box(det[0], det[1], thr)
        d = rng.normal(0.0, shift_px, 2)
        img = np.asarray(frames["image"][i])
        t0 = time.perf_counter()
        px, score, look = est.look(img, roi=(lo + d, hi + d))
        res = est.solve(px, score)
        times.append(time.perf_counter() - t0)
        looks[look] = looks.get(look, 0) + 1
        lost += res is None
        out.append(_estimate(res, {"scores": score, "look": look}))
    est.camera = est.trained_camera
    return {"estimates": out, "followed": followed, "lost": lost, "looks": looks, "shift_px": shift_px,
            "ms_per_frame": 1e3 * float(np.median(times)) if times else None}


#: The gates and range terms ``calibrate`` chooses among on the development frames. No range gate
#: nearer than 10 m: docking starts that far out (``loop/starts.py``), and a boat that cannot see
#: the dock from its start has nothing to approach.
TUNE_GRID = {"score_threshold": (0.3, 0.4, 0.5), "max_rms_px": (1.0, 1.5, 2.0, 3.0, 4.0),
             "min_inlier_fraction": (0.0, 0.6), "min_keypoints": (5, 6, 8), "max_range_m": (10.0, 100.0),
             "range_sigma_10m": (0.0, 0.5, 1.0, 1.5, 2.0, 3.0), "range_yaw_10m_deg": (0.0, 5.0, 20.0),
             "max_yaw_sigma_deg": (0.75, 1.0, 1.5, 180.0), "min_explained": (0.5, 0.6, 0.75)}
_NO_YAW_GATE = 180.0
#: The 2-sigma coverage a combination should not exceed on dev frames (the held-out bar is 0.90-0.98):
#: a covariance that covers more than that is wider than the errors, and the filter trusts it too little.
COVERAGE_MAX = 0.975
#: The fraction of per-axis errors within 2 sigma that the covariance scale is set to on dev frames.
COVERAGE_TARGET = 0.95
#: A confident answer: the larger position sigma under this [m] (the confident-wrong count's bar).
CONFIDENT_SIGMA_M = 0.5
#: ... which is wrong when the dock is absent or the position is off by more than this [m].
WRONG_M = 1.0
#: Accuracy a combination must keep on the dev frames, per band of true distance [m]:
#: (from, to, position RMSE [m], yaw RMSE [deg]), the held-out bars of docs/ndpe.md with DEV_MARGIN,
#: the errors measured as the bench measures them (the boat's pose in the dock frame,
#: :func:`~usv_docking.ndpe.scoring.frame_errors`).
DEV_BARS = ((0.0, 5.0, 0.15, 4.0), (5.0, 10.0, 0.5, 6.0))
DEV_MARGIN = 0.8
#: Answers within this true distance [m] count first: the last metres are where docking needs them.
NEAR_M = 5.0


def _detections(est: KeypointEstimator, frames: Mapping[str, np.ndarray], i: int):
    """The network's keypoints for frame ``i`` through the node's path (zoom included where full size)."""
    est.camera = _frame_camera(frames["lens"][i])
    img = frames["image"][i]
    if img.shape == (est.camera.height, est.camera.width):
        try:
            est._check(img, None)
        except PreprocessError:
            return None
        return est.look(np.asarray(img))[:2]
    return est.keypoints(img)


def _fit_table(est: KeypointEstimator, dev: Mapping[str, np.ndarray], dets: list, thr: float) -> Dict[str, np.ndarray]:
    """PnP (scale 1, no range term) of every frame's detections above ``thr``: arrays over the frames fitted."""
    rows = []
    for i, d in enumerate(dets):
        if d is None:
            continue
        est.camera = _frame_camera(dev["lens"][i])
        px, score = d
        w = np.where(score >= thr, score, 0.0)
        n_det = int((w > 0).sum())
        if n_det < MIN_KEYPOINTS:
            continue
        r = solve_dock_pose(est.camera, est.base_T_optical, est.points, px, w,
                            min_pixel_sigma=est.pnp["min_pixel_sigma"], cov_scale=1.0)
        if r is not None:
            rows.append((i, n_det, int(r.inliers.sum()), r.rms_px, r.pose, r.cov, est.explained(r)))
    est.camera = est.trained_camera
    if not rows:
        return {"index": np.zeros(0, int)}
    return {"index": np.array([r[0] for r in rows]), "n_det": np.array([r[1] for r in rows]),
            "n_in": np.array([r[2] for r in rows]), "rms": np.array([r[3] for r in rows]),
            "pose": np.array([r[4] for r in rows]), "cov": np.array([r[5] for r in rows]),
            "explained": np.array([r[6] for r in rows])}


def _coverage_scale(e: np.ndarray, c: np.ndarray, x: np.ndarray, groups: list) -> float:
    """The smallest scale s in [1, 1e3] that puts COVERAGE_TARGET of |e| within 2 sqrt(s c + x) in every
    column and every group of rows (boolean masks; an empty group is skipped).

    Never below 1: the fit's covariance from its own residual scatter is a floor, which only an
    error the residuals cannot see (the range term's, a scale above 1) adds to.
    """
    groups = [g for g in groups if g.any()]

    def worst(s):
        inside = e <= 2.0 * np.sqrt(s * c + x)
        return min(float(np.min(inside[g].mean(axis=0))) for g in groups)

    lo, hi = 1.0, 1e3
    if worst(lo) >= COVERAGE_TARGET:
        return lo
    for _ in range(40):  # every coverage grows with s: bisect in log
        mid = math.sqrt(lo * hi)
        if worst(mid) < COVERAGE_TARGET:
            lo = mid
        else:
            hi = mid
    return hi


def choose_gates(tables: Mapping[float, Mapping[str, np.ndarray]], truth: np.ndarray, visible: np.ndarray,
                 grid: Mapping[str, tuple] = None, table: Optional[list] = None):
    """The gates and covariance model that answer the most dock frames with none confidently wrong.

    ``tables``: per score threshold, :func:`_fit_table`'s arrays; ``truth`` (N, 3) poses, ``visible`` (N,)
    whether the dock is in view. For each combination of ``grid`` (default :data:`TUNE_GRID`) the
    covariance is the fit's scaled (``cov_scale``; its yaw part by ``yaw_cov_scale`` more) plus
    ``range_covariance``, each scale the smallest (at least 1) that puts :data:`COVERAGE_TARGET`
    of each of its axes' errors within 2 sigma. Errors are scored as the bench scores them
    (:func:`~usv_docking.ndpe.scoring.frame_errors`: the boat's pose in the dock frame, where a
    heading error far out moves the boat sideways). A combination is admissible when none of its
    answers is confidently wrong (larger position sigma under :data:`CONFIDENT_SIGMA_M` with the
    dock absent or a position error over :data:`WRONG_M`) and its position and yaw RMSE in each
    band of :data:`DEV_BARS` are within the bars times :data:`DEV_MARGIN`, and one whose 2-sigma
    coverage is at most :data:`COVERAGE_MAX` comes first; of those the one answering the most
    dock frames within :data:`NEAR_M` wins (ties: the most answered in all,
    then the sharpest, i.e. the smallest median position sigma, then the lower position RMSE).
    Returns (pnp settings, dev figures), or None when no combination answers anything; ``table``
    receives every row.
    """
    g = dict(TUNE_GRID if grid is None else grid)
    best = None
    for thr in g["score_threshold"]:
        t = tables.get(thr)
        if t is None or len(t["index"]) == 0:
            continue
        idx = t["index"]
        vis = np.asarray(visible, bool)[idx]
        tru = np.asarray(truth, float)[idx]
        fe = frame_errors(t["pose"], tru)
        err = fe["base"]                     # per axis in base_link: what the covariance is about
        pos_d, yaw_d = fe["pos"], fe["yaw"]  # in the dock frame: what the bars are about
        dist = np.hypot(t["pose"][:, 0], t["pose"][:, 1])
        true_dist = np.hypot(tru[:, 0], tru[:, 1])
        bands = [((true_dist >= lo) & (true_dist < hi), bar_m * DEV_MARGIN, math.radians(bar_deg) * DEV_MARGIN)
                 for lo, hi, bar_m, bar_deg in DEV_BARS]
        cdiag = np.stack([t["cov"][:, 0, 0], t["cov"][:, 1, 1], t["cov"][:, 2, 2]], 1)
        yaw_sig = np.degrees(np.sqrt(np.maximum(cdiag[:, 2], 0.0)))
        f3 = (dist / 10.0) ** 3
        explained = t.get("explained", np.ones(len(idx)))
        gates = itertools.product(g["max_rms_px"], g["min_inlier_fraction"], g["min_keypoints"], g["max_range_m"],
                                  g.get("max_yaw_sigma_deg", (_NO_YAW_GATE,)), g.get("min_explained", (0.0,)))
        for rms, frac, kmin, rmax, ysmax, emin in gates:
            acc = ((t["rms"] <= rms) & (t["n_in"] >= kmin) & (t["n_in"] >= frac * t["n_det"]) & (dist <= rmax)
                   & (yaw_sig <= ysmax) & (explained >= emin))
            on = acc & vis
            if on.sum() < 10:
                continue
            for a10, y10 in itertools.product(g["range_sigma_10m"], g["range_yaw_10m_deg"]):
                extra = np.stack([(a10 * f3) ** 2, (a10 * f3) ** 2, (math.radians(y10) * f3) ** 2], 1)
                e, c, x = np.abs(err[on]), cdiag[on], extra[on]
                groups = [np.ones(int(on.sum()), bool)]
                scale = _coverage_scale(e[:, :2], c[:, :2], x[:, :2], groups)
                yaw_scale = _coverage_scale(e[:, 2:], scale * c[:, 2:], x[:, 2:], groups)
                c = c * np.array([scale, scale, scale * yaw_scale])
                a = scale * t["cov"][acc, 0, 0] + extra[acc, 0]
                b = scale * t["cov"][acc, 0, 1]
                d = scale * t["cov"][acc, 1, 1] + extra[acc, 1]
                sig = np.sqrt(np.maximum((a + d) / 2 + np.sqrt(((a - d) / 2) ** 2 + b ** 2), 0.0))
                bad = ~vis[acc] | (pos_d[acc] > WRONG_M)
                wrong = int(np.sum((sig < CONFIDENT_SIGMA_M) & bad))
                answered = int(on.sum())
                near = int((on & (true_dist < NEAR_M)).sum())
                rmse = float(np.sqrt(np.mean(pos_d[on] ** 2)))
                cov2 = float(np.mean(e <= 2.0 * np.sqrt(c + x)))
                cov1 = float(np.mean(e <= np.sqrt(c + x)))
                bars_ok = True
                for band, bar_pos, bar_yaw in bands:
                    m = on & band
                    if m.any() and (np.mean(pos_d[m] ** 2) > bar_pos ** 2 or np.mean(yaw_d[m] ** 2) > bar_yaw ** 2):
                        bars_ok = False
                sharp = float(np.median(sig[on[acc]])) if on.any() else 0.0
                if table is not None:
                    table.append((thr, rms, frac, kmin, rmax, a10, y10, answered, wrong, rmse, scale,
                                  bars_ok, near, yaw_scale, cov2, sharp, ysmax, emin))
                ok = wrong == 0 and bars_ok
                key = (ok and cov2 <= COVERAGE_MAX, ok, wrong == 0, near, answered, -round(sharp, 4), -rmse)
                if best is None or key > best[0]:
                    best = (key, {"score_threshold": thr, "max_rms_px": rms,
                                  "min_inlier_fraction": frac, "min_keypoints": kmin,
                                  "max_range_m": rmax, "max_yaw_sigma_deg": ysmax, "min_explained": emin,
                                  "range_sigma_10m": a10,
                                  "range_yaw_10m_deg": y10, "cov_scale": scale,
                                  "yaw_cov_scale": yaw_scale},
                            {"dev_answered": answered, "dev_answered_near": near,
                             "dev_confident_wrong": wrong,
                             "dev_pos_rmse_m": rmse, "dev_coverage_1sigma": cov1,
                             "dev_coverage_2sigma": cov2, "dev_within_bars": bool(bars_ok)})
    return None if best is None else (best[1], best[2])


def calibrate(ckpt: Dict[str, Any], dev: Mapping[str, np.ndarray], limit: Optional[int] = None,
              progress: bool = False, table: Optional[list] = None) -> Dict[str, Any]:
    """Tune the gates and the covariance model on development frames (never the held-out ones).

    The network runs once per frame (the node's path, zoom included); PnP once per score
    threshold; then :func:`choose_gates` picks among :data:`TUNE_GRID`. Returns the checkpoint
    with its ``pnp`` settings and ``metrics`` (dev figures) replaced.
    """
    from tqdm import tqdm  # heavy optional import, only for the progress bar

    est = KeypointEstimator(ckpt, jit=True)
    n = len(dev["image"]) if limit is None else min(limit, len(dev["image"]))
    visible = np.asarray(dev["visible"][:n]).any(axis=1)
    dets = [_detections(est, dev, i) for i in tqdm(range(n), disable=not progress, mininterval=5.0, desc="dev")]
    tables = {thr: _fit_table(est, dev, dets, thr) for thr in TUNE_GRID["score_threshold"]}
    chosen = choose_gates(tables, np.asarray(dev["pose"][:n], float), visible, table=table)
    ck = dict(ckpt)
    ck["pnp"] = dict(ckpt["pnp"])
    # The dev figures are this tuning's, none left from an earlier one.
    kept = {k: v for k, v in (ckpt.get("metrics") or {}).items() if not str(k).startswith("dev_")}
    ck["metrics"] = dict(kept, dev_frames=int(n), dev_dock_frames=int(visible.sum()))
    if chosen is not None:
        ck["pnp"].update(chosen[0])
        ck["metrics"].update(chosen[1])
    return ck
