"""pbvs_node: position-based visual servo — a filtered dock pose and the goal, through tf2.

Each ``DockPoseEstimate`` is gated and fused into a filtered W_T_D
(:class:`usv_docking.pbvs.dock_filter.DockFilter`: its uncertainty, a χ²
test against the belief, a jump bound; hold when estimates go stale or are
rejected repeatedly; recovery on consistent evidence). At ``node/rate_hz`` the
:class:`usv_docking.pbvs.supervisor.DockingSupervisor` turns the belief and
the boat's pose into a phase and a goal, published through tf2 as
``world → dock`` and ``world → dock_goal`` (what controller_node follows).
No goal (IDLE, SEARCH before a belief, ABORTED) means no ``dock_goal``
broadcast: the controller's goal goes stale and it holds neutral.

The estimate callback and the cycle timer are :func:`~usv_docking.nodes.common.guarded`:
an exception in either is logged (throttled) and the node goes to its safe
state (no goal this cycle, a DockingState saying why) and keeps running; an
exception escaping a rospy.Timer would end the cycle for good. A filter state
that became non-finite (it resets itself, uninitialised) is logged as an error.
The cycle timer survives the clock going back (``reset=True``: a plain rospy.Timer's
thread ends when simulated time jumps back, a bag looping or ``/clock`` reset), and the
supervisor's phase timers move with a jump (logged, and counted on ``/diagnostics``).

Subscribes
    ``estimate`` (usv_docking/DockPoseEstimate): ndpe_node's, or an oracle's.
tf2
    looks up ``~world_frame`` → ``~base_frame``; broadcasts ``~world_frame`` →
    ``node/dock_frame`` and → ``node/goal_frame``.
Publishes
    ``~state`` (usv_docking/DockingState), ``~goal`` (geometry_msgs/PoseStamped),
    ``~dock`` (geometry_msgs/PoseStamped, the filtered dock, for rviz);
    ``/diagnostics`` (status ``pbvs: dock filter``, about once a second of wall time): the
    phase, estimates accepted and rejected with every rejection reason's count (``rejected
    <reason>``, 0 included), ignored, state and clock resets of the filter, boat poses
    refused as implausible, the supervisor's clock jumps and the last one;
    ``~markers`` (visualization_msgs/MarkerArray, :mod:`usv_docking.viz.markers`):
    built only while someone subscribes, at the cycle rate: the dock model's
    blocks and docking area at the belief (and, in the simulator, at the truth
    from ``sim/ground_truth/odom`` and ``sim/ground_truth/dock``, subscribed
    only while the markers are), the hull, the pre-dock point and the goal, the
    estimates of the last ``MARKER_ESTIMATE_AGE`` seconds with the filter's
    verdict, and a status text.
Services
    ``~start``, ``~abort`` (std_srvs/Trigger): start docking in the configured filter mode (ends
    an undock), abort docking or an undock.
Actions (actionlib, docs/pbvs.md "Dock and Undock actions")
    ``~dock`` (usv_docking/Dock): starts docking as ``~start`` does, with the goal's filter mode
    (the filter is rebuilt when it differs, :meth:`~usv_docking.pbvs.core.PbvsCore.set_filter_mode`),
    feedback each cycle, succeeded at DOCKED, aborted at ABORTED or the goal's timeout; a
    cancel aborts the docking (no goal: the controller holds neutral) and ends it preempted.
    ``~undock`` (usv_docking/Undock): from IDLE, DOCKED or ABORTED with a belief
    (:mod:`usv_docking.pbvs.undock`): the node broadcasts the undock goal as ``node/goal_frame``
    instead of the supervisor's until the boat is at the pre-dock point, then none. The supervisor
    is left as it is while the undock runs (DOCKED keeps the dock belief frozen) and aborted when
    it ends if it is still DOCKED (its DOCKED goal would pull the boat back in). The servers' goals run on their own threads; every change of
    the docking happens under the node's lock, and no actionlib call is made while holding it.
Parameters
    ``config/pbvs.yaml`` (sections ``filter``, ``supervisor``, ``geometry``,
    ``node``; every value with its unit), ``~undock/astern_step``, ``~undock/timeout``
    (:class:`~usv_docking.pbvs.undock.UndockConfig`) and ``~world_frame``/``~base_frame``
    from ``config/frames.yaml``.
"""

from __future__ import annotations

import collections
import math
import threading
import time

import actionlib
import rospy
import tf2_ros
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_updater import Updater
from geometry_msgs.msg import PoseStamped, TransformStamped
from nav_msgs.msg import Odometry
from std_srvs.srv import Trigger, TriggerResponse
from visualization_msgs.msg import MarkerArray

from usv_docking.dock_model import load_dock_model
from usv_docking.geometry import (
    GeometryError,
    Pose2D,
    pose2d_from_pose_msg,
    quaternion_from_yaw,
    transform3d_from_pose_msg,
    wrap_angle,
)
from usv_docking.msg import (
    DockAction,
    DockFeedback,
    DockingState,
    DockPoseEstimate,
    DockResult,
    UndockAction,
    UndockFeedback,
    UndockResult,
)
from usv_docking.nodes.common import TF_ERRORS, guarded, param, run_node
from usv_docking.pbvs import dock_goal, undock
from usv_docking.pbvs.core import PbvsCore
from usv_docking.pbvs.dock_filter import REJECT_REASONS, PbvsConfigError, estimate_from_msg
from usv_docking.pbvs.supervisor import ABORTED, DOCKED, IDLE, PHASE_NAMES, load_pbvs_config
from usv_docking.pbvs.undock import Undocker, load_undock_config, undock_refusal
from usv_docking.viz.markers import MarkerScene, build_markers, estimate_view, status_text

#: Estimates drawn on ``~markers``: those received in the last this many seconds [s] (at most 30).
MARKER_ESTIMATE_AGE = 3.0

#: An action goal's thread wakes at least this often [s of wall time] without a cycle (a paused clock).
ACTION_WAKE = 0.5


def _state_label(out) -> str:
    """The phase, and the state where FINAL has several (FINAL/TRACK, FINAL/HOLD, FINAL/BACK_OUT)."""
    phase = PHASE_NAMES[out.phase]
    return phase if not out.state or out.state == phase else "%s/%s" % (phase, out.state)


def status_timer_survives_clock_jumps(server) -> None:
    """actionlib's ActionServer publishes its goals' status on a plain rospy.Timer, whose thread ends
    (with a traceback) when the clock goes back, and clients then hear no status again: replace
    it by one with ``reset=True``, like the node's own cycle timer."""
    a = server.action_server
    old = getattr(a, "status_timer", None)
    if old is None:  # status_frequency 0: none to replace
        return
    old.shutdown()
    a.status_timer = rospy.Timer(rospy.Duration(1.0 / a.status_frequency), a.publish_status_async, reset=True)


class ActiveGoal:
    """An action goal being followed: its run (DockRun or Undocker), what the cycles left for its
    thread to publish, and the verdict once it has ended. Guarded by the node's lock."""

    def __init__(self, run):
        self.run = run
        self.feedback = []
        self.verdict = None


def pose_msg(pose: Pose2D, frame: str, stamp) -> PoseStamped:
    m = PoseStamped()
    m.header.stamp = stamp
    m.header.frame_id = frame
    m.pose.position.x, m.pose.position.y = pose.x, pose.y
    o = m.pose.orientation
    o.x, o.y, o.z, o.w = quaternion_from_yaw(pose.yaw)
    return m


def transform_msg(pose: Pose2D, parent: str, child: str, stamp) -> TransformStamped:
    t = TransformStamped()
    t.header.stamp = stamp
    t.header.frame_id = parent
    t.child_frame_id = child
    t.transform.translation.x, t.transform.translation.y = pose.x, pose.y
    r = t.transform.rotation
    r.x, r.y, r.z, r.w = quaternion_from_yaw(pose.yaw)
    return t


class PbvsNode:
    def __init__(self):
        params = dict(rospy.get_param("~", {}))
        self.undock_cfg = load_undock_config(params.pop("undock", None))
        self.cfg = load_pbvs_config(params)
        self.world_frame = param("world_frame", "camera_odom_frame", str)
        self.base_frame = param("base_frame", "base_link", str)
        self.lock = threading.Lock()
        self.core = PbvsCore(self.cfg)  # the same object the closed-loop library runs (usv_docking.loop)
        self.supervisor = self.core.supervisor
        self.tf_buffer = tf2_ros.Buffer(cache_time=rospy.Duration(10.0))
        self.tf_listener = tf2_ros.TransformListener(self.tf_buffer)
        self.tf = tf2_ros.TransformBroadcaster()
        self.state_pub = rospy.Publisher("~state", DockingState, queue_size=10)
        self.goal_pub = rospy.Publisher("~goal", PoseStamped, queue_size=10)
        self.dock_pub = rospy.Publisher("~dock", PoseStamped, queue_size=10)
        self.marker_pub = rospy.Publisher("~markers", MarkerArray, queue_size=1)
        self.dock_model = load_dock_model()
        self.recent = collections.deque(maxlen=30)  # (receipt time, EstimateView): drawn once, on arrival
        self.truth_subs = None  # the simulator's ground truth, subscribed while ~markers is
        self.truth = {}
        self.draw = guarded("pbvs", self.markers)  # a drawing bug never fails the cycle (no safe state)
        self.keep = guarded("pbvs", self.keep_estimate)  # ... nor the estimate's filter update
        self.last_phase = None
        self.state_resets = 0  # the filter's, as last logged
        self.clock_jumps = 0  # the supervisor's, as last logged
        self.diag = Updater()
        self.diag.setHardwareID("pbvs")
        self.diag.add("dock filter", self.diagnose)  # published as "pbvs: dock filter"
        self.diag_wall = time.monotonic()
        self.last_fs = None
        rospy.Subscriber("estimate", DockPoseEstimate, guarded("pbvs", self.on_estimate), queue_size=10)
        rospy.Service("~start", Trigger, self.on_start)
        rospy.Service("~abort", Trigger, self.on_abort)
        self.ticked = threading.Condition(self.lock)  # notified each cycle and on a preempt request
        self.dock_goal = None  # ActiveGoal(DockRun) while a Dock goal is followed
        self.undock_goal = None  # ActiveGoal(Undocker) while an undock runs
        # Last: their execute threads outlive a configuration error raised before them.
        self.dock_server = actionlib.SimpleActionServer(
            rospy.get_name() + "/dock", DockAction, execute_cb=self.action_body(self.execute_dock, "dock"),
            auto_start=False)
        self.undock_server = actionlib.SimpleActionServer(
            rospy.get_name() + "/undock", UndockAction, execute_cb=self.action_body(self.execute_undock, "undock"),
            auto_start=False)
        for server in (self.dock_server, self.undock_server):
            server.register_preempt_callback(self.wake)
            server.start()
            status_timer_survives_clock_jumps(server)
        if self.cfg.node.autostart:
            self.core.start(rospy.get_time())
        # reset=True: a plain rospy.Timer's thread ends (ROSTimeMovedBackwardsException) when the clock goes back.
        self.timer = rospy.Timer(rospy.Duration(1.0 / self.cfg.node.rate_hz),
                                 guarded("pbvs", self.cycle, self.safe_state), reset=True)
        rospy.loginfo("pbvs: %s mode, goal frame %s in %s, %s", self.cfg.filter.mode, self.cfg.node.goal_frame,
                      self.world_frame, "started" if self.cfg.node.autostart else "waiting for ~start")

    def on_estimate(self, msg):
        est = estimate_from_msg(msg)
        with self.lock:
            t = rospy.get_time()
            r = self.core.on_estimate(t, est)
        if self.marker_pub.get_num_connections() > 0:  # drawn once, on arrival; nothing kept for nobody
            self.keep(t, est, r)
        # A "reset" (the filter's state went non-finite) is logged by the cycle, from the counter.
        if not r.accepted and r.outcome not in ("pending", "ignored", "reset"):
            rospy.logwarn_throttle(2.0, "pbvs: estimate rejected (%s): %s" % (r.outcome, r.detail))

    @property
    def filter(self):
        return self.core.filter

    def docking(self) -> bool:
        """The supervisor is driving a docking (SEARCH .. FINAL); call with the lock held."""
        return self.supervisor.phase not in (IDLE, DOCKED, ABORTED)

    def use_mode(self, mode: str) -> None:
        """The dock filter in ``mode`` (rebuilt if it runs another); only while not docking, lock held."""
        if self.core.set_filter_mode(mode):
            self.state_resets = 0  # the new filter counts from 0
            rospy.loginfo("pbvs: dock filter rebuilt in %s mode", mode)

    def end_undock(self, outcome: int, reason: str) -> bool:
        """Stop a running undock (its goal ends with ``outcome``); lock held. True if one ran."""
        g, self.undock_goal = self.undock_goal, None
        if g is None:
            return False
        g.verdict = g.run.stop(outcome, reason)
        self.undock_ended(rospy.get_time(), g.verdict)
        self.ticked.notify_all()
        return True

    def undock_ended(self, t, st) -> None:
        """An undock ended (lock held): a supervisor left in DOCKED is aborted, or its DOCKED goal
        would pull the boat back in."""
        if self.supervisor.phase == DOCKED:
            self.core.abort(t, "left the dock (Undock): %s" % st.reason)

    def on_start(self, _req):
        with self.lock:
            t = rospy.get_time()
            self.end_undock(undock.PREEMPTED, "undock ended by ~start")
            if not self.docking():
                self.use_mode(self.cfg.filter.mode)
            ok = self.core.start(t)
        return TriggerResponse(success=bool(ok), message="docking started" if ok else "already docking")

    def on_abort(self, _req):
        with self.lock:
            t = rospy.get_time()
            undocking = self.end_undock(undock.ABORTED_OUTCOME, "undock aborted by ~abort")
            ok = self.core.abort(t, "abort requested")
        if undocking:
            return TriggerResponse(success=True, message="undock aborted")
        return TriggerResponse(success=bool(ok), message="aborted" if ok else "not docking")

    # -- the actions: each goal's execute callback runs on its server's thread --------------------

    def wake(self):
        """A preempt request (a cancel or a newer goal): wake the goal threads now."""
        with self.lock:
            self.ticked.notify_all()

    def action_body(self, body, what):
        """``body`` as an execute callback that never leaves a goal active or the boat driven after a bug."""
        server_of = {"dock": lambda: self.dock_server, "undock": lambda: self.undock_server}[what]
        result_of = {"dock": DockResult, "undock": UndockResult}[what]

        def execute(goal):
            try:
                body(goal)
            except Exception as e:  # noqa: BLE001 - a bug must end in a safe stop and one clear error
                reason = "pbvs: %s goal failed (%s: %s): docking and undocking stopped" % (what, type(e).__name__, e)
                rospy.logerr(reason)
                with self.lock:
                    self.end_undock(undock.ABORTED_OUTCOME, reason)
                    self.core.abort(rospy.get_time(), reason)
                    self.dock_goal = None
                server = server_of()
                if server.is_active():
                    server.set_aborted(result_of(outcome=2, reason=reason), reason)

        return execute

    def wait_goal(self, server, g: ActiveGoal):
        """Block (lock held) until the cycles left something for goal ``g``, a preempt request or a timeout."""
        if not g.feedback and g.verdict is None and not server.is_preempt_requested():
            self.ticked.wait(ACTION_WAKE)
        feedback, g.feedback = g.feedback, []
        return feedback

    def execute_dock(self, goal):
        server = self.dock_server
        with self.lock:
            g, refused = self.begin_dock(rospy.get_time(), goal)
        if refused:
            nan = math.nan
            server.set_aborted(DockResult(outcome=dock_goal.OUTCOME_ABORTED, distance_error=nan, heading_error=nan,
                                          reason=refused), refused)
            return
        while True:
            with self.lock:
                feedback = self.wait_goal(server, g)
                verdict = g.verdict
                if verdict is None and server.is_preempt_requested():
                    if server.is_new_goal_available():  # the next goal decides whether docking goes on
                        verdict = g.run.preempted("replaced by a newer Dock goal")
                    else:
                        self.core.abort(rospy.get_time(), "Dock goal cancelled")
                        verdict = g.run.preempted("cancelled: docking aborted, no goal (the controller holds neutral)")
                    if self.dock_goal is g:
                        self.dock_goal = None
                elif verdict is None and rospy.is_shutdown():
                    verdict = dock_goal.DockVerdict(dock_goal.OUTCOME_ABORTED, False, math.nan, math.nan,
                                                    "pbvs_node shut down")
            for out in feedback:
                server.publish_feedback(DockFeedback(
                    phase=out.phase, phase_name=PHASE_NAMES[out.phase], distance_error=out.distance_error,
                    heading_error=out.heading_error, reason=out.reason))
            if verdict is not None:
                result = DockResult(outcome=verdict.outcome, distance_error=verdict.distance_error,
                                    heading_error=verdict.heading_error, reason=verdict.reason)
                if verdict.succeeded:
                    server.set_succeeded(result, verdict.reason)
                elif verdict.outcome == dock_goal.OUTCOME_PREEMPTED:
                    server.set_preempted(result, verdict.reason)
                else:
                    server.set_aborted(result, verdict.reason)
                rospy.loginfo("pbvs: Dock goal ended %s: %s", dock_goal.OUTCOME_NAMES[verdict.outcome], verdict.reason)
                return

    def begin_dock(self, t, goal):
        """Start (or go on with) docking for a Dock goal; lock held. (ActiveGoal, None) or (None, why not)."""
        try:
            mode = dock_goal.filter_mode(goal.mode, self.cfg.filter.mode)
        except PbvsConfigError as e:
            return None, str(e)
        hint = Pose2D(goal.hint.x, goal.hint.y, goal.hint.theta) if goal.use_hint else None
        self.end_undock(undock.PREEMPTED, "undock ended by a Dock goal")
        if self.docking() and mode != self.filter.config.mode:
            self.core.abort(t, "restarting in %s mode for a Dock goal" % mode)
        seeded = False
        if not self.docking():
            self.use_mode(mode)
            self.core.start(t, hint)
            seeded = hint is not None and self.filter.last_reason.startswith("seeded")
        note = dock_goal.HINT_NOT_USED if hint is not None and not seeded else ""
        # Else a docking in this mode is under way (~start, or the goal this one replaced): followed as it is.
        self.dock_goal = ActiveGoal(dock_goal.DockRun(t, goal.timeout, note))
        rospy.loginfo("pbvs: Dock goal accepted (%s mode)%s", mode, "; " + note if note else "")
        return self.dock_goal, None

    def execute_undock(self, goal):
        server = self.undock_server
        with self.lock:
            t = rospy.get_time()
            fs = self.filter.state(t)
            refused = undock_refusal(self.supervisor.phase, fs.belief if fs.initialised else None)
            if refused is None:
                # The supervisor stays where it is (DOCKED keeps the dock belief frozen, as the last metres
                # in froze it); its goal is not broadcast while the undock runs, and a DOCKED one is
                # aborted when the undock ends (undock_ended).
                self.end_undock(undock.PREEMPTED, "replaced by a newer Undock goal")
                g = self.undock_goal = ActiveGoal(Undocker.for_supervisor(self.supervisor, t, goal.timeout,
                                                                          self.undock_cfg))
        if refused:
            server.set_aborted(UndockResult(outcome=undock.ABORTED_OUTCOME, distance=math.nan, reason=refused),
                               refused)
            return
        rospy.loginfo("pbvs: Undock goal accepted")
        while True:
            with self.lock:
                feedback = self.wait_goal(server, g)
                verdict = g.verdict
                if verdict is None and server.is_preempt_requested():
                    why = "replaced by a newer Undock goal" if server.is_new_goal_available() else "cancelled"
                    if self.undock_goal is g:
                        self.end_undock(undock.PREEMPTED, "undock %s: no goal" % why)
                    verdict = g.verdict if g.verdict is not None else g.run.stop(undock.PREEMPTED, why)
                elif verdict is None and rospy.is_shutdown():
                    verdict = g.run.stop(undock.ABORTED_OUTCOME, "pbvs_node shut down")
            for st in feedback:
                server.publish_feedback(UndockFeedback(distance=st.distance, stage=st.stage, reason=st.reason))
            if verdict is not None:
                result = UndockResult(outcome=verdict.outcome, distance=verdict.distance, reason=verdict.reason)
                if verdict.outcome == undock.UNDOCKED:
                    server.set_succeeded(result, verdict.reason)
                elif verdict.outcome == undock.PREEMPTED:
                    server.set_preempted(result, verdict.reason)
                else:
                    server.set_aborted(result, verdict.reason)
                rospy.loginfo("pbvs: Undock goal ended %s: %s", undock.OUTCOME_NAMES[verdict.outcome],
                              verdict.reason)
                return

    def follow_goals(self, t, out, fs, world_T_base):
        """The cycle's part for the action goals (lock held): their feedback and verdicts; the goal and
        the reason to publish (an undock's instead of the supervisor's)."""
        goal, reason = out.goal, out.reason
        g = self.dock_goal
        if g is not None:
            g.feedback.append(out)
            verdict = g.run.step(t, out)
            if verdict is not None:
                if verdict.outcome == dock_goal.OUTCOME_TIMEOUT:
                    self.core.abort(t, "Dock goal timed out")
                    goal = None
                g.verdict, self.dock_goal = verdict, None
        u = self.undock_goal
        if u is not None:
            st = u.run.step(t, world_T_base, fs.belief if fs.initialised else None)
            u.feedback.append(st)
            goal, reason = st.goal, st.reason
            if st.outcome is not None:
                u.verdict, self.undock_goal = st, None
                self.undock_ended(t, st)
        self.ticked.notify_all()
        return goal, reason

    def boat_pose(self):
        try:
            tf = self.tf_buffer.lookup_transform(self.world_frame, self.base_frame, rospy.Time(0), rospy.Duration(0.02))
            return transform3d_from_pose_msg(tf.transform).to_pose2d()
        except TF_ERRORS as e:
            rospy.logwarn_throttle(5.0, "pbvs: no %s in %s: %s" % (self.base_frame, self.world_frame, e))
        except GeometryError as e:
            rospy.logwarn_throttle(5.0, "pbvs: bad boat transform: %s" % e)
        return None

    def cycle(self, _event):
        t = rospy.get_time()
        world_T_base = self.boat_pose()
        with self.lock:
            out, fs, done = self.core.cycle(t, world_T_base)
            self.last_fs = fs
            goal, reason = self.follow_goals(t, out, fs, world_T_base)
        for what in done:
            rospy.loginfo("pbvs: %s", what)
        if self.supervisor.clock_jumps > self.clock_jumps:
            self.clock_jumps = self.supervisor.clock_jumps
            rospy.logwarn_throttle(2.0, "pbvs: %s" % self.supervisor.last_clock_jump)
        if fs.state_resets > self.state_resets:
            self.state_resets = fs.state_resets
            rospy.logerr_throttle(2.0, "pbvs: the dock filter's state became non-finite, belief forgotten (%d so far); "
                                  "filter: %s" % (fs.state_resets, fs.last_reason))
        now = rospy.Time.now()
        if out.changed or out.phase != self.last_phase:
            rospy.loginfo("pbvs: %s: %s", _state_label(out), out.reason)
            self.last_phase = out.phase
        transforms = []
        if fs.belief is not None:
            transforms.append(transform_msg(fs.belief, self.world_frame, self.cfg.node.dock_frame, now))
            self.dock_pub.publish(pose_msg(fs.belief, self.world_frame, now))
        dist, heading = out.distance_error, out.heading_error
        if goal is not out.goal:  # an undock's goal, or none after a goal's timeout
            dist = heading = math.nan
            if goal is not None and world_T_base is not None:
                dist = math.hypot(goal.x - world_T_base.x, goal.y - world_T_base.y)
                heading = wrap_angle(goal.yaw - world_T_base.yaw)
        if goal is not None:
            transforms.append(transform_msg(goal, self.world_frame, self.cfg.node.goal_frame, now))
            self.goal_pub.publish(pose_msg(goal, self.world_frame, now))
        if transforms:
            self.tf.sendTransform(transforms)
        s = DockingState()
        s.header.stamp = now
        s.header.frame_id = self.world_frame
        s.phase = out.phase
        s.state = out.state
        nan = Pose2D(math.nan, math.nan, math.nan)
        s.dock.x, s.dock.y, s.dock.theta = fs.belief if fs.belief is not None else nan
        s.goal.x, s.goal.y, s.goal.theta = goal if goal is not None else nan
        s.distance_error, s.heading_error = dist, heading
        s.accepted_estimates, s.rejected_estimates = fs.accepted, fs.rejected
        for rule, n in self.supervisor.rule_counts.items():
            setattr(s, rule, n)
        s.reason = reason
        self.state_pub.publish(s)
        self.draw(t, now, world_T_base, fs, out._replace(goal=goal, reason=reason, distance_error=dist,
                                                         heading_error=heading))
        # On wall time: diagnostic_updater's own period is on ROS time and stops after a jump back.
        if time.monotonic() - self.diag_wall >= 1.0:
            self.diag_wall = time.monotonic()
            self.diag.force_update()

    def diagnose(self, stat):
        fs, sup = self.last_fs, self.supervisor
        if fs is None:
            stat.summary(DiagnosticStatus.WARN, "no cycle yet")
            return stat
        level = DiagnosticStatus.OK
        if fs.state_resets or sup.refused_poses or sup.clock_jumps or fs.clock_resets:
            level = DiagnosticStatus.WARN
        stat.summary(level, "%s: %s" % (PHASE_NAMES[sup.phase], sup.reason))
        stat.add("phase", PHASE_NAMES[sup.phase])
        stat.add("accepted", str(fs.accepted))
        stat.add("rejected", str(fs.rejected))
        for reason in REJECT_REASONS:
            stat.add("rejected " + reason, str(fs.rejected_by_reason.get(reason, 0)))
        stat.add("ignored", str(fs.ignored))
        stat.add("filter last", fs.last_reason)
        stat.add("filter state resets", str(fs.state_resets))
        stat.add("filter clock resets", str(fs.clock_resets))
        stat.add("boat poses refused", str(sup.refused_poses))
        stat.add("clock jumps", str(sup.clock_jumps))
        stat.add("last clock jump", sup.last_clock_jump)
        return stat

    def markers(self, t, now, world_T_base, fs, out):
        """``~markers``, only while someone subscribes (and the truth's subscriptions only then)."""
        if self.marker_pub.get_num_connections() == 0:
            if self.truth_subs is not None:
                for sub in self.truth_subs:
                    sub.unregister()
                self.truth_subs = None
                self.truth = {}
            return
        if self.truth_subs is None:
            self.truth_subs = [
                rospy.Subscriber("sim/ground_truth/odom", Odometry, guarded("pbvs", self.on_truth_odom),
                                 queue_size=1),
                rospy.Subscriber("sim/ground_truth/dock", PoseStamped, guarded("pbvs", self.on_truth_dock),
                                 queue_size=1)]
        with self.lock:
            recent = [v for tr, v in self.recent if t - tr <= MARKER_ESTIMATE_AGE]
        truth = None
        boat_true, dock_true = self.truth.get("boat"), self.truth.get("dock")
        if world_T_base is not None and boat_true is not None and dock_true is not None:
            # The true dock seen from the true boat, put at the boat's pose in W: where the dock is
            # in the frame the stack works in (the simulator's own frame is not W: VIO drifts).
            truth = world_T_base.compose(boat_true.inverse().compose(dock_true))
        belief = fs.belief
        scene = MarkerScene(
            frame=self.world_frame, stamp=now, dock=self.dock_model, hull=self.cfg.geometry.hull,
            belief=belief, truth=truth, boat=world_T_base,
            predock=belief.compose(Pose2D(self.supervisor.predock_x, 0.0, 0.0)) if belief is not None else None,
            goal=out.goal, estimates=recent,
            status=status_text(_state_label(out), out.distance_error, out.heading_error, fs.accepted,
                               fs.rejected, self.supervisor.rule_counts, out.reason))
        self.marker_pub.publish(build_markers(scene))

    def keep_estimate(self, t, est, r):
        view = estimate_view(est, r)
        with self.lock:
            self.recent.append((t, view))

    def on_truth_odom(self, msg):
        self.truth["boat"] = pose2d_from_pose_msg(msg.pose.pose)

    def on_truth_dock(self, msg):
        self.truth["dock"] = pose2d_from_pose_msg(msg.pose)

    def safe_state(self):
        """After a failed cycle: no goal was broadcast (the controller's goal goes stale: neutral);
        say so on ``~state``."""
        s = DockingState()
        s.header.stamp = rospy.Time.now()
        s.header.frame_id = self.world_frame
        s.phase = self.supervisor.phase
        s.dock.x = s.dock.y = s.dock.theta = math.nan
        s.goal.x = s.goal.y = s.goal.theta = math.nan
        s.distance_error = s.heading_error = math.nan
        s.accepted_estimates, s.rejected_estimates = self.filter.accepted, self.filter.rejected
        s.reason = "pbvs: cycle failed (see the log): no goal this cycle"
        self.state_pub.publish(s)


def main():
    run_node("pbvs", PbvsNode)
