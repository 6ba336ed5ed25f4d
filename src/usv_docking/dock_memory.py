"""Where the dock is in the world frame, remembered from odometry.

The paper labels every image with dT = (W_T_B)^-1 * W_T_D, where W_T_D is the
pose base_link had when the boat sat docked. This module keeps that W_T_D and
turns odometry into dock poses relative to the boat. The data logger (labels)
and the open-loop baseline (remembered_dock_node: drive to the dock pose
remembered in drifting VIO) share it.

The T265 reports camera_pose_frame in camera_odom_frame; base_link hangs below
camera_pose_frame through a fixed mount, so W_T_B = W_T_P * P_T_B.

No rospy here: poses are :class:`~usv_docking.geometry.Pose2D`, times are floats.
"""

from __future__ import annotations

from typing import NamedTuple, Optional, Sequence

from .errors import ConfigurationError
from .geometry import GeometryError, Pose2D, relative_pose

#: Where W_T_D comes from.
DOCK_SOURCES = ("first_odometry", "param", "service")


class DockMemoryError(ConfigurationError):
    """Bad configuration of the dock memory (unknown source, malformed pose)."""


class DockFix(NamedTuple):
    """One odometry sample turned into a dock pose seen from the boat."""

    world_T_base: Pose2D
    relative: Pose2D  #: dT = B_T_D
    world_T_dock: Pose2D


def pose_from_param(value: Sequence[float], name: str) -> Pose2D:
    """A Pose2D from a ``[x, y, yaw]`` parameter list (m, m, rad), with a clear error."""
    try:
        x, y, yaw = (float(v) for v in value)
        return Pose2D.make(x, y, yaw)
    except (TypeError, ValueError, GeometryError) as e:
        raise DockMemoryError("~%s must be [x, y, yaw] in m, m, rad; got %r (%s)" % (name, value, e)) from e


class DockMemory:
    """Remembers W_T_D and converts odometry poses W_T_P into dock fixes.

    ``source`` says how the dock pose is set:

    * ``first_odometry`` — the first valid odometry after start (the paper's
      procedure: the boat starts docked);
    * ``param`` — given explicitly (``dock``);
    * ``service`` — only when :meth:`mark` is called ("the boat is docked now").

    :meth:`mark` works in every mode and starts a new scene (``scene`` counts).
    """

    def __init__(self, mount: Pose2D, source: str = "first_odometry", dock: Optional[Pose2D] = None):
        if source not in DOCK_SOURCES:
            raise DockMemoryError("dock source must be one of %s, not %r" % (", ".join(DOCK_SOURCES), source))
        if source == "param" and dock is None:
            raise DockMemoryError("dock source 'param' needs an explicit dock pose")
        self.mount = mount  #: P_T_B, base_link in camera_pose_frame
        self.source = source
        self.world_T_dock: Optional[Pose2D] = dock if source == "param" else None
        self.scene = 0 if self.world_T_dock is None else 1
        self._last_world_T_base: Optional[Pose2D] = None

    def base_pose(self, world_T_pose: Pose2D) -> Pose2D:
        """W_T_B = W_T_P * P_T_B."""
        return world_T_pose.compose(self.mount)

    @property
    def known(self) -> bool:
        return self.world_T_dock is not None

    def mark(self, world_T_base: Optional[Pose2D] = None) -> Pose2D:
        """Declare the boat docked now: W_T_D := W_T_B. Starts a new scene.

        Without an argument the last pose seen by :meth:`update` is used;
        raises :class:`DockMemoryError` if there is none yet.
        """
        pose = world_T_base if world_T_base is not None else self._last_world_T_base
        if pose is None:
            raise DockMemoryError("cannot mark the dock: no odometry received yet")
        self.world_T_dock = pose
        self.scene += 1
        return pose

    def update(self, world_T_pose: Pose2D) -> Optional[DockFix]:
        """Feed one odometry pose (camera_pose_frame in the world).

        Returns the dock seen from the boat, or None while the dock pose is
        not known yet (``service`` mode before the first :meth:`mark`).
        """
        world_T_base = self.base_pose(world_T_pose)
        self._last_world_T_base = world_T_base
        if self.world_T_dock is None and self.source == "first_odometry":
            self.mark(world_T_base)
        if self.world_T_dock is None:
            return None
        return DockFix(world_T_base, relative_pose(world_T_base, self.world_T_dock), self.world_T_dock)
