"""pbvs_node under a clock that goes back (issue 21): it keeps cycling, and the docking searches again.

A plain rospy.Timer's thread ends for good when simulated time jumps back (rospy.sleep
raises ROSTimeMovedBackwardsException): pbvs_node would stop publishing its state and
goals. test/clock_jump_scene.py drives a real pbvs_node on its own /clock and jumps it
back 80 s; the node must go on publishing ``~state``, forget the belief (the filter's rule),
search again rather than abort, approach again on the new time line, and say so on
``/diagnostics``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(__file__))
from rosmaster import rosmaster  # noqa: E402

SEARCH, APPROACH, ABORTED = 1, 2, 6


def test_pbvs_node_cycles_on_and_searches_again_after_the_clock_goes_back(tmp_path):
    out = tmp_path / "scene.json"
    with rosmaster() as env:
        def param(*args):
            subprocess.run(["rosparam"] + list(args), env=env, check=True, timeout=30)

        param("set", "/use_sim_time", "true")
        param("load", os.path.join(ROOT, "config", "pbvs.yaml"), "/pbvs")
        param("load", os.path.join(ROOT, "config", "frames.yaml"), "/pbvs")
        param("set", "/pbvs/node/autostart", "true")
        log = open(str(tmp_path / "pbvs.log"), "w")
        pbvs = subprocess.Popen(["rosrun", "usv_docking", "pbvs_node", "__name:=pbvs", "estimate:=/estimator/estimate"],
                                env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            subprocess.run([sys.executable, os.path.join(ROOT, "test", "clock_jump_scene.py"), str(out)], env=env,
                           check=True, timeout=120)
        finally:
            pbvs.terminate()
            try:
                pbvs.wait(timeout=20)
            except subprocess.TimeoutExpired:
                pbvs.kill()
            log.close()
    node_log = (tmp_path / "pbvs.log").read_text()
    r = json.loads(out.read_text())
    jumped = r["jumped_at"]
    before = [s for s in r["states"] if s[0] < jumped]
    after = [s for s in r["states"] if s[0] > jumped + 1.0]
    assert [s for s in before if s[2] == APPROACH], (before[-5:], node_log[-3000:])
    # The cycle goes on at its 10 Hz on the new time line (a dead timer publishes nothing more).
    assert len(after) > 0.5 * 10 * (r["ended_at"] - jumped - 1.0), (len(after), node_log[-3000:])
    assert all(s[1] < 100.0 for s in after)  # stamped on the new time line
    phases = [s[2] for s in r["states"] if s[0] > jumped]
    assert ABORTED not in phases, [s for s in r["states"] if s[2] == ABORTED][:3]
    assert SEARCH in phases and phases[-1] == APPROACH, sorted(set(phases))
    assert any("clock went back" in s[3] for s in r["states"]), node_log[-3000:]
    d = r["diagnostics"]
    assert int(d["clock jumps"]) >= 1 and int(d["filter clock resets"]) >= 1, d
    assert "back" in d["last clock jump"], d
    assert "Traceback" not in node_log, node_log[-3000:]
