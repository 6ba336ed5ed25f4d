"""Undocking: out of the dock to the pre-dock point (pbvs_node's ``Undock`` action). No rospy.

The hull cannot move sideways, steers badly astern, and cannot turn inside the
dock without sweeping into its arms. So the undock goal comes in two stages,
in the dock frame D of the belief W_T_D (x into the dock, see
:mod:`usv_docking.pbvs.success`):

* ``astern``: while base_link is inside the supervisor's commit line
  (x > ``commit_x``: turning in place there, the hull would sweep into the
  dock's mouth), the goal is a carrot ``astern_step`` behind the boat along the
  axis, at the boat's own lateral offset, with D's yaw. ``astern_step`` lies
  inside controller_node's ``arrival_radius`` (0.2 m), so the controller is
  holding: it keeps the hull on the dock's heading and creeps astern onto the
  carrot (``surge_pos_kp`` x ``astern_step``, at most ``max_reverse_speed``),
  which is how the supervisor's back-out leaves a wedged mouth too. A carrot
  further away would be tracked instead: the controller turns toward a goal
  behind it before it drives, and would turn in the dock.
* ``to_predock``: past the commit line the goal is the pre-dock point
  P = D * (``predock_x``, 0, 0) with D's yaw, APPROACH's goal: the controller
  turns toward P clear of the dock, drives there and lines up with the dock on
  arrival. The boat does not go back to ``astern`` if it drifts in again.

The undock ends UNDOCKED within ``predock_radius`` of P, TIMEOUT after its
timeout (time counted in steps, so a clock jump neither ends it nor stalls it),
ABORTED when the belief is lost or the boat is behind the dock (backing out
along the axis would cross it), or as the caller says (:meth:`Undocker.stop`).
Once it has ended the goal is None: the controller's goal goes stale and it
holds neutral. The supervisor is not asked for anything: pbvs_node broadcasts
the undock goal instead of the supervisor's while an undock runs.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, NamedTuple, Optional

from usv_docking.geometry import Pose2D
from usv_docking.pbvs.dock_filter import config_from_mapping, config_param
from usv_docking.pbvs.supervisor import ABORTED, DOCKED, IDLE, PHASE_NAMES, DockingSupervisor

__all__ = [
    "UNDOCKED",
    "ABORTED_OUTCOME",
    "PREEMPTED",
    "TIMEOUT",
    "OUTCOME_NAMES",
    "UndockConfig",
    "UndockStep",
    "Undocker",
    "load_undock_config",
    "undock_refusal",
]

#: Undock.action's result outcomes.
UNDOCKED, ABORTED_OUTCOME, PREEMPTED, TIMEOUT = 1, 2, 3, 4
OUTCOME_NAMES = {UNDOCKED: "UNDOCKED", ABORTED_OUTCOME: "ABORTED", PREEMPTED: "PREEMPTED", TIMEOUT: "TIMEOUT"}

#: Longest step [s] between two calls counted toward the timeout: a longer gap (a clock jumping ahead,
#: a paused simulation) counts as this; a clock going back counts as nothing.
MAX_STEP = 1.0


@dataclasses.dataclass(frozen=True)
class UndockConfig:
    """pbvs_node's ``~undock/<name>`` parameters (defaults here; docs/pbvs.md)."""

    astern_step: float = config_param(0.15, "m", "the astern carrot this far behind the boat; must be inside "
                                      "controller_node's arrival_radius (0.2 m) so that it creeps astern",
                                      0.0, 1.0, lo_open=True)
    timeout: float = config_param(120.0, "s", "an Undock goal with timeout 0 ends TIMEOUT after this", 0.0, 1e5,
                                  lo_open=True)


def load_undock_config(params: Optional[Mapping[str, Any]]) -> UndockConfig:
    """From the ``undock`` parameters; raises :class:`~usv_docking.pbvs.dock_filter.PbvsConfigError`."""
    return config_from_mapping(UndockConfig, params, "undock")


def undock_refusal(phase: int, belief: Optional[Pose2D]) -> Optional[str]:
    """Why an undock cannot start with the supervisor in ``phase`` and this belief; None if it can."""
    if phase not in (IDLE, DOCKED, ABORTED):
        return "docking in progress (%s): cancel the Dock goal or call ~abort first" % PHASE_NAMES.get(phase, phase)
    if belief is None:
        return "no dock belief: nothing to back out of"
    return None


class UndockStep(NamedTuple):
    """One undock step: the goal in W (None: command nothing), the distance to P [m], the stage,
    what is happening, and the outcome once it has ended (None while it runs)."""

    goal: Optional[Pose2D]
    distance: float
    stage: str
    reason: str
    outcome: Optional[int] = None


class Undocker:
    """One undock, from :meth:`step` calls with time passed in; see the module docstring."""

    def __init__(self, predock_x: float, predock_radius: float, commit_x: float, dock_back_x: float,
                 t0: float, timeout: float = 0.0, config: Optional[UndockConfig] = None):
        self.config = config if config is not None else UndockConfig()
        self.predock_x = float(predock_x)
        self.predock_radius = float(predock_radius)
        self.commit_x = float(commit_x)
        self.dock_back_x = float(dock_back_x)
        self.timeout = float(timeout) if timeout and timeout > 0 else self.config.timeout
        self.elapsed = 0.0  # [s]
        self._t_last = float(t0)
        self.stage = "astern"
        self.last = UndockStep(None, math.nan, self.stage, "undocking: starting")

    @classmethod
    def for_supervisor(cls, supervisor: DockingSupervisor, t0: float, timeout: float = 0.0,
                       config: Optional[UndockConfig] = None) -> Undocker:
        """With the supervisor's pre-dock point, ``predock_radius``, commit line and the dock's footprint."""
        return cls(supervisor.predock_x, supervisor.config.predock_radius, supervisor.commit_x,
                   0.5 * supervisor.geometry.footprint_length, t0, timeout, config)

    @property
    def finished(self) -> bool:
        return self.last.outcome is not None

    @property
    def outcome(self) -> Optional[int]:
        return self.last.outcome

    def stop(self, outcome: int, reason: str) -> UndockStep:
        """End it now (the caller's reason: cancelled, a Dock goal, ~abort); no goal from then on."""
        if not self.finished:
            self.last = UndockStep(None, self.last.distance, self.stage, reason, outcome)
        return self.last

    def step(self, t: float, world_T_base: Optional[Pose2D], belief: Optional[Pose2D]) -> UndockStep:
        """The goal at time ``t`` [s] for the boat at W_T_B (None: unknown) and the dock belief W_T_D."""
        if self.finished:
            return self.last
        try:
            dt = float(t) - self._t_last
        except (TypeError, ValueError):
            dt = 0.0
        if math.isfinite(dt):
            self.elapsed += min(max(dt, 0.0), MAX_STEP)
            self._t_last = float(t)
        if belief is None:
            return self._end(ABORTED_OUTCOME, "undock aborted: the dock belief was lost", math.nan)
        predock = belief.compose(Pose2D(self.predock_x, 0.0, 0.0))
        if world_T_base is None:
            if self.elapsed > self.timeout:
                return self._end(TIMEOUT, "undock timed out after %.0f s (no odometry)" % self.elapsed, math.nan)
            self.last = UndockStep(None, self.last.distance, self.stage, "undocking: no odometry, no goal")
            return self.last
        dist = math.hypot(world_T_base.x - predock.x, world_T_base.y - predock.y)
        if dist <= self.predock_radius:
            return self._end(UNDOCKED, "undocked: %.2f m from the pre-dock point" % dist, dist)
        if self.elapsed > self.timeout:
            return self._end(TIMEOUT, "undock timed out after %.0f s, %.2f m from the pre-dock point"
                             % (self.elapsed, dist), dist)
        b = belief.inverse().compose(world_T_base)  # the boat in D
        if self.stage == "astern" and b.x > self.dock_back_x:
            return self._end(ABORTED_OUTCOME, "undock refused: the boat is behind the dock (x = %.2f m in D); "
                             "backing out along the axis would cross it" % b.x, dist)
        if self.stage == "astern" and b.x <= self.commit_x:
            self.stage = "to_predock"
        if self.stage == "astern":
            goal = belief.compose(Pose2D(b.x - self.config.astern_step, b.y, 0.0))
            reason = "undocking: backing out astern on the dock's heading, %.2f m to the turning point" % (
                b.x - self.commit_x)
        else:
            goal = predock
            reason = "undocking: clear of the dock, %.2f m to the pre-dock point" % dist
        self.last = UndockStep(goal, dist, self.stage, reason)
        return self.last

    def _end(self, outcome: int, reason: str, dist: float) -> UndockStep:
        self.last = UndockStep(None, dist, self.stage, reason, outcome)
        return self.last
