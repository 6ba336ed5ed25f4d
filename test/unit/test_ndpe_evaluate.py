"""NDPE evaluation: per-sample errors, summary JSON / Markdown, the paper's figures, data efficiency."""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest
from test_ndpe_synth import TINY, write_synthetic_scene

from usv_docking.ndpe import evaluate as ev
from usv_docking.ndpe import train as tr
from usv_docking.ndpe.train import Record

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("ndpe_eval")
    train_dir, held = str(root / "train"), str(root / "held")
    write_synthetic_scene(os.path.join(train_dir, "scene_000"), 32, height=48, width=56, seed=0)
    write_synthetic_scene(os.path.join(held, "scene_000"), 12, height=48, width=56, seed=7)
    out = str(root / "run")
    args = [
        train_dir,
        "--out",
        out,
        "--epochs",
        "2",
        "--lr",
        "0.01",
        "--batch-size",
        "8",
        "--cache-dir",
        str(root / "cache"),
        "--quiet",
        "--device",
        "cpu",
    ]
    assert tr.main(args + TINY) == 0
    return {"train": train_dir, "held": held, "ckpt": os.path.join(out, "best.pt"), "root": root}


def test_cli_writes_figures_table_and_summary(trained, tmp_path, capsys):
    out = str(tmp_path / "eval")
    assert ev.main(["--checkpoint", trained["ckpt"], "--data", trained["held"], "--out", out, "--quiet"]) == 0
    assert "pos RMSE" in capsys.readouterr().out
    files = set(os.listdir(out))
    assert {"per_sample.csv", "summary.json", "summary.md", "error_vs_distance.png", "error_vs_speed.png"} <= files
    for f in ("error_vs_distance.png", "error_vs_speed.png"):
        assert open(os.path.join(out, f), "rb").read(8) == PNG
    s = json.load(open(os.path.join(out, "summary.json")))
    assert s["n"] == 12 and s["overall"]["n"] == 12 and not s["same_data_as_training"]
    assert set(s["bands"]) == {"0-5m", "5-10m", ">10m"} and sum(b["n"] for b in s["bands"].values()) == 12
    for key in ("vs_distance", "vs_speed"):
        assert set(s[key]["mse_norm"]) == {"slope", "intercept", "r", "n"}
    assert s["uncertainty"]["coverage_95"] >= 0.0 and s["mc_samples"] == 16
    with open(os.path.join(out, "per_sample.csv")) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 12 and {"pos_err_m", "yaw_err_deg", "mse_norm", "distance_m", "speed_mps", "std_x_m"} <= set(
        rows[0]
    )
    md = open(os.path.join(out, "summary.md")).read()
    assert "| 0-5m |" in md and "slope" in md


def test_metrics_by_hand():
    from usv_docking.ndpe.checkpoint import LabelStats

    recs = [Record("a", (1.0, 0.0, 3.1), "k0", "g0", speed=0.1), Record("b", (6.0, 0.0, 0.0), "k1", "g1", speed=0.5)]
    pred = np.array([[1.3, 0.4, -3.1], [6.0, 0.0, 0.1]])  # first yaw error wraps: 0.083 rad, not 6.2
    cov = np.tile(np.eye(3) * 0.01, (2, 1, 1))
    t = ev.per_sample(recs, pred, cov, LabelStats((0.0, 0.0, 0.0), (2.0, 1.0, 0.5)))
    assert np.allclose(t["pos_err_m"], [0.5, 0.0])
    assert np.allclose(t["yaw_err_deg"], np.degrees([2 * np.pi - 6.2, 0.1]))
    e = np.array([0.3 / 2.0, 0.4 / 1.0, (2 * np.pi - 6.2) / 0.5])
    assert t["mse_norm"][0] == pytest.approx(np.mean(e**2))
    s = ev.summarize(t)
    assert s["bands"]["0-5m"]["n"] == 1 and s["bands"]["5-10m"]["n"] == 1
    assert s["overall"]["pos_rmse_m"] == pytest.approx(np.sqrt(0.125))
    assert s["vs_speed"]["pos_err_m"]["slope"] == pytest.approx(-0.5 / 0.4)
    assert ev.regression(np.ones(3), np.arange(3.0)) is None  # x does not vary: no slope


def test_data_efficiency_with_and_without_augmentation(trained, tmp_path):
    pool, _ = tr.records_from_dataset_dirs([trained["train"]])
    held, _ = tr.records_from_dataset_dirs([trained["held"]])
    # "augmented" copies: the same pixels inverted, grouped with their original
    rs = np.random.RandomState(0)
    aug = []
    for r in pool:
        img = __import__("cv2").imread(r.image, -1)
        aug.append(
            Record(255 - img if rs.rand() < 0.5 else img, r.label, "aug/" + r.key, r.group, r.speed, r.distance, True)
        )
    cfg = tr.TrainConfig(
        backbone="resnet_lite",
        arch_kwargs={"widths": [8, 8, 16, 16, 32], "hidden": 32, "pool": 2},
        epochs=2,
        lr=0.01,
        batch_size=8,
        image_size=32,
        device="cpu",
        progress=False,
        mc_samples=0,
    )
    res = ev.data_efficiency(
        pool,
        held,
        str(tmp_path),
        sizes=(10, 20, 500),
        augmented=aug,
        config=cfg,
        cache_dir=str(tmp_path / "cache"),
        progress=False,
    )
    assert res["skipped_sizes"] == [500]
    got = {(r["size"], r["augmented"]): r for r in res["runs"]}
    assert set(got) == {(10, False), (10, True), (20, False), (20, True)}
    assert got[(10, True)]["n_train_rows"] + got[(10, True)]["n_val_rows"] == 20  # 10 originals + their 10 copies
    assert got[(20, False)]["n_train_rows"] + got[(20, False)]["n_val_rows"] == 20
    for r in res["runs"]:
        assert np.isfinite(r["heldout_pos_rmse_m"]) and np.isfinite(r["val_loss"])
    for f in ("data_efficiency.json", "data_efficiency.csv"):
        assert os.path.isfile(str(tmp_path / f))
    assert open(str(tmp_path / "data_efficiency.png"), "rb").read(8) == PNG


def test_eval_cli_errors(tmp_path, capsys):
    assert ev.main(["--data", str(tmp_path / "none"), "--checkpoint", "x.pt", "--quiet"]) == 2
    assert "ndpe_eval: error:" in capsys.readouterr().err
