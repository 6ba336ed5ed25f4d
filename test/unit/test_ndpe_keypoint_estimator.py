"""The keypoint estimator's checkpoint and rollout: validated, hash-checked, bad frames and lenses refused."""

from __future__ import annotations

import copy
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from usv_docking.dock_model import load_dock_model
from usv_docking.fisheye import FisheyeCamera
from usv_docking.ndpe.checkpoint import save_checkpoint
from usv_docking.ndpe.estimators import load_estimator
from usv_docking.ndpe.keypoint_estimator import KeypointEstimator, build_checkpoint
from usv_docking.ndpe.keypoint_model import KeypointNet
from usv_docking.ndpe.preprocess import NdpeError, PreprocessError

DOCK = load_dock_model()


@pytest.fixture(scope="module")
def ckpt():
    torch.manual_seed(0)
    return build_checkpoint(KeypointNet(len(DOCK.keypoints()), 8), DOCK)


@pytest.fixture(scope="module")
def path(ckpt, tmp_path_factory):
    return save_checkpoint(ckpt, str(tmp_path_factory.mktemp("kp") / "kp.pt"))


def _frame(seed=0):
    return np.random.default_rng(seed).integers(30, 220, (800, 848), dtype=np.uint8)


def test_round_trip_through_the_common_loader(path, ckpt):
    est = load_estimator(path, num_threads=1)
    assert isinstance(est, KeypointEstimator) and est.model_id == ckpt["model_id"]
    e = est.predict(_frame(), encoding="mono8")  # an untrained net on noise sees no dock
    assert e is None


@pytest.mark.parametrize("mutate, match", [
    (lambda c: c["model_state"].__setitem__("heat.bias", c["model_state"]["heat.bias"] + 1e-3), "hash"),
    (lambda c: c["model_state"]["heat.bias"].fill_(float("nan")), "NaN"),
    (lambda c: c["arch"].__setitem__("width", -3), "arch.width"),
    (lambda c: c["arch"].__setitem__("num_keypoints", [1, 2]), "arch.num_keypoints"),
    (lambda c: c["pnp"].__setitem__("cov_scale", "big"), "pnp.cov_scale"),
    (lambda c: c["input"].__setitem__("scale", 1e9), "input.scale"),
    (lambda c: c["mount"].__setitem__("R", [[2, 0, 0], [0, 1, 0], [0, 0, 1]]), "mount"),
    (lambda c: c["dock"].__setitem__("grid", ["#x#"]), "grid"),
    (lambda c: c.pop("camera"), "missing"),
])
def test_a_damaged_or_crafted_checkpoint_is_one_ndpe_error(ckpt, tmp_path, mutate, match):
    bad = copy.deepcopy(ckpt)
    mutate(bad)
    p = save_checkpoint(bad, str(tmp_path / "bad.pt"))
    with pytest.raises(NdpeError, match=match):
        load_estimator(p)


def test_random_bytes_are_an_ndpe_error(tmp_path):
    p = tmp_path / "junk.pt"
    p.write_bytes(np.random.default_rng(1).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(NdpeError, match="not a readable torch checkpoint"):
        load_estimator(str(p))


@pytest.mark.parametrize("image, encoding, match", [
    (np.zeros((800, 848), np.uint8), "mono8", "black"),
    (np.full((800, 848), 255, np.uint8), "mono8", "saturated"),
    (np.zeros((800, 848, 3), np.uint8), "bgr8", "encoding"),
    (np.zeros((400, 424), np.uint8), "mono8", "424x400"),
    (np.zeros((800, 848), np.float32), None, "uint8"),
])
def test_bad_frames_give_a_clear_error_not_an_estimate(path, image, encoding, match):
    est = load_estimator(path)
    with pytest.raises(PreprocessError, match=match):
        est.predict(image, encoding=encoding)


def _info(cam, model="equidistant"):
    return SimpleNamespace(width=cam.width, height=cam.height, distortion_model=model, D=list(cam.distortion),
                           K=[cam.fx, 0, cam.cx, 0, cam.fy, cam.cy, 0, 0, 1])


def test_the_cameras_own_calibration_is_used_and_a_foreign_one_refused(path):
    est = load_estimator(path)
    unit = FisheyeCamera(848, 800, 280.0, 281.0, 425.0, 401.0, (-0.01, 0.05, -0.05, 0.01), fov=math.radians(163))
    est.set_camera_info(_info(unit))
    assert est.camera.fx == 280.0 and est.camera.cy == 401.0
    with pytest.raises(NdpeError, match="disagrees"):
        est.set_camera_info(_info(FisheyeCamera.from_fov(848, 800, 173.0, 423.5, 399.5)))
    with pytest.raises(NdpeError, match="distortion_model"):
        est.set_camera_info(_info(unit, "plumb_bob"))
    with pytest.raises(NdpeError, match="640x480"):
        est.set_camera(FisheyeCamera(640, 480, 285.0, 285.0, 320.0, 240.0))
    assert est.camera.fx == 280.0  # a refused camera_info changes nothing


def _tables(n_near=200, n_far=60, seed=0):
    """Fits like the estimator's: good near answers with honest covariances, far ones with a shared error
    the residual covariance does not see, and a few absent-dock answers that only a strict rms gate drops."""
    rng = np.random.default_rng(seed)
    n = n_near + n_far + 10
    truth = np.zeros((n, 3))
    dist = np.r_[rng.uniform(1, 5, n_near), rng.uniform(9, 11, n_far), rng.uniform(2, 4, 10)]
    truth[:, 0] = dist
    visible = np.r_[np.ones(n_near + n_far, bool), np.zeros(10, bool)]
    sig = np.r_[0.01 * dist[:n_near], 0.1 * np.ones(n_far), 0.02 * np.ones(10)]
    err = np.r_[rng.normal(0, 1, n_near) * sig[:n_near], rng.normal(0, 1.5, n_far), np.zeros(10)]
    pose = truth.copy()
    pose[:, 1] += err
    cov = np.zeros((n, 3, 3))
    cov[:, 0, 0] = cov[:, 1, 1] = sig ** 2
    cov[:, 2, 2] = 1e-4
    rms = np.r_[rng.uniform(0.5, 1.5, n_near + n_far), 2.5 * np.ones(10)]
    t = {"index": np.arange(n), "n_det": np.full(n, 10), "n_in": np.full(n, 10), "rms": rms, "pose": pose, "cov": cov}
    return {0.4: t}, truth, visible


def test_gates_answer_the_most_with_none_confidently_wrong():
    from usv_docking.ndpe.keypoint_tuning import choose_gates
    tables, truth, visible = _tables()
    grid = {"score_threshold": (0.4,), "max_rms_px": (2.0, 3.0), "min_inlier_fraction": (0.0,),
            "min_keypoints": (5,), "max_range_m": (100.0,), "range_sigma_10m": (0.0, 1.0, 2.0),
            "range_yaw_10m_deg": (0.0,)}
    rows = []
    pnp, fig = choose_gates(tables, truth, visible, grid, table=rows)
    assert fig["dev_confident_wrong"] == 0
    assert pnp["max_rms_px"] == 2.0  # 3 px lets the absent-dock answers through
    # Without the range term the far answers (sigma 0.1 m, 1.5 m off) can only be covered by
    # scaling every covariance up, the near ones' too: the term is the sharper answer, and chosen.
    assert pnp["range_sigma_10m"] > 0 and fig["dev_answered"] == 260
    no_term = [r for r in rows if r[1] == 2.0 and r[5] == 0.0][0]
    chosen = [r for r in rows if r[1] == 2.0 and r[5] == pnp["range_sigma_10m"]][0]
    assert no_term[10] > 10 * pnp["cov_scale"] and no_term[15] > chosen[15]
    assert fig["dev_coverage_2sigma"] >= 0.95


def test_the_range_term_grows_with_distance_and_is_zero_when_off():
    from usv_docking.ndpe.keypoint_estimator import range_covariance
    assert np.allclose(range_covariance(10.0, 1.0, 10.0), np.diag([1.0, 1.0, math.radians(10.0) ** 2]))
    assert np.allclose(range_covariance(5.0, 1.0, 0.0)[0, 0], (1.0 * 0.125) ** 2)
    assert not range_covariance(8.0, 0.0, 0.0).any()


def test_gates_keep_the_accuracy_bars_on_dev_before_answering_more():
    from usv_docking.ndpe.keypoint_tuning import choose_gates
    tables, truth, visible = _tables()
    grid = {"score_threshold": (0.4,), "max_rms_px": (2.0,), "min_inlier_fraction": (0.0,),
            "min_keypoints": (5,), "max_range_m": (8.0, 100.0), "range_sigma_10m": (0.0, 2.0),
            "range_yaw_10m_deg": (0.0,)}
    pnp, fig = choose_gates(tables, truth, visible, grid)
    # The far answers (1.5 m off at 9-11 m) would break the 5-10 m RMSE bar: the range gate drops them.
    assert pnp["max_range_m"] == 8.0 and fig["dev_within_bars"] and fig["dev_answered"] == 200
    assert fig["dev_confident_wrong"] == 0


def test_gates_score_as_the_bench_does_and_refuse_a_fit_unsure_of_its_yaw():
    # Far answers whose base_link position is right but whose heading is 6 deg off: the boat's pose in
    # the dock frame is ~1 m off, which only the dock-frame scoring sees. Their fits say their yaw is
    # loose (sigma 2 deg); the yaw-sigma gate refuses them and the bars hold.
    from usv_docking.ndpe.keypoint_tuning import choose_gates
    from usv_docking.ndpe.scoring import frame_errors
    tables, truth, visible = _tables()
    t = tables[0.4]
    far = (truth[:, 0] > 8.5) & visible
    t["pose"][far, 1] = truth[far, 1] + 0.01
    t["pose"][far, 2] = truth[far, 2] + math.radians(6.0)
    t["cov"][far, 2, 2] = math.radians(2.0) ** 2
    t["cov"][~far, 2, 2] = math.radians(0.3) ** 2
    assert np.all(frame_errors(t["pose"][far], truth[far])["pos"] > 0.9)
    grid = {"score_threshold": (0.4,), "max_rms_px": (2.0,), "min_inlier_fraction": (0.0,),
            "min_keypoints": (5,), "max_range_m": (100.0,), "range_sigma_10m": (0.0, 2.0),
            "range_yaw_10m_deg": (0.0, 20.0)}
    _pnp, loose = choose_gates(tables, truth, visible, grid)
    assert not loose["dev_within_bars"] or loose["dev_answered"] == 200
    pnp, fig = choose_gates(tables, truth, visible, dict(grid, max_yaw_sigma_deg=(1.0, 180.0)))
    assert pnp["max_yaw_sigma_deg"] == 1.0 and fig["dev_within_bars"] and fig["dev_confident_wrong"] == 0
    assert fig["dev_answered"] == 200


def test_solve_refuses_a_loose_yaw_and_a_pose_that_does_not_explain_its_view(ckpt):
    from usv_docking.fisheye import CameraMount
    from usv_docking.geometry import Transform3D, quaternion_from_rpy
    est = KeypointEstimator(ckpt)
    mount = CameraMount(0.45, 0.0, 0.25)
    base_T_dock = Transform3D.from_quaternion((4.0, 0.3, 0.0), quaternion_from_rpy(0.0, 0.0, 0.1))
    opt_T_dock = mount.base_T_optical.inverse().compose(base_T_dock)
    pts = est.points @ opt_T_dock.R.T + opt_T_dock.t
    px = est.camera.project(pts)
    vis = est.dock.keypoint_visibility(est.camera, opt_T_dock, pts)
    score = np.where(vis, 0.9, 0.0)
    base = dict(est.pnp, min_keypoints=5)
    res = est.solve(px, score, base)
    assert res is not None and est.explained(res) == 1.0
    assert est.solve(px, score, dict(base, max_yaw_sigma_deg=1e-3)) is None
    # Drop every other keypoint it sees: the pose (still right) puts the dropped ones in view too.
    keep = np.nonzero(vis)[0][::2]
    few = np.zeros_like(score)
    few[keep] = 0.9
    res5 = est.solve(px, few, base)
    assert res5 is not None and est.explained(res5) == pytest.approx(len(keep) / vis.sum())
    assert len(keep) / vis.sum() < 0.75
    assert est.solve(px, few, dict(base, min_explained=0.75)) is None
