"""The firmware's frame decoder (host build, under ASan/UBSan where available) on >= 10^6 fuzzed bytes.

firmware/host/fw_fuzz.c: a stream of random valid frames, every other one hit by a lost or
inserted byte, a flipped bit, a truncation, length abuse with a correct CRC, an over-long block,
a random burst or a repeat; then random bytes. No corrupted frame may be accepted.
"""

from __future__ import annotations

import json
import subprocess

import pytest
from firmware_host import FUZZ, build_host


@pytest.fixture(scope="module")
def fuzz_binary():
    build_host()
    return FUZZ


@pytest.mark.parametrize("seed", [1, 2])
def test_a_million_fuzzed_bytes_accept_no_corrupt_frame(fuzz_binary, seed):
    r = subprocess.run([fuzz_binary, "--seed", str(seed), "--stream-bytes", "1000000", "--random-bytes", "1000000"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode in (0, 1), r.stderr[-3000:]  # anything else: a sanitizer or a crash
    out = json.loads(r.stdout)
    assert out["fuzz_bytes"] >= 2_000_000
    assert out["accepted_corrupt"] == 0 and out["false_arms"] == 0
    assert out["random_accepted"] == 0
    assert out["clean_frames_lost"] == 0
    assert out["duplicates_delivered"] == 0
    # Every kind of damage happened, and the decoder saw each kind of error.
    for k in ("lost_bytes", "inserted_bytes", "bit_flips", "truncations", "forced_timeouts", "length_abuse",
              "random_bursts", "duplicates_sent"):
        assert out[k] > 500, k
    for k in ("framing_errors", "length_errors", "crc_errors", "version_errors", "overruns", "unknown_types",
              "duplicates", "timeouts"):
        assert out["decoder"][k] > 0, k
    assert out["accepted"] > out["frames_sent"] // 2
    assert r.returncode == 0
