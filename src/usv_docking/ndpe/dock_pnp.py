"""The dock's pose from its keypoints in a fisheye image: RANSAC PnP, then a robust fisheye refinement.

Given pixel positions of the dock model's keypoints (each with a weight, the
network's peak score), the camera's own calibration (``camera_info``:
Kannala-Brandt, :class:`~usv_docking.fisheye.FisheyeCamera`) and the mount
``B_T_O``, :func:`solve_dock_pose` finds ``B_T_D``:

1. **Initial pose.** Of two detections on the same spot only the stronger is
   kept (the network's confusion of two corners). The keypoints within 80 deg of the axis are undistorted
   to the normalised plane (``cv2.fisheye.undistortPoints``) and
   ``cv2.solvePnPRansac`` (EPnP hypotheses, a 3 px threshold scaled to the
   normalised plane) finds the pose and the inliers.
2. **Refinement** over all six degrees of freedom by Gauss-Newton on the
   reprojection error in pixels through the exact fisheye model, with Huber
   weights (1.5 px). The six are the dock's planar pose (x, y, yaw) in the
   levelled base frame and the boat's wave attitude (heave, roll, pitch), so
   ``B_T_D = A^-1 Q`` (:func:`base_T_dock`): the weak priors that the boat
   rides level at the water line (heave 5 cm, roll and pitch 4 deg) hold at
   any distance (a pitch of 3 deg lifts a dock 10 m ahead by half a metre in
   base_link, which a prior on the dock's own height would fight), and keep
   the problem well posed when few keypoints are seen.
3. **Covariance** of (x, y, yaw): ``s^2 (J^T W J + P)^-1`` with ``s`` the
   weighted RMS residual (at least ``min_pixel_sigma``), times a scale
   calibrated on the development set so the 2-sigma coverage is what it says.

The result says how many inliers and what residual it rests on, so the caller
can refuse a weak one. numpy and cv2 only.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Optional

import cv2
import numpy as np

from usv_docking.fisheye import FisheyeCamera
from usv_docking.geometry import Transform3D

__all__ = ["PnpResult", "solve_dock_pose", "base_T_dock", "MIN_KEYPOINTS"]

#: Fewer keypoints than this: no pose (the dock is not seen well enough).
MIN_KEYPOINTS = 5
_HUBER_PX = 1.5
#: Two detections closer than this [px] are one spot: the weaker is dropped (:func:`_shadowed`).
_SAME_PX = 4.0
#: A detection further than this from the fitted pose's projection is an outlier [px].
_INLIER_PX = 6.0
_PRIOR_SIGMA = np.array([np.inf, np.inf, 0.05, math.radians(4.0), math.radians(4.0), np.inf])


class PnpResult(NamedTuple):
    """``pose`` (x, y, yaw) of the dock in base_link; ``cov`` (3, 3); ``inliers`` (K,) bool; ``rms_px``."""

    pose: np.ndarray
    cov: np.ndarray
    inliers: np.ndarray
    rms_px: float
    full: np.ndarray  # (6,) x, y, heave, roll, pitch, yaw (:func:`base_T_dock`)


def _base_T_dock(ps: np.ndarray):
    """``B_T_D`` (R (N, 3, 3), t (N, 3)) for each row (x, y, heave, roll, pitch, yaw) of ``ps``.

    The boat's wave attitude A = T(0, 0, heave) Ry(pitch) Rx(roll) tilts base_link against the
    level water, and the dock lies at the planar pose Q = (x, y, yaw) in the levelled base frame:
    ``B_T_D = A^-1 Q`` (``W_T_B = Q_W_B A``, the simulator's base_transform). So the priors on
    heave, roll and pitch are the boat's own motion, whatever the distance to the dock.
    """
    ca, sa = np.cos(-ps[:, 3]), np.sin(-ps[:, 3])
    cb, sb = np.cos(-ps[:, 4]), np.sin(-ps[:, 4])
    cc, sc = np.cos(ps[:, 5]), np.sin(ps[:, 5])
    A_inv = np.empty((len(ps), 3, 3))  # Rx(-roll) Ry(-pitch)
    A_inv[:, 0] = np.stack([cb, np.zeros_like(cb), sb], 1)
    A_inv[:, 1] = np.stack([sa * sb, ca, -sa * cb], 1)
    A_inv[:, 2] = np.stack([-ca * sb, sa, ca * cb], 1)
    R = np.empty_like(A_inv)  # A^-1 Rz(yaw)
    R[:, :, 0] = A_inv[:, :, 0] * cc[:, None] + A_inv[:, :, 1] * sc[:, None]
    R[:, :, 1] = A_inv[:, :, 1] * cc[:, None] - A_inv[:, :, 0] * sc[:, None]
    R[:, :, 2] = A_inv[:, :, 2]
    t = A_inv[:, :, 0] * ps[:, 0:1] + A_inv[:, :, 1] * ps[:, 1:2] - A_inv[:, :, 2] * ps[:, 2:3]
    return R, t


def base_T_dock(full: np.ndarray) -> Transform3D:
    """The fitted ``B_T_D`` of a :class:`PnpResult`'s ``full`` (x, y, heave, roll, pitch, yaw)."""
    R, t = _base_T_dock(np.asarray(full, dtype=float)[None])
    return Transform3D(R[0], t[0])


def _params_from(base_T_dock: Transform3D) -> np.ndarray:
    """(x, y, heave, roll, pitch, yaw) of :func:`_base_T_dock` for a full ``B_T_D``: R = Rx(-roll) Ry(-pitch) Rz(yaw)."""
    R, t = base_T_dock.R, base_T_dock.t
    a = math.atan2(-R[1, 2], R[2, 2])
    b = math.asin(max(-1.0, min(1.0, R[0, 2])))
    c = math.atan2(-R[0, 1], R[0, 0])
    A_inv = _base_T_dock(np.array([[0.0, 0.0, 0.0, -a, -b, 0.0]]))[0][0]  # Rx(a) Ry(b)
    v = A_inv.T @ t
    return np.array([v[0], v[1], -v[2], -a, -b, c])


def _jacobian(camera, opt_T_base, p, pts_d, px, eps):
    """Residuals (2N,) at ``p`` and their forward-difference Jacobian (2N, 6), in one projection call."""
    ps = np.tile(p, (7, 1))
    ps[1:] += np.diag(eps)
    B_R_D, B_t_D = _base_T_dock(ps)
    R = np.einsum("ij,njk->nik", opt_T_base.R, B_R_D)                         # O_R_D per hypothesis
    t = B_t_D @ opt_T_base.R.T + opt_T_base.t                                 # O_t_D
    cam_pts = np.einsum("nik,mk->nmi", R, pts_d) + t[:, None, :]
    uv = camera.project(cam_pts.reshape(-1, 3)).reshape(7, len(pts_d), 2) - px
    r0 = uv[0].ravel()
    J = ((uv[1:].reshape(6, -1) - r0) / eps[:, None]).T
    return r0, J


def _shadowed(px: np.ndarray, w: np.ndarray, use: np.ndarray) -> np.ndarray:
    """(K,) True for a detection within :data:`_SAME_PX` of a stronger one: one spot in the image is one keypoint.

    The network sometimes puts two of the dock's corners on the same spot (the corner it sees,
    and one it cannot see, guessed there); PnP would then fit both. The weaker one is dropped.
    """
    idx = np.nonzero(use)[0]
    out = np.zeros(len(w), bool)
    if len(idx) < 2:
        return out
    d = np.hypot(*(px[idx, None, :] - px[None, idx, :]).transpose(2, 0, 1))
    close = (d < _SAME_PX) & ~np.eye(len(idx), dtype=bool)
    order = np.argsort(-w[idx], kind="stable")
    kept = np.zeros(len(idx), bool)
    for a in order:
        if not (close[a] & kept).any():
            kept[a] = True
    out[idx[~kept]] = True
    return out


def solve_dock_pose(camera: FisheyeCamera, base_T_optical: Transform3D, points_dock: np.ndarray,
                    pixels: np.ndarray, weights: np.ndarray, min_pixel_sigma: float = 0.7,
                    cov_scale: float = 1.0, iterations: int = 8) -> Optional[PnpResult]:
    """``B_T_D`` from keypoints; None when fewer than :data:`MIN_KEYPOINTS` are usable or PnP fails.

    :param camera: the full-resolution camera (its own calibration).
    :param base_T_optical: the camera's optical frame in base_link.
    :param points_dock: (K, 3) keypoints in D [m].
    :param pixels: (K, 2) detected positions [px] (any value where ``weights`` is 0).
    :param weights: (K,) >= 0; 0 = not detected.
    """
    w = np.asarray(weights, dtype=float)
    px = np.asarray(pixels, dtype=float)
    pts = np.asarray(points_dock, dtype=float)
    use = (w > 0) & np.all(np.isfinite(px), axis=1)
    use &= ~_shadowed(px, w, use)
    if use.sum() < MIN_KEYPOINTS:
        return None
    rays = camera.unproject(px[use])
    front = rays[:, 2] > math.cos(math.radians(80.0))
    idx = np.nonzero(use)[0][front]
    if len(idx) < MIN_KEYPOINTS:
        return None
    norm = rays[front][:, :2] / rays[front][:, 2:3]
    # RANSAC's threshold is on the normalised plane, where a pixel at angle theta from the axis
    # weighs 1 / (f cos^2 theta): scale 3 px by the detections' median angle.
    cos2 = float(np.median(rays[front][:, 2])) ** 2
    ok, rvec, tvec, inl = cv2.solvePnPRansac(pts[idx].astype(np.float64), norm.astype(np.float64), np.eye(3), None,
                                             iterationsCount=100, reprojectionError=3.0 / (camera.fx * cos2),
                                             confidence=0.995, flags=cv2.SOLVEPNP_EPNP)
    if not ok or inl is None or len(inl) < 4:
        # A nearly degenerate view (the dock edge-on far away): the global SQPnP on every point.
        ok, rvec, tvec = cv2.solvePnP(pts[idx].astype(np.float64), norm.astype(np.float64), np.eye(3), None,
                                      flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            return None
    R_od, _ = cv2.Rodrigues(rvec)
    opt_T_dock = Transform3D(R_od, tvec.ravel())
    p = _params_from(base_T_optical.compose(opt_T_dock))
    if not np.all(np.isfinite(p)) or np.hypot(p[0], p[1]) > 100.0:
        return None
    opt_T_base = base_T_optical.inverse()
    prior_w = np.where(np.isfinite(_PRIOR_SIGMA), 1.0 / np.square(np.where(np.isfinite(_PRIOR_SIGMA),
                                                                            _PRIOR_SIGMA, 1.0)), 0.0)
    eps = np.array([1e-4, 1e-4, 1e-4, 1e-5, 1e-5, 1e-5])
    cand = np.nonzero(use)[0]
    # Start from the detections the initial pose explains (every detection, behind-the-lens ones too).
    r_all, _ = _jacobian(camera, opt_T_base, p, pts[cand], px[cand], eps)
    e_all = np.hypot(*r_all.reshape(-1, 2).T)
    sel = cand[e_all < _INLIER_PX * 3.0]
    if len(sel) < MIN_KEYPOINTS:
        return None
    for _ in range(3):  # refine on the inliers, re-admit the detections within the inlier bound, repeat
        p, r0, J, hub = _refine(camera, opt_T_base, p, pts[sel], px[sel], w[sel], prior_w, eps, iterations)
        if p is None:
            return None
        r_all, _ = _jacobian(camera, opt_T_base, p, pts[cand], px[cand], eps)
        new = cand[np.hypot(*r_all.reshape(-1, 2).T) < _INLIER_PX]
        if len(new) < MIN_KEYPOINTS:
            return None
        if np.array_equal(new, sel):
            break
        sel = new
    else:
        p, r0, J, hub = _refine(camera, opt_T_base, p, pts[sel], px[sel], w[sel], prior_w, eps, iterations)
        if p is None:
            return None
    inliers = np.zeros(len(w), bool)
    inliers[sel] = True
    sw = w[sel]
    err = np.hypot(*r0.reshape(-1, 2).T)
    W = hub * np.repeat(sw, 2)
    dof = max(1, len(r0) - 6)
    rms = float(math.sqrt(np.sum(W * r0 ** 2) / max(np.sum(W), 1e-9) * len(r0) / dof))
    s2 = max(rms, min_pixel_sigma) ** 2
    H = J.T @ (J * W[:, None]) + np.diag(prior_w) * s2
    try:
        C = np.linalg.inv(H) * s2 * float(cov_scale)
    except np.linalg.LinAlgError:
        return None
    keep = [0, 1, 5]
    cov = C[np.ix_(keep, keep)]
    cov = 0.5 * (cov + cov.T)
    yaw = math.atan2(math.sin(p[5]), math.cos(p[5]))
    if not (np.all(np.isfinite(cov)) and np.all(np.isfinite(p))):
        return None
    return PnpResult(np.array([p[0], p[1], yaw]), cov, inliers, float(math.sqrt(np.mean(err ** 2))), p)


def _refine(camera, opt_T_base, p, P, X, sw, prior_w, eps, iterations):
    """Gauss-Newton with Huber weights from ``p``: (p, residuals, Jacobian, Huber weights), p None on failure."""
    r0, J = _jacobian(camera, opt_T_base, p, P, X, eps)
    hub = np.ones(len(r0))
    for _ in range(iterations):
        if not (np.all(np.isfinite(r0)) and np.all(np.isfinite(J))):
            return None, None, None, None
        a = np.abs(r0)
        hub = np.where(a <= _HUBER_PX, 1.0, _HUBER_PX / np.maximum(a, 1e-12))
        W = hub * np.repeat(sw, 2)
        H = J.T @ (J * W[:, None]) + np.diag(prior_w)
        g = J.T @ (W * r0) + prior_w * (p - np.array([0, 0, 0, 0, 0, p[5]]))
        try:
            step = np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            return None, None, None, None
        p = p - step
        r0, J = _jacobian(camera, opt_T_base, p, P, X, eps)
        if np.max(np.abs(step[:3])) < 1e-4 and np.max(np.abs(step[3:])) < 1e-5:
            break
    if not (np.all(np.isfinite(r0)) and np.all(np.isfinite(J))):
        return None, None, None, None
    return p, r0, J, hub
