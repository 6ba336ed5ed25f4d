"""Docking geometry and the success rule (usv_docking.pbvs.success), against hand-computed cases."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usv_docking.geometry import Pose2D
from usv_docking.pbvs.success import (
    DEFAULT_DOCK,
    MARGIN_ACROSS,
    MARGIN_ALONG,
    SUCCESS_MAX_HEADING_ERROR,
    DockGeometry,
    HullGeometry,
    area_margin,
    dock_wall_polygons,
    docking_area_polygon,
    docking_errors,
    docking_success,
    forward_extent,
    hull_corners,
    hull_wall_contact,
    inside_docking_area,
    lateral_half_extent,
    polygons_overlap,
    turning_radius,
)

pytestmark = pytest.mark.py38

ORIGIN = Pose2D.identity()
# A dock somewhere in the world, turned, so the frame algebra is exercised.
DOCK = Pose2D.make(5.0, -3.0, 0.7)


def in_dock(x: float, y: float, yaw: float, dock: Pose2D = DOCK) -> Pose2D:
    """World pose of base_link at (x, y, yaw) in the dock frame."""
    return dock.compose(Pose2D.make(x, y, yaw))


def test_margins_of_the_paper_hull_in_the_paper_dock():
    # 1.1 m hull in a 1.5 m area: 0.2 m fore and aft; 0.78 m beam: 0.36 m each side.
    assert MARGIN_ALONG == pytest.approx(0.2)
    assert MARGIN_ACROSS == pytest.approx(0.36)
    assert area_margin(DOCK, DOCK) == pytest.approx(0.2)
    assert DEFAULT_DOCK.opening_x == pytest.approx(-0.75)
    assert DEFAULT_DOCK.mouth_x == pytest.approx(-1.25)


def test_docking_area_polygon_spans_plus_minus_075():
    assert docking_area_polygon() == [(-0.75, -0.75), (0.75, -0.75), (0.75, 0.75), (-0.75, 0.75)]


def test_hull_corners_by_hand():
    # base_link at (1, 2) facing +y: the rear-right corner (-0.55, -0.39) maps to (1.39, 1.45).
    corners = hull_corners(Pose2D.make(1.0, 2.0, math.pi / 2))
    expected = [(1.39, 1.45), (1.39, 2.55), (0.61, 2.55), (0.61, 1.45)]
    for (x, y), (ex, ey) in zip(corners, expected):
        assert (x, y) == pytest.approx((ex, ey))
    # A footprint centred 0.1 m ahead of base_link.
    shifted = hull_corners(ORIGIN, HullGeometry(1.0, 0.5, 0.1))
    assert shifted[0] == pytest.approx((-0.4, -0.25)) and shifted[2] == pytest.approx((0.6, 0.25))


@pytest.mark.parametrize("x, y, inside", [
    # Just inside / just outside the 0.2 m fore-aft and 0.36 m side margins
    # (exactly on the edge is left to floating point after the world transform).
    (0.199, 0.0, True),
    (0.201, 0.0, False),
    (-0.199, 0.0, True),
    (-0.201, 0.0, False),
    (0.0, 0.359, True),
    (0.0, -0.361, False),
    (-1.0, 0.0, False),   # still in the entry channel
])
def test_inside_along_and_across(x, y, inside):
    assert inside_docking_area(in_dock(x, y, 0.0), DOCK) is inside


def test_area_margin_yawed_by_hand():
    # At 20 deg the hull reaches 0.55 cos20 + 0.39 sin20 = 0.650 m along x:
    # 0.0996 m left to the edge; across 0.55 sin20 + 0.39 cos20 = 0.554 m.
    yaw = math.radians(20.0)
    along = 0.55 * math.cos(yaw) + 0.39 * math.sin(yaw)
    assert area_margin(in_dock(0.0, 0.0, yaw), DOCK) == pytest.approx(0.75 - along)
    assert lateral_half_extent(yaw) == pytest.approx(0.55 * math.sin(yaw) + 0.39 * math.cos(yaw))
    assert lateral_half_extent(0.0) == pytest.approx(0.39)
    assert lateral_half_extent(math.pi / 2) == pytest.approx(0.55)
    assert turning_radius() == pytest.approx(math.hypot(0.55, 0.39))
    # Forward along the axis: the same 0.650 m at 20 deg, either sign; the half-diagonal at its angle.
    assert forward_extent(yaw) == pytest.approx(along) and forward_extent(-yaw) == pytest.approx(along)
    assert forward_extent(0.0) == pytest.approx(0.55)
    assert forward_extent(math.atan2(0.39, 0.55)) == pytest.approx(turning_radius())
    assert forward_extent(math.pi) == pytest.approx(0.55)  # facing out: the stern leads
    assert forward_extent(0.0, HullGeometry(1.1, 0.78, 0.1)) == pytest.approx(0.65)


def test_docking_errors_by_hand():
    err = docking_errors(in_dock(-0.3, 0.1, 0.05), DOCK)
    assert err.along == pytest.approx(-0.3)
    assert err.lateral == pytest.approx(0.1)
    assert err.position == pytest.approx(math.hypot(0.3, 0.1))
    assert err.yaw == pytest.approx(0.05)


def test_success_rule_heading_limit_is_20_degrees():
    assert SUCCESS_MAX_HEADING_ERROR == pytest.approx(math.radians(20.0))
    ok = docking_success(in_dock(0.0, 0.0, math.radians(19.9)), DOCK)
    assert ok.success and ok.inside
    assert "docked" in ok.reason
    bad = docking_success(in_dock(0.0, 0.0, math.radians(-20.5)), DOCK)
    assert not bad.success and bad.inside
    assert "heading error" in bad.reason
    assert bad.yaw_error == pytest.approx(math.radians(-20.5))
    out = docking_success(in_dock(-0.3, 0.0, 0.0), DOCK)
    assert not out.success and not out.inside
    assert out.margin == pytest.approx(-0.1)
    assert "outside" in out.reason
    # Broadside in the area: the footprint still fits (0.55 < 0.75) but the heading fails.
    side = docking_success(in_dock(0.0, 0.0, math.pi / 2), DOCK)
    assert side.inside and not side.success


def test_a_hull_resting_against_a_side_wall_is_docked():
    from usv_docking.pbvs.success import EDGE_TOLERANCE

    # bench seed 116: pressed onto the arm's inner face by a 3.6 m/s crosswind, the contact
    # projection left a corner 2e-8 m past the area's edge
    against = docking_success(in_dock(0.06, 0.3599997, math.radians(3.3e-5)), DOCK)
    assert -1e-7 < against.margin < 0.0 and against.inside and against.success
    assert EDGE_TOLERANCE == pytest.approx(1e-3)
    over = docking_success(in_dock(0.06, MARGIN_ACROSS + 2 * EDGE_TOLERANCE, 0.0), DOCK)
    assert not over.inside and not over.success


def test_wall_layout():
    back, left, right = dock_wall_polygons()
    assert back == [(0.75, -1.25), (1.25, -1.25), (1.25, 1.25), (0.75, 1.25)]
    assert left == [(-1.25, 0.75), (0.75, 0.75), (0.75, 1.25), (-1.25, 1.25)]
    assert right == [(-1.25, -1.25), (0.75, -1.25), (0.75, -0.75), (-1.25, -0.75)]


@pytest.mark.parametrize("x, y, yaw, contact", [
    (0.0, 0.0, 0.0, False),     # docked
    (0.25, 0.0, 0.0, True),     # nose 5 cm into the back wall
    (0.0, 0.4, 0.0, True),      # side 4 cm into the left arm
    (-1.0, 0.0, 0.0, False),    # in the entry channel, centred
    (-1.0, -0.4, 0.0, True),    # in the channel, against the right arm
    (-3.0, 2.0, 1.0, False),    # out in open water
    (-1.9, 0.0, 1.5, False),    # turning just outside the mouth: 0.674 m radius clears -1.25
])
def test_hull_wall_contact(x, y, yaw, contact):
    assert hull_wall_contact(in_dock(x, y, yaw), DOCK) is contact


def test_touching_polygons_do_not_overlap():
    a = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
    b = [(1.0, 0.0), (2.0, 0.0), (2.0, 1.0), (1.0, 1.0)]
    assert not polygons_overlap(a, b)
    c = [(0.9, 0.5), (2.0, 0.5), (2.0, 2.0), (0.9, 2.0)]
    assert polygons_overlap(a, c)


def test_custom_geometry():
    dock = DockGeometry(area_length=2.0, area_width=1.0, footprint_length=3.0, footprint_width=2.0)
    hull = HullGeometry(1.0, 0.5)
    assert area_margin(ORIGIN, ORIGIN, hull, dock) == pytest.approx(0.25)  # across: 0.5 - 0.25
    assert inside_docking_area(Pose2D.make(0.49, 0.0, 0.0), ORIGIN, hull, dock)
    assert not inside_docking_area(Pose2D.make(0.51, 0.0, 0.0), ORIGIN, hull, dock)


finite = st.floats(-50.0, 50.0, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(wx=finite, wy=finite, wyaw=angle, x=st.floats(-2.0, 2.0), y=st.floats(-2.0, 2.0), yaw=angle)
def test_verdicts_do_not_depend_on_where_the_dock_is(wx, wy, wyaw, x, y, yaw):
    local = Pose2D.make(x, y, yaw)
    dock = Pose2D.make(wx, wy, wyaw)
    here = area_margin(local, ORIGIN)
    there = area_margin(dock.compose(local), dock)
    assert there == pytest.approx(here, abs=1e-9)
    assert hull_wall_contact(local, ORIGIN) == hull_wall_contact(dock.compose(local), dock)
