"""The fuzz suite at smoke size: every target passes its bars, the CLI writes its JSON and fails on a broken bar."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from usv_docking.fuzz import TARGETS, Report, main, run_target

SRC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "src")


@pytest.fixture(scope="module")
def reports():
    return {name: run_target(name, "smoke", seed=0) for name in TARGETS}


@pytest.mark.parametrize("name", list(TARGETS))
def test_every_target_passes_its_bars_at_smoke_size(reports, name):
    r = reports[name]
    assert r.cases > 0 and r.bars, r.to_dict()
    assert r.failed_bars() == [], (r.failed_bars(), r.examples)
    assert r.seconds < 30.0


def test_the_targets_reach_what_they_are_meant_to(reports):
    o = {name: r.outcomes for name, r in reports.items()}
    assert o["decoder"]["accepted_never_sent"] == 0 and o["decoder"]["duplicates_dropped"] == 1500
    assert o["mcu_sim"]["watchdog_trips"] > 10 and o["mcu_sim"]["event_damaged"] > 100
    assert o["dataset"]["cases_with_damaged_images"] > 10 and o["dataset"]["check_exit_1"] > 10
    assert o["checkpoint"]["refused"] > 20 and o["checkpoint"]["loaded"] > 0
    assert o["filter"]["outcome_accepted"] > 100 and o["filter"]["outcome_not_finite"] > 50
    assert o["filter"]["phase_DOCKED"] > 0


def test_a_target_is_seeded(reports):
    again = run_target("mcu_sim", "smoke", seed=0)
    assert again.outcomes == reports["mcu_sim"].outcomes
    assert run_target("mcu_sim", "smoke", seed=1).outcomes != again.outcomes


def _broken(report: Report, size: str, seed: int) -> None:
    report.cases = 1
    report.count("exceptions")
    report.zero("exceptions")


def test_the_command_line_writes_json_and_exits_1_on_a_failing_bar(tmp_path, monkeypatch, capsys):
    out = str(tmp_path / "results" / "fuzz.json")
    assert main(["--smoke", "--targets", "decoder", "--output", out]) == 0
    doc = json.load(open(out))
    assert doc["pass"] and doc["size"] == "smoke" and doc["failures"] == [] and list(doc["targets"]) == ["decoder"]
    t = doc["targets"]["decoder"]
    assert set(t) >= {"cases", "outcomes", "seconds", "cpu_seconds", "bars", "pass"}
    assert all(b["pass"] and b["want"] for b in t["bars"])
    # --merge keeps what the file holds for the targets not run.
    assert main(["--smoke", "--targets", "mcu_sim", "--output", out, "--merge"]) == 0
    assert list(json.load(open(out))["targets"]) == ["decoder", "mcu_sim"]
    monkeypatch.setitem(TARGETS, "broken", "test_fuzz_smoke:_broken")
    assert main(["--smoke", "--targets", "broken", "--output", out, "--merge"]) == 1
    doc = json.load(open(out))
    assert not doc["pass"] and doc["failures"] == ["broken: exceptions = 1 (want == 0)"]
    assert list(doc["targets"]) == ["decoder", "mcu_sim", "broken"]
    assert "FAIL" in capsys.readouterr().out
    with pytest.raises(SystemExit):  # another size or seed is not merged
        main(["--smoke", "--seed", "3", "--targets", "decoder", "--output", out, "--merge"])


def test_nothing_on_the_boat_imports_the_fuzz_suite_and_it_imports_no_torch():
    pkg = os.path.join(SRC, "usv_docking")
    for dirpath, _, files in os.walk(pkg):
        if os.path.basename(dirpath) == "fuzz":
            continue
        for name in files:
            if name.endswith(".py"):
                with open(os.path.join(dirpath, name), encoding="utf-8") as f:
                    assert "usv_docking.fuzz" not in f.read(), os.path.join(dirpath, name)
    r = subprocess.run([sys.executable, "-c", "import sys, usv_docking.fuzz; print('torch' in sys.modules)"],
                       env=dict(os.environ, PYTHONPATH=SRC), stdout=subprocess.PIPE, text=True, timeout=60)
    assert r.stdout.strip() == "False"
