"""Docking geometry: hull footprint, docking area, dock walls and the success rule.

Pure geometry on :class:`~usv_docking.geometry.Pose2D`; no rospy, no state.

Frames (see ``docs/pbvs.md``):

* Dock frame D: the pose ``base_link`` has when the boat sits docked; x points
  INTO the dock, y to the left (REP-103). The U's open side is at negative x.
* Docking area (paper: 1500 x 1500 mm): the rectangle x in [-0.75, 0.75],
  y in [-0.75, 0.75] around D's origin; the opening is its edge x = -0.75.
* Dock footprint (paper: 2500 x 2500 mm): the square x, y in [-1.25, 1.25]
  around D's origin. Its walls are the footprint minus the docking area and
  minus the entry channel in front of the opening (x in [-1.25, -0.75],
  |y| < 0.75): a back wall x in [0.75, 1.25] and two arms |y| in [0.75, 1.25].
  This is a model for clearance checks; the simulator's block layout is the
  authority on where the real blocks are.
* Hull footprint (paper: USV 1100 x 780 mm): a rectangle centred
  ``center_x`` ahead of ``base_link`` (0 by default: base_link is the hull
  centre, ``config/frames.yaml``).

Docked at D exactly, the 1.1 m hull leaves 0.2 m to the area's edge fore and
aft and the 0.78 m beam leaves 0.36 m each side (:data:`MARGIN_ALONG`,
:data:`MARGIN_ACROSS`): the position tolerance along the axis is only
+-0.2 m, which is why the supervisor aims slightly inside the area.

The success rule used by the trials (:func:`docking_success`): the hull
footprint fully inside the docking area and the heading error at most 20 deg.
"""

from __future__ import annotations

import math
from typing import List, NamedTuple, Sequence, Tuple

from usv_docking.geometry import Pose2D, wrap_angle

__all__ = [
    "HullGeometry",
    "DockGeometry",
    "DEFAULT_HULL",
    "DEFAULT_DOCK",
    "MARGIN_ALONG",
    "MARGIN_ACROSS",
    "SUCCESS_MAX_HEADING_ERROR",
    "DockingErrors",
    "SuccessResult",
    "hull_corners",
    "hull_corners_in",
    "docking_area_polygon",
    "dock_wall_polygons",
    "area_margin",
    "inside_docking_area",
    "lateral_half_extent",
    "forward_extent",
    "turning_radius",
    "docking_errors",
    "docking_success",
    "EDGE_TOLERANCE",
    "polygons_overlap",
    "hull_wall_contact",
]

Point = Tuple[float, float]


class HullGeometry(NamedTuple):
    """The boat's footprint on the water: a ``length`` x ``width`` rectangle [m].

    ``center_x`` [m] is how far the rectangle's centre lies ahead of base_link.
    """

    length: float = 1.1
    width: float = 0.78
    center_x: float = 0.0


class DockGeometry(NamedTuple):
    """The U dock in its own frame D, all in metres, both rectangles centred on D's origin.

    ``area_length`` x ``area_width``: the docking area (x along the dock axis);
    ``footprint_length`` x ``footprint_width``: the outer footprint of the blocks.
    """

    area_length: float = 1.5
    area_width: float = 1.5
    footprint_length: float = 2.5
    footprint_width: float = 2.5

    @property
    def opening_x(self) -> float:
        """x of the docking area's open edge in D [m] (-0.75 by default)."""
        return -0.5 * self.area_length

    @property
    def mouth_x(self) -> float:
        """x in D where the arms end, i.e. where the entry channel starts [m] (-1.25)."""
        return -0.5 * self.footprint_length


DEFAULT_HULL = HullGeometry()
DEFAULT_DOCK = DockGeometry()

#: Room left fore and aft [m] with the default hull docked exactly at D: (1.5 - 1.1) / 2.
MARGIN_ALONG = 0.5 * (DEFAULT_DOCK.area_length - DEFAULT_HULL.length)
#: Room left on each side [m] with the default hull docked exactly at D: (1.5 - 0.78) / 2.
MARGIN_ACROSS = 0.5 * (DEFAULT_DOCK.area_width - DEFAULT_HULL.width)

#: The trials' heading tolerance for a successful docking [rad] (20 deg).
SUCCESS_MAX_HEADING_ERROR = math.radians(20.0)


class DockingErrors(NamedTuple):
    """How far base_link is from the dock pose D.

    ``position`` [m]: distance between the origins; ``yaw`` [rad]: boat yaw
    minus dock yaw, wrapped to (-pi, pi]; ``along`` / ``lateral`` [m]: the
    boat's x / y in D (``along`` < 0 before the boat reaches D's origin).
    """

    position: float
    yaw: float
    along: float
    lateral: float


class SuccessResult(NamedTuple):
    """Outcome of :func:`docking_success`: the verdict and the numbers behind it."""

    success: bool
    inside: bool
    margin: float  #: [m] smallest corner clearance to the area's edge; < 0 means a corner is out
    position_error: float  #: [m]
    yaw_error: float  #: [rad], signed
    reason: str


def _rect(x0: float, x1: float, y0: float, y1: float) -> List[Point]:
    """Counter-clockwise corners of an axis-aligned rectangle."""
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def hull_corners(parent_T_base: Pose2D, hull: HullGeometry = DEFAULT_HULL) -> List[Point]:
    """The hull footprint's four corners in the parent frame of ``parent_T_base`` [m].

    Counter-clockwise from the rear right corner: rear-right, front-right,
    front-left, rear-left.
    """
    hl, hw = 0.5 * hull.length, 0.5 * hull.width
    local = _rect(hull.center_x - hl, hull.center_x + hl, -hw, hw)
    return [parent_T_base.transform_point(px, py) for px, py in local]


def hull_corners_in(world_T_frame: Pose2D, world_T_base: Pose2D, hull: HullGeometry = DEFAULT_HULL) -> List[Point]:
    """The hull corners expressed in ``frame`` (e.g. the dock frame D) [m]."""
    return hull_corners(world_T_frame.inverse().compose(world_T_base), hull)


def docking_area_polygon(dock: DockGeometry = DEFAULT_DOCK) -> List[Point]:
    """The docking area in D, counter-clockwise [m]: x, y in [-0.75, 0.75] by default."""
    hx, hy = 0.5 * dock.area_length, 0.5 * dock.area_width
    return _rect(-hx, hx, -hy, hy)


def dock_wall_polygons(dock: DockGeometry = DEFAULT_DOCK) -> List[List[Point]]:
    """The dock's walls in D as three rectangles [m]: back wall, left arm, right arm.

    The footprint minus the docking area and the entry channel; see the
    module docstring for the layout this assumes.
    """
    ax, ay = 0.5 * dock.area_length, 0.5 * dock.area_width
    fx, fy = 0.5 * dock.footprint_length, 0.5 * dock.footprint_width
    return [
        _rect(ax, fx, -fy, fy),  # back wall, behind the docking area
        _rect(-fx, ax, ay, fy),  # left arm (+y)
        _rect(-fx, ax, -fy, -ay),  # right arm (-y)
    ]


def area_margin(world_T_base: Pose2D, world_T_dock: Pose2D, hull: HullGeometry = DEFAULT_HULL,
                dock: DockGeometry = DEFAULT_DOCK) -> float:
    """Smallest clearance of a hull corner to the docking area's edge [m].

    Positive: the whole footprint is inside (both are convex, so the corners
    decide) with that much room; negative: at least one corner is outside.
    Docked exactly at D with the defaults it is 0.2 m (the fore/aft margin).
    """
    hx, hy = 0.5 * dock.area_length, 0.5 * dock.area_width
    return min(min(hx - abs(x), hy - abs(y)) for x, y in hull_corners_in(world_T_dock, world_T_base, hull))


def inside_docking_area(world_T_base: Pose2D, world_T_dock: Pose2D, hull: HullGeometry = DEFAULT_HULL,
                        dock: DockGeometry = DEFAULT_DOCK, margin: float = 0.0) -> bool:
    """True if the hull footprint lies fully inside the docking area, with ``margin`` [m] to spare."""
    return area_margin(world_T_base, world_T_dock, hull, dock) >= margin


def lateral_half_extent(yaw: float, hull: HullGeometry = DEFAULT_HULL) -> float:
    """Half the width [m] the hull covers across the dock axis when yawed ``yaw`` [rad] to it.

    ``0.5 * (length * |sin yaw| + width * |cos yaw|)``: 0.39 m aligned, 0.55 m
    broadside. With ``center_x`` != 0 this is the half-width of the swept band
    around the footprint's centre, not around base_link.
    """
    return 0.5 * (hull.length * abs(math.sin(yaw)) + hull.width * abs(math.cos(yaw)))


def forward_extent(yaw: float, hull: HullGeometry = DEFAULT_HULL) -> float:
    """How far [m] the hull reaches ahead of base_link along the dock axis when yawed ``yaw`` [rad] to it.

    The largest x of the footprint's corners: 0.55 m aligned, 0.674 m (the
    half-diagonal) at 35 degrees. A hull resting against the back wall
    (x = area_length / 2 in D) has base_link at x = area_length / 2 minus this.
    """
    c, s = math.cos(yaw), math.sin(yaw)
    return max(c * (hull.center_x + sx * 0.5 * hull.length) - s * sy * 0.5 * hull.width
               for sx in (-1.0, 1.0) for sy in (-1.0, 1.0))


def turning_radius(hull: HullGeometry = DEFAULT_HULL) -> float:
    """Radius [m] of the circle the hull sweeps turning in place about base_link (0.674 m)."""
    far_x = abs(hull.center_x) + 0.5 * hull.length
    return math.hypot(far_x, 0.5 * hull.width)


def docking_errors(world_T_base: Pose2D, world_T_dock: Pose2D) -> DockingErrors:
    """Position and heading error of base_link against the dock pose D (see :class:`DockingErrors`)."""
    d_T_b = world_T_dock.inverse().compose(world_T_base)
    return DockingErrors(
        position=math.hypot(d_T_b.x, d_T_b.y),
        yaw=wrap_angle(world_T_base.yaw - world_T_dock.yaw),
        along=d_T_b.x,
        lateral=d_T_b.y,
    )


#: [m] How far past the area's edge a corner may lie and still count as inside: the
#: docking area is closed, and a hull resting against a block's inner face sits on
#: its edge, where the simulator's contact projection leaves it to within rounding
#: (a corner 2e-8 m "outside" in one trial). One millimetre is far below anything a
#: boat or a camera could tell apart, and far above floating-point noise.
EDGE_TOLERANCE = 1e-3


def docking_success(world_T_base: Pose2D, world_T_dock: Pose2D, hull: HullGeometry = DEFAULT_HULL,
                    dock: DockGeometry = DEFAULT_DOCK,
                    max_heading_error: float = SUCCESS_MAX_HEADING_ERROR) -> SuccessResult:
    """The trials' success rule: footprint fully inside the area and |heading error| <= 20 deg.

    Both poses are true (not estimated) poses in one frame. ``max_heading_error`` in rad.
    "Inside" includes the edge, to :data:`EDGE_TOLERANCE`: a hull against a wall is docked.
    """
    err = docking_errors(world_T_base, world_T_dock)
    margin = area_margin(world_T_base, world_T_dock, hull, dock)
    inside = margin >= -EDGE_TOLERANCE
    heading_ok = abs(err.yaw) <= max_heading_error
    if inside and heading_ok:
        reason = "docked: footprint inside with %.2f m to spare, heading error %.1f deg" % (
            margin, math.degrees(err.yaw))
    elif not inside:
        reason = "footprint outside the docking area by %.2f m" % (-margin,)
    else:
        reason = "heading error %.1f deg exceeds %.1f deg" % (math.degrees(err.yaw), math.degrees(max_heading_error))
    return SuccessResult(inside and heading_ok, inside, margin, err.position, err.yaw, reason)


def _axes(poly: Sequence[Point]) -> List[Point]:
    out = []
    n = len(poly)
    for i in range(n):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % n]
        out.append((y0 - y1, x1 - x0))  # edge normal
    return out


def polygons_overlap(a: Sequence[Point], b: Sequence[Point]) -> bool:
    """True if two convex polygons overlap with positive area (separating axis test).

    Polygons that only touch along an edge or at a corner do not overlap.
    """
    for ax, ay in _axes(a) + _axes(b):
        pa = [ax * x + ay * y for x, y in a]
        pb = [ax * x + ay * y for x, y in b]
        if max(pa) <= min(pb) or max(pb) <= min(pa):
            return False
    return True


def hull_wall_contact(world_T_base: Pose2D, world_T_dock: Pose2D, hull: HullGeometry = DEFAULT_HULL,
                      dock: DockGeometry = DEFAULT_DOCK) -> bool:
    """True if the hull footprint overlaps one of the modelled dock walls."""
    corners = hull_corners_in(world_T_dock, world_T_base, hull)
    return any(polygons_overlap(corners, wall) for wall in dock_wall_polygons(dock))
