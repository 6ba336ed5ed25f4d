"""Checkpoints round-trip; the Estimator refuses missing, corrupt and mismatched files with NdpeError."""

from __future__ import annotations

import os
import zipfile

import numpy as np
import pytest
import torch

from usv_docking.ndpe.checkpoint import (
    FORMAT,
    LabelStats,
    load_checkpoint,
    make_checkpoint,
    model_from_checkpoint,
    save_checkpoint,
)
from usv_docking.ndpe.infer import Estimator
from usv_docking.ndpe.model import build_model
from usv_docking.ndpe.preprocess import NdpeError, PreprocessError, PreprocessParams

KW = {"widths": [8, 8, 16, 16, 32], "hidden": 32, "pool": 2}
STATS = LabelStats((3.0, 0.5, 0.1), (2.0, 1.0, 0.3))
PARAMS = PreprocessParams(size=32)


def _ckpt(seed: int = 0, **over):
    torch.manual_seed(seed)
    model = build_model("resnet_lite", **KW)
    # A trained-looking network: non-trivial batch-norm statistics.
    model.train()
    with torch.no_grad():
        model(torch.randn(8, 1, 32, 32))
    model.eval()
    ck = make_checkpoint(
        model,
        "resnet_lite",
        KW,
        STATS,
        PARAMS,
        {"epochs": 1},
        {"fingerprint": "abc"},
        {"val_loss": 0.5},
        {"cov_scale": 2.0},
    )
    ck.update(over)
    return model, ck


@pytest.fixture()
def saved(tmp_path):
    model, ck = _ckpt()
    path = str(tmp_path / "m.pt")
    save_checkpoint(ck, path)
    return model, ck, path


def test_round_trip_gives_the_same_outputs(saved, tmp_path):
    model, ck, path = saved
    assert os.listdir(str(tmp_path)) == ["m.pt"]  # the atomic save left no temp file
    loaded = load_checkpoint(path)
    for k in (
        "format",
        "model_id",
        "arch",
        "labels",
        "preprocess",
        "uncertainty",
        "train_config",
        "dataset",
        "metrics",
        "software_version",
        "torch_version",
        "created",
    ):
        assert k in loaded, k
    assert (
        loaded["format"] == FORMAT
        and loaded["model_id"] == ck["model_id"]
        and loaded["model_id"].startswith("ndpe-resnet_lite-")
    )
    m2, stats, params = model_from_checkpoint(loaded, path)
    assert stats == STATS and params == PARAMS
    x = torch.randn(4, 1, 32, 32)
    with torch.inference_mode():
        assert torch.equal(model(x), m2(x))
    # ... and through the Estimator (fp32, eager and traced) in label units
    img = np.random.RandomState(0).randint(0, 255, (60, 70)).astype(np.uint8)
    e_eager = Estimator.load(path, precision="fp32", jit=False, mc_samples=0)
    e_jit = Estimator.load(path, precision="fp32", jit=True, mc_samples=0)
    with torch.inference_mode():
        ref = STATS.denormalize(model(torch.from_numpy(np.stack([_prep(img)]))).numpy())[0]
    for est in (e_eager, e_jit):
        x_, y_, yaw, cov, info = est.predict(img)
        assert np.allclose([x_, y_, yaw], ref, atol=1e-4)
        assert not cov.any() and info["model_id"] == ck["model_id"]
    assert e_jit.jit and e_eager.cov_scale == 2.0 and e_eager.arch == "resnet_lite"


def _prep(img):
    from usv_docking.ndpe.preprocess import preprocess

    return preprocess(img, PARAMS)


def test_model_id_is_the_weights(saved):
    _, ck, _ = saved
    assert _ckpt(0)[1]["model_id"] == ck["model_id"]
    assert _ckpt(1)[1]["model_id"] != ck["model_id"]


def test_missing_file(tmp_path):
    with pytest.raises(NdpeError, match="no such file"):
        Estimator.load(str(tmp_path / "absent.pt"))
    with pytest.raises(NdpeError, match="not a regular file"):
        Estimator.load(str(tmp_path))


def test_corrupt_and_truncated_files(saved, tmp_path):
    _, _, path = saved
    junk = tmp_path / "junk.pt"
    junk.write_bytes(os.urandom(4096))
    with pytest.raises(NdpeError, match="not a readable torch checkpoint"):
        Estimator.load(str(junk))
    data = open(path, "rb").read()
    cut = tmp_path / "cut.pt"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(NdpeError, match="not a readable torch checkpoint"):
        Estimator.load(str(cut))
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(NdpeError):
        Estimator.load(str(empty))


def _save(tmp_path, obj, name="x.pt"):
    p = str(tmp_path / name)
    torch.save(obj, p)
    return p


@pytest.mark.parametrize(
    "change, words",
    [
        (lambda ck: ck.pop("model_state"), "lacks model_state"),
        (lambda ck: ck.update(format="other/9"), "format"),
        (lambda ck: ck["arch"].update(name="resnet152"), "unknown architecture"),
        (lambda ck: ck["arch"].update(kwargs=dict(KW, widths=[8, 8, 16, 16, 64])), "wrong shape"),
        (lambda ck: ck["model_state"].pop("classifier.6.weight"), "missing classifier.6.weight"),
        (lambda ck: ck["model_state"].update(extra=torch.zeros(1)), "unexpected extra"),
        (lambda ck: ck.update(labels={"columns": ["x", "y", "z"], "mean": [0, 0, 0], "std": [1, 1, 1]}), "predicts"),
        (
            lambda ck: ck.update(
                labels={"columns": ["label_x", "label_y", "label_yaw"], "mean": [0, 0, 0], "std": [1, 0, 1]}
            ),
            "std > 0",
        ),
        (lambda ck: ck.update(preprocess=dict(PARAMS.to_dict(), size=-1)), "size"),
        (lambda ck: ck.update(preprocess=dict(PARAMS.to_dict(), flip=True)), "unknown preprocessing"),
    ],
)
def test_mismatched_checkpoints_are_refused(tmp_path, change, words):
    _, ck = _ckpt()
    change(ck)
    with pytest.raises(NdpeError, match=words):
        Estimator.load(_save(tmp_path, ck))


def test_a_bare_state_dict_is_not_a_checkpoint(tmp_path):
    model, _ = _ckpt()
    with pytest.raises(NdpeError, match="not a checkpoint dict|format"):
        Estimator.load(_save(tmp_path, model.state_dict()))


def test_estimator_rejects_bad_images_and_settings(saved):
    _, _, path = saved
    est = Estimator.load(path, precision="fp32")
    with pytest.raises(PreprocessError):
        est.predict(np.zeros((800, 848), np.float32))
    with pytest.raises(PreprocessError):
        est.predict(np.zeros((800, 848), np.uint8), encoding="16UC1")
    with pytest.raises(NdpeError, match="precision"):
        Estimator.load(path, precision="fp8")
    with pytest.raises(NdpeError, match="mc_samples"):
        Estimator.load(path, mc_samples=1)
    if not torch.cuda.is_available():
        with pytest.raises(NdpeError, match="CUDA"):
            Estimator.load(path, device="cuda")


def test_bf16_rollout_stays_close_to_fp32(saved):
    from usv_docking.ndpe.infer import cpu_has_native_bf16

    _, _, path = saved
    if not cpu_has_native_bf16():
        pytest.skip("no native bf16 on this CPU")
    img = np.random.RandomState(3).randint(0, 255, (60, 70)).astype(np.uint8)
    a = Estimator.load(path, precision="fp32", mc_samples=0).predict(img)
    b = Estimator.load(path, precision="bf16", mc_samples=0).predict(img)
    # within 5 % of a label standard deviation (bf16 keeps 8 mantissa bits)
    assert np.all(np.abs(np.subtract(a[:3], b[:3])) <= 0.05 * np.asarray(STATS.std))


# ---------------------------------------------------------------- crafted and damaged files (issue 21)


class _NotPlainData:
    """A class a weights-only load must refuse to unpickle."""


def _flip_first_weight(ck):
    w = ck["model_state"]["classifier.6.weight"]
    w.view(-1)[0] = w.view(-1)[0] + 0.5


@pytest.mark.parametrize(
    "change, words",
    [
        (lambda ck: ck["arch"]["kwargs"].update(hidden=-1), "hidden must be an integer in"),
        (lambda ck: ck["arch"]["kwargs"].update(hidden=10 ** 7), "hidden must be an integer in"),
        (lambda ck: ck["arch"]["kwargs"].update(hidden=32.0), "hidden must be an integer in"),
        (lambda ck: ck["arch"]["kwargs"].update(widths=[8, -8, 16, 16, 32]), "widths must be a list"),
        (lambda ck: ck["arch"]["kwargs"].update(widths="wide"), "widths must be a list"),
        (lambda ck: ck["arch"]["kwargs"].update(pool=0), "pool must be"),
        (lambda ck: ck["arch"]["kwargs"].update(blocks=10 ** 6), "blocks must be"),
        (lambda ck: ck["arch"]["kwargs"].update(dropout=float("nan")), "dropout must be"),
        (lambda ck: ck["arch"]["kwargs"].update(colour=True), "does not take argument"),
        (lambda ck: ck["arch"]["kwargs"].update(in_channels=3), "feeds 1"),
        (lambda ck: ck["arch"].update(name="vgg19", kwargs={"hidden": 16384}), "parameters, more than"),
        (lambda ck: ck["model_state"].update({"classifier.6.weight": [0.0] * 96}), "not tensors"),
        (lambda ck: ck["model_state"].update({7: torch.zeros(1)}), "non-text keys"),
        (lambda ck: ck["model_state"].update({"classifier.6.bias": torch.zeros(3, dtype=torch.complex64)}),
         "not dense float"),
        (lambda ck: ck.update(model_state=[1, 2]), "not a state_dict"),
        (lambda ck: ck["uncertainty"].update(samples="many"), "samples must be"),
        (lambda ck: ck["uncertainty"].update(samples=10 ** 9), "samples must be"),
        (lambda ck: ck["uncertainty"].update(samples=True), "samples must be"),
        (lambda ck: ck["uncertainty"].update(cov_scale=float("inf")), "cov_scale must be"),
        (lambda ck: ck["uncertainty"].update(min_var=[1e-6]), "min_var must be"),
        (lambda ck: ck["uncertainty"].update(method="ensemble"), "method"),
        (lambda ck: ck.update(uncertainty=[16]), "uncertainty must be a mapping"),
        (lambda ck: ck.update(preprocess=dict(PARAMS.to_dict(), size=4096)), "needs sides in"),
        (lambda ck: ck.update(preprocess=dict(PARAMS.to_dict(), size=10 ** 9)), "size"),
        (lambda ck: ck.update(preprocess=dict(PARAMS.to_dict(), std=1e-300)), "std must be"),
        (lambda ck: ck.update(labels=dict(STATS.to_dict(), std=[1e300, 1.0, 1.0])), "beyond"),
        (lambda ck: ck.update(int8=[1, 2]), "int8 calibration"),
        (lambda ck: ck.update(int8={"format": "usv_docking.ndpe.int8/1", "engine": "x86", "observers": [1]}),
         "observers"),
        (lambda ck: ck.update(model_id=12), "model_id"),
        (lambda ck: ck.update(model_id="ndpe-resnet_lite"), "model_id"),
        (_flip_first_weight, "do not match the sha256"),
        (lambda ck: ck["model_state"]["classifier.6.weight"].fill_(float("nan")), "NaN"),
    ],
)
def test_crafted_metadata_and_weights_are_one_ndpe_error(tmp_path, change, words):
    _, ck = _ckpt()
    change(ck)
    with pytest.raises(NdpeError, match=words):
        Estimator.load(_save(tmp_path, ck), jit=False)


def test_vgg_needs_an_input_its_pooling_leaves_something_of(tmp_path):
    ck = {"format": FORMAT, "model_id": "ndpe-vgg19-000000000000", "arch": {"name": "vgg19", "kwargs": {"hidden": 8}},
          "model_state": {"x": torch.zeros(1)}, "labels": STATS.to_dict(), "preprocess": {"size": 16}}
    with pytest.raises(NdpeError, match=r"vgg19 needs sides in \[32, 1024\]"):
        load_checkpoint(_save(tmp_path, ck))


def test_a_flipped_byte_in_the_file_fails_the_archive_crc(saved, tmp_path):
    _, _, path = saved
    data = bytearray(open(path, "rb").read())
    # A byte in the middle of the file is inside some tensor's data: torch alone would load it.
    data[len(data) // 2] ^= 0x10
    bad = tmp_path / "flipped.pt"
    bad.write_bytes(bytes(data))
    with pytest.raises(NdpeError, match="fails its CRC-32"):
        Estimator.load(str(bad))


def test_file_damage_is_named_not_torch_advice(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(np.random.default_rng(2).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(NdpeError, match="does not start as a zip archive") as e:
        Estimator.load(str(junk))
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(NdpeError, match="empty file"):
        Estimator.load(str(empty))
    unsafe = _save(tmp_path, {"format": FORMAT, "thing": _NotPlainData()}, "unsafe.pt")
    with pytest.raises(NdpeError, match="pickled metadata is not plain data") as e2:
        Estimator.load(unsafe)
    # A sound zip archive that torch.save did not write (members of random bytes).
    foreign = tmp_path / "foreign.pt"
    with zipfile.ZipFile(str(foreign), "w") as zf:
        zf.writestr("archive/data.pkl", np.random.default_rng(3).integers(0, 256, 300, dtype=np.uint8).tobytes())
    with pytest.raises(NdpeError, match="not a readable torch checkpoint") as e3:
        Estimator.load(str(foreign))
    for err in (e, e2, e3):
        text = str(err.value)
        assert "file an issue" not in text and "weights_only" not in text and "PyTorch" not in text, text


def test_a_model_that_fails_its_warmup_is_an_ndpe_error(saved, monkeypatch):
    _, _, path = saved

    def broken(self, n=2):
        raise RuntimeError("Output size is too small")

    monkeypatch.setattr(Estimator, "warmup", broken)
    with pytest.raises(NdpeError, match="fails on a 32x32 input: Output size is too small"):
        Estimator.load(path, jit=False)


def test_mc_samples_setting_is_bounded(saved):
    _, _, path = saved
    with pytest.raises(NdpeError, match="mc_samples"):
        Estimator.load(path, jit=False, mc_samples=10 ** 6)


MODELS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "models")


@pytest.mark.parametrize("name", ["ndpe_regression.pt"])
def test_the_shipped_regressor_passes_every_check(name):
    path = os.path.join(MODELS_DIR, name)
    if not os.path.isfile(path):
        pytest.skip("no models/%s in this checkout" % name)
    ck = load_checkpoint(path)  # archive CRCs, bounds, fit, finite weights, sha256 in model_id
    assert ck["format"] == FORMAT and ck["model_id"].startswith("ndpe-")


def test_any_checkpoint_whose_weights_have_non_text_names_is_refused_by_the_reader(tmp_path):
    # Found by the checkpoint fuzz target: a keypoint checkpoint with an int key in model_state raised a
    # TypeError from the hash (sorted names). The reader both formats share refuses it.
    from usv_docking.ndpe.checkpoint import read_checkpoint_file

    ck = {"format": "usv_docking.ndpe_keypoints/1", "model_state": {"heat.weight": torch.zeros(2), 7: torch.zeros(1)}}
    with pytest.raises(NdpeError, match="non-text keys"):
        read_checkpoint_file(_save(tmp_path, ck))
