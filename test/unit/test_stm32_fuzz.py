"""The framing fuzzer: a seeded damaged stream and random bytes, small enough for a unit test (a few seconds)."""

from __future__ import annotations

import json

import pytest

from usv_docking.stm32.fuzz import failures, fuzz, main

pytestmark = pytest.mark.py38


def test_seeded_fuzz_accepts_nothing_never_sent_and_drops_duplicates():
    r = fuzz(seed=21, lost_bytes=8000, inserted_bytes=3000, bit_flips=3000, duplicates=3000, random_bytes=300000)
    assert failures(r) == []
    assert r["cases"] == 17000
    assert r["accepted_never_sent"] == 0 and r["false_arms"] == 0 and r["random_accepted"] == 0
    assert r["duplicates_dropped"] == 3000 and r["duplicates_delivered"] == 0
    # Damage costs at most the frame it hits: every clean neighbour arrives, and
    # every lost frame is seen as a skipped sequence number.
    assert r["clean_frames_lost"] == 0
    assert r["frames_missed"] == r["frames_lost"] > 0.8 * (8000 + 3000 + 3000)
    assert r["gaps"] > 0 and r["random_blocks_rejected"] > 1000
    # Seeded: the same arguments give the same counts.
    assert fuzz(seed=21, lost_bytes=300, random_bytes=1000) == fuzz(seed=21, lost_bytes=300, random_bytes=1000)


def test_failures_names_each_broken_rule():
    r = fuzz(seed=1, lost_bytes=10, random_bytes=0)
    assert failures(r) == []
    broken = dict(r, accepted_never_sent=1, duplicates_dropped=r["duplicates_dropped"] + 1)
    assert len(failures(broken)) == 2


def test_command_line_prints_json_and_exits_0(capsys):
    assert main(["--seed", "3", "--lost-bytes", "200", "--inserted-bytes", "50", "--bit-flips", "50",
                 "--duplicates", "50", "--random-bytes", "5000"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["cases"] == 350 and report["failures"] == [] and "seconds" in report
