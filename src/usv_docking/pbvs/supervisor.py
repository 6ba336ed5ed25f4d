"""DockingSupervisor: the docking state machine and the goal it hands to the controller.

Time is passed in; no rospy. Each cycle pbvs_node (through :class:`~usv_docking.pbvs.core.PbvsCore`) calls::

    out = supervisor.update(now, world_T_base, dock_filter.state(now))

and publishes ``out.goal`` (a Pose2D in the world frame W) through tf2 as
``dock_goal``; ``out.goal is None`` means "command nothing" (the controller
times the goal out and goes neutral).

States and their goals, with the dock frame D from the filter's belief W_T_D
(x into the dock, opening at x = -0.75, see :mod:`usv_docking.pbvs.success`).
``out.phase`` is the state's phase in ``msg/DockingState.msg`` (TRACK, HOLD and
BACK_OUT are the three behaviours of FINAL); ``out.state`` names the state.

* IDLE (phase IDLE): nothing commanded until :meth:`DockingSupervisor.start`.
* SEARCH: waiting for the filter's first belief. With ``search_spin`` the goal
  is the boat's own position with a yaw ``search_yaw_step`` ahead of its own,
  so the controller turns in place until the dock comes into view.
* APPROACH: the pre-dock point P = D * (-(0.75 + predock_distance), 0, 0) with
  D's yaw: on the axis, outside the commit line, facing in.
* ALIGN: the boat's own position with D's yaw: the controller is inside its
  arrival radius and turns onto the axis the short way.
* TRACK (phase FINAL): a carrot on the axis ``final_lookahead`` ahead of the
  boat's projection onto it, saturating at D * (``final_goal_inset``, 0, 0),
  moved across the axis by integral line-of-sight guidance
  (``final_cross_track_ki``, at most ``final_cross_track_max``) so a steady
  drift is crabbed against; inside the last ``final_lookahead`` its lateral
  offset blends toward the boat's own, so the pursuit angle does not steepen
  into the blocks.
* HOLD (phase FINAL): the boat's own pose (the controller holds still): the
  estimates disagree with the belief, which may be wrong, and the blocks are close.
* PUSH (phase FINAL): D * (x + ``push_distance``, y, 0) from the boat's own
  (x, y) in D: straight on along the axis, far enough ahead for real thrust
  (a creep onto the final goal that wind or current holds up).
* BACK_OUT (phase FINAL): astern along the boat's own heading (a goal
  ``backout_distance`` behind it, inside the arrival radius, so it creeps back
  holding its yaw), to the commit line.
* DOCKED: D * (``final_goal_inset`` + ``docked_hold_inset``, y, 0) at the
  boat's own lateral offset y (the hull cannot move sideways): the controller
  is neutral but for the yaw, and drives back in if pushed out. While
  ``final_pause_rejections`` estimates in a row are rejected, its own pose.
* ABORTED: no goal; ``reason`` says why.

Transitions: :data:`TABLE`, one row per transition, evaluated in order for the
current state each cycle; the first whose guard holds fires. Each guard is one
method (``_when_<guard>``) that returns why it holds, or None. docs/pbvs.md
draws the table (:func:`table_markdown`). :meth:`~DockingSupervisor.start`
(IDLE / DOCKED / ABORTED -> SEARCH) and :meth:`~DockingSupervisor.abort`
(any -> ABORTED) are commands, not rows.

Why it is shaped like this (the underactuated hull; the paper's two failures
began with a large heading error near the dock): the boat is never asked to
move sideways. The big turns happen at P, outside the *commit line*
``turning_radius(hull) + turn_clearance`` in front of the mouth, where the hull
can turn in place clear of the dock (checked at construction). TRACK keeps
the hull within ``final_max_lateral`` of the axis and ``final_max_heading`` of
its heading before the commit line, else it goes back to APPROACH; past it,
where it can no longer turn, a drift off the axis is left to the line-of-sight
guidance, and only a boat carried out beside the dock (further off the axis
than its outer edge) backs out. A stall
past the commit line (moving less than ``stall_progress`` along the axis in
``stall_time``, not docked) pushes when ``push_max_to_go`` or less is left, and
backs out further out (wedged at the mouth). A stall says the hull is held,
not where the dock is, so it never moves the belief.

The last ``final_freeze_distance`` run on a frozen belief (:attr:`freeze_belief`,
the caller freezes the filter): close up the camera sees only part of the dock,
while VIO drifts centimetres over those metres.

A filter hold longer than ``hold_abort_timeout`` (the dock out of view,
estimates disagreeing with the belief) forgets the belief
(:meth:`~DockingSupervisor.take_reset_request`, the caller then resets the
filter) and SEARCHes again, at most ``hold_research_max`` times and never past
the commit line, where it aborts instead.

A clock that jumps: the timers (since start, in the state, how long a guard's
condition has held) are differences of the times passed in. A time more than
:data:`CLOCK_BACK_TOLERANCE` before the previous one (simulated time
restarting, a bag looping) or more than :data:`CLOCK_FORWARD_JUMP` after it
moves every timer by the jump, so each keeps the time it had counted;
:attr:`~DockingSupervisor.clock_jumps` counts it and
:attr:`~DockingSupervisor.last_clock_jump` says what happened. A filter hold
that began before the jump counts from the jump. A docking whose filter
forgot its belief because its clock went back searches again.
"""

from __future__ import annotations

import collections
import math
from typing import Callable, Deque, Dict, FrozenSet, List, NamedTuple, Optional, Tuple

from usv_docking.geometry import Pose2D, wrap_angle
from usv_docking.pbvs.config import (
    GeometryConfig,
    NodeConfig,
    PbvsConfig,
    SupervisorConfig,
    check_config,
    commit_x,
    load_pbvs_config,
    predock_x,
)
from usv_docking.pbvs.dock_filter import (
    CLOCK_BACK_TOLERANCE,
    MAX_POSE_COORDINATE,
    MAX_POSE_YAW,
    DockFilter,
    FilterState,
)
from usv_docking.pbvs.success import area_margin

__all__ = [
    "IDLE", "SEARCH", "APPROACH", "ALIGN", "FINAL", "DOCKED", "ABORTED", "PHASE_NAMES",
    "STATES", "PHASE_OF", "TABLE", "Row", "ALLOWED_TRANSITIONS", "table_markdown",
    "SupervisorError", "SupervisorConfig", "GeometryConfig", "NodeConfig", "PbvsConfig", "load_pbvs_config",
    "Output", "RULES", "Transition", "CLOCK_BACK_TOLERANCE", "CLOCK_FORWARD_JUMP", "DockingSupervisor",
    "sync_filter",
]

# Values of msg/DockingState.msg PHASE_*.
IDLE = 0
SEARCH = 1
APPROACH = 2
ALIGN = 3
FINAL = 4
DOCKED = 5
ABORTED = 6

PHASE_NAMES: Dict[int, str] = {
    IDLE: "IDLE", SEARCH: "SEARCH", APPROACH: "APPROACH", ALIGN: "ALIGN",
    FINAL: "FINAL", DOCKED: "DOCKED", ABORTED: "ABORTED",
}

#: The states, and the DockingState phase each one reports.
PHASE_OF: Dict[str, int] = {
    "IDLE": IDLE, "SEARCH": SEARCH, "APPROACH": APPROACH, "ALIGN": ALIGN,
    "TRACK": FINAL, "HOLD": FINAL, "PUSH": FINAL, "BACK_OUT": FINAL, "DOCKED": DOCKED, "ABORTED": ABORTED,
}
STATES: Tuple[str, ...] = tuple(PHASE_OF)

_DOCKING = ("SEARCH", "APPROACH", "ALIGN", "TRACK", "HOLD", "PUSH", "BACK_OUT")
_ON_BELIEF = ("APPROACH", "ALIGN", "TRACK", "HOLD", "PUSH", "BACK_OUT")
_FINAL = ("TRACK", "HOLD", "PUSH", "BACK_OUT")


class Row(NamedTuple):
    """One transition: from any of ``sources`` to ``target`` when ``guard`` holds."""

    sources: Tuple[str, ...]
    target: str
    guard: str
    text: str  #: the guard in words (docs/pbvs.md's table)


#: The transition table, in the order the guards are tried.
TABLE: Tuple[Row, ...] = (
    Row(_DOCKING, "ABORTED", "docking_timeout", "not docked `docking_timeout` after start"),
    Row(_ON_BELIEF, "SEARCH", "clock_reset", "the filter forgot the belief: its clock went back"),
    Row(_ON_BELIEF, "ABORTED", "belief_lost", "no belief (the filter was reset)"),
    Row(_ON_BELIEF, "SEARCH", "long_hold_research",
        "filter on hold `hold_abort_timeout`, not past the commit line, under `hold_research_max` re-searches: "
        "forget the belief"),
    Row(_ON_BELIEF, "ABORTED", "long_hold", "filter on hold `hold_abort_timeout` otherwise"),
    Row(("SEARCH",), "ABORTED", "search_timeout", "no belief `search_timeout` after SEARCH began"),
    Row(("SEARCH",), "APPROACH", "dock_found", "the filter has a belief"),
    Row(("APPROACH",), "ALIGN", "at_predock", "within `predock_radius` of P"),
    Row(("ALIGN",), "APPROACH", "drifted", "beyond `realign_radius` of P"),
    Row(("ALIGN",), "TRACK", "aligned", "heading error <= `align_heading_tol`, within `align_lateral_tol` of the axis"),
    Row(("ALIGN",), "APPROACH", "aligned_off_axis", "heading error <= `align_heading_tol`, further off the axis"),
    Row(("TRACK", "PUSH"), "HOLD", "rejecting", "`final_pause_rejections` estimates in a row rejected"),
    Row(("TRACK", "PUSH"), "DOCKED", "docked", "footprint `docked_margin` inside the area and heading error <= "
        "`docked_heading_tol`, for `docked_dwell`"),
    Row(("TRACK",), "APPROACH", "misaligned_outside", "more than `final_max_lateral` off the axis or "
        "`final_max_heading` off its heading for `final_misalign_time`, before the commit line"),
    Row(("TRACK", "PUSH"), "BACK_OUT", "beside_the_dock", "past the commit line, the boat further off the axis "
        "than the dock's outer edge (carried out beside it) for `final_misalign_time`"),
    Row(("TRACK",), "PUSH", "stalled_near", "past the commit line, moving under `stall_progress` along the axis "
        "in `stall_time`, at most `push_max_to_go` to go"),
    Row(("TRACK",), "BACK_OUT", "stalled_far", "the same, further to go (wedged at the mouth)"),
    Row(("PUSH",), "TRACK", "moving", "`stall_progress` along the axis made, or `push_time` in PUSH"),
    Row(("HOLD",), "TRACK", "agreeing", "fewer than `final_pause_rejections` in a row rejected (an estimate "
        "accepted, the belief re-initialised or frozen)"),
    Row(("BACK_OUT",), "APPROACH", "backed_out", "behind the commit line, or `backout_timeout` in BACK_OUT"),
)

#: Every (from, to) phase change the supervisor can make: the table's, plus start and abort.
ALLOWED_TRANSITIONS: FrozenSet[Tuple[int, int]] = frozenset(
    {(PHASE_OF[s], PHASE_OF[r.target]) for r in TABLE for s in r.sources if PHASE_OF[s] != PHASE_OF[r.target]}
    | {(p, SEARCH) for p in (IDLE, DOCKED, ABORTED)} | {(p, ABORTED) for p in PHASE_NAMES if p != ABORTED})

#: A step between two consecutive times passed in longer than this is a clock jump, not a pause [s]
#: (pbvs_node calls update at ``node/rate_hz``; the longest timeout, ``docking_timeout``, is 300 s).
CLOCK_FORWARD_JUMP = 600.0

#: What the supervisor counts per docking (:attr:`DockingSupervisor.rule_counts`, DockingState's
#: fields of these names): ``back_outs`` -> BACK_OUT; ``holds`` -> HOLD; ``pushes`` -> PUSH;
#: ``reapproaches`` back to APPROACH from FINAL; ``searches`` (re)searches, the first included.
RULES = ("back_outs", "holds", "pushes", "reapproaches", "searches")


def table_markdown() -> str:
    """:data:`TABLE` as a markdown table (docs/pbvs.md carries it; a test keeps the two the same)."""
    lines = ["| from | to | when |", "|---|---|---|"]
    for r in TABLE:
        src = "any docking state" if r.sources == _DOCKING else (
            "any state with a belief" if r.sources == _ON_BELIEF else ", ".join(r.sources))
        lines.append("| %s | %s | %s |" % (src, r.target, r.text))
    return "\n".join(lines)


class SupervisorError(RuntimeError):
    """A transition the state machine does not allow: a bug, never bad input."""


class Output(NamedTuple):
    """One supervisor cycle's result (what DockingState carries, plus the dock-frame view).

    ``goal``: in W, None means command nothing. ``distance_error`` [m] and
    ``heading_error`` [rad] (goal yaw minus boat yaw, wrapped) are to the goal,
    NaN without a goal or odometry. ``dock``: the belief W_T_D used.
    ``dock_T_base``: the boat in D (x along the axis, y off it), when known.
    ``changed``: the state changed in this cycle. ``state``: the state's name.
    """

    phase: int
    goal: Optional[Pose2D]
    reason: str
    distance_error: float
    heading_error: float
    dock: Optional[Pose2D] = None
    dock_T_base: Optional[Pose2D] = None
    changed: bool = False
    state: str = ""

    @property
    def phase_name(self) -> str:
        return PHASE_NAMES[self.phase]


class Transition(NamedTuple):
    t: float
    from_phase: int
    to_phase: int
    reason: str
    from_state: str = ""
    to_state: str = ""


class _View(NamedTuple):
    """What the guards and goals of one cycle look at."""

    t: float
    dt: float  #: [s] since the previous cycle, at most 0.5
    boat: Pose2D  #: W_T_B
    belief: Optional[Pose2D]  #: W_T_D
    b: Optional[Pose2D]  #: the boat in D
    fs: FilterState
    clock_reset: bool  #: the filter forgot its belief because its clock went back


class DockingSupervisor:
    """The state machine; see the module docstring. Time ``t`` is float seconds, passed in."""

    def __init__(self, config: Optional[SupervisorConfig] = None, geometry: Optional[GeometryConfig] = None):
        self.config = config if config is not None else SupervisorConfig()
        self.geometry = geometry if geometry is not None else GeometryConfig()
        check_config(self.config, self.geometry)
        #: x in D of the pre-dock point P, and of the commit line [m].
        self.predock_x = predock_x(self.config, self.geometry)
        self.commit_x = commit_x(self.config, self.geometry)
        self._rows: Dict[str, List[Tuple[Row, Callable[[_View], Optional[str]]]]] = {s: [] for s in STATES}
        for row in TABLE:
            for s in row.sources:
                self._rows[s].append((row, getattr(self, "_when_" + row.guard)))
        self.state = "IDLE"
        self.reason = "idle: waiting for start"
        self.transitions: Deque[Transition] = collections.deque(maxlen=200)
        self._t_start: Optional[float] = None
        self._t_state: Optional[float] = None
        self._since: Dict[str, float] = {}  # guard -> time its condition began to hold, in this state
        self._window: Deque[Tuple[float, float]] = collections.deque()  # (t, x in D) in TRACK, for stalls
        self._push_x: Optional[float] = None  # x in D where the boat was when PUSH began
        self._goal: Optional[Pose2D] = None
        self._cross_track_integral = 0.0  # [m]: ki * integral of the cross-track error in TRACK
        self._t_last: Optional[float] = None  # the previous update's time
        self._last_b: Optional[Pose2D] = None  # the boat in D at the previous update
        #: True in the last ``final_freeze_distance`` of FINAL and in DOCKED: the caller freezes
        #: the dock filter (``DockFilter.set_frozen``).
        self.freeze_belief = False
        self._reset_requested = False  # the caller must forget the dock belief (a re-search)
        #: Boat poses refused as implausible (see :meth:`update`) since construction.
        self.refused_poses = 0
        #: Clock jumps (module docstring) since construction, and what the last one was ("" before one).
        self.clock_jumps = 0
        self.last_clock_jump = ""
        self._t_clock_jump: Optional[float] = None
        self._filter_clock_resets: Optional[int] = None  # the filter's clock_resets at the previous update
        #: How often each of :data:`RULES` happened since :meth:`start` (what DockingState reports).
        self.rule_counts: Dict[str, int] = dict.fromkeys(RULES, 0)

    @classmethod
    def from_params(cls, supervisor=None, geometry=None) -> DockingSupervisor:
        """From the ``supervisor`` and ``geometry`` sections of pbvs.yaml; raises ``PbvsConfigError``."""
        cfg = load_pbvs_config({"supervisor": supervisor or {}, "geometry": geometry or {}})
        return cls(cfg.supervisor, cfg.geometry)

    @property
    def phase(self) -> int:
        """The current state's DockingState phase."""
        return PHASE_OF[self.state]

    @property
    def active(self) -> bool:
        """True while driving toward the dock (APPROACH, ALIGN, FINAL)."""
        return self.state in _ON_BELIEF

    # -- commands -------------------------------------------------------------

    def start(self, t: float) -> bool:
        """Begin docking (IDLE, DOCKED or ABORTED -> SEARCH). False if already docking."""
        self._check_clock(t)
        if self.state not in ("IDLE", "DOCKED", "ABORTED"):
            return False
        self.rule_counts = dict.fromkeys(RULES, 0)
        self._goto(t, "SEARCH", "started: searching for the dock")
        self._t_start = t
        self._reset_requested = False
        return True

    def abort(self, t: float, reason: str) -> bool:
        """Stop docking now (any state -> ABORTED: the abort service, an estop). False if already so."""
        self._check_clock(t)
        if self.state == "ABORTED":
            return False
        self._goto(t, "ABORTED", "aborted: %s" % (reason,))
        return True

    def take_reset_request(self) -> bool:
        """True once after a re-search began: the caller must now ``reset()`` the dock filter.

        Until it is taken, SEARCH treats the (old) belief as absent.
        """
        requested, self._reset_requested = self._reset_requested, False
        return requested

    # -- the cycle ------------------------------------------------------------

    def update(self, t: float, world_T_base: Optional[Pose2D], filter_state: FilterState) -> Output:
        """One cycle at time ``t`` [s]: at most one transition, then the goal for the controller.

        ``world_T_base``: the boat's pose W_T_B now (None if odometry is missing:
        the state and goal are kept). ``filter_state``: ``DockFilter.state(t)``.

        A boat pose that is not finite or beyond physical bounds (|x|, |y| >
        ``MAX_POSE_COORDINATE``, |yaw| > ``MAX_POSE_YAW``: a broken transform) is
        refused before any arithmetic: the state is kept, no goal is commanded
        (the controller holds neutral), the reason says why and
        :attr:`refused_poses` counts it. A belief beyond the same bounds is
        treated as no belief.
        """
        state0 = self.state
        belief = filter_state.belief if filter_state.initialised else None
        if belief is not None and not _plausible(belief):
            belief = None
        refused = world_T_base is not None and not _plausible(world_T_base)
        if refused:
            self.refused_poses += 1
            world_T_base = None
        # Step since the previous cycle; a long gap (paused, no odometry) must not wind anything up.
        dt = 0.0 if self._t_last is None else min(max(t - self._t_last, 0.0), 0.5)
        if self._check_clock(t):
            dt = 0.0
        clock_reset = (self._filter_clock_resets is not None
                       and filter_state.clock_resets > self._filter_clock_resets)
        self._filter_clock_resets = filter_state.clock_resets
        if self._reset_requested and self.state == "SEARCH":
            belief = None  # the caller has not forgotten the old belief yet
        b = belief.inverse().compose(world_T_base) if belief is not None and world_T_base is not None else None
        self._last_b = b

        if self.state in ("IDLE", "ABORTED"):
            self._goal = None
        elif world_T_base is None:
            self.reason = "%s: no odometry, goal kept" % self.state
        else:
            v = _View(t, dt, world_T_base, belief, b, filter_state, clock_reset)
            self._step(v)
            if self.state not in ("IDLE", "ABORTED"):
                self._goal = self._goal_of(v)

        if refused and self.state not in ("IDLE", "ABORTED"):
            self._goal = None
            self.reason = "%s: implausible boat pose (beyond %g m or not finite), refused: no goal, holding" % (
                self.state, MAX_POSE_COORDINATE)

        if self.state not in _FINAL + ("DOCKED",):
            self.freeze_belief = False
        elif (not self.freeze_belief and b is not None and self.config.final_freeze_distance > 0
              and math.hypot(b.x, b.y) <= self.config.final_freeze_distance):
            self.freeze_belief = True  # stays until the boat leaves FINAL / DOCKED

        dist = heading = float("nan")
        if self._goal is not None and world_T_base is not None:
            dist = math.hypot(self._goal.x - world_T_base.x, self._goal.y - world_T_base.y)
            heading = wrap_angle(self._goal.yaw - world_T_base.yaw)
        return Output(self.phase, self._goal, self.reason, dist, heading, belief, b, self.state != state0,
                      self.state)

    def _step(self, v: _View) -> None:
        """Try the current state's rows in order; the first guard that holds fires."""
        for row, guard in self._rows[self.state]:
            why = guard(v)
            if why is not None:
                self._goto(v.t, row.target, why)
                return
        self.reason = self._status(v)

    # -- guards (one per row of TABLE; each returns why it holds, or None) -----

    def _when_docking_timeout(self, v: _View) -> Optional[str]:
        c = self.config
        assert self._t_start is not None
        if c.docking_timeout > 0 and v.t - self._t_start > c.docking_timeout:
            return "aborted: not docked within %.0f s" % c.docking_timeout
        return None

    def _when_clock_reset(self, v: _View) -> Optional[str]:
        if v.belief is None and v.clock_reset:
            return "the clock went back: the dock filter forgot the belief, searching again"
        return None

    def _when_belief_lost(self, v: _View) -> Optional[str]:
        return "aborted: dock belief lost (filter reset?)" if v.belief is None else None

    def _held_too_long(self, v: _View) -> Optional[str]:
        fs = v.fs
        if not fs.holding or fs.hold_since is None:
            return None
        held = v.t - self._hold_start(v.t, fs.hold_since)
        if held <= self.config.hold_abort_timeout:
            return None
        return "dock estimate on hold for %.1f s (%s)" % (held, fs.hold_reason)

    def _when_long_hold_research(self, v: _View) -> Optional[str]:
        held = self._held_too_long(v)
        researches = self.rule_counts["searches"] - 1  # since start (whose search is the first)
        committed = self.state in _FINAL and v.b is not None and v.b.x >= self.commit_x
        if held is None or committed or researches >= self.config.hold_research_max:
            return None
        self._reset_requested = True
        return "%s: forgetting the dock, searching again (%d of %d)" % (
            held, researches + 1, self.config.hold_research_max)

    def _when_long_hold(self, v: _View) -> Optional[str]:
        held = self._held_too_long(v)
        return None if held is None else "aborted: " + held

    def _when_search_timeout(self, v: _View) -> Optional[str]:
        c = self.config
        assert self._t_state is not None
        if v.belief is None and c.search_timeout > 0 and v.t - self._t_state > c.search_timeout:
            return "aborted: no dock found within %.0f s" % c.search_timeout
        return None

    def _when_dock_found(self, v: _View) -> Optional[str]:
        if v.belief is None:
            return None
        return "dock found at (%.2f, %.2f, %.0f deg): approaching the pre-dock point" % (
            v.belief.x, v.belief.y, math.degrees(v.belief.yaw))

    def _to_predock(self, v: _View) -> float:
        assert v.b is not None
        return math.hypot(v.b.x - self.predock_x, v.b.y)

    def _when_at_predock(self, v: _View) -> Optional[str]:
        d = self._to_predock(v)
        return "at the pre-dock point (%.2f m): turning onto the dock axis" % d if d <= self.config.predock_radius \
            else None

    def _when_drifted(self, v: _View) -> Optional[str]:
        d = self._to_predock(v)
        return "drifted %.2f m from the pre-dock point: approaching again" % d if d > self.config.realign_radius \
            else None

    def _when_aligned(self, v: _View) -> Optional[str]:
        b, c = v.b, self.config
        assert b is not None
        if abs(b.yaw) <= c.align_heading_tol and abs(b.y) <= c.align_lateral_tol:
            return "aligned (heading error %.1f deg, %.2f m off the axis): going in" % (math.degrees(-b.yaw), b.y)
        return None

    def _when_aligned_off_axis(self, v: _View) -> Optional[str]:
        assert v.b is not None
        if abs(v.b.yaw) <= self.config.align_heading_tol:
            return "aligned but %.2f m off the axis: approaching the pre-dock point again" % v.b.y
        return None

    def _when_rejecting(self, v: _View) -> Optional[str]:
        n, c = v.fs.consecutive_rejections, self.config
        if c.final_pause_rejections > 0 and n >= c.final_pause_rejections:
            return "%d consecutive estimates rejected (%s): holding still" % (n, v.fs.last_reason)
        return None

    def _when_agreeing(self, v: _View) -> Optional[str]:
        if self._when_rejecting(v) is None:
            return "estimates agree with the belief again: going in"
        return None

    def _lasted(self, key: str, condition: bool, t: float, duration: float) -> bool:
        """``condition`` has held continuously for ``duration`` [s] in this state (timer ``key``)."""
        if not condition:
            self._since.pop(key, None)
            return False
        return t - self._since.setdefault(key, t) >= duration

    def _when_docked(self, v: _View) -> Optional[str]:
        b, c, geo = v.b, self.config, self.geometry
        assert b is not None
        margin = area_margin(b, Pose2D.identity(), geo.hull, geo.dock)
        inside = margin >= c.docked_margin and abs(b.yaw) <= c.docked_heading_tol
        if self._lasted("docked", inside, v.t, c.docked_dwell):
            return "docked: footprint %.2f m inside the area, heading error %.1f deg" % (
                margin, math.degrees(-b.yaw))
        return None

    def _when_misaligned_outside(self, v: _View) -> Optional[str]:
        b, c = v.b, self.config
        assert b is not None
        off = b.x < self.commit_x and (abs(b.y) > c.final_max_lateral or abs(b.yaw) > c.final_max_heading)
        if not self._lasted("misaligned", off, v.t, c.final_misalign_time):
            return None
        return ("misaligned (%.2f m off the axis, heading error %.0f deg) before the commit line: approaching the "
                "pre-dock point again" % (b.y, math.degrees(-b.yaw)))

    def _when_beside_the_dock(self, v: _View) -> Optional[str]:
        b, c = v.b, self.config
        assert b is not None
        half = 0.5 * self.geometry.dock.footprint_width
        out = b.x >= self.commit_x and abs(b.y) > half
        if not self._lasted("beside", out, v.t, c.final_misalign_time):
            return None
        return "carried %.2f m off the axis past the commit line, beside the dock (beyond %.2f m): backing out" % (
            b.y, half)

    def _stalled(self, v: _View) -> bool:
        """Past the commit line, the boat's x in D has spanned under ``stall_progress`` over ``stall_time``."""
        b, c = v.b, self.config
        assert b is not None
        if c.stall_time <= 0 or b.x < self.commit_x:
            self._window.clear()
            return False
        if not self._window or self._window[-1][0] != v.t:  # one sample per cycle (two guards look)
            self._window.append((v.t, b.x))
        while v.t - self._window[0][0] > c.stall_time:
            self._window.popleft()
        if v.t - self._window[0][0] < c.stall_time - 0.25:
            return False  # not watched long enough yet
        xs = [x for _, x in self._window]
        return max(xs) - min(xs) < c.stall_progress

    def _when_stalled_near(self, v: _View) -> Optional[str]:
        assert v.b is not None
        to_go = self.config.final_goal_inset - v.b.x
        if to_go > self.config.push_max_to_go or not self._stalled(v):
            return None
        return "no progress for %.1f s with %.2f m to go: pushing in" % (self.config.stall_time, to_go)

    def _when_stalled_far(self, v: _View) -> Optional[str]:
        assert v.b is not None
        if not self._stalled(v):
            return None
        return "no progress for %.1f s with %.2f m to go: wedged at the mouth, backing out" % (
            self.config.stall_time, self.config.final_goal_inset - v.b.x)

    def _when_moving(self, v: _View) -> Optional[str]:
        b, c = v.b, self.config
        assert b is not None and self._t_state is not None
        if self._push_x is None:
            self._push_x = b.x
        x0 = self._push_x
        if b.x - x0 >= c.stall_progress:
            return "moving in again (%.2f m): going in" % (b.x - x0)
        if v.t - self._t_state >= c.push_time:
            return "no progress in %.1f s of pushing: going in" % c.push_time
        return None

    def _when_backed_out(self, v: _View) -> Optional[str]:
        b, c = v.b, self.config
        assert b is not None and self._t_state is not None
        if b.x < self.commit_x:
            return "backed out behind the commit line: approaching the pre-dock point again"
        if v.t - self._t_state > c.backout_timeout:
            return "back-out not done in %.0f s: approaching the pre-dock point again" % c.backout_timeout
        return None

    # -- goals ----------------------------------------------------------------

    def _goal_of(self, v: _View) -> Optional[Pose2D]:
        """The goal the current state hands the controller (module docstring)."""
        c, s, boat, belief, b = self.config, self.state, v.boat, v.belief, v.b
        if s == "SEARCH":
            return Pose2D.make(boat.x, boat.y, boat.yaw + c.search_yaw_step) if c.search_spin else None
        if belief is None or b is None:
            return self._goal
        if s == "APPROACH":
            return belief.compose(Pose2D(self.predock_x, 0.0, 0.0))
        if s == "ALIGN":
            return Pose2D.make(boat.x, boat.y, belief.yaw)
        if s == "TRACK":
            return self._carrot(v)
        if s == "HOLD":
            return boat
        if s == "PUSH":
            return belief.compose(Pose2D(b.x + c.push_distance, b.y, 0.0))
        if s == "BACK_OUT":
            return boat.compose(Pose2D(-c.backout_distance, 0.0, 0.0))
        assert s == "DOCKED"
        if self._when_rejecting(v) is not None:
            self.reason = "DOCKED: holding still, %d consecutive estimates rejected" % v.fs.consecutive_rejections
            return boat
        if not self.reason.startswith("docked:"):
            self.reason = "DOCKED: holding at the final goal"
        return belief.compose(Pose2D(c.final_goal_inset + c.docked_hold_inset, b.y, 0.0))

    def _carrot(self, v: _View) -> Pose2D:
        """TRACK's goal: ``final_lookahead`` ahead of the boat, at most the final goal; D's yaw.

        Laterally: the axis, moved across it by the cross-track integral; within the last
        ``final_lookahead`` blended toward the boat's own offset, so the pursuit angle
        atan((y_aim - y) / lookahead) stays what it was there.
        """
        c, b, belief = self.config, v.b, v.belief
        assert b is not None and belief is not None
        lim = c.final_cross_track_max
        if self._t_state != v.t:  # from the cycle after TRACK began
            self._cross_track_integral = min(lim, max(-lim, self._cross_track_integral
                                                      + c.final_cross_track_ki * b.y * v.dt))
        carrot_x = min(b.x + c.final_lookahead, c.final_goal_inset)
        near = min(1.0, max(0.0, 1.0 - (carrot_x - b.x) / c.final_lookahead))
        carrot_y = near * b.y + (1.0 - near) * -self._cross_track_integral
        return belief.compose(Pose2D(carrot_x, carrot_y, 0.0))

    def _status(self, v: _View) -> str:
        """The reason text of a cycle without a transition."""
        s, b = self.state, v.b
        if s == "SEARCH":
            if self._t_state == v.t:  # in the cycle it began, the reason is why (a re-search's hold)
                return self.reason
            return "SEARCH: %s, waiting for consistent dock estimates" % (
                "turning in place" if self.config.search_spin else "no goal")
        if b is None:
            return self.reason
        if s == "APPROACH":
            return "APPROACH: %.1f m to the pre-dock point" % self._to_predock(v)
        if s == "ALIGN":
            return "ALIGN: heading error %.1f deg, %.2f m off the axis" % (math.degrees(-b.yaw), b.y)
        if s == "TRACK":
            return "TRACK: %.2f m to go, %.2f m off the axis, heading error %.1f deg%s" % (
                self.config.final_goal_inset - b.x, b.y, math.degrees(-b.yaw),
                " (committed)" if b.x >= self.commit_x else "")
        if s == "HOLD":
            return "HOLD: %d consecutive estimates rejected (%s)" % (v.fs.consecutive_rejections, v.fs.last_reason)
        if s == "PUSH":
            return "PUSH: %.2f m to go" % (self.config.final_goal_inset - b.x)
        if s == "BACK_OUT":
            return "BACK_OUT: %.2f m to the commit line" % (b.x - self.commit_x)
        return self.reason

    # -- internals ------------------------------------------------------------

    def _goto(self, t: float, state: str, reason: str) -> None:
        p0, p1 = self.phase, PHASE_OF[state]
        if p0 != p1 and (p0, p1) not in ALLOWED_TRANSITIONS:
            raise SupervisorError("transition %s -> %s is not allowed" % (self.state, state))
        self.transitions.append(Transition(t, p0, p1, reason, self.state, state))
        counts = self.rule_counts
        if state == "SEARCH":
            counts["searches"] += 1
        elif state == "BACK_OUT":
            counts["back_outs"] += 1
        elif state == "HOLD":
            counts["holds"] += 1
        elif state == "PUSH":
            counts["pushes"] += 1
        elif state == "APPROACH" and self.state in _FINAL:
            counts["reapproaches"] += 1
        if state == "TRACK" and self.state not in ("HOLD", "PUSH"):
            self._cross_track_integral = 0.0
        self.state = state
        self.reason = reason
        self._t_state = t
        self._since.clear()
        self._window.clear()
        self._push_x = None
        if state == "ABORTED":
            self._goal = None

    def _check_clock(self, t: float) -> bool:
        """Note time ``t``; True (every timer moved by the jump) if the clock jumped (module docstring)."""
        try:
            t = float(t)
        except (TypeError, ValueError):
            return False
        last = self._t_last
        if not math.isfinite(t):
            return False
        self._t_last = t
        if last is None or (last - CLOCK_BACK_TOLERANCE <= t <= last + CLOCK_FORWARD_JUMP):
            return False
        shift = t - last
        if self._t_start is not None:
            self._t_start += shift
        if self._t_state is not None:
            self._t_state += shift
        self._since = {k: v + shift for k, v in self._since.items()}
        self._window = collections.deque((tw + shift, x) for tw, x in self._window)
        self._t_clock_jump = t
        self.clock_jumps += 1
        self.last_clock_jump = ("the clock jumped %s %.3f s (from %r to %r) in %s: timers moved with it "
                                "(%d so far)" % ("back" if shift < 0 else "ahead", abs(shift), last, t,
                                                 self.state, self.clock_jumps))
        return True

    def _hold_start(self, t: float, hold_since: float) -> float:
        """When a filter hold began, for its timeout: not before the last clock jump, never after ``t``."""
        j = self._t_clock_jump
        if j is not None and (hold_since < j or hold_since > t):
            return j
        return hold_since


def _plausible(pose: Pose2D) -> bool:
    """``pose`` is finite and within the physical bounds the dock filter also applies."""
    try:
        x, y, yaw = float(pose.x), float(pose.y), float(pose.yaw)
    except (TypeError, ValueError):
        return False
    return (all(math.isfinite(v) for v in (x, y, yaw)) and max(abs(x), abs(y)) <= MAX_POSE_COORDINATE
            and abs(yaw) <= MAX_POSE_YAW)


def sync_filter(supervisor: DockingSupervisor, dock_filter: DockFilter, t: float) -> List[str]:
    """After ``supervisor.update``: carry out what it asks of the dock filter; what was done, for the log.

    A re-search forgets the belief (``reset``); ``freeze_belief`` freezes or
    thaws it (``set_frozen``; in ``first_estimate`` mode the belief stays frozen
    anyway). pbvs_node, the simulated docking driver and the closed-loop library
    all go through here (:class:`~usv_docking.pbvs.core.PbvsCore`), so they behave the same.
    """
    done = []
    if supervisor.take_reset_request():
        dock_filter.reset()
        done.append("dock belief forgotten: %s" % supervisor.reason)
    if dock_filter.config.mode == "every_frame" and supervisor.freeze_belief != dock_filter.state(t).frozen:
        dock_filter.set_frozen(supervisor.freeze_belief, t)
        done.append("dock belief %s" % ("frozen for the final approach" if supervisor.freeze_belief else "thawed"))
    return done
