"""Per-estimate uncertainty from Monte-Carlo dropout, in label units (m, rad).

Why MC dropout (and not a predicted log-variance head): the paper's network
already has Dropout in its three-layer head, so the uncertainty needs no change
to the model, the MSE loss or the training recipe (the default stays
paper-faithful), and it works for every checkpoint, VGG-19 included. It is also
cheap here: the dropout sits in the head only, so the backbone and the first
fully connected layer run once and only the small remaining layers run per
sample (:meth:`~usv_docking.ndpe.model.NDPENet.forward_head_mc`); 16 samples
cost well under a millisecond on the light backbone (``docs/ndpe.md``).

MC dropout is known to be over-confident, so training calibrates one scale
factor on the validation split (:func:`calibrate_cov_scale`: the mean squared
Mahalanobis distance of the validation errors is made equal to 3, its
expectation for a 3-D Gaussian) and stores it in the checkpoint.

numpy only; no torch.
"""

from __future__ import annotations

import math
from typing import Sequence, Tuple

import numpy as np

__all__ = ["wrap_angles", "mc_moments", "calibrate_cov_scale", "mahalanobis_sq", "YAW_INDEX", "DEFAULT_MIN_VAR"]

#: Index of yaw in the label vector (x, y, yaw).
YAW_INDEX = 2
#: Variance floor added to the diagonal [m^2, m^2, rad^2]: (1 mm)^2 and (0.06 deg)^2,
#: far below any real error, so the covariance is always positive definite.
DEFAULT_MIN_VAR = (1e-6, 1e-6, 1e-6)


def wrap_angles(a: np.ndarray) -> np.ndarray:
    """Angles [rad] wrapped into (-pi, pi] (the label convention), element-wise."""
    a = np.asarray(a, dtype=np.float64)
    return a - 2.0 * math.pi * np.ceil((a - math.pi) / (2.0 * math.pi))


def mc_moments(
    det_norm: np.ndarray,
    samples_norm: np.ndarray,
    label_mean: Sequence[float],
    label_std: Sequence[float],
    cov_scale: float = 1.0,
    min_var: Sequence[float] = DEFAULT_MIN_VAR,
    yaw_index: int = YAW_INDEX,
) -> Tuple[np.ndarray, np.ndarray]:
    """Estimate and covariance in label units from the deterministic pass and the MC samples.

    :param det_norm: (B, k) normalised deterministic output (dropout off): the estimate.
    :param samples_norm: (S, B, k) normalised outputs with dropout on, S >= 2.
    :param label_mean, label_std: the checkpoint's label statistics (k values, label units).
    :param cov_scale: calibration factor applied to the sample covariance.
    :param min_var: variance floor added to the diagonal (label units squared).
    :returns: ``(pred (B, k), cov (B, k, k))``: pred in [m, m, rad] with yaw in
        (-pi, pi]; cov in [m^2, m^2, rad^2] (cross terms m*rad), symmetric
        positive definite. Yaw deviations are wrapped about the estimate, so a
        dock seen at +-180 deg does not get a 2*pi spread.
    """
    mean = np.asarray(label_mean, dtype=np.float64)
    std = np.asarray(label_std, dtype=np.float64)
    det = np.asarray(det_norm, dtype=np.float64) * std + mean
    if yaw_index is not None and 0 <= yaw_index < det.shape[-1]:
        det[..., yaw_index] = wrap_angles(det[..., yaw_index])
    s = np.asarray(samples_norm, dtype=np.float64) * std + mean
    if s.ndim != 3 or s.shape[0] < 2:
        raise ValueError("need (S >= 2, B, k) MC samples, got shape %s" % (s.shape,))
    dev = s - det[None]
    if yaw_index is not None and 0 <= yaw_index < det.shape[-1]:
        dev[..., yaw_index] = wrap_angles(dev[..., yaw_index])
    dev = dev - dev.mean(axis=0, keepdims=True)
    cov = np.einsum("sbi,sbj->bij", dev, dev) / (s.shape[0] - 1)
    cov = cov * float(cov_scale) + np.diag(np.asarray(min_var, dtype=np.float64))[None]
    return det, 0.5 * (cov + np.swapaxes(cov, 1, 2))


def mahalanobis_sq(errors: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distance ``e^T C^-1 e`` per row: errors (N, k), cov (N, k, k)."""
    e = np.asarray(errors, dtype=np.float64)
    sol = np.linalg.solve(np.asarray(cov, dtype=np.float64), e[..., None])[..., 0]
    return np.einsum("ni,ni->n", e, sol)


#: Median of the chi-square distribution with k degrees of freedom (k = 1..3).
CHI2_MEDIAN = {1: 0.4549, 2: 1.3863, 3: 2.3660}


def calibrate_cov_scale(errors: np.ndarray, cov: np.ndarray, lo: float = 1e-2, hi: float = 1e4,
                        method: str = "median") -> float:
    """Scale ``s`` so that ``s * cov`` explains ``errors``, clipped to [lo, hi].

    ``method="median"`` (the default): the median squared Mahalanobis distance becomes the
    chi-square median, so the covariance describes the typical error and the gross errors
    stand out as outliers for the servo's chi-square and jump gates. ``"mean"``: mean(d^2) / k,
    which the tails dominate: with a network that is badly wrong on a few per cent of views
    (the dock out of sight) it inflated every sigma to 3 m and the uncertainty gate rejected
    every estimate.

    :param errors: (N, k) estimate minus truth in label units (yaw wrapped).
    :param cov: (N, k, k) uncalibrated covariances (the variance floor included).
    """
    if method not in ("median", "mean"):
        raise ValueError("calibration method must be 'median' or 'mean', got %r" % (method,))
    e = np.asarray(errors, dtype=np.float64)
    if e.ndim != 2 or e.shape[0] == 0:
        return 1.0
    d2 = mahalanobis_sq(e, cov)
    d2 = d2[np.isfinite(d2)]
    if d2.size == 0:
        return 1.0
    k = e.shape[1]
    if method == "median" and k in CHI2_MEDIAN:
        return float(np.clip(np.median(d2) / CHI2_MEDIAN[k], lo, hi))
    return float(np.clip(d2.mean() / k, lo, hi))
