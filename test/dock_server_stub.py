"""A stand-in for pbvs_node's Dock and Undock action servers, for test/test_dock_client.py.

``dock_server_stub.py OUT.json``: serves /pbvs/dock and /pbvs/undock. A Dock goal gets three
feedbacks (SEARCH, APPROACH, FINAL) then DOCKED, unless its timeout is 99 (then it waits for a
cancel and ends preempted); an Undock goal gets two feedbacks then UNDOCKED. Every goal received
(and whether it was cancelled) is appended to OUT.json.
"""

import json
import sys
import time

import actionlib
import rospy

from usv_docking.msg import DockAction, DockFeedback, DockResult, UndockAction, UndockFeedback, UndockResult

OUT = sys.argv[1]
seen = []


def save():
    with open(OUT, "w") as f:
        json.dump(seen, f)


def execute_dock(goal):
    rec = {"action": "dock", "mode": goal.mode, "use_hint": goal.use_hint,
           "hint": [goal.hint.x, goal.hint.y, goal.hint.theta], "timeout": goal.timeout, "cancelled": False}
    seen.append(rec)
    save()
    if goal.timeout == 99.0:
        while not dock.is_preempt_requested() and not rospy.is_shutdown():
            dock.publish_feedback(DockFeedback(phase=2, phase_name="APPROACH", distance_error=2.0, reason="waiting"))
            time.sleep(0.1)
        rec["cancelled"] = True
        save()
        dock.set_preempted(DockResult(outcome=DockResult.PREEMPTED, reason="cancelled"))
        return
    # Each feedback is sent for 1 s at 10 Hz, as pbvs_node does every cycle: the client tracks the goal only
    # once the server's first status reaches it, and a single feedback sent before that is dropped.
    for phase, name in ((1, "SEARCH"), (2, "APPROACH"), (4, "FINAL")):
        for _ in range(10):
            dock.publish_feedback(DockFeedback(phase=phase, phase_name=name, distance_error=1.0, reason=name.lower()))
            time.sleep(0.1)
    dock.set_succeeded(DockResult(outcome=DockResult.DOCKED, distance_error=0.05, reason="docked"))


def execute_undock(goal):
    seen.append({"action": "undock", "timeout": goal.timeout})
    save()
    for stage in ("astern", "to_predock"):
        for _ in range(10):
            undock.publish_feedback(UndockFeedback(distance=2.0, stage=stage, reason=stage))
            time.sleep(0.1)
    undock.set_succeeded(UndockResult(outcome=UndockResult.UNDOCKED, distance=0.3, reason="undocked"))


rospy.init_node("pbvs")
dock = actionlib.SimpleActionServer("/pbvs/dock", DockAction, execute_cb=execute_dock, auto_start=False)
undock = actionlib.SimpleActionServer("/pbvs/undock", UndockAction, execute_cb=execute_undock, auto_start=False)
dock.start()
undock.start()
save()
rospy.spin()
