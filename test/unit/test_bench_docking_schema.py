"""bench/bench_docking.py: its JSON (start sets side by side, time ratio, latency, --merge per set, the library
loop's section kept), assembled from fake trials: no ROS, no simulator."""

from __future__ import annotations

import importlib.util
import json
import os
import sys

import pytest

_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(_ROOT, "src"))

from usv_docking.loop.starts import start_set  # noqa: E402

#: seconds to dock per (method, seed); None: that trial fails.
TIMES = {"oracle": {100: 20.0, 101: 30.0, 102: None}, "ndpe": {100: 30.0, 101: 36.0, 102: 50.0},
         "open_loop": {100: None, 101: None, 102: None}}


@pytest.fixture()
def bench(tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location("bench_docking", os.path.join(_ROOT, "bench", "bench_docking.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.setattr(mod, "ROOT", str(tmp_path))
    runs = []

    def fake_run_set(a, name, starts, methods, ctx, out_json):
        runs.append((name, [s["seed"] for s in starts], list(methods)))
        out = {}
        for m in methods:
            per = []
            for s in starts:
                t = TIMES.get(m, {}).get(s["seed"], 40.0)
                per.append({"seed": s["seed"], "success": t is not None, "time_to_dock_s": t, "outcome": "docked",
                            "final_pos_err_m": 0.2, "final_yaw_err_deg": 1.0, "contacts_over_limit": 0,
                            "contacts_over_0p3_mps": 1 if s["seed"] == 101 else 0,
                            "contact_before_docked": s["seed"] == 101, "accepted_estimates": 10,
                            "rejected_estimates": 1, "latency_ms": [40.0 + s["seed"] % 100] * 10 + [300.0],
                            "latency_ms_p50": 41.0, "latency_ms_p99": 290.0, "path": [], "trace": [],
                            "events": [], "current": s["current"], "variation": s["variation"]})
            out[m] = {"summary": mod.summarise(per), "per_trial": per}
        return out

    monkeypatch.setattr(mod, "run_set", fake_run_set)
    mod.runs = runs
    return mod


def _read(tmp_path, name="t"):
    with open(tmp_path / "bench" / "results" / (name + ".json")) as f:
        return json.load(f)


def test_sets_side_by_side_with_time_ratio_latency_and_contacts(bench, tmp_path):
    out = tmp_path / "bench" / "results"
    out.mkdir(parents=True)
    (out / "t.json").write_text(json.dumps({"library_loop": {"starts": {"heldout": 200}}, "methods": {"old": {}}}))
    bench.main(["--sets", "dev,heldout", "--dev", "3", "--heldout", "2", "--methods", "ndpe,oracle", "--out", "t"])
    d = _read(tmp_path)
    assert d["library_loop"] == {"starts": {"heldout": 200}}  # bench-loop's section, kept
    assert "methods" not in d  # the layout before start sets is gone
    assert set(d["start_sets"]) == {"dev", "heldout"}
    dev = d["start_sets"]["dev"]
    assert dev["starts"] == json.loads(json.dumps(start_set("dev", 3)))
    assert d["start_sets"]["heldout"]["starts"] == json.loads(json.dumps(start_set("heldout", 2)))
    ndpe, oracle = dev["methods"]["ndpe"], dev["methods"]["oracle"]
    assert (ndpe["successes"], oracle["successes"]) == (3, 2)
    # Over the starts both docked (100, 101): median 33 s against 25 s.
    assert ndpe["time_to_dock_ratio_vs_oracle"] == pytest.approx(33.0 / 25.0)
    assert ndpe["time_ratio_starts"] == 2
    assert "time_to_dock_ratio_vs_oracle" not in oracle
    assert ndpe["contacts_over_0p3_mps"] == 1 and ndpe["trials_with_contact_before_docked"] == 1
    # Latency pooled over every sample of every trial: 30 samples at 40-42 ms, 3 at 300 ms.
    assert ndpe["latency_samples"] == 33
    assert ndpe["latency_ms_p50"] == pytest.approx(41.0) and ndpe["latency_ms_p99"] == pytest.approx(300.0)
    assert oracle["failed_seeds"] == [102]
    # The rows keep each trial's figures, not its samples or path.
    row = ndpe["per_trial"][0]
    assert "latency_ms" not in row and "path" not in row and row["latency_ms_p99"] == 290.0
    held = d["start_sets"]["heldout"]["methods"]["ndpe"]["per_trial"]
    assert all(r["variation"] and r["current"] for r in held)
    assert (out / "t_trajectories.png").is_file()


def test_merge_keeps_other_methods_and_sets_and_refuses_other_starts(bench, tmp_path):
    bench.main(["--sets", "dev", "--dev", "3", "--methods", "oracle", "--out", "t"])
    bench.main(["--sets", "heldout", "--heldout", "2", "--methods", "oracle", "--merge", "--out", "t"])
    d = _read(tmp_path)
    assert set(d["start_sets"]) == {"dev", "heldout"}  # dev kept from the first invocation
    bench.main(["--sets", "dev", "--dev", "3", "--methods", "ndpe", "--merge", "--out", "t"])
    d = _read(tmp_path)
    dev = d["start_sets"]["dev"]
    assert list(dev["methods"]) == ["ndpe", "oracle"] and dev["merged"] == ["oracle"]
    # The ratio is made against the oracle of the earlier invocation (same starts).
    assert dev["methods"]["ndpe"]["time_to_dock_ratio_vs_oracle"] == pytest.approx(33.0 / 25.0)
    assert set(d["start_sets"]) == {"dev", "heldout"}
    assert bench.runs[-1] == ("dev", [100, 101, 102], ["ndpe"])
    with pytest.raises(SystemExit, match="other dev starts"):
        bench.main(["--sets", "dev", "--dev", "4", "--methods", "ndpe", "--merge", "--out", "t"])
    # Without --merge a run stands alone (the library loop's section aside).
    bench.main(["--sets", "dev", "--dev", "3", "--methods", "ndpe", "--out", "t"])
    d = _read(tmp_path)
    assert set(d["start_sets"]) == {"dev"} and list(d["start_sets"]["dev"]["methods"]) == ["ndpe"]
    assert "time_to_dock_ratio_vs_oracle" not in d["start_sets"]["dev"]["methods"]["ndpe"]  # no oracle beside it


def test_unknown_set_is_refused_before_any_trial(bench):
    with pytest.raises(SystemExit, match="unknown start set 'held'"):
        bench.main(["--sets", "held", "--methods", "oracle", "--out", "t"])
    assert bench.runs == []
