"""The ``dock`` and ``undock`` CLIs (usv_docking.nodes.dock_client) against stand-in action servers
(test/dock_server_stub.py) on a real master: the goal they send, the feedback and result they
print, their exit status, and Ctrl-C cancelling the goal."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(__file__))
from rosmaster import rosmaster  # noqa: E402


def _wait(pred, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.1)
    return False


def test_dock_and_undock_clis(tmp_path):
    out = tmp_path / "goals.json"
    with rosmaster() as env:
        stub = subprocess.Popen([sys.executable, os.path.join(ROOT, "test", "dock_server_stub.py"), str(out)], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        try:
            assert _wait(out.exists, 30.0), "the stand-in servers did not start"

            def cli(*args, timeout=60):
                return subprocess.run(["rosrun", "usv_docking"] + list(args), env=env, stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT, text=True, timeout=timeout)

            r = cli("dock", "--mode", "first_frame", "--hint", "1.0", "2.0", "0.5", "--timeout", "30")
            assert r.returncode == 0, r.stdout
            for word in ("SEARCH", "APPROACH", "FINAL", "DOCKED"):
                assert word in r.stdout, r.stdout
            r = cli("undock")
            assert r.returncode == 0 and "to_predock" in r.stdout and "UNDOCKED" in r.stdout, r.stdout
            # Ctrl-C cancels the goal; the CLI then says it did not succeed.
            p = subprocess.Popen(["rosrun", "usv_docking", "dock", "--timeout", "99"], env=env,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            assert _wait(lambda: len(json.loads(out.read_text())) == 3, 30.0)
            time.sleep(1.0)
            p.send_signal(signal.SIGINT)
            text, _ = p.communicate(timeout=30)
            assert p.returncode == 1, text
            goals = json.loads(out.read_text())
        finally:
            stub.terminate()
            stub.wait(timeout=20)
    dock1, undock, dock2 = goals
    assert dock1["action"] == "dock" and dock1["mode"] == 1 and dock1["use_hint"]
    assert dock1["hint"] == [1.0, 2.0, 0.5] and dock1["timeout"] == 30.0
    assert undock["action"] == "undock" and undock["timeout"] == 0.0
    assert dock2["mode"] == 0 and dock2["cancelled"], goals
