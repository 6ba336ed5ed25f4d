"""Position-based visual servoing: the dock filter, the docking supervisor and success geometry.

No rospy here (pbvs_node is the glue): :class:`DockFilter` keeps the filtered
dock pose W_T_D from NDPE estimates, :class:`DockingSupervisor` walks the
docking phases and produces the goal for the controller, and
:mod:`usv_docking.pbvs.success` holds the hull / dock geometry and the
trials' success rule. Parameters: ``config/pbvs.yaml``, validated by
:func:`load_pbvs_config`. See ``docs/pbvs.md``.
"""

from __future__ import annotations

from usv_docking.pbvs.dock_filter import (
    MODES,
    REJECT_REASONS,
    DockEstimate,
    DockFilter,
    FilterConfig,
    FilterState,
    FilterUpdate,
    PbvsConfigError,
    estimate_from_msg,
    world_covariance,
)
from usv_docking.pbvs.success import (
    DEFAULT_DOCK,
    DEFAULT_HULL,
    DockGeometry,
    HullGeometry,
    docking_errors,
    docking_success,
    hull_corners,
    hull_wall_contact,
    inside_docking_area,
)
from usv_docking.pbvs.supervisor import (
    ABORTED,
    ALIGN,
    ALLOWED_TRANSITIONS,
    APPROACH,
    DOCKED,
    FINAL,
    IDLE,
    PHASE_NAMES,
    SEARCH,
    DockingSupervisor,
    GeometryConfig,
    NodeConfig,
    Output,
    PbvsConfig,
    SupervisorConfig,
    SupervisorError,
    Transition,
    load_pbvs_config,
)

__all__ = [
    "MODES",
    "REJECT_REASONS",
    "DockEstimate",
    "DockFilter",
    "FilterConfig",
    "FilterState",
    "FilterUpdate",
    "PbvsConfigError",
    "estimate_from_msg",
    "world_covariance",
    "DEFAULT_DOCK",
    "DEFAULT_HULL",
    "DockGeometry",
    "HullGeometry",
    "docking_errors",
    "docking_success",
    "hull_corners",
    "hull_wall_contact",
    "inside_docking_area",
    "IDLE",
    "SEARCH",
    "APPROACH",
    "ALIGN",
    "FINAL",
    "DOCKED",
    "ABORTED",
    "PHASE_NAMES",
    "ALLOWED_TRANSITIONS",
    "DockingSupervisor",
    "GeometryConfig",
    "NodeConfig",
    "Output",
    "PbvsConfig",
    "SupervisorConfig",
    "SupervisorError",
    "Transition",
    "load_pbvs_config",
]
