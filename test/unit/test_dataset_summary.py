"""The data logger's one-line account of its pairs: counts by reason, a hint when one reason dominates."""

from __future__ import annotations

import pytest

from usv_docking.dataset.labels import REASONS
from usv_docking.dataset.summary import HINTS, dominant_reason, pair_summary

pytestmark = pytest.mark.py38


def test_counts_by_reason_largest_first_with_percentages():
    line = pair_summary({"received": 200, "kept": 100, "too_far": 30, "too_little_motion": 70, "queue_drops": 0})
    assert line.startswith("200 pairs: 100 (50 %) kept")
    assert line.index("too_little_motion 70 (35 %)") < line.index("too_far 30 (15 %)")
    assert "Hint" not in line  # nothing took more than half


def test_a_dominant_reason_gets_its_hint():
    counts = {"received": 301, "kept": 39, "too_little_motion": 262, "queue_drops": 0}
    assert dominant_reason(counts)[0] == "too_little_motion"
    line = pair_summary(counts)
    assert "too_little_motion 262 (87 %)" in line
    assert "Hint: mostly too_little_motion: " + HINTS["too_little_motion"] in line


def test_queue_drops_count_as_pairs_and_can_dominate():
    counts = {"received": 40, "kept": 40, "queue_drops": 181}
    line = pair_summary(counts)
    assert line.startswith("221 pairs: 40 (18 %) kept")
    assert "dropped (worker queue full) 181 (82 %)" in line
    assert "Hint: mostly queue_drops" in line


def test_since_summarises_only_what_came_after():
    before = {"received": 100, "kept": 90, "too_far": 10}
    now = {"received": 150, "kept": 90, "too_far": 60}
    line = pair_summary(now, since=before)
    assert line.startswith("50 pairs: 0 (0 %) kept") and "too_far 50 (100 %)" in line
    assert pair_summary(before, since=before) == "no pairs"


def test_every_rejection_reason_has_a_hint():
    assert set(REASONS) <= set(HINTS)
    assert all(HINTS[r] for r in REASONS)
