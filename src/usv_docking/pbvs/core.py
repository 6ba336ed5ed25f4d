"""The PBVS core: the dock filter and the supervisor behind one object, with time passed in.

:class:`PbvsCore` is what pbvs_node runs and what the closed-loop library
(:mod:`usv_docking.loop`) runs, so a trial in the library is the node's logic,
not a copy of it::

    core = PbvsCore(load_pbvs_config(yaml_dict))
    core.start(t)
    core.on_estimate(t, estimate)            # each DockPoseEstimate, on arrival
    cycle = core.cycle(t, world_T_base)      # at node/rate_hz: phase, goal, what the filter did

The goal reaches the controller through tf2 in ROS (pbvs_node broadcasts
``world → dock_goal``; controller_node looks up ``base_link → dock_goal`` at
the latest time, which tf2 composes from the latest ``world → base_link``);
:func:`goal_in_base` is that same composition for callers without tf2. No rospy.
"""

from __future__ import annotations

import dataclasses
from typing import List, NamedTuple, Optional

from usv_docking.geometry import Pose2D
from usv_docking.pbvs.dock_filter import MODES, DockEstimate, DockFilter, FilterState, FilterUpdate, PbvsConfigError
from usv_docking.pbvs.supervisor import (
    ABORTED,
    DOCKED,
    IDLE,
    DockingSupervisor,
    Output,
    PbvsConfig,
    load_pbvs_config,
    sync_filter,
)

__all__ = ["Cycle", "PbvsCore", "goal_in_base"]


class Cycle(NamedTuple):
    """One supervisor cycle: its output, the filter state it saw (after what was done), and what was done."""

    output: Output
    filter_state: FilterState
    done: List[str]


def goal_in_base(world_T_base: Optional[Pose2D], goal: Optional[Pose2D]) -> Optional[Pose2D]:
    """The goal (in W) seen from base_link: ``(W_T_B)^-1 * W_T_G``; None without either.

    What controller_node's tf2 lookup of ``base_link → dock_goal`` returns.
    """
    if world_T_base is None or goal is None:
        return None
    return world_T_base.inverse().compose(goal)


class PbvsCore:
    """DockFilter + DockingSupervisor + :func:`~usv_docking.pbvs.supervisor.sync_filter`, as pbvs_node runs them.

    Not thread-safe: the node holds its lock around each call.
    """

    def __init__(self, config: Optional[PbvsConfig] = None):
        self.config = config if config is not None else load_pbvs_config({})
        self.filter = DockFilter(self.config.filter)
        self.supervisor = DockingSupervisor(self.config.supervisor, self.config.geometry)

    def start(self, t: float, hint: Optional[Pose2D] = None) -> bool:
        """Start docking (the ``~start`` service); forgets the belief first if the node is set to. False if active.

        ``hint`` (W_T_D, the Dock action's): seeds a filter without a belief
        (``DockFilter.seed``), so SEARCH goes straight on to APPROACH toward it.
        """
        if self.config.node.reset_filter_on_start and not self.supervisor.active:
            self.filter.reset()
        started = self.supervisor.start(t)
        if started and hint is not None:
            self.filter.seed(t, hint)
        return started

    def set_filter_mode(self, mode: str) -> bool:
        """Run the dock filter in ``mode`` (``every_frame`` or ``first_estimate``) from now on; True if it changed.

        A filter in another mode is replaced by a new one in that mode, the rest of
        ``config.filter`` kept: uninitialised and its counters at zero, as after
        ``DockFilter.reset`` (which :meth:`start` does anyway with ``node/reset_filter_on_start``).
        The Dock action's goal mode. Only while not docking (IDLE, DOCKED, ABORTED): raises
        RuntimeError otherwise, and :class:`PbvsConfigError` for an unknown mode.
        """
        if mode not in MODES:
            raise PbvsConfigError("filter mode must be one of %s, got %r" % (", ".join(MODES), mode))
        if mode == self.filter.config.mode:
            return False
        if self.supervisor.phase not in (IDLE, DOCKED, ABORTED):
            raise RuntimeError("the filter mode cannot change while docking")
        self.config = self.config._replace(filter=dataclasses.replace(self.config.filter, mode=mode))
        self.filter = DockFilter(self.config.filter)
        return True

    def abort(self, t: float, reason: str = "abort requested") -> bool:
        """Stop docking now (the ``~abort`` service). False if not docking."""
        return self.supervisor.abort(t, reason)

    def on_estimate(self, t: float, estimate: DockEstimate) -> FilterUpdate:
        """One estimate, received at ``t`` [s]: gated and fused (or refused) by the filter."""
        return self.filter.update(t, estimate)

    def cycle(self, t: float, world_T_base: Optional[Pose2D]) -> Cycle:
        """One supervisor cycle at ``t`` [s] with the boat's pose W_T_B (None when unknown)."""
        fs = self.filter.state(t)
        out = self.supervisor.update(t, world_T_base, fs)
        done = sync_filter(self.supervisor, self.filter, t)
        if done:
            fs = self.filter.state(t)
        return Cycle(out, fs, done)

    @property
    def phase(self) -> int:
        return self.supervisor.phase
