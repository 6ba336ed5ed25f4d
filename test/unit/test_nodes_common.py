"""nodes.common: ``guarded`` (a callback, subscriber or rospy.Timer body, never lets an exception escape)
and ``run_node`` (bad configuration is one fatal line and exit 1; a bug keeps its traceback)."""

from __future__ import annotations

import pytest

rospy = pytest.importorskip("rospy")
from usv_docking.control.pid import ControlConfigError  # noqa: E402
from usv_docking.dataset.labels import LabelerConfig  # noqa: E402
from usv_docking.dock_memory import pose_from_param  # noqa: E402
from usv_docking.nodes import common  # noqa: E402
from usv_docking.pbvs import PbvsConfigError  # noqa: E402
from usv_docking.sim.config import SimConfigError  # noqa: E402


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


@pytest.fixture
def node_runtime(monkeypatch):
    """rospy's node calls replaced: what run_node logged as fatal, and whether it spun."""
    seen = {"fatal": [], "spun": 0}
    monkeypatch.setattr(common.rospy, "init_node", lambda name, anonymous=False: None)
    monkeypatch.setattr(common.rospy, "get_name", lambda: "/test_node")
    monkeypatch.setattr(common.rospy, "logfatal", lambda fmt, *args: seen["fatal"].append(fmt % args))
    monkeypatch.setattr(common.rospy, "spin", lambda: seen.__setitem__("spun", seen["spun"] + 1))
    return seen


def _raises(exc):
    def build():
        raise exc
    return build


def _labeler_config_error():
    try:
        LabelerConfig.from_dict({"max_distanse": 3.0})
    except ValueError as e:
        return e
    raise AssertionError("LabelerConfig took an unknown key")


def _dock_pose_error():
    try:
        pose_from_param([1.0, 2.0], "dock_pose")
    except ValueError as e:
        return e
    raise AssertionError("pose_from_param took two numbers")


@pytest.mark.parametrize("error", [
    common.ConfigError("~rate must be >= 0"),
    SimConfigError("boat.yaml: hull.mass out of range"),
    ControlConfigError("rate_hz must be > 0"),
    PbvsConfigError("filter/chi2_threshld: unknown key"),
    _labeler_config_error(),
    _dock_pose_error(),
], ids=lambda e: type(e).__name__)
def test_a_configuration_error_is_one_fatal_line_and_exit_1(node_runtime, error):
    with pytest.raises(SystemExit) as exit_:
        common.run_node("test_node", _raises(error))
    assert exit_.value.code == 1
    assert node_runtime["fatal"] == ["/test_node: %s" % error]
    assert node_runtime["spun"] == 0


@pytest.mark.parametrize("error", [ValueError("math domain error"), KeyError("gain"), ZeroDivisionError("boom")],
                         ids=lambda e: type(e).__name__)
def test_any_other_error_in_build_propagates_with_its_traceback(node_runtime, error):
    with pytest.raises(type(error)) as raised:
        common.run_node("test_node", _raises(error))
    assert raised.value is error
    assert node_runtime["fatal"] == []  # not reported as configuration


def test_a_built_node_runs_its_own_loop_or_spins(node_runtime):
    ran = []

    class Looping:
        def run(self):
            ran.append(True)

    common.run_node("test_node", Looping)
    assert ran == [True] and node_runtime["spun"] == 0
    common.run_node("test_node", object)
    assert node_runtime["spun"] == 1
