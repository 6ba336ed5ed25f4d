"""pbvs_node's Dock and Undock actions in the simulator: test/rostest/dock_action.test.

The rostest's check node (test/rostest/check_dock_action.py) cancels a Dock goal while the
boat approaches (preempted, ABORTED, neutral PWM), docks with a second goal (feedback from
SEARCH on, DOCKED, judged on ground truth) and undocks (at the pre-dock point, out of the dock, on
ground truth). Here the rostest's whole output, pbvs_node's included (sim.launch runs it on the
screen), must hold no traceback, and what was measured is printed (``-s`` shows it).
"""

from __future__ import annotations

import json
import os
import re
import subprocess

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_dock_and_undock_actions_rostest(tmp_path):
    result = tmp_path / "dock_action.json"
    r = subprocess.run(["rostest", "usv_docking", "dock_action.test", "result:=%s" % result], cwd=ROOT,
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600)
    out = re.sub(r"\x1b\[[0-9;]*m", "", r.stdout)
    measured = json.loads(result.read_text()) if result.exists() else {}
    print(json.dumps(measured, indent=1))
    assert r.returncode == 0 and "* RESULT: SUCCESS" in out, out[-8000:]
    assert "Traceback" not in out, out[max(0, out.find("Traceback") - 2000):][:6000]
    assert measured["dock"]["outcome"] == 1 and measured["undock"]["outcome"] == 1, measured
