"""NDPE training: overfits a tiny set, the CLI writes its files, the cache, resume, the split by source."""

from __future__ import annotations

import csv
import os

import numpy as np
import pytest
import torch
from test_ndpe_synth import TINY, synthetic_arrays, write_synthetic_scene

from usv_docking.ndpe import train as tr
from usv_docking.ndpe.checkpoint import load_checkpoint
from usv_docking.ndpe.preprocess import NdpeError, PreprocessParams
from usv_docking.ndpe.train import Record, TrainConfig, fit, records_from_csv, records_from_dataset_dirs, split_indices


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("ndpe_data") / "train"
    write_synthetic_scene(str(root / "scene_000"), 24, height=60, width=70, seed=0)
    write_synthetic_scene(str(root / "scene_001"), 16, height=60, width=70, seed=1)
    return str(root)


def test_overfits_sixteen_images():
    torch.set_num_threads(2)
    images, labels = synthetic_arrays(16, 32, seed=0)
    cfg = TrainConfig(
        backbone="resnet_lite",
        arch_kwargs={"widths": [16, 16, 32, 32, 64], "hidden": 64, "pool": 2, "dropout": 0.1},
        epochs=150,
        lr=1e-2,
        batch_size=8,
        seed=1,
        write_files=False,
        progress=False,
        mc_samples=0,
        device="cpu",
    )
    everything = np.arange(16)
    res = fit(images, labels, everything, everything, cfg)
    first = res.history[0]["val_loss"]
    assert res.best_val_loss < first / 10.0, (first, res.best_val_loss)
    assert res.history[-1]["train_loss"] < res.history[0]["train_loss"] / 5.0
    # the returned model is the best epoch's
    est_out = res.model(torch.from_numpy(((images.astype(np.float32) / 255 - 0.449) / 0.226)[:, None])).detach().numpy()
    mse = float(np.mean((est_out - res.labels.normalize(labels)) ** 2))
    assert mse == pytest.approx(res.best_val_loss, rel=1e-3)


def test_cli_writes_checkpoints_csv_and_figure(data_dir, tmp_path):
    out, cache = str(tmp_path / "run"), str(tmp_path / "cache")
    rc = tr.main(
        [
            data_dir,
            "--out",
            out,
            "--epochs",
            "3",
            "--lr",
            "0.01",
            "--batch-size",
            "8",
            "--cache-dir",
            cache,
            "--quiet",
            "--device",
            "cpu",
        ]
        + TINY
    )
    assert rc == 0
    assert sorted(os.listdir(out)) == ["best.pt", "last.pt", "loss.png", "losses.csv", "train_summary.json"]
    with open(os.path.join(out, "losses.csv")) as f:
        rows = list(csv.DictReader(f))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3]
    assert {"train_loss", "val_loss", "val_pos_rmse_m", "val_yaw_rmse_deg", "lr", "time_s"} <= set(rows[0])
    best = load_checkpoint(os.path.join(out, "best.pt"))
    assert "resume" not in best and best["arch"]["name"] == "resnet_lite"
    tc = best["train_config"]
    assert (tc["lr"], tc["momentum"], tc["batch_size"], tc["val_fraction"], tc["seed"]) == (0.01, 0.9, 8, 0.2, 0)
    assert best["dataset"]["n_records"] == 40 and best["dataset"]["n_train"] + best["dataset"]["n_val"] == 40
    assert len(best["dataset"]["fingerprint"]) == 64
    assert best["metrics"]["best_epoch"] in (1, 2, 3) and best["uncertainty"]["cov_scale"] > 0
    assert best["preprocess"]["size"] == 32
    assert open(os.path.join(out, "loss.png"), "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    assert len(os.listdir(cache)) == 1 and os.listdir(cache)[0].endswith("_32.npy")


def test_horizon_band_run_trains_caches_and_rolls_out(data_dir, tmp_path):
    from usv_docking.ndpe.infer import Estimator

    out, cache = str(tmp_path / "band"), str(tmp_path / "cache")
    args = [data_dir, "--out", out, "--epochs", "2", "--lr", "0.01", "--batch-size", "8", "--cache-dir", cache]
    args += ["--quiet", "--device", "cpu"] + TINY + ["--crop", "horizon_band", "--image-height", "16"]
    assert tr.main(args) == 0
    best = load_checkpoint(os.path.join(out, "best.pt"))
    assert best["preprocess"]["crop"] == "horizon_band" and best["preprocess"]["height"] == 16
    assert best["train_config"]["crop"] == "horizon_band"
    cached = np.load(os.path.join(cache, os.listdir(cache)[0]), mmap_mode="r")
    assert cached.shape == (40, 16, 32)
    est = Estimator.load(os.path.join(out, "best.pt"), device="cpu", mc_samples=4)
    e = est.predict(np.full((60, 70), 90, np.uint8))
    assert np.all(np.isfinite([e.x, e.y, e.yaw])) and e.cov.shape == (3, 3)
    with pytest.raises(NdpeError, match="preprocessing makes"):
        fit(np.zeros((4, 32, 32), np.uint8), np.zeros((4, 3)), [0, 1], [2, 3], TrainConfig(crop="horizon_band", image_size=32, image_height=16))


def test_recalibrate_rewrites_the_scale_on_the_runs_own_validation_split(data_dir, tmp_path, capsys):
    out, cache = str(tmp_path / "run"), str(tmp_path / "cache")
    args = [data_dir, "--out", out, "--epochs", "2", "--lr", "0.01", "--batch-size", "8", "--cache-dir", cache]
    assert tr.main(args + ["--quiet", "--device", "cpu"] + TINY) == 0
    best = os.path.join(out, "best.pt")
    ck = load_checkpoint(best)
    ck["uncertainty"]["cov_scale"] = 123.0  # as if calibrated by another rule
    from usv_docking.ndpe.checkpoint import save_checkpoint

    save_checkpoint(ck, best)
    assert tr.main(["--recalibrate", best, "--cache-dir", cache, "--quiet"]) == 0
    assert "cov_scale 123 ->" in capsys.readouterr().out
    again = load_checkpoint(best)
    assert again["uncertainty"]["calibration"] == "median" and again["uncertainty"]["cov_scale"] != 123.0
    assert again["metrics"]["calibration_n"] == again["dataset"]["n_val"] > 0
    assert again["model_id"] == ck["model_id"]
    with pytest.raises(SystemExit):
        tr.main(["--quiet"])  # neither DATA nor --recalibrate


def test_hflip_mirrors_image_and_label_together():
    from usv_docking.ndpe.train import mirror_batch

    x = torch.arange(2 * 3 * 4, dtype=torch.float32).reshape(2, 1, 3, 4)
    y = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    y_m = -y
    out, yo = mirror_batch(x, y, y_m, np.array([False, True]))
    assert torch.equal(out[0], x[0]) and torch.equal(out[1, 0, :, 0], x[1, 0, :, 3])
    assert np.array_equal(yo, [[1.0, 2.0, 3.0], [-4.0, -5.0, -6.0]])
    assert torch.equal(mirror_batch(x, y, y_m, np.array([False, False]))[0], x)
    # end to end: the flag trains and is recorded
    images, labels = synthetic_arrays(12, 32, seed=3)
    cfg = TrainConfig(backbone="resnet_lite", arch_kwargs={"widths": [8, 8, 16, 16, 32], "hidden": 32, "pool": 2},
                      epochs=2, lr=1e-3, batch_size=4, write_files=False, progress=False, mc_samples=0,
                      device="cpu", hflip=True, optimizer="adamw")
    res = fit(images, labels, np.arange(8), np.arange(8, 12), cfg)
    assert res.checkpoint["train_config"]["hflip"] is True and np.isfinite(res.best_val_loss)


def test_paper_defaults():
    cfg = tr.config_from_args(tr.build_parser().parse_args(["data/"]))
    assert (cfg.lr, cfg.momentum, cfg.batch_size, cfg.epochs, cfg.val_fraction, cfg.backbone, cfg.image_size) == (
        1e-3,
        0.9,
        32,
        100,
        0.2,
        "vgg19",
        224,
    )


def test_second_epoch_source_is_the_cache(data_dir, tmp_path, monkeypatch):
    records, _ = records_from_dataset_dirs([data_dir])
    params = PreprocessParams(size=32)
    fp = tr.dataset_fingerprint(records)
    a = tr.load_images(records, params, str(tmp_path), fp, progress=False)

    def no_decoding(*args, **kw):
        raise AssertionError("decoded an image although the cache exists")

    monkeypatch.setattr(tr, "_read_one", no_decoding)
    b = tr.load_images(records, params, str(tmp_path), fp, progress=False)
    assert isinstance(b, np.memmap) and np.array_equal(a, b) and b.shape == (40, 32, 32)
    # another preprocessing is another cache file
    with pytest.raises(AssertionError, match="decoded"):
        tr.load_images(records, PreprocessParams(size=16), str(tmp_path), fp, progress=False)


def test_resume_continues_the_run(data_dir, tmp_path):
    out, cache = str(tmp_path / "run"), str(tmp_path / "cache")
    base = [
        data_dir,
        "--out",
        out,
        "--lr",
        "0.01",
        "--batch-size",
        "8",
        "--cache-dir",
        cache,
        "--quiet",
        "--device",
        "cpu",
    ] + TINY
    assert tr.main(base + ["--epochs", "2"]) == 0
    last = load_checkpoint(os.path.join(out, "last.pt"))
    assert last["resume"]["epoch"] == 2 and "optimizer_state" in last["resume"] and "rng" in last["resume"]
    assert tr.main(base + ["--epochs", "4", "--resume", os.path.join(out, "last.pt")]) == 0
    with open(os.path.join(out, "losses.csv")) as f:
        rows = list(csv.DictReader(f))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3, 4]
    assert load_checkpoint(os.path.join(out, "last.pt"))["resume"]["epoch"] == 4
    # best.pt is not a resume point
    assert tr.main(base + ["--epochs", "5", "--resume", os.path.join(out, "best.pt")]) == 2


def test_bad_inputs_exit_with_one_message(tmp_path, capsys):
    assert tr.main([str(tmp_path / "none"), "--out", str(tmp_path / "o"), "--quiet"] + TINY) == 2
    assert "ndpe_train: error:" in capsys.readouterr().err
    with pytest.raises(NdpeError, match="val_fraction"):
        TrainConfig(val_fraction=1.0).validate()


def test_split_keeps_augmented_copies_with_their_original():
    recs = []
    for i in range(20):
        recs.append(Record("x", (1.0, 0.0, 0.0), "d/s/%d" % i, "s/%d" % i))
        recs.append(Record("x", (1.0, 0.0, 0.0), "a/s/%d" % i, "s/%d" % i, augmented=True))
    train_idx, val_idx = split_indices(len(recs), 0.2, 0, [r.group for r in recs])
    assert len(val_idx) == 8
    assert not {recs[i].group for i in train_idx} & {recs[i].group for i in val_idx}


def test_csv_fallback_reads_the_same_records(data_dir):
    a, _ = records_from_dataset_dirs([data_dir])
    b, issues = records_from_csv([data_dir])
    assert issues == [] and [r.key for r in a] == [r.key for r in b] and [r.group for r in a] == [r.group for r in b]
    assert np.allclose([r.label for r in a], [r.label for r in b])
    assert tr.dataset_fingerprint(a) == tr.dataset_fingerprint(b)


def test_optimizer_and_lr_schedule_options():
    cfg = TrainConfig(epochs=10, lr=0.01, optimizer="adamw", lr_schedule="cosine", warmup_epochs=2, momentum=0.8)
    cfg.validate()
    opt = tr.make_optimizer(cfg, [torch.nn.Parameter(torch.zeros(3))])
    assert isinstance(opt, torch.optim.AdamW) and opt.param_groups[0]["betas"][0] == 0.8
    f = [tr.lr_factor(cfg, e) for e in range(10)]
    assert f[0] == pytest.approx(1 / 3) and f[1] == pytest.approx(2 / 3)  # linear warm-up
    assert f[2] == pytest.approx(1.0)  # then cosine from the full lr ...
    assert all(a > b for a, b in zip(f[2:], f[3:])) and f[9] < 0.05  # ... falling towards 0
    paper = TrainConfig(epochs=10)
    assert isinstance(tr.make_optimizer(paper, [torch.nn.Parameter(torch.zeros(3))]), torch.optim.SGD)
    assert {tr.lr_factor(paper, e) for e in range(10)} == {1.0}  # the paper: constant
    for bad in (dict(optimizer="rmsprop"), dict(lr_schedule="step"), dict(warmup_epochs=10)):
        with pytest.raises(NdpeError):
            TrainConfig(epochs=10, **bad).validate()


def test_val_by_scene_keeps_whole_scenes_on_one_side():
    recs = [Record("x.png", (1.0, 0.0, 0.0), "d/scene_%03d/%06d" % (s, i), "scene_%03d/%06d" % (s, i))
            for s in range(10) for i in range(7)]
    by_scene = tr.split_groups(recs, TrainConfig(val_by_scene=True))
    tr_idx, va_idx = split_indices(len(recs), 0.2, 0, by_scene)
    scenes = lambda idx: {recs[i].group.split("/")[0] for i in idx}  # noqa: E731
    assert len(scenes(va_idx)) == 2 and not scenes(tr_idx) & scenes(va_idx)
    assert tr.split_groups(recs, TrainConfig())[3] == recs[3].group  # default: by source image
    assert tr.split_groups(recs, TrainConfig(group_by_source=False)) is None
    assert tr.config_from_args(tr.build_parser().parse_args(["d/", "--val-by-scene"])).val_by_scene
