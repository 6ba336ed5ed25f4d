"""int8 rollout: calibration, the quantised backbone, the Estimator's int8 precision, ndpe_quantize."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch
from test_ndpe_synth import write_synthetic_scene

from usv_docking.ndpe import quantize as q
from usv_docking.ndpe import quantize_cli as qcli
from usv_docking.ndpe.checkpoint import LabelStats, load_checkpoint, make_checkpoint, save_checkpoint
from usv_docking.ndpe.infer import Estimator, _Backbone
from usv_docking.ndpe.model import build_model
from usv_docking.ndpe.preprocess import NdpeError, PreprocessParams, crop_resize, normalize

KW = {"widths": [8, 8, 16, 16, 32], "hidden": 32, "pool": 2}
STATS = LabelStats((3.0, 0.5, 0.1), (2.0, 1.0, 0.3))
PARAMS = PreprocessParams(size=32)


def _images(n, seed=0):
    """Smooth images with a bright blob: not noise, so the activations have structure."""
    rs = np.random.RandomState(seed)
    yy, xx = np.mgrid[0:32, 0:32]
    out = []
    for _ in range(n):
        cy, cx, r = rs.uniform(6, 26), rs.uniform(6, 26), rs.uniform(3, 8)
        img = 60 + 2 * yy + 120 * np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * r * r))
        out.append(np.clip(img + rs.normal(0, 4, img.shape), 0, 255).astype(np.uint8))
    return out


def _model(seed=0, arch="resnet_lite", kw=KW):
    torch.manual_seed(seed)
    m = build_model(arch, **kw)
    m.train()
    with torch.no_grad():  # non-trivial batch-norm statistics, as after training
        m(normalize(torch.from_numpy(np.stack(_images(16, seed + 5))), PARAMS).unsqueeze(1))
    return m.eval()


@pytest.fixture()
def calibrated(tmp_path):
    model = _model()
    cal = q.calibrate(_Backbone(model), PARAMS, _images(24))
    ck = make_checkpoint(model, "resnet_lite", KW, STATS, PARAMS, {"epochs": 1}, {"fingerprint": "abc"},
                         {"val_loss": 0.5}, {"cov_scale": 2.0})
    plain = save_checkpoint(ck, str(tmp_path / "fp32.pt"))
    path = save_checkpoint(dict(ck, int8=cal), str(tmp_path / "int8.pt"))
    return model, cal, plain, path


def test_calibration_is_tensors_and_converts_close_to_fp32(calibrated):
    model, cal, _, _ = calibrated
    assert cal["format"] == q.INT8_FORMAT and cal["images"] == 24 and cal["engine"] in q.ENGINES
    assert cal["observers"] and all(isinstance(v, torch.Tensor) for v in cal["observers"].values())
    qb = q.quantized_backbone(_Backbone(model), PARAMS, cal)
    x = normalize(torch.from_numpy(np.stack(_images(8, seed=11))), PARAMS).unsqueeze(1)
    with torch.no_grad():
        ref, got = _Backbone(model)(x), qb(x)
    assert got.dtype == torch.float32 and got.shape == ref.shape
    rel = float((got - ref).norm() / ref.norm())
    assert rel < 0.1, rel
    # An int8 network is not the fp32 one: it rounds (a conversion that did nothing would be exact).
    assert rel > 1e-4
    assert any(".quantized." in type(m).__module__ for m in qb.modules())  # integer conv kernels


def test_the_checkpoint_loads_weights_only_and_auto_runs_int8(calibrated):
    _, _, plain, path = calibrated
    ck = load_checkpoint(path)  # weights_only=True inside
    assert ck["int8"]["images"] == 24
    auto = Estimator.load(path, mc_samples=0)
    assert auto.precision == "int8" and auto.int8_engine in q.ENGINES
    assert "observers" not in auto.checkpoint["int8"]  # metadata only
    fp32 = Estimator.load(path, precision="fp32", mc_samples=0)
    assert fp32.precision == "fp32"
    # A checkpoint without a calibration stays as it was.
    assert Estimator.load(plain, mc_samples=0).precision in ("fp32", "bf16")
    for img in _images(6, seed=21):
        a, b = fp32.predict(img), auto.predict(img)
        assert np.all(np.abs(np.subtract(a[:3], b[:3])) <= 0.1 * np.asarray(STATS.std)), (a[:3], b[:3])
    # With MC dropout the int8 backbone feeds the int8 head (the default): a covariance comes out.
    est = Estimator.load(path, mc_samples=8)
    assert est.head_precision == "int8"
    x, y, yaw, cov, info = est.predict(_images(1, seed=3)[0])
    assert np.all(np.isfinite([x, y, yaw])) and np.all(np.diag(cov) > 0)


def test_the_head_runs_in_int8_unless_the_calibration_says_fp32(calibrated, tmp_path):
    model, cal, plain, path = calibrated
    assert cal["head"] == "int8"
    engine = torch.backends.quantized.engine
    head = q.quantized_head(model.classifier)
    assert torch.backends.quantized.engine == engine  # the backbone's engine is left as it was
    assert [".quantized.dynamic." in type(m).__module__ for m in head if "Linear" in type(m).__name__] == [True] * 3
    assert [type(m) for m in model.classifier.modules() if isinstance(m, torch.nn.Linear)]  # the original stays fp32
    assert sum(isinstance(m, torch.nn.Dropout) for m in head.modules()) == 2  # MC dropout still has its layers
    f = _Backbone(model)(normalize(torch.from_numpy(np.stack(_images(8, seed=12))), PARAMS).unsqueeze(1)).detach()
    with torch.no_grad():
        ref, got = model.classifier(f), head(f)
    rel = float((got - ref).norm() / ref.norm())
    assert 1e-5 < rel < 0.05, rel  # int8 rounding, not a different network
    ck = load_checkpoint(plain)
    fp32_head = save_checkpoint(dict(ck, int8=dict(cal, head="fp32")), str(tmp_path / "fp32head.pt"))
    old = {k: v for k, v in cal.items() if k != "head"}  # a calibration from before heads were quantised
    older = save_checkpoint(dict(ck, int8=old), str(tmp_path / "old.pt"))
    for p in (fp32_head, older):
        est = Estimator.load(p, mc_samples=8)
        assert est.precision == "int8" and est.head_precision == "fp32"
        assert isinstance(est._head[0], torch.nn.Linear)
    ref_est, int8_est = Estimator.load(plain, precision="fp32", mc_samples=0), Estimator.load(path, mc_samples=0)
    for img in _images(6, seed=22):
        a, b = ref_est.predict(img), int8_est.predict(img)
        assert np.all(np.abs(np.subtract(a[:3], b[:3])) <= 0.1 * np.asarray(STATS.std)), (a[:3], b[:3])
    with pytest.raises(NdpeError, match="head"):
        Estimator.load(save_checkpoint(dict(ck, int8=dict(cal, head="int4")), str(tmp_path / "int4.pt")))
    with pytest.raises(NdpeError, match="head"):
        q.calibrate(_Backbone(model), PARAMS, _images(2), head="fp16")


def test_int8_refuses_what_it_cannot_run(calibrated, tmp_path):
    model, cal, plain, path = calibrated
    with pytest.raises(NdpeError, match="ndpe_quantize"):
        Estimator.load(plain, precision="int8")
    with pytest.raises(NdpeError, match="CPU only" if torch.cuda.is_available() else "CUDA"):
        Estimator.load(path, precision="int8", device="cuda")
    # A calibration taken on another architecture does not fit.
    other = _model(arch="mobilenet_lite", kw={"hidden": 32, "pool": 2})
    ck = load_checkpoint(plain)
    foreign = q.calibrate(_Backbone(other), PARAMS, _images(4))
    with pytest.raises(NdpeError, match="does not fit"):
        Estimator.load(save_checkpoint(dict(ck, int8=foreign), str(tmp_path / "foreign.pt")))
    with pytest.raises(NdpeError, match="format"):
        Estimator.load(save_checkpoint(dict(ck, int8=dict(cal, format="x/0")), str(tmp_path / "fmt.pt")))
    with pytest.raises(NdpeError, match="format"):  # not even a dict
        Estimator.load(save_checkpoint(dict(ck, int8="garbage"), str(tmp_path / "junk.pt")))
    with pytest.raises(NdpeError, match="calibration image"):
        q.calibrate(_Backbone(model), PARAMS, [np.zeros((10, 10), np.uint8)])
    with pytest.raises(NdpeError, match="at least one"):
        q.calibrate(_Backbone(model), PARAMS, [])
    with pytest.raises(NdpeError, match="engine"):
        q.available_engine("no_such_engine")


def test_cli_calibrates_on_a_dataset_and_compares_on_held_out(calibrated, tmp_path, capsys):
    _, _, plain, _ = calibrated
    data, held = str(tmp_path / "data"), str(tmp_path / "held")
    write_synthetic_scene(os.path.join(data, "scene_000"), 20, height=48, width=56, seed=0)
    write_synthetic_scene(os.path.join(held, "scene_000"), 8, height=48, width=56, seed=7)
    # A corrupt image file in the calibration set is reported and skipped, not fatal.
    scene = os.path.join(data, "scene_000")
    victim = sorted(f for f in os.listdir(os.path.join(scene, "images")))[0]
    with open(os.path.join(scene, "images", victim), "wb") as f:
        f.write(b"not a png")
    out = str(tmp_path / "q.pt")
    rc = qcli.main([plain, "--data", data, "--images", "20", "--out", out, "--eval", held])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "skipped" in cap.err
    assert "fp32 on 8 held-out pairs" in cap.out and "int8 on 8 held-out pairs" in cap.out
    ck = load_checkpoint(out)
    assert ck["int8"]["images"] == 19 and ck["int8"]["source"] == os.path.abspath(plain)
    assert Estimator.load(out, mc_samples=0).precision == "int8"
    # The image it calibrated on went through the one preprocessing: same crop as the node's.
    assert crop_resize(np.zeros((48, 56), np.uint8), PARAMS).shape == PARAMS.shape
    assert qcli.main([str(tmp_path / "absent.pt"), "--data", data, "--out", out]) == 2
    assert "no such file" in capsys.readouterr().err


def test_simulator_frames_calibrate_without_a_dataset(calibrated, tmp_path, capsys):
    frames = list(qcli.simulator_images(3, seed=5, per_scene=2))
    assert len(frames) == 3 and all(f.shape == (800, 848) and f.dtype == np.uint8 for f in frames)
    assert all(f.std() > 5 for f in frames)  # a scene, not a blank frame
    _, _, plain, _ = calibrated
    out = str(tmp_path / "sim.pt")
    assert qcli.main([plain, "--sim", "--images", "3", "--out", out]) == 0, capsys.readouterr().err
    ck = load_checkpoint(out)
    assert ck["int8"]["data"] == "simulator" and ck["int8"]["images"] == 3 and ck["int8"]["head"] == "int8"
    assert qcli.main([plain, "--sim", "--images", "2", "--head", "fp32", "--out", out]) == 0, capsys.readouterr().err
    assert load_checkpoint(out)["int8"]["head"] == "fp32"
    assert Estimator.load(out, mc_samples=0).head_precision == "fp32"
