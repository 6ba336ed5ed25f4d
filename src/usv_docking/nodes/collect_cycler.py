"""collect_cycler_node: scene after scene in one simulated data collection, until ``~pairs`` pairs.

Started by ``collect.launch sim:=true pairs:=N``. It reads the data logger's ``/diagnostics`` (scene folder and
rows); after ``~pairs_per_scene`` rows it stops the logger, calls the
simulator's ``new_scene`` service (the next seeded dock, shoreline and look,
the boat docked in it, the VIO restarted), waits ``~settle`` s of simulated
time so that only new-scene odometry is left in the synchronizer, marks the
dock (a new scene folder) and starts recording again. After ``~pairs`` rows in
all it stops the logger, says where the data is, and ends the launch the way Ctrl-C
does (SIGINT to the roslaunch that started it; ``~end_launch``), so that a normal end
reads as one; it is also ``required`` in collect.launch, so that a crash of it ends
the launch too (as roslaunch's "REQUIRED process has died"). The logic is
:class:`usv_docking.dataset.cycler.SceneCycler`.

Subscribes
    ``/diagnostics`` (diagnostic_msgs/DiagnosticArray): the status whose name
    contains ``~logger_name``.
Calls
    ``~logger`` + ``/stop``, ``/mark_dock``, ``/start`` (std_srvs/Trigger), ``~new_scene_service``.
Parameters
    ``~pairs`` (int, required), ``~pairs_per_scene`` (int, 400), ``~settle``
    (s, 1.0), ``~logger`` (str, ``data_logger``), ``~logger_name`` (str,
    ``data_logger``), ``~new_scene_service`` (str, ``sim/new_scene``),
    ``~end_launch`` (bool, true: end the roslaunch that started this node when done),
    ``~output_dir`` (str, only for the last line: where the data is).
"""

from __future__ import annotations

import os
import signal
import threading
import time

import rospy
from diagnostic_msgs.msg import DiagnosticArray
from std_srvs.srv import Trigger

from usv_docking.dataset.cycler import FINISH, NEXT_SCENE, SceneCycler
from usv_docking.nodes.common import ConfigError, param, run_node


class CollectCyclerNode:
    def __init__(self):
        pairs = param("pairs", 0, int)
        if pairs < 1:
            raise ConfigError("~pairs must be >= 1 (the pairs to collect in all), got %d" % pairs)
        self.cycler = SceneCycler(pairs, param("pairs_per_scene", 400, int))
        self.settle = param("settle", 1.0, float)
        logger = param("logger", "data_logger", str).rstrip("/")
        self.logger_name = param("logger_name", "data_logger", str)
        self.calls = {name: rospy.ServiceProxy("%s/%s" % (logger, name), Trigger) for name in ("stop", "mark_dock", "start")}
        self.new_scene = rospy.ServiceProxy(param("new_scene_service", "sim/new_scene", str), Trigger)
        self.lock = threading.Lock()
        self.report = None
        self.event = threading.Event()
        rospy.Subscriber("/diagnostics", DiagnosticArray, self.on_diagnostics, queue_size=10)

    def on_diagnostics(self, msg):
        for st in msg.status:
            if self.logger_name not in st.name:
                continue
            values = {kv.key: kv.value for kv in st.values}
            if "scene" in values and "rows" in values:
                try:
                    report = (values["scene"], int(values["rows"]))
                except ValueError:
                    continue
                with self.lock:
                    self.report = report
                self.event.set()

    def call(self, name, proxy):
        try:
            proxy.wait_for_service(timeout=30.0)
            r = proxy()
        except (rospy.ROSException, rospy.ServiceException) as e:
            rospy.logerr("collect_cycler: %s failed: %s", name, e)
            return False
        if not r.success:
            rospy.logerr("collect_cycler: %s: %s", name, r.message)
        else:
            rospy.loginfo("collect_cycler: %s: %s", name, r.message)
        return r.success

    def run(self):
        c = self.cycler
        rospy.loginfo("collect_cycler: %d pairs, %d per scene", c.pairs, c.pairs_per_scene)
        while not rospy.is_shutdown():
            if not self.event.wait(1.0):
                continue
            self.event.clear()
            with self.lock:
                scene, rows = self.report
            action = c.update(scene, rows)
            if action == FINISH:
                self.call("stop", self.calls["stop"])
                where = param("output_dir", "", str)
                rospy.loginfo("collect_cycler: done: %d pairs in %d scenes%s; ending the launch", c.total, c.scenes,
                              " in " + os.path.expanduser(where) if where else "")
                self.end_launch()
                rospy.signal_shutdown("collected %d pairs" % c.total)
                return
            if action == NEXT_SCENE:
                rospy.loginfo("collect_cycler: %s has %d rows (%d of %d in all): next scene", scene, rows, c.total, c.pairs)
                ok = (self.call("stop", self.calls["stop"]) and self.call("new_scene", self.new_scene))
                if ok:
                    rospy.sleep(self.settle)  # simulated time: the old scene's odometry leaves the synchronizer
                    ok = self.call("mark_dock", self.calls["mark_dock"]) and self.call("start", self.calls["start"])
                if not ok:
                    c.switch_failed()
                    self.call("start", self.calls["start"])
                    rospy.sleep(2.0)


    def end_launch(self):
        """Ctrl-C for the roslaunch that started this node: every node stops, the launch exits 0."""
        if not param("end_launch", True, bool):
            return
        parent = launcher_pid()
        if parent is None:
            return  # started by hand (rosrun): only this node ends
        os.kill(parent, signal.SIGINT)
        # roslaunch now stops every node, this one included; a required node that exited first
        # would read as a crash, so wait to be stopped (or give up after a while).
        deadline = time.monotonic() + 30.0  # wall time: the simulator's /clock stops with it
        while not rospy.is_shutdown() and time.monotonic() < deadline:
            time.sleep(0.2)


def launcher_pid():
    """The pid of the roslaunch (or rostest) that started this process, else None."""
    ppid = os.getppid()
    try:
        with open("/proc/%d/cmdline" % ppid, "rb") as f:
            argv = f.read().split(b"\0")
    except OSError:
        return None
    if any(os.path.basename(a.decode("utf-8", "replace")) in ("roslaunch", "rostest") for a in argv[:2]):
        return ppid
    return None


def main():
    run_node("collect_cycler", CollectCyclerNode)
