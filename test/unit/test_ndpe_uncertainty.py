"""MC-dropout uncertainty: moments in label units, yaw wrapping, positive definiteness, calibration, OOD."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from test_ndpe_synth import synthetic_arrays

from usv_docking.ndpe.checkpoint import LabelStats
from usv_docking.ndpe.infer import Estimator
from usv_docking.ndpe.model import build_model
from usv_docking.ndpe.preprocess import PreprocessParams
from usv_docking.ndpe.train import TrainConfig, fit
from usv_docking.ndpe.uncertainty import calibrate_cov_scale, mc_moments, wrap_angles


def test_moments_are_denormalised_sample_moments():
    rs = np.random.RandomState(0)
    det = rs.normal(size=(2, 3))
    samples = det[None] + rs.normal(scale=[0.1, 0.2, 0.05], size=(500, 2, 3))
    mean, std = np.array([3.0, 0.0, 0.0]), np.array([2.0, 1.0, 0.5])
    pred, cov = mc_moments(det, samples, mean, std, cov_scale=1.0, min_var=(0, 0, 0))
    assert np.allclose(pred, det * std + mean)
    for b in range(2):
        ref = np.cov((samples[:, b] * std).T)  # de-normalised sample covariance [m^2, rad^2]
        assert np.allclose(cov[b], ref)
    assert cov[0, 0, 0] == pytest.approx((0.1 * 2.0) ** 2, rel=0.2)
    _, cov2 = mc_moments(det, samples, mean, std, cov_scale=4.0, min_var=(1e-6, 1e-6, 1e-6))
    assert np.allclose(cov2, 4 * cov + np.diag([1e-6] * 3))


def test_yaw_spread_is_wrapped_about_the_estimate():
    # The dock seen from behind: samples straddle +-pi; the spread is 0.02 rad, not ~pi.
    det = np.array([[0.0, 0.0, math.pi - 0.01]])
    samples = np.array([[[0.0, 0.0, math.pi - 0.02]], [[0.0, 0.0, -math.pi + 0.02]], [[0.0, 0.0, math.pi - 0.01]]])
    pred, cov = mc_moments(det, samples, (0, 0, 0), (1, 1, 1))
    assert math.sqrt(cov[0, 2, 2]) < 0.05
    assert -math.pi < pred[0, 2] <= math.pi
    assert np.allclose(wrap_angles(np.array([math.pi, -math.pi, 3 * math.pi, 0.5])), [math.pi, math.pi, math.pi, 0.5])


def test_calibration_scale_matches_the_errors():
    rs = np.random.RandomState(1)
    cov = np.tile(np.diag([0.01, 0.01, 0.001]), (4000, 1, 1))
    errors = rs.normal(size=(4000, 3)) * np.sqrt([0.04, 0.04, 0.004])  # truly 4x the claimed variance
    assert calibrate_cov_scale(errors, cov) == pytest.approx(4.0, rel=0.1)
    assert calibrate_cov_scale(errors, cov, method="mean") == pytest.approx(4.0, rel=0.1)
    # 5 % gross errors (the dock out of view): the median scale still describes the typical
    # error, the mean is dragged up by the tail
    bad = errors.copy()
    bad[:200] *= 30.0
    assert calibrate_cov_scale(bad, cov) == pytest.approx(4.0, rel=0.15)
    assert calibrate_cov_scale(bad, cov, method="mean") > 40.0
    with pytest.raises(ValueError):
        calibrate_cov_scale(errors, cov, method="max")


def test_estimator_covariance_is_positive_definite_and_in_label_units():
    torch.manual_seed(0)
    model = build_model("resnet_lite", widths=[8, 8, 16, 16, 32], hidden=32, pool=2)
    state = {k: v.clone() for k, v in model.state_dict().items()}
    params = PreprocessParams(size=32)
    img = np.random.RandomState(0).randint(0, 255, (48, 56)).astype(np.uint8)
    outs = []
    for scale in (1.0, 10.0):
        m = build_model("resnet_lite", widths=[8, 8, 16, 16, 32], hidden=32, pool=2)
        m.load_state_dict(state)
        est = Estimator(
            m,
            LabelStats((1.0, 2.0, 0.0), (scale, scale, 0.5)),
            params,
            precision="fp32",
            jit=False,
            mc_samples=32,
            min_var=(0, 0, 0),
        )
        torch.manual_seed(5)  # the same dropout masks for both
        outs.append(est.predict(img))
    (x1, y1, _, c1, info), (x10, y10, _, c10, _) = outs
    assert c1.shape == (3, 3) and np.allclose(c1, c1.T) and np.all(np.linalg.eigvalsh(c1) > 0)
    assert info["std"][0] == pytest.approx(math.sqrt(c1[0, 0]))
    assert (x10 - 1.0) == pytest.approx(10 * (x1 - 1.0), rel=1e-4) and (y10 - 2.0) == pytest.approx(
        10 * (y1 - 2.0), rel=1e-4
    )
    assert c10[:2, :2] == pytest.approx(100 * c1[:2, :2], rel=1e-4)  # m^2 scale with the square of the label std
    assert c10[2, 2] == pytest.approx(c1[2, 2], rel=1e-4)


@pytest.fixture(scope="module")
def trained():
    torch.set_num_threads(2)
    images, labels = synthetic_arrays(64, 32, seed=0)
    cfg = TrainConfig(
        backbone="resnet_lite",
        arch_kwargs={"widths": [16, 16, 32, 32, 64], "hidden": 64, "pool": 2, "dropout": 0.3},
        epochs=60,
        lr=1e-2,
        batch_size=16,
        seed=0,
        write_files=False,
        progress=False,
        mc_samples=16,
        device="cpu",
    )
    res = fit(images, labels, np.arange(48), np.arange(48, 64), cfg)
    return res


def test_uncertainty_grows_out_of_distribution(trained):
    est = Estimator(
        trained.model, trained.labels, PreprocessParams(size=32), precision="fp32", jit=False, mc_samples=32
    )
    ind, _ = synthetic_arrays(24, 32, seed=11)  # unseen, same kind
    rs = np.random.RandomState(3)
    ood = rs.randint(0, 256, (24, 32, 32)).astype(np.uint8)  # bright noise: no dock, nothing like training
    torch.manual_seed(0)
    _, c_in = est.predict_prepared(ind)
    _, c_out = est.predict_prepared(ood)
    std = np.asarray(trained.labels.std)
    # normalised trace: every label dimension weighs the same
    tr_in = np.mean([np.trace(c / np.outer(std, std)) for c in c_in])
    tr_out = np.mean([np.trace(c / np.outer(std, std)) for c in c_out])
    assert tr_out > 3.0 * tr_in, (tr_in, tr_out)  # measured 39x to 110x over six seeds
