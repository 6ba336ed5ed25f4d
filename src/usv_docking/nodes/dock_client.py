"""``dock`` and ``undock``: command-line clients of pbvs_node's Dock and Undock actions.

::

    rosrun usv_docking dock [--mode default|first_frame|every_frame] [--hint X Y YAW] [--timeout S] [--server /pbvs/dock]
    rosrun usv_docking undock [--timeout S] [--server /pbvs/undock]

Each sends one goal, prints the feedback when the phase (or stage) changes and about once a
second otherwise, and then the result. The exit status is 0 if the goal succeeded and 1 if it
did not. Ctrl-C cancels the goal: a cancelled Dock goal aborts the docking (safe stop), and a
cancelled Undock goal withdraws the undock goal.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

import actionlib
import rospy
from actionlib_msgs.msg import GoalStatus

from usv_docking.msg import DockAction, DockGoal, DockResult, UndockAction, UndockGoal, UndockResult

MODES = {"default": DockGoal.DEFAULT, "first_frame": DockGoal.FIRST_FRAME, "every_frame": DockGoal.EVERY_FRAME}
DOCK_OUTCOMES = {DockResult.DOCKED: "DOCKED", DockResult.ABORTED: "ABORTED", DockResult.PREEMPTED: "PREEMPTED",
                 DockResult.TIMEOUT: "TIMEOUT"}
UNDOCK_OUTCOMES = {UndockResult.UNDOCKED: "UNDOCKED", UndockResult.ABORTED: "ABORTED",
                   UndockResult.PREEMPTED: "PREEMPTED", UndockResult.TIMEOUT: "TIMEOUT"}


class Printer:
    """Feedback lines: on every change of ``key(feedback)``, else at most once per ``period`` s."""

    def __init__(self, key, line, period=1.0):
        self.key, self.line, self.period = key, line, period
        self.last_key, self.last_t = None, 0.0

    def __call__(self, fb):
        k, now = self.key(fb), time.monotonic()
        if k != self.last_key or now - self.last_t >= self.period:
            self.last_key, self.last_t = k, now
            print(self.line(fb), flush=True)


def run_goal(client, goal, feedback_cb, server: str, connect_timeout: float) -> int:
    if not client.wait_for_server(rospy.Duration(connect_timeout)):
        print("no action server at %s within %.0f s (is pbvs_node running?)" % (server, connect_timeout),
              file=sys.stderr)
        return 2
    # Ctrl-C only sets a flag: a KeyboardInterrupt raised inside actionlib's wait (between a lock's
    # acquire and its release) could leave the client's lock held and the cancel below waiting forever.
    stop = threading.Event()
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, lambda *_: stop.set()) if main else None
    client.send_goal(goal, feedback_cb=feedback_cb)
    try:
        while not client.wait_for_result(rospy.Duration(0.5)):
            if stop.is_set() or rospy.is_shutdown():
                break
    except (KeyboardInterrupt, rospy.ROSInterruptException):
        pass
    try:
        if client.get_state() in (GoalStatus.PENDING, GoalStatus.ACTIVE):
            print("cancelling the goal", flush=True)
            client.cancel_goal()
            client.wait_for_result(rospy.Duration(5.0))
        return 0 if client.get_state() == GoalStatus.SUCCEEDED else 1
    finally:
        if main:
            signal.signal(signal.SIGINT, old)


def _args(argv, description, add):
    p = argparse.ArgumentParser(description=description)
    add(p)
    p.add_argument("--connect-timeout", type=float, default=10.0, help="[s] wait this long for the server")
    return p.parse_args(rospy.myargv(argv if argv is not None else sys.argv)[1:])


def main_dock(argv=None) -> int:
    def add(p):
        p.add_argument("--mode", choices=sorted(MODES), default="default",
                       help="dock filter mode for this docking (default: filter/mode of pbvs.yaml)")
        p.add_argument("--hint", type=float, nargs=3, metavar=("X", "Y", "YAW"),
                       help="dock hint W_T_D in the world frame [m, m, rad]: the boat approaches it before the camera sees the dock")
        p.add_argument("--timeout", type=float, default=0.0, help="[s] of ROS time; 0: none")
        p.add_argument("--server", default="/pbvs/dock")

    a = _args(argv, "Dock the boat through pbvs_node's Dock action.", add)
    rospy.init_node("dock_client", anonymous=True, disable_signals=True)
    goal = DockGoal(mode=MODES[a.mode], timeout=a.timeout, use_hint=a.hint is not None)
    if a.hint is not None:
        goal.hint.x, goal.hint.y, goal.hint.theta = a.hint
    client = actionlib.SimpleActionClient(a.server, DockAction)
    show = Printer(lambda f: f.phase, lambda f: "%-8s %6.2f m %6.1f deg  %s" % (
        f.phase_name, f.distance_error, f.heading_error * 57.29578, f.reason))
    rc = run_goal(client, goal, show, a.server, a.connect_timeout)
    r = client.get_result()
    if r is not None:
        print("result: %s (%.2f m, %.1f deg): %s" % (DOCK_OUTCOMES.get(r.outcome, r.outcome), r.distance_error,
                                                    r.heading_error * 57.29578, r.reason))
    return rc


def main_undock(argv=None) -> int:
    def add(p):
        p.add_argument("--timeout", type=float, default=0.0, help="[s] of ROS time; 0: the node's undock/timeout")
        p.add_argument("--server", default="/pbvs/undock")

    a = _args(argv, "Back the boat out of the dock to the pre-dock point through pbvs_node's Undock action.", add)
    rospy.init_node("undock_client", anonymous=True, disable_signals=True)
    client = actionlib.SimpleActionClient(a.server, UndockAction)
    show = Printer(lambda f: f.stage, lambda f: "%-10s %6.2f m  %s" % (f.stage, f.distance, f.reason))
    rc = run_goal(client, UndockGoal(timeout=a.timeout), show, a.server, a.connect_timeout)
    r = client.get_result()
    if r is not None:
        print("result: %s (%.2f m from the pre-dock point): %s" % (UNDOCK_OUTCOMES.get(r.outcome, r.outcome),
                                                                   r.distance, r.reason))
    return rc
