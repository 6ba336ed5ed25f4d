"""nodes.common.guarded: a callback (subscriber or rospy.Timer body) never lets an exception escape."""

from __future__ import annotations

import pytest

rospy = pytest.importorskip("rospy")
from usv_docking.nodes import common  # noqa: E402


@pytest.fixture
def logged(monkeypatch):
    lines = []
    monkeypatch.setattr(common.rospy, "logerr_throttle", lambda period, text: lines.append((period, text)))
    return lines


def test_a_failing_callback_is_logged_goes_safe_and_keeps_running(logged):
    calls, safe = [], []

    def cycle(event):
        calls.append(event)
        if event % 2:
            raise ZeroDivisionError("boom")
        return "ok"

    wrapped = common.guarded("node", cycle, lambda: safe.append(True), period=3.0)
    assert [wrapped(e) for e in range(5)] == ["ok", None, "ok", None, "ok"]
    assert calls == [0, 1, 2, 3, 4]  # every tick ran, the failures did not end the "thread"
    assert len(safe) == 2 and len(logged) == 2
    assert all(period == 3.0 and "ZeroDivisionError" in text for period, text in logged)
    assert wrapped.__name__ == "cycle"


def test_neither_a_failing_safe_state_nor_a_failing_log_escapes(monkeypatch):
    def bad_log(period, text):
        raise RuntimeError("rosout is gone")

    monkeypatch.setattr(common.rospy, "logerr_throttle", bad_log)

    def safe():
        raise OSError("serial port gone")

    wrapped = common.guarded("node", lambda msg: 1 / 0, safe)
    assert wrapped(object()) is None


def test_without_a_safe_state_the_message_is_dropped(logged):
    wrapped = common.guarded("node", lambda msg: msg["missing"])
    assert wrapped({}) is None
    assert len(logged) == 1 and "KeyError" in logged[0][1]
