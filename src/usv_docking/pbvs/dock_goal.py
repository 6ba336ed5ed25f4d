"""One ``Dock`` action goal followed through the supervisor's cycles (pbvs_node's ``~dock``). No rospy.

pbvs_node starts the docking (:meth:`usv_docking.pbvs.core.PbvsCore.start`, the filter in
the goal's mode: :func:`filter_mode`) and hands each cycle's
:class:`~usv_docking.pbvs.supervisor.Output` to :meth:`DockRun.step`, which says when
the goal has ended: DOCKED (the action succeeds), ABORTED or TIMEOUT (it aborts; on
TIMEOUT the node aborts the supervisor). A cancel is the node's: it aborts the
supervisor and ends the goal with :meth:`DockRun.preempted`.
"""

from __future__ import annotations

import math
from typing import List, NamedTuple, Optional

from usv_docking.pbvs.dock_filter import PbvsConfigError
from usv_docking.pbvs.supervisor import ABORTED, DOCKED, PHASE_NAMES, Output

__all__ = [
    "DEFAULT",
    "FIRST_FRAME",
    "EVERY_FRAME",
    "OUTCOME_DOCKED",
    "OUTCOME_ABORTED",
    "OUTCOME_PREEMPTED",
    "OUTCOME_TIMEOUT",
    "OUTCOME_NAMES",
    "DockRun",
    "DockVerdict",
    "filter_mode",
]

#: Dock.action's goal modes.
DEFAULT, FIRST_FRAME, EVERY_FRAME = 0, 1, 2
#: Dock.action's result outcomes.
OUTCOME_DOCKED, OUTCOME_ABORTED, OUTCOME_PREEMPTED, OUTCOME_TIMEOUT = 1, 2, 3, 4
OUTCOME_NAMES = {OUTCOME_DOCKED: "DOCKED", OUTCOME_ABORTED: "ABORTED", OUTCOME_PREEMPTED: "PREEMPTED",
                 OUTCOME_TIMEOUT: "TIMEOUT"}

_MODE_NAMES = {FIRST_FRAME: "first_estimate", EVERY_FRAME: "every_frame"}

#: Longest step [s] between two cycles counted toward the goal's timeout (a clock jump counts this, or nothing).
MAX_STEP = 1.0

#: Said in the result of a goal whose hint could not seed the filter (it already had a belief, or the
#: hint was not finite).
HINT_NOT_USED = "dock hint not used (the dock filter already had a belief, or the hint was not a pose)"


def filter_mode(goal_mode: int, configured: str) -> str:
    """The dock filter's mode for a goal's ``mode`` (DEFAULT: ``configured``, pbvs.yaml's filter/mode)."""
    if goal_mode == DEFAULT:
        return configured
    try:
        return _MODE_NAMES[int(goal_mode)]
    except (KeyError, TypeError, ValueError):
        raise PbvsConfigError("unknown Dock goal mode %r (DEFAULT 0, FIRST_FRAME 1, EVERY_FRAME 2)"
                              % (goal_mode,)) from None


class DockVerdict(NamedTuple):
    """How a Dock goal ended: the result's outcome, whether the action succeeded, the final errors, why."""

    outcome: int
    succeeded: bool
    distance_error: float
    heading_error: float
    reason: str


class DockRun:
    """One Dock goal from its start at ``t0`` [s]; ``timeout`` [s] of the goal (0: none)."""

    def __init__(self, t0: float, timeout: float = 0.0, note: str = ""):
        self.timeout = float(timeout) if timeout and math.isfinite(timeout) and timeout > 0 else 0.0
        self.note = note
        self.elapsed = 0.0
        self._t_last = float(t0)
        #: Every phase the goal's cycles saw, in order, without repeats.
        self.phases: List[int] = []
        self.last: Optional[Output] = None

    def _reason(self, reason: str) -> str:
        return reason if not self.note else "%s; %s" % (reason, self.note)

    def step(self, t: float, out: Output) -> Optional[DockVerdict]:
        """One cycle's output at ``t`` [s]; the verdict once the goal has ended, else None."""
        dt = float(t) - self._t_last
        if math.isfinite(dt):
            self.elapsed += min(max(dt, 0.0), MAX_STEP)
            self._t_last = float(t)
        self.last = out
        if not self.phases or self.phases[-1] != out.phase:
            self.phases.append(out.phase)
        if out.phase == DOCKED:
            return DockVerdict(OUTCOME_DOCKED, True, out.distance_error, out.heading_error, self._reason(out.reason))
        if out.phase == ABORTED:
            return DockVerdict(OUTCOME_ABORTED, False, out.distance_error, out.heading_error,
                               self._reason(out.reason))
        if self.timeout and self.elapsed > self.timeout:
            return DockVerdict(OUTCOME_TIMEOUT, False, out.distance_error, out.heading_error,
                               self._reason("not docked within the goal's %.0f s (%s): docking aborted"
                                            % (self.timeout, PHASE_NAMES[out.phase])))
        return None

    def preempted(self, reason: str) -> DockVerdict:
        """The verdict of a cancelled or replaced goal."""
        last = self.last
        dist = last.distance_error if last is not None else math.nan
        heading = last.heading_error if last is not None else math.nan
        return DockVerdict(OUTCOME_PREEMPTED, False, dist, heading, self._reason(reason))
