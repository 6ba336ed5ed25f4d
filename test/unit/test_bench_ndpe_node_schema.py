"""bench/bench_ndpe_node.py: the ``backbones`` / ``heldout`` sections of its JSON (pure assembly, no ROS, no torch)."""

from __future__ import annotations

import importlib.util
import json
import math
import os

import pytest

_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_ndpe_node", os.path.join(_ROOT, "bench", "bench_ndpe_node.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _summary(hz=25.0):
    return {
        "estimate_hz": hz,
        "wall_latency_p50_ms": 12.5,
        "wall_latency_p99_ms": 80.0,
        "hwm_mb": 400.0,
        "latency_p50_s": 0.015,
        "latency_p99_s": 0.09,
        "rss_mb": 390.0,
    }


def _block(n, pos, yaw):
    return {"n": n, "pos_rmse_m": pos, "pos_median_m": pos / 2, "yaw_rmse_deg": yaw, "yaw_median_deg": yaw / 2,
            "pos_mae_m": pos, "mse_norm": 0.1}


def _accuracy():
    return {
        "overall": _block(10, 1.0, 5.0),
        "bands": {"0-5m": _block(7, 0.5, 4.0), "5-10m": _block(3, 2.0, 8.0), ">10m": _block(0, math.nan, math.nan)},
        "n": 10,
        "model_id": "ndpe-resnet_lite-x",
        "arch": "resnet_lite",
        "precision": "fp32",
        "mc_samples": 16,
        "dataset_fingerprint": "abc",
        "same_data_as_training": False,
        "dataset_issues": 0,
    }


def _results():
    return {
        "resnet_lite": dict(_summary(30.0), model={"arch": "resnet_lite", "size": 224, "weights": "random init",
                                                   "model_id": "r"}, runs=[]),
        "shipped": dict(_summary(20.0), model={"arch": "resnet_lite", "size": 160, "weights": "models/ndpe.pt",
                                               "model_id": "s", "precision": "int8", "head_precision": "int8"},
                        runs=[]),
    }


REQUIRED = ("hz", "latency_ms_p50", "latency_ms_p99", "peak_rss_mb", "pos_rmse_m", "yaw_rmse_deg", "pos_median_m",
            "yaw_median_deg", "bands", "arch", "weights", "input", "accuracy")


def test_backbones_section_schema(bench):
    sec = bench.backbones_section(_results(), {"shipped": _accuracy()},
                                  {"shipped": {"size": 160, "crop": "center_square", "height": 0}})
    assert set(sec) == {"resnet_lite", "shipped"}
    for e in sec.values():
        for k in REQUIRED:
            assert k in e
    s = sec["shipped"]
    assert s["hz"] == 20.0 and s["latency_ms_p50"] == pytest.approx(15.0) and s["latency_ms_p99"] == pytest.approx(90.0)
    assert s["peak_rss_mb"] == 400.0
    assert s["input"] == "160x160 center_square" and s["weights"] == "models/ndpe.pt"
    assert s["pos_rmse_m"] == 1.0 and s["yaw_rmse_deg"] == 5.0 and s["pos_median_m"] == 0.5
    assert set(s["bands"]) == {"0-5m", "5-10m"}
    assert s["bands"]["0-5m"] == {"n": 7, "pos_rmse_m": 0.5, "pos_median_m": 0.25, "yaw_rmse_deg": 4.0,
                                  "yaw_median_deg": 2.0}
    assert s["bands"]["5-10m"]["n"] == 3
    assert s["accuracy"].startswith("measured")
    assert s["precision"] == "int8" and s["head_precision"] == "int8"
    r = sec["resnet_lite"]
    assert r["accuracy"] == bench.RANDOM_INIT_REASON
    assert r["pos_rmse_m"] is None and r["yaw_rmse_deg"] is None and r["bands"] is None
    assert r["input"] == "224x224 center_square"  # from the model's size when no preprocess dict is given
    json.dumps(sec, allow_nan=False)  # strict JSON: no NaN anywhere


def test_empty_band_and_nan_become_null(bench):
    acc = _accuracy()
    acc["bands"]["5-10m"] = _block(0, math.nan, math.nan)
    e = bench.backbone_entry(_summary(), {"arch": "a", "weights": "w", "size": 224}, acc)
    assert e["bands"]["5-10m"] == {"n": 0, "pos_rmse_m": None, "pos_median_m": None, "yaw_rmse_deg": None,
                                   "yaw_median_deg": None}
    e = bench.backbone_entry(dict(_summary(), hwm_mb=math.nan), {"arch": "a", "weights": "w"}, "not measured: x")
    assert e["peak_rss_mb"] is None and e["accuracy"] == "not measured: x" and e["input"] is None


def test_input_description(bench):
    assert bench.input_description({"size": 224, "crop": "center_square"}) == "224x224 center_square"
    assert bench.input_description({"size": 320, "crop": "horizon_band", "height": 160}) == "320x160 horizon_band"
    assert bench.input_description(None) is None


def test_heldout_section(bench):
    dirs = [os.path.join(_ROOT, "data", "sim_heldout"), "/elsewhere/set"]
    h = bench.heldout_section(dirs, {"shipped": _accuracy(), "vgg19": bench.RANDOM_INIT_REASON})
    assert h["dirs"] == [os.path.join("data", "sim_heldout"), "/elsewhere/set"]
    assert h["n"] == 10
    h = bench.heldout_section([], {"vgg19": bench.RANDOM_INIT_REASON}, "not measured: no held-out folder found")
    assert h == {"dirs": [], "n": None, "reason": "not measured: no held-out folder found"}


def test_measure_accuracy_without_heldout_does_not_fail(bench):
    models = [("vgg19", "/x/vgg19.pt", {"weights": "random init"}), ("shipped", "/x/ndpe.pt",
                                                                     {"weights": "models/ndpe.pt"})]
    acc, reason = bench.measure_accuracy(models, [], True, "fp32", 10.0)
    assert acc["vgg19"] == bench.RANDOM_INIT_REASON
    assert acc["shipped"] == reason and "no held-out folder" in reason
    acc, reason = bench.measure_accuracy(models, ["/some/dir"], False, "fp32", 10.0)
    assert "--no-accuracy" in acc["shipped"]


def test_backbone_entry_reports_every_feed(bench):
    head = dict(_summary(29.9), dropped_fraction=0.0, feed="replay")
    head["feeds"] = {"replay": dict(head), "render": dict(_summary(27.0)), "capacity": dict(_summary(55.0))}
    e = bench.backbone_entry(head, {"arch": "resnet_lite", "size": 224}, "reason")
    assert e["hz"] == 29.9 and e["feed"] == "replay" and e["dropped_fraction"] == 0.0
    assert e["hz_rendered_feed"] == 27.0 and e["capacity_hz"] == 55.0
    # A run with one feed only: the others are null, not missing.
    e = bench.backbone_entry(_summary(20.0), {"arch": "vgg19", "size": 224}, "reason")
    assert e["hz_rendered_feed"] is None and e["capacity_hz"] is None and e["feed"] == "render"


def test_feeds_are_what_sim_launch_takes(bench):
    assert set(bench.FEEDS) >= {"replay", "render", "capacity"}
    assert bench.DEFAULT_FEEDS.split(",")[0] == "replay"
    for replay, hz in bench.FEEDS.values():
        assert replay >= 0 and hz > 0


def test_machine_description_names_the_inference_relevant_flags():
    from usv_docking.hostinfo import INFERENCE_FLAGS, machine_description

    d = machine_description()
    assert {"cpu_model", "cpu_flags", "native_bf16", "cpus", "python"} <= set(d)
    assert isinstance(d["native_bf16"], bool) and set(d["cpu_flags"]) <= set(INFERENCE_FLAGS)
    assert json.loads(json.dumps(d)) == d
