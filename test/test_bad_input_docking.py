"""Bad input injected into a running docking (issue 21): test/rostest/bad_input_docking.test.

The rostest's check node (test/rostest/check_bad_input.py) injects bad DockPoseEstimates
and a boat at 1e308 m on tf and checks goals, the refusal counters and the docking; here
the rostest's whole output, pbvs_node's stderr included (sim.launch runs it on the
screen), must hold no traceback, and what was measured is printed (``-s`` shows it).
"""

from __future__ import annotations

import json
import os
import re
import subprocess

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_bad_input_docking_rostest(tmp_path):
    result = tmp_path / "bad_input.json"
    r = subprocess.run(["rostest", "usv_docking", "bad_input_docking.test", "result:=%s" % result], cwd=ROOT,
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600)
    out = re.sub(r"\x1b\[[0-9;]*m", "", r.stdout)
    assert r.returncode == 0 and "* RESULT: SUCCESS" in out, out[-8000:]
    assert "Traceback" not in out, out[max(0, out.find("Traceback") - 2000):][:6000]
    measured = json.loads(result.read_text())
    print(json.dumps(measured, indent=1))
    assert measured["success"] and measured["estimates_injected"] > 0
