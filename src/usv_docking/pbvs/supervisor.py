"""DockingSupervisor: the docking phase machine and the goal it hands to the controller.

Time is passed in; no rospy. Each cycle pbvs_node calls::

    out = supervisor.update(now, world_T_base, dock_filter.state(now))

and publishes ``out.goal`` (a Pose2D in the world frame W) through tf2 as
``dock_goal``; ``out.goal is None`` means "command nothing" (the controller
times the goal out and goes neutral).

Phases (values of ``msg/DockingState.msg``) and the goal in each, with the
dock frame D from the filter's belief W_T_D (x into the dock, opening at
x = -0.75, see :mod:`usv_docking.pbvs.success`):

* IDLE: nothing commanded until :meth:`DockingSupervisor.start`.
* SEARCH: waiting for the filter's first belief. With ``search_spin`` the goal
  is the boat's own position with a yaw ``search_yaw_step`` ahead of its own,
  so the controller turns in place (no translation) until the dock comes into
  the camera's view; otherwise no goal.
* APPROACH: the pre-dock point P = D * (-(0.75 + predock_distance), 0, 0) with
  D's yaw: on the dock's axis, outside the opening, facing in. The controller
  turns toward P and drives there; the goal yaw only matters on arrival.
* ALIGN (within ``predock_radius`` of P): the goal is the boat's own position
  with D's yaw, so the controller is always inside its arrival radius and turns
  in place, the short way, onto the axis. (Handing it P itself, 0.2-0.4 m
  away, made it chase P's bearing: a boat that had coasted past P turned
  round towards it, up to 180 degrees, with the dock out of the camera's view
  for tens of seconds.) Done when the heading error is below
  ``align_heading_tol`` and the boat is within ``align_lateral_tol`` of the
  axis; aligned in heading but further off the axis (the wind drifted it
  while it turned), it approaches P again.
* FINAL: a carrot on the axis, ``final_lookahead`` ahead of the boat's
  projection onto it, saturating at D * (``final_goal_inset``, 0, 0). Chasing
  a point on the axis ahead of it makes the boat converge onto the axis
  instead of cutting the corner to D, and it only ever asks for turning and
  driving forward. Two refinements for the crosswind that pushed hulls into
  the side blocks: integral line-of-sight guidance (the carrot moves
  ``final_cross_track_ki`` * integral of the cross-track error, at most
  ``final_cross_track_max``, to the other side of the axis, so a steady drift
  is crabbed against instead of settling off the axis), and inside the last
  ``final_lookahead`` the carrot's lateral offset blends toward the boat's own,
  so the pursuit angle stays what it was at ``final_lookahead`` instead of
  steepening into the blocks as the carrot stops at the final goal. The goal sits slightly inside D because the controller
  stops within its arrival radius short of the goal, and the hull has only
  0.2 m to spare fore and aft. After ``final_pause_rejections`` consecutive
  rejected estimates the goal becomes the boat's own pose (pause): the
  belief may be wrong (a VIO pose jump) and the blocks are close; steering
  resumes once the filter accepts an estimate or re-initialises.
* DOCKED: the footprint is inside the docking area with ``docked_margin`` to
  spare and the heading error below ``docked_heading_tol``, continuously for
  ``docked_dwell``. The goal is the final goal D * (``final_goal_inset``,
  y, 0) at the boat's own lateral offset y (the hull cannot move sideways, and a
  goal beside it would make the controller turn toward it), which the boat is
  then within the controller's arrival radius of, so
  the controller is neutral but for lining up the yaw, and it drives back in
  if a current pushes the boat out. It follows the belief (not a pose latched
  in the world), so a VIO pose jump is corrected once the filter recovers;
  while estimates are being rejected (``final_pause_rejections``) the goal is
  the boat's own pose instead.
* ABORTED: no goal; ``reason`` says why.

A filter hold longer than ``hold_abort_timeout`` in APPROACH, ALIGN or FINAL
before the commit line (the dock out of view, estimates disagreeing with the
belief) does not abort at once: the supervisor asks the caller to forget the
belief (:meth:`DockingSupervisor.take_reset_request`, pbvs_node then calls
``DockFilter.reset``) and SEARCHes again, turning in place until consistent
estimates re-initialise the belief; after ``hold_research_max`` such
re-searches it aborts.

Why it is shaped like this (the underactuated hull; the paper's two failures
began with a large heading error near the dock): the boat is never asked to
move sideways. Every goal is reached by turning, then driving forward. The
big turns happen at P, far enough out that the hull can turn in place
without touching the dock: P must lie outside the *commit line*, which is
``turning_radius(hull) + turn_clearance`` in front of the dock's mouth
(checked at construction). In FINAL, while the boat is still outside the
commit line, a lateral offset beyond ``final_max_lateral`` or a heading error
beyond ``final_max_heading`` lasting ``final_misalign_time`` sends it back to
APPROACH (turn, go back out to P, align again) instead of letting it hit the
blocks. Past the commit line it can no longer turn safely and is committed,
until a back-out (see ``_stall``): one that ends, or times out, beyond those
same bounds sends it back to APPROACH instead of in again.

A clock that jumps: the phase timers (time since start, in the phase, misaligned, in the
docked dwell, backing out, pushing, the stall window) are differences of the times passed
in. A time more than :data:`CLOCK_BACK_TOLERANCE` before the previous one (simulated time
restarting, a bag looping, a one-off glitch ahead coming back) or more than
:data:`CLOCK_FORWARD_JUMP` after it (a ``/clock`` reset forward: pbvs_node calls
:meth:`~DockingSupervisor.update` every cycle, so a gap that long is not a pause) would make
them negative, freezing the phase until the clock caught up, or huge, aborting or skipping it.
Such a jump moves every timer by the jump, so each keeps the time it had counted;
:attr:`~DockingSupervisor.clock_jumps` counts it and
:attr:`~DockingSupervisor.last_clock_jump` says what happened (pbvs_node logs it and puts it
on ``/diagnostics``). A filter hold that began before the jump (or after it, on the old
time line) counts from the jump. The dock filter forgets its belief when its clock goes back
(its own rule): a docking that loses its belief that way searches again (a re-search, no
abort).

Transitions (anything else raises :class:`SupervisorError`, an internal bug):
IDLE -> SEARCH -> APPROACH -> ALIGN -> FINAL -> DOCKED in order; fall-backs
ALIGN -> APPROACH (drifted beyond ``realign_radius`` from P, or aligned but
beyond ``align_lateral_tol`` off the axis) and FINAL -> APPROACH (misaligned
before the commit line, or at the end of a back-out past it); APPROACH / ALIGN / FINAL -> SEARCH (a long filter
hold, see above); any -> ABORTED
(:meth:`~DockingSupervisor.abort`, the filter holding longer than
``hold_abort_timeout``, ``search_timeout``, ``docking_timeout``, the belief
lost); ABORTED / DOCKED -> SEARCH on :meth:`~DockingSupervisor.start`; APPROACH / ALIGN /
FINAL -> SEARCH when the dock filter forgot the belief because its clock went back.
"""

from __future__ import annotations

import collections
import dataclasses
import math
from typing import Any, Deque, Dict, List, Mapping, NamedTuple, Optional

from usv_docking.geometry import Pose2D, wrap_angle
from usv_docking.pbvs.dock_filter import (
    CLOCK_BACK_TOLERANCE,
    MAX_POSE_COORDINATE,
    MAX_POSE_YAW,
    DockFilter,
    FilterConfig,
    FilterState,
    PbvsConfigError,
    config_from_mapping,
    config_param,
)
from usv_docking.pbvs.success import (
    DockGeometry,
    HullGeometry,
    area_margin,
    forward_extent,
    lateral_half_extent,
    turning_radius,
)

__all__ = [
    "IDLE",
    "SEARCH",
    "APPROACH",
    "ALIGN",
    "FINAL",
    "DOCKED",
    "ABORTED",
    "PHASE_NAMES",
    "ALLOWED_TRANSITIONS",
    "SupervisorError",
    "SupervisorConfig",
    "GeometryConfig",
    "NodeConfig",
    "PbvsConfig",
    "load_pbvs_config",
    "Output",
    "RULES",
    "Transition",
    "CLOCK_BACK_TOLERANCE",
    "CLOCK_FORWARD_JUMP",
    "DockingSupervisor",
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

#: Every transition the supervisor may make (from, to).
ALLOWED_TRANSITIONS = frozenset(
    [(IDLE, SEARCH), (SEARCH, APPROACH), (APPROACH, ALIGN), (ALIGN, FINAL), (FINAL, DOCKED),
     (ALIGN, APPROACH), (FINAL, APPROACH), (DOCKED, SEARCH), (ABORTED, SEARCH),
     (APPROACH, SEARCH), (ALIGN, SEARCH), (FINAL, SEARCH)]
    + [(p, ABORTED) for p in PHASE_NAMES if p != ABORTED]
)

_ACTIVE = (APPROACH, ALIGN, FINAL)

#: A step between two consecutive times passed in longer than this is a clock jump, not a pause [s]
#: (pbvs_node calls update at ``node/rate_hz``; the longest timeout, ``docking_timeout``, is 300 s).
CLOCK_FORWARD_JUMP = 600.0


class SupervisorError(RuntimeError):
    """A transition the phase machine does not allow: a bug, never bad input."""


# --------------------------------------------------------------------------- configuration


@dataclasses.dataclass(frozen=True)
class SupervisorConfig:
    """Every phase-machine parameter (``~supervisor/<name>`` of pbvs_node); see ``config/pbvs.yaml``."""

    predock_distance: float = config_param(2.5, "m", "pre-dock point P this far outside the opening, on the axis",
                                     0.0, 50.0, lo_open=True)
    predock_radius: float = config_param(0.4, "m", "APPROACH -> ALIGN within this of P (> controller arrival_radius)",
                                   0.0, 10.0, lo_open=True)
    realign_radius: float = config_param(1.0, "m", "ALIGN -> APPROACH when drifted this far from P", 0.0, 20.0,
                                   lo_open=True)
    align_heading_tol: float = config_param(0.26, "rad", "ALIGN -> FINAL below this heading error (15 deg)", 0.0,
                                      math.pi, lo_open=True)
    align_lateral_tol: float = config_param(0.4, "m", "ALIGN -> FINAL within this of the axis", 0.0, 5.0, lo_open=True)
    final_lookahead: float = config_param(1.0, "m", "FINAL carrot this far ahead of the boat along the axis", 0.0, 10.0,
                                    lo_open=True)
    final_goal_inset: float = config_param(0.0, "m", "final goal this far inside D along x (controller stops short)",
                                     -0.5, 0.5)
    final_cross_track_ki: float = config_param(0.1, "1/s", "FINAL integral line-of-sight gain on the cross-track "
                                               "error (0: pure pursuit)", 0.0, 5.0)
    final_cross_track_max: float = config_param(0.4, "m", "FINAL carrot moved at most this far across the axis",
                                                0.0, 2.0)
    final_max_lateral: float = config_param(0.55, "m", "FINAL -> APPROACH beyond this off the axis (before commit)",
                                      0.0, 5.0, lo_open=True)
    final_max_heading: float = config_param(0.7, "rad", "FINAL -> APPROACH beyond this heading error (40 deg)", 0.0,
                                      math.pi, lo_open=True)
    final_misalign_time: float = config_param(0.5, "s", "misalignment must last this long to fall back", 0.0, 60.0)
    turn_clearance: float = config_param(0.1, "m", "room kept between the turning hull and the dock's mouth", 0.0, 5.0)
    final_pause_rejections: int = config_param(3, "-", "FINAL and DOCKED pause (goal = own pose) after this many "
                                               "consecutive rejected estimates (0: never)", 0, 1000)
    final_freeze_distance: float = config_param(
        2.5, "m", "in FINAL and DOCKED, within this of D the dock belief is frozen (freeze_belief): the last "
        "metres run on VIO, which drifts centimetres over them, not on close-up estimates (0: never)", 0.0, 20.0)
    stall_time: float = config_param(
        3.0, "s", "in the frozen final approach past the commit line, the boat making less than stall_progress along "
        "the axis for this long is stalled: pushed in (touch), or backed out (0: never)", 0.0, 60.0)
    stall_progress: float = config_param(0.03, "m", "progress along the dock axis below which the boat is stalled",
                                         0.0, 1.0, lo_open=True)
    touch_max_to_go: float = config_param(
        0.6, "m", "stalled with at most this left to the final goal: push in; still stalled after touch_push_time, "
        "the hull rests on the back wall, and the frozen belief is moved so that it does", 0.0, 2.0)
    touch_push_distance: float = config_param(0.5, "m", "the push's goal this far ahead of the boat along the axis",
                                              0.0, 2.0, lo_open=True)
    touch_push_time: float = config_param(3.0, "s", "a push that makes no progress this long is a touch", 0.0, 60.0,
                                          lo_open=True)
    backout_distance: float = config_param(
        0.15, "m", "stalled further out than touch_max_to_go (wedged at the mouth): back out astern along the "
        "boat's heading, goal this far behind it, to clear the commit line, then approach again", 0.0, 1.0,
        lo_open=True)
    backout_timeout: float = config_param(30.0, "s", "a back-out that has not got where it backs out to this long "
                                          "gives up and resumes the final approach", 0.0, 120.0, lo_open=True)
    backout_clearance: float = config_param(
        0.3, "m", "wedged with a side on an arm's tip, the belief is moved across to put it there; the boat backs out "
        "this far and goes in again (without that, to the commit line and approaches again)", 0.0, 2.0, lo_open=True)
    wedge_side_yaw: float = config_param(
        0.21, "rad", "wedged with the bow turned at least this far (12 deg), the side it turns toward rests on that "
        "arm's tip; turned less, the bow corner on the side the boat is offset to does", 0.0, math.pi / 2)
    wedge_min_offset: float = config_param(
        0.05, "m", "turned less than wedge_side_yaw and believed closer than this to the axis, the side cannot be "
        "told", 0.0, 1.0)
    wedge_moves_max: int = config_param(
        1, "-", "across-moves of the belief per final approach; wedged again after that, the belief is not to be "
        "trusted across: back out to the commit line and approach again (the belief re-estimated)", 0, 100)
    touch_repeat_window: float = config_param(
        0.1, "m", "a stall within this of where the last push began is a touch at once (a hull that turns a "
        "little against the back wall when pushed, then settles back)", 0.0, 1.0)
    touch_lateral_inset: float = config_param(
        0.05, "m", "a touch puts a hull believed beside the arms back between them with this much to spare, so the "
        "moved belief has the footprint inside, not on the area's edge", 0.0, 0.5)
    docked_margin: float = config_param(0.0, "m", "DOCKED needs the footprint this far inside the area", 0.0, 0.5)
    docked_heading_tol: float = config_param(0.26, "rad", "DOCKED needs the heading error below this (15 deg)", 0.0,
                                       math.pi, lo_open=True)
    docked_dwell: float = config_param(1.0, "s", "DOCKED conditions must hold this long", 0.0, 60.0)
    docked_hold_inset: float = config_param(
        0.25, "m", "DOCKED holds its goal this much further into the dock than the final goal: the controller "
        "stops within its arrival radius (0.2 m) of a goal, so from where DOCKED is declared the hull creeps on; one "
        "that came to rest at the area's stern edge would have no room left for a gust to push it back (the back "
        "wall stops it if the belief puts the goal beyond)", 0.0, 0.5)
    search_spin: bool = config_param(True, "-", "SEARCH turns the boat in place to bring the dock into view")
    search_yaw_step: float = config_param(0.5, "rad", "SEARCH goal yaw this far ahead of the boat's (CCW)", -math.pi,
                                    math.pi)
    search_timeout: float = config_param(120.0, "s", "ABORTED if SEARCH finds no dock this long (0: never)", 0.0, 1e5)
    hold_abort_timeout: float = config_param(15.0, "s", "a filter hold this long while docking: forget the belief "
                                             "and SEARCH again (ABORTED past the commit line or after "
                                             "hold_research_max re-searches)", 0.0, 1e5, lo_open=True)
    hold_research_max: int = config_param(3, "-", "re-searches after long holds before ABORTED (0: abort at once)",
                                          0, 1000)
    docking_timeout: float = config_param(300.0, "s", "ABORTED if not DOCKED this long after start (0: never)", 0.0,
                                    1e5)


@dataclasses.dataclass(frozen=True)
class GeometryConfig:
    """Hull and dock dimensions (``~geometry/<name>``): paper Table "Hardware specifications"."""

    hull_length: float = config_param(1.1, "m", "hull footprint length", 0.0, 20.0, lo_open=True)
    hull_width: float = config_param(0.78, "m", "hull footprint width", 0.0, 20.0, lo_open=True)
    hull_center_x: float = config_param(0.0, "m", "footprint centre ahead of base_link", -10.0, 10.0)
    area_length: float = config_param(1.5, "m", "docking area along the dock axis", 0.0, 50.0, lo_open=True)
    area_width: float = config_param(1.5, "m", "docking area across the dock axis", 0.0, 50.0, lo_open=True)
    footprint_length: float = config_param(2.5, "m", "dock's outer footprint along the axis", 0.0, 50.0, lo_open=True)
    footprint_width: float = config_param(2.5, "m", "dock's outer footprint across the axis", 0.0, 50.0, lo_open=True)
    success_max_heading_error: float = config_param(0.349066, "rad", "success rule: heading error at most this "
                                                    "(20 deg)", 0.0, math.pi, lo_open=True)

    def __post_init__(self) -> None:
        if self.footprint_length < self.area_length or self.footprint_width < self.area_width:
            raise PbvsConfigError("geometry/footprint_* must be at least geometry/area_*")
        if self.hull_width > self.area_width or self.hull_length > self.area_length:
            raise PbvsConfigError("geometry: the hull (%.2f x %.2f m) does not fit the docking area (%.2f x %.2f m)"
                                  % (self.hull_length, self.hull_width, self.area_length, self.area_width))

    @property
    def hull(self) -> HullGeometry:
        return HullGeometry(self.hull_length, self.hull_width, self.hull_center_x)

    @property
    def dock(self) -> DockGeometry:
        return DockGeometry(self.area_length, self.area_width, self.footprint_length, self.footprint_width)


@dataclasses.dataclass(frozen=True)
class NodeConfig:
    """What pbvs_node itself reads (``~node/<name>``); not used by this library."""

    rate_hz: float = config_param(10.0, "Hz", "supervisor cycle and tf2 broadcast rate", 0.1, 200.0)
    dock_frame: str = config_param("dock", "-", "tf2 child frame of the filtered W_T_D")
    goal_frame: str = config_param("dock_goal", "-", "tf2 child frame of the goal handed to the controller")
    autostart: bool = config_param(False, "-", "start docking at launch (else wait for the start service)")
    reset_filter_on_start: bool = config_param(True, "-", "forget the dock belief on every start")


class PbvsConfig(NamedTuple):
    """All of ``config/pbvs.yaml``, validated."""

    filter: FilterConfig
    supervisor: SupervisorConfig
    geometry: GeometryConfig
    node: NodeConfig


_SECTIONS = {"filter": FilterConfig, "supervisor": SupervisorConfig, "geometry": GeometryConfig,
             "node": NodeConfig}


def load_pbvs_config(params: Optional[Mapping[str, Any]]) -> PbvsConfig:
    """Validate pbvs_node's private parameters (``rospy.get_param("~")`` or the parsed YAML).

    Sections ``filter``, ``supervisor``, ``geometry``, ``node``; a missing key
    takes its default, anything unknown or out of range raises
    :class:`PbvsConfigError`. Keys outside these sections are ignored only if
    they are not mappings (so the node may keep scalar params of its own).
    """
    params = dict(params or {})
    for key, value in params.items():
        if key not in _SECTIONS and isinstance(value, Mapping):
            raise PbvsConfigError("unknown parameter section %r (expected %s)" % (key, ", ".join(_SECTIONS)))
    out = {}
    for name, cls in _SECTIONS.items():
        section = params.get(name) or {}
        if not isinstance(section, Mapping):
            raise PbvsConfigError("%s must be a mapping, got %r" % (name, section))
        out[name] = config_from_mapping(cls, section, name)
    cfg = PbvsConfig(**out)
    DockingSupervisor(cfg.supervisor, cfg.geometry)  # cross-checks between sections
    return cfg


# --------------------------------------------------------------------------- outputs


#: The recovery rules the supervisor counts per docking (:attr:`DockingSupervisor.rule_counts`,
#: DockingState's fields of the same names): ``back_outs`` wedged at the mouth, backing out;
#: ``push_ins`` stalled near the back wall, pushing in; ``touches`` taken as touching the back
#: wall (the belief moved there); ``reapproaches`` FINAL sent back to APPROACH; ``searches``
#: (re)searches for the dock, the first included.
RULES = ("back_outs", "push_ins", "touches", "reapproaches", "searches")


class Output(NamedTuple):
    """One supervisor cycle's result (what DockingState carries, plus the dock-frame view).

    ``goal``: in W, None means command nothing. ``distance_error`` [m] and
    ``heading_error`` [rad] (goal yaw minus boat yaw, wrapped) are to the goal,
    NaN without a goal or odometry. ``dock``: the belief W_T_D used.
    ``dock_T_base``: the boat in D (x along the axis, y off it), when known.
    ``changed``: a transition happened in this cycle.
    """

    phase: int
    goal: Optional[Pose2D]
    reason: str
    distance_error: float
    heading_error: float
    dock: Optional[Pose2D] = None
    dock_T_base: Optional[Pose2D] = None
    changed: bool = False

    @property
    def phase_name(self) -> str:
        return PHASE_NAMES[self.phase]


class Transition(NamedTuple):
    t: float
    from_phase: int
    to_phase: int
    reason: str


# --------------------------------------------------------------------------- the supervisor


class DockingSupervisor:
    """The phase machine; see the module docstring. Time ``t`` is float seconds, passed in."""

    def __init__(self, config: Optional[SupervisorConfig] = None, geometry: Optional[GeometryConfig] = None):
        self.config = config if config is not None else SupervisorConfig()
        self.geometry = geometry if geometry is not None else GeometryConfig()
        c, dock, hull = self.config, self.geometry.dock, self.geometry.hull
        #: x in D of the pre-dock point P [m].
        self.predock_x = dock.opening_x - c.predock_distance
        #: x in D in front of which the hull can still turn in place clear of the dock [m].
        self.commit_x = dock.mouth_x - turning_radius(hull) - c.turn_clearance
        if self.predock_x > self.commit_x:
            raise PbvsConfigError(
                "supervisor/predock_distance %.2f m puts the pre-dock point (x = %.2f m in D) inside the commit "
                "line (x = %.2f m): the hull could not turn there clear of the dock; use at least %.2f m"
                % (c.predock_distance, self.predock_x, self.commit_x, dock.opening_x - self.commit_x))
        if c.realign_radius <= c.predock_radius:
            raise PbvsConfigError("supervisor/realign_radius must exceed supervisor/predock_radius")
        if c.final_max_lateral <= c.align_lateral_tol or c.final_max_heading <= c.align_heading_tol:
            raise PbvsConfigError("supervisor/final_max_* must exceed supervisor/align_*_tol, or FINAL could "
                                  "fall back right after ALIGN")
        self.phase = IDLE
        self.reason = "idle: waiting for start"
        self.transitions: Deque[Transition] = collections.deque(maxlen=200)
        self._t_start: Optional[float] = None
        self._t_phase: Optional[float] = None
        self._misaligned_since: Optional[float] = None
        self._docked_since: Optional[float] = None
        self._goal: Optional[Pose2D] = None
        self._cross_track_integral = 0.0  # [m]: ki * integral of the cross-track error in FINAL
        self._t_last: Optional[float] = None  # the previous update's time
        self._last_b: Optional[Pose2D] = None  # the boat in D at the previous update
        #: True in the last ``final_freeze_distance`` of FINAL and in DOCKED: the caller freezes
        #: the dock filter (``DockFilter.set_frozen``), see docs/pbvs.md.
        self.freeze_belief = False
        self._reset_requested = False  # the caller must forget the dock belief (a re-search)
        self._relocation: Optional[Pose2D] = None  # a new W_T_D for the frozen belief (a touch)
        self._progress: Deque[Any] = collections.deque()  # (t, x in D) in FINAL, for stall detection
        self._push: Optional[Any] = None  # (t, x in D) when a push began
        self._backout_since: Optional[float] = None
        self._backout_to: Optional[float] = None  # x in D a back-out ends at (None: the commit line)
        self._last_push_x: Optional[float] = None  # where the last push began, x in D
        self._touch_x: Optional[float] = None  # where the last touch put the boat in this final approach, x in D
        #: Wedge re-localisations since construction.
        self.wedges = 0
        self._wedge_moves = 0  # across-moves in this final approach
        #: Boat poses refused as implausible (see :meth:`update`) since construction.
        self.refused_poses = 0
        #: Clock jumps (module docstring) since construction, and what the last one was ("" before one).
        self.clock_jumps = 0
        self.last_clock_jump = ""
        self._t_clock_jump: Optional[float] = None  # the time passed in when the last jump was seen
        self._filter_clock_resets: Optional[int] = None  # the filter's clock_resets at the previous update
        #: How often each of :data:`RULES` fired since :meth:`start` (what DockingState reports).
        self.rule_counts: Dict[str, int] = dict.fromkeys(RULES, 0)

    @classmethod
    def from_params(cls, supervisor: Optional[Mapping[str, Any]] = None,
                    geometry: Optional[Mapping[str, Any]] = None) -> DockingSupervisor:
        """From the ``supervisor`` and ``geometry`` sections of pbvs.yaml; raises :class:`PbvsConfigError`."""
        return cls(config_from_mapping(SupervisorConfig, supervisor, "supervisor"),
                   config_from_mapping(GeometryConfig, geometry, "geometry"))

    @property
    def touches(self) -> int:
        """Touches of the back wall since :meth:`start` (``rule_counts["touches"]``)."""
        return self.rule_counts["touches"]

    # -- commands -------------------------------------------------------------

    def start(self, t: float) -> bool:
        """Begin docking (IDLE, DOCKED or ABORTED -> SEARCH). False if already docking."""
        self._check_clock(t)
        if self.phase not in (IDLE, DOCKED, ABORTED):
            return False
        self.rule_counts = dict.fromkeys(RULES, 0)
        self._goto(t, SEARCH, "started: searching for the dock")
        self._t_start = t
        self._reset_requested = False
        return True

    def take_relocation(self) -> Optional[Pose2D]:
        """Once after a touch: the W_T_D the caller moves its frozen belief to (``DockFilter.relocate``)."""
        pose, self._relocation = self._relocation, None
        return pose

    def take_reset_request(self) -> bool:
        """True once after a re-search began: the caller must now ``reset()`` the dock filter.

        Until it is taken, SEARCH treats the (old) belief as absent.
        """
        requested, self._reset_requested = self._reset_requested, False
        return requested

    def abort(self, t: float, reason: str) -> bool:
        """Stop docking now (any phase -> ABORTED, e.g. the abort service or an estop). False if already so."""
        self._check_clock(t)
        if self.phase == ABORTED:
            return False
        self._goto(t, ABORTED, "aborted: %s" % (reason,))
        return True

    @property
    def active(self) -> bool:
        """True while driving toward the dock (APPROACH, ALIGN, FINAL)."""
        return self.phase in _ACTIVE

    # -- the cycle ------------------------------------------------------------

    def update(self, t: float, world_T_base: Optional[Pose2D], filter_state: FilterState) -> Output:
        """One cycle at time ``t`` [s]: maybe one transition, then the goal for the controller.

        ``world_T_base``: the boat's pose W_T_B now (None if odometry is missing:
        the phase and goal are kept). ``filter_state``: ``DockFilter.state(t)``.

        A boat pose that is not finite or beyond physical bounds (|x|, |y| >
        ``MAX_POSE_COORDINATE``, |yaw| > ``MAX_POSE_YAW``: a broken transform) is
        refused before any arithmetic: the phase is kept, no goal is commanded
        (the controller holds neutral), the reason says why and
        :attr:`refused_poses` counts it. A belief beyond the same bounds is
        treated as no belief.

        A clock jump (module docstring) moves the phase timers by the jump first.
        """
        phase0 = self.phase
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
        filter_clock_reset = (self._filter_clock_resets is not None
                              and filter_state.clock_resets > self._filter_clock_resets)
        self._filter_clock_resets = filter_state.clock_resets
        self._check_aborts(t, filter_state, belief, filter_clock_reset)
        if self._reset_requested and self.phase == SEARCH:
            belief = None  # the caller has not forgotten the old belief yet

        d_T_b = None
        if belief is not None and world_T_base is not None:
            d_T_b = belief.inverse().compose(world_T_base)
        self._last_b = d_T_b

        if self.phase in (IDLE, ABORTED):
            self._goal = None
        elif self.phase == DOCKED:
            if world_T_base is not None and belief is not None:
                self._docked_goal(belief, world_T_base, filter_state)
        elif world_T_base is None:
            self.reason = "%s: no odometry, goal kept" % PHASE_NAMES[self.phase]
        elif self.phase == SEARCH:
            self._search(t, world_T_base, belief)
        else:
            assert belief is not None and d_T_b is not None  # _check_aborts aborted otherwise
            self._dock_phases(t, dt, belief, world_T_base, d_T_b, filter_state)

        if refused and self.phase not in (IDLE, ABORTED):
            self._goal = None
            self.reason = "%s: implausible boat pose (beyond %g m or not finite), refused: no goal, holding" % (
                PHASE_NAMES[self.phase], MAX_POSE_COORDINATE)

        if self.phase not in (FINAL, DOCKED):
            self.freeze_belief = False
        elif (not self.freeze_belief and d_T_b is not None and self.config.final_freeze_distance > 0
              and math.hypot(d_T_b.x, d_T_b.y) <= self.config.final_freeze_distance):
            self.freeze_belief = True  # stays until the boat leaves FINAL / DOCKED

        dist = heading = float("nan")
        if self._goal is not None and world_T_base is not None:
            dist = math.hypot(self._goal.x - world_T_base.x, self._goal.y - world_T_base.y)
            heading = wrap_angle(self._goal.yaw - world_T_base.yaw)
        return Output(self.phase, self._goal, self.reason, dist, heading, belief, d_T_b, self.phase != phase0)

    # -- internals ------------------------------------------------------------

    def _check_clock(self, t: float) -> bool:
        """Note time ``t``; True (every phase timer moved by the jump) if the clock jumped (module docstring)."""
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

        def moved(v: Optional[float]) -> Optional[float]:
            return None if v is None else v + shift

        self._t_start, self._t_phase = moved(self._t_start), moved(self._t_phase)
        self._misaligned_since, self._docked_since = moved(self._misaligned_since), moved(self._docked_since)
        self._backout_since = moved(self._backout_since)
        if self._push is not None:
            self._push = (self._push[0] + shift, self._push[1])
        self._progress = collections.deque((tp + shift, x) for tp, x in self._progress)
        self._t_clock_jump = t
        self.clock_jumps += 1
        self.last_clock_jump = ("the clock jumped %s %.3f s (from %r to %r) in %s: phase timers moved with it "
                                "(%d so far)" % ("back" if shift < 0 else "ahead", abs(shift), last, t,
                                                 PHASE_NAMES[self.phase], self.clock_jumps))
        return True

    def _hold_start(self, t: float, hold_since: float) -> float:
        """When a filter hold began, for its timeout: not before the last clock jump, never after ``t``."""
        j = self._t_clock_jump
        if j is not None and (hold_since < j or hold_since > t):
            return j
        return hold_since

    def _goto(self, t: float, phase: int, reason: str) -> None:
        if (self.phase, phase) not in ALLOWED_TRANSITIONS:
            raise SupervisorError("transition %s -> %s is not allowed" % (PHASE_NAMES[self.phase], PHASE_NAMES[phase]))
        self.transitions.append(Transition(t, self.phase, phase, reason))
        if phase == SEARCH and self.phase != SEARCH:
            self.rule_counts["searches"] += 1
        elif phase == APPROACH and self.phase == FINAL:
            self.rule_counts["reapproaches"] += 1
        self.phase = phase
        self.reason = reason
        self._t_phase = t
        self._misaligned_since = None
        self._docked_since = None
        self._cross_track_integral = 0.0
        self._progress.clear()
        self._push = None
        self._backout_since = None
        self._backout_to = None
        self._last_push_x = None
        self._touch_x = None
        self._wedge_moves = 0
        if phase == ABORTED:
            self._goal = None

    def _check_aborts(self, t: float, fs: FilterState, belief: Optional[Pose2D],
                      filter_clock_reset: bool = False) -> None:
        c = self.config
        if self.phase in (IDLE, DOCKED, ABORTED):
            return
        assert self._t_start is not None and self._t_phase is not None
        if c.docking_timeout > 0 and t - self._t_start > c.docking_timeout:
            self._goto(t, ABORTED, "aborted: not docked within %.0f s" % c.docking_timeout)
        elif self.phase == SEARCH:
            if belief is None and c.search_timeout > 0 and t - self._t_phase > c.search_timeout:
                self._goto(t, ABORTED, "aborted: no dock found within %.0f s" % c.search_timeout)
        elif belief is None and filter_clock_reset:
            self._goto(t, SEARCH, "the clock went back: the dock filter forgot the belief, searching again")
        elif belief is None:
            self._goto(t, ABORTED, "aborted: dock belief lost (filter reset?)")
        elif fs.holding and fs.hold_since is not None and t - self._hold_start(t, fs.hold_since) > c.hold_abort_timeout:
            held = "dock estimate on hold for %.1f s (%s)" % (t - self._hold_start(t, fs.hold_since), fs.hold_reason)
            committed = (self.phase == FINAL and self._last_b is not None and self._last_b.x >= self.commit_x)
            researches = self.rule_counts["searches"] - 1  # since start (whose search is the first)
            if researches < c.hold_research_max and not committed:
                self._reset_requested = True
                self._goto(t, SEARCH, "%s: forgetting the dock, searching again (%d of %d)" % (
                    held, researches + 1, c.hold_research_max))
            else:
                self._goto(t, ABORTED, "aborted: " + held)

    def _search(self, t: float, world_T_base: Pose2D, belief: Optional[Pose2D]) -> None:
        c = self.config
        if belief is not None:
            self._goto(t, APPROACH, "dock found at (%.2f, %.2f, %.0f deg): approaching the pre-dock point" % (
                belief.x, belief.y, math.degrees(belief.yaw)))
            self._goal = self._predock(belief)
            return
        if c.search_spin:
            self._goal = Pose2D.make(world_T_base.x, world_T_base.y, world_T_base.yaw + c.search_yaw_step)
            reason = "SEARCH: turning in place, waiting for consistent dock estimates"
        else:
            self._goal = None
            reason = "SEARCH: waiting for consistent dock estimates"
        if self._t_phase != t:  # in the cycle it began, the reason is why (a re-search's hold)
            self.reason = reason

    def _dock_phases(self, t: float, dt: float, belief: Pose2D, world_T_base: Pose2D, b: Pose2D,
                     fs: FilterState) -> None:
        """APPROACH, ALIGN and FINAL; ``b`` is the boat in D, ``dt`` [s] the step since the last cycle."""
        c, geo = self.config, self.geometry
        predock = self._predock(belief)
        to_p = math.hypot(b.x - self.predock_x, b.y)
        yaw_err = wrap_angle(-b.yaw)  # dock yaw minus boat yaw

        if self.phase == APPROACH:
            if to_p <= c.predock_radius:
                self._goto(t, ALIGN, "at the pre-dock point (%.2f m): turning onto the dock axis" % to_p)
                self._goal = Pose2D.make(world_T_base.x, world_T_base.y, belief.yaw)
            else:
                self.reason = "APPROACH: %.1f m to the pre-dock point" % to_p
                self._goal = predock
        elif self.phase == ALIGN:
            if to_p > c.realign_radius:
                self._goto(t, APPROACH, "drifted %.2f m from the pre-dock point: approaching again" % to_p)
                self._goal = predock
            elif abs(yaw_err) <= c.align_heading_tol and abs(b.y) <= c.align_lateral_tol:
                self._goto(t, FINAL, "aligned (heading error %.1f deg, %.2f m off the axis): going in" % (
                    math.degrees(yaw_err), b.y))
                self._goal = self._carrot(belief, b)
                return
            elif abs(yaw_err) <= c.align_heading_tol:
                self._goto(t, APPROACH, "aligned but %.2f m off the axis: approaching the pre-dock point again"
                           % b.y)
                self._goal = predock
            else:
                self.reason = "ALIGN: heading error %.1f deg, %.2f m off the axis" % (math.degrees(yaw_err), b.y)
                # Turn in place, the short way: the boat's own position with D's yaw.
                self._goal = Pose2D.make(world_T_base.x, world_T_base.y, belief.yaw)
        if self.phase != FINAL:
            return

        # FINAL: first the pause, then the fall-back, then success, then the carrot.
        n_rej = fs.consecutive_rejections
        if c.final_pause_rejections > 0 and n_rej >= c.final_pause_rejections:
            # The estimates disagree with the belief: it may be wrong (a VIO pose jump), and the
            # blocks are close. Neither steer nor fall back on it until the filter accepts an
            # estimate or re-initialises.
            self._goal = world_T_base
            self._misaligned_since = self._docked_since = None
            self.reason = "FINAL: paused, %d consecutive estimates rejected (%s)" % (n_rej, fs.last_reason)
            return
        lim = c.final_cross_track_max
        self._cross_track_integral = min(lim, max(-lim, self._cross_track_integral
                                                  + c.final_cross_track_ki * b.y * dt))
        misaligned = abs(b.y) > c.final_max_lateral or abs(yaw_err) > c.final_max_heading
        if misaligned and b.x < self.commit_x:
            if self._misaligned_since is None:
                self._misaligned_since = t
            if t - self._misaligned_since >= c.final_misalign_time:
                self._goto(t, APPROACH, "misaligned before the dock (%.2f m off the axis, heading error %.0f deg): "
                           "backing out to the pre-dock point" % (b.y, math.degrees(yaw_err)))
                self._goal = predock
                return
        else:
            self._misaligned_since = None

        if self._backout_since is not None:
            backed_off = self._backout_to is not None and b.x <= self._backout_to
            if not backed_off and self._backout_to is None and b.x < self.commit_x:
                self._goto(t, APPROACH, "backed out of the mouth (%.2f m off the axis, heading error %.0f deg): "
                           "approaching the pre-dock point again" % (b.y, math.degrees(yaw_err)))
                self._goal = predock
                return
            if not backed_off and t - self._backout_since <= c.backout_timeout:
                # Astern along the hull's own heading: inside the controller's arrival radius, so it
                # creeps back (max_reverse_speed) holding its yaw.
                self._goal = world_T_base.compose(Pose2D(-c.backout_distance, 0.0, 0.0))
                to = self.commit_x if self._backout_to is None else self._backout_to
                self.reason = "FINAL: wedged at the mouth, backing out (%.2f m to go back)" % (b.x - to)
                return
            # Backed off the arm, or the back-out timed out: in again, within the final bounds.
            self._backout_since = self._backout_to = None
            self._progress.clear()
            if misaligned:
                self._reapproach(t, predock, "backed off the arm" if backed_off else "back-out timed out", b, yaw_err)
                return

        final_x = c.final_goal_inset
        margin = area_margin(b, Pose2D.identity(), geo.hull, geo.dock)
        if margin >= c.docked_margin and abs(yaw_err) <= c.docked_heading_tol:
            if self._docked_since is None:
                self._docked_since = t
            if t - self._docked_since >= c.docked_dwell:
                self._goto(t, DOCKED, "docked: footprint %.2f m inside the area, heading error %.1f deg" % (
                    margin, math.degrees(yaw_err)))
                self._docked_goal(belief, world_T_base, fs)
                return
        else:
            self._docked_since = None

        if self._docked_since is None and self._stall(t, belief, world_T_base, b, final_x - b.x):
            return
        self._goal = self._carrot(belief, b)
        self.reason = "FINAL: %.2f m to go, %.2f m off the axis, heading error %.1f deg%s" % (
            final_x - b.x, b.y, math.degrees(yaw_err), " (committed)" if b.x >= self.commit_x else "")

    def _reapproach(self, t: float, predock: Pose2D, how: str, b: Pose2D, yaw_err: float) -> None:
        """A back-out past the commit line ended beyond the misalignment bounds: approach again.

        Before the commit line such an offset sends FINAL back to APPROACH; past it the hull is
        committed to the mouth. A back-out ends that commitment, so going in again from there is
        held to the same bounds (``final_max_lateral``, ``final_max_heading``): a hull that ends a
        back-out 0.9-1.9 m off the axis, or 65 deg off, wedges again (bench seeds 111 and 117).
        """
        self._goto(t, APPROACH, "%s %.2f m off the axis, heading error %.0f deg: beyond the final approach's "
                   "bounds, approaching the pre-dock point again" % (how, b.y, math.degrees(yaw_err)))
        self._goal = predock

    def _stall(self, t: float, belief: Pose2D, world_T_base: Pose2D, b: Pose2D, to_go: float) -> bool:
        """FINAL past the commit line on a frozen belief: push, touch or back out. True if it set the goal.

        The frozen belief can be a few decimetres off along the axis (the NDPE
        reads a close dock too far): the boat then rests against the back wall
        believing it has 0.3 m to go, pushes on, and cannot turn. Stalled with
        little to go, it pushes (a goal ``touch_push_distance`` ahead); if even
        that makes no progress, the hull touches the back wall, and the belief
        is moved to where the dock must be for that (along the axis; across it
        only as far as it takes to put the hull between the arms). A second stall
        where the last push began is a touch at once. Stalled further out, it is
        wedged at the mouth with a side on an arm's tip: the belief is moved
        across to put it there, and the boat backs out ``backout_clearance`` and
        goes in again; when the side cannot be told, it backs out to the commit
        line and approaches again, as it does when wedged again after
        ``wedge_moves_max`` across-moves in this final approach.
        """
        c = self.config
        if not (self.freeze_belief and c.stall_time > 0 and b.x >= self.commit_x):
            self._progress.clear()
            self._push = None
            return False
        if self._push is not None:
            t0, x0 = self._push
            if b.x - x0 >= c.stall_progress:  # moving again: it was not touching
                self._push = None
                self._progress.clear()
                return False
            if t - t0 < c.touch_push_time:
                self._goal = belief.compose(Pose2D(b.x + c.touch_push_distance, b.y, 0.0))
                self.reason = "FINAL: no progress for %.1f s with %.2f m to go: pushing in" % (
                    c.stall_time, to_go)
                return True
            self._push = None
            self._progress.clear()
            return self._touch(belief, world_T_base, b)
        self._progress.append((t, b.x))
        while self._progress and t - self._progress[0][0] > c.stall_time:
            self._progress.popleft()
        if not self._progress or t - self._progress[0][0] < c.stall_time - 0.25:
            return False  # not watched long enough yet
        xs = [x for _, x in self._progress]
        if max(xs) - min(xs) >= c.stall_progress:
            return False
        self._progress.clear()
        if to_go <= c.touch_max_to_go:
            if self._last_push_x is not None and abs(b.x - self._last_push_x) <= c.touch_repeat_window:
                self._last_push_x = None
                if self._touch(belief, world_T_base, b):
                    return True
            self._push = (t, b.x)
            self._last_push_x = b.x
            self.rule_counts["push_ins"] += 1
            self._goal = belief.compose(Pose2D(b.x + c.touch_push_distance, b.y, 0.0))
            self.reason = "FINAL: no progress for %.1f s with %.2f m to go: pushing in" % (c.stall_time, to_go)
            return True
        self._backout_since = t
        self.rule_counts["back_outs"] += 1
        y_wedge = self._wedge_offset(b) if self._wedge_moves < c.wedge_moves_max else None
        moved = ""
        if y_wedge is not None:
            self._relocation = world_T_base.compose(Pose2D.make(b.x, y_wedge, b.yaw).inverse())
            self._backout_to = b.x - c.backout_clearance
            self.wedges += 1
            self._wedge_moves += 1
            moved = "; a side on the %s arm's tip: dock belief moved %.2f m across" % (
                "left" if y_wedge > 0 else "right", abs(y_wedge - b.y))
        elif self._wedge_moves:
            # Wedged again after moving the belief across: the hull may not be between the arms at
            # all (a bow on an arm's tip from outside); re-estimate from the pre-dock point.
            moved = "; wedged again after %d across-move(s): to the commit line to approach again" % self._wedge_moves
        self._goal = world_T_base.compose(Pose2D(-c.backout_distance, 0.0, 0.0))
        self.reason = "FINAL: no progress for %.1f s with %.2f m to go: wedged at the mouth, backing out%s" % (
            c.stall_time, to_go, moved)
        return True

    def _touch(self, belief: Pose2D, world_T_base: Pose2D, b: Pose2D) -> bool:
        """The hull rests on the back wall: move the belief there (goal and reason set).

        False if it already is, or if the boat is further out than where the last touch of this
        final approach put it: the back wall cannot be in two places, so that stall is friction
        (a side on an arm), and moving the belief in again would ratchet it in while the hull
        backs out (bench seed 108: three touches 0.2 m apart, DOCKED declared 0.5 m short).
        """
        c, geo = self.config, self.geometry
        x_touch = 0.5 * geo.area_length - forward_extent(b.yaw, geo.hull)
        # Touching the back wall, the hull is between the arms: no further off the axis than that,
        # less the inset (on the edge, the footprint check would be a coin toss).
        y_max = max(0.0, 0.5 * geo.area_width - lateral_half_extent(b.yaw, geo.hull) - c.touch_lateral_inset)
        y_touch = min(y_max, max(-y_max, b.y))
        if x_touch <= b.x:
            return False
        if self._touch_x is not None and b.x < self._touch_x - c.touch_repeat_window:
            return False
        self._touch_x = x_touch
        # The boat in D is (x_touch, y_touch, b.yaw): W_T_D = W_T_B * (D_T_B)^-1, D's yaw unchanged.
        self._relocation = world_T_base.compose(Pose2D.make(x_touch, y_touch, b.yaw).inverse())
        self.rule_counts["touches"] += 1
        self._goal = self._carrot(belief, b)  # the moved belief takes over from the next cycle
        self.reason = ("FINAL: touching the back wall: dock belief moved %.2f m along its axis, %.2f m across"
                       % (x_touch - b.x, b.y - y_touch))
        return True

    def _wedge_offset(self, b: Pose2D) -> Optional[float]:
        """Wedged at the mouth: the lateral offset that puts the hull on the arm's tip, or None.

        The tip is the corner (mouth_x, +-area_width / 2). Which side rests on it:
        with the bow turned at least ``wedge_side_yaw`` toward an arm, the side it
        turns toward (its line swept across the tip); turned less, the side the
        boat is believed offset to, its bow corner on the tip (a boat off the axis
        steering back toward it leads with the corner on its offset side: in 34
        wedges of four bench runs the turn's side was the touching one in 15 and
        wrong in 10, this rule in 29 and 2). The belief's x and yaw are kept; the
        offset is where that side's line passes through the tip, or, if that point
        lies beyond the bow, where the bow corner does. None when the side cannot
        be told (turned less than ``wedge_side_yaw`` and within ``wedge_min_offset``
        of the axis) or when it changes nothing worth moving (under 5 cm).
        """
        c, geo = self.config, self.geometry
        if abs(b.yaw) >= c.wedge_side_yaw:
            side = 1.0 if b.yaw > 0 else -1.0
        elif abs(b.y) >= c.wedge_min_offset:
            side = 1.0 if b.y > 0 else -1.0
        else:
            return None
        cy, sy = math.cos(b.yaw), math.sin(b.yaw)
        half_w, hull = 0.5 * geo.hull.width, geo.hull
        tip_x, tip_y = geo.dock.mouth_x, side * 0.5 * geo.area_width
        # The side's line in D: (b.x + s cy - side half_w sy, y + s sy + side half_w cy), s along the hull.
        s_along = (tip_x - b.x + side * half_w * sy) / cy
        s_along = min(max(s_along, hull.center_x - 0.5 * hull.length), hull.center_x + 0.5 * hull.length)
        y = tip_y - s_along * sy - side * half_w * cy
        return y if abs(y - b.y) >= 0.05 else None

    def _docked_goal(self, belief: Pose2D, world_T_base: Pose2D, fs: FilterState) -> None:
        c = self.config
        if c.final_pause_rejections > 0 and fs.consecutive_rejections >= c.final_pause_rejections:
            self._goal = world_T_base
            self.reason = "DOCKED: holding still, %d consecutive estimates rejected" % fs.consecutive_rejections
        else:
            # At the boat's own lateral offset: the hull cannot move sideways, and a goal beside it
            # would have the controller turn toward it inside the dock.
            b = belief.inverse().compose(world_T_base)
            self._goal = belief.compose(Pose2D(c.final_goal_inset + c.docked_hold_inset, b.y, 0.0))
            if not self.reason.startswith("docked:"):
                self.reason = "DOCKED: holding at the final goal"

    def _predock(self, belief: Pose2D) -> Pose2D:
        """The pre-dock point P in W: on the dock axis outside the opening, facing in."""
        return belief.compose(Pose2D(self.predock_x, 0.0, 0.0))

    def _carrot(self, belief: Pose2D, b: Pose2D) -> Pose2D:
        """FINAL's goal: ``final_lookahead`` ahead of the boat, at most the final goal; D's yaw.

        Laterally: the axis, moved across it by the cross-track integral; within
        the last ``final_lookahead`` blended toward the boat's own offset, so the
        pursuit angle atan((y_aim - y) / lookahead) stays what it was there.
        """
        c = self.config
        lookahead = c.final_lookahead
        carrot_x = min(b.x + lookahead, c.final_goal_inset)
        aim_y = -self._cross_track_integral
        near = min(1.0, max(0.0, 1.0 - (carrot_x - b.x) / lookahead))
        carrot_y = near * b.y + (1.0 - near) * aim_y
        return belief.compose(Pose2D(carrot_x, carrot_y, 0.0))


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
    thaws it (``set_frozen``, only in ``every_frame`` mode: in
    ``first_estimate`` mode the belief never moves anyway); a touch moves the
    frozen belief (``relocate``). pbvs_node, the simulated docking driver and
    the closed-loop tests all go through here, so they behave the same.
    """
    done = []
    if supervisor.take_reset_request():
        dock_filter.reset()
        done.append("dock belief forgotten: %s" % supervisor.reason)
    frozen = dock_filter.state(t).frozen
    if dock_filter.config.mode == "every_frame" and supervisor.freeze_belief != frozen:
        dock_filter.set_frozen(supervisor.freeze_belief, t)
        done.append("dock belief %s" % ("frozen for the final approach" if supervisor.freeze_belief else "thawed"))
    pose = supervisor.take_relocation()
    if pose is not None and dock_filter.relocate(pose, supervisor.reason):
        done.append("dock belief relocated: %s" % supervisor.reason)
    return done
