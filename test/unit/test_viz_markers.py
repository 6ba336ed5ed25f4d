"""viz.markers: what pbvs_node's ~markers draws, checked against the dock model and hand geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("visualization_msgs")

from visualization_msgs.msg import Marker  # noqa: E402

from usv_docking.dock_model import load_dock_model  # noqa: E402
from usv_docking.geometry import Pose2D, yaw_from_quaternion  # noqa: E402
from usv_docking.pbvs.dock_filter import DockEstimate, FilterUpdate  # noqa: E402
from usv_docking.pbvs.success import HullGeometry  # noqa: E402
from usv_docking.viz.markers import (  # noqa: E402
    COLOURS,
    MarkerScene,
    build_markers,
    ellipse_points,
    estimate_view,
    status_text,
)

DOCK = load_dock_model()
HULL = HullGeometry(1.1, 0.78, 0.0)


def scene(**kw):
    base = dict(frame="camera_odom_frame", stamp=None, dock=DOCK, hull=HULL)
    base.update(kw)
    if base["stamp"] is None:
        from genpy import Time
        base["stamp"] = Time(12, 0)
    return MarkerScene(**base)


def by_ns(array):
    out = {}
    for m in array.markers:
        out.setdefault(m.ns, []).append(m)
    return out


def marker_pose(m):
    p, q = m.pose.position, m.pose.orientation
    return Pose2D(p.x, p.y, yaw_from_quaternion(q.x, q.y, q.z, q.w))


def colour(m):
    return (m.color.r, m.color.g, m.color.b)


def test_first_marker_clears_and_nothing_known_draws_nothing_else():
    a = build_markers(scene())
    assert [m.action for m in a.markers] == [Marker.DELETEALL]


def test_dock_blocks_sit_where_the_model_puts_them_at_the_belief():
    belief = Pose2D(3.0, -1.0, 0.7)
    ns = by_ns(build_markers(scene(belief=belief)))
    (blocks,) = ns["dock_belief"]
    assert blocks.type == Marker.CUBE_LIST and blocks.header.frame_id == "camera_odom_frame"
    pose = marker_pose(blocks)
    world = np.array([pose.transform_point(p.x, p.y) for p in blocks.points])
    expect = np.array([belief.transform_point(x, y) for x, y in DOCK.block_centres()])
    assert len(world) == 16
    np.testing.assert_allclose(world, expect, atol=1e-9)
    assert blocks.scale.z == pytest.approx(DOCK.freeboard)
    assert colour(blocks) == pytest.approx(COLOURS["belief"][:3])
    # The docking area's outline: the model's area, at the belief.
    outline = [m for m in ns["docking_area"] if m.type == Marker.LINE_STRIP][0]
    x0, x1, y0, y1 = DOCK.docking_area()
    corners = {(round(p.x, 6), round(p.y, 6)) for p in outline.points}
    assert corners == {(x0, y0), (x1, y0), (x1, y1), (x0, y1)}
    assert "dock_truth" not in ns  # no truth given: none drawn


def test_truth_is_drawn_in_its_own_colour_at_its_own_pose():
    belief, truth = Pose2D(3.0, 0.0, 0.0), Pose2D(3.4, 0.2, 0.1)
    ns = by_ns(build_markers(scene(belief=belief, truth=truth)))
    (outline,) = ns["dock_truth"]
    assert colour(outline) != colour(ns["dock_belief"][0])
    pose = marker_pose(outline)
    xs = [pose.transform_point(p.x, p.y) for p in outline.points]
    x0, x1, y0, y1 = DOCK.footprint()
    # Every outline vertex lies on the footprint's bounding box or inside it, at the truth.
    local = np.array([truth.inverse().transform_point(x, y) for x, y in xs])
    assert local[:, 0].min() == pytest.approx(x0) and local[:, 0].max() == pytest.approx(x1)
    assert local[:, 1].min() == pytest.approx(y0) and local[:, 1].max() == pytest.approx(y1)


def test_hull_is_a_box_of_the_hull_size_at_the_boat():
    boat = Pose2D(1.0, 2.0, -0.4)
    hull = HullGeometry(1.1, 0.78, 0.1)
    ns = by_ns(build_markers(scene(boat=boat, hull=hull)))
    body = [m for m in ns["hull"] if m.type == Marker.CUBE][0]
    assert (body.scale.x, body.scale.y) == pytest.approx((1.1, 0.78))
    p = marker_pose(body)
    assert (p.x, p.y) == pytest.approx(boat.transform_point(0.1, 0.0))
    assert p.yaw == pytest.approx(boat.yaw)


def test_predock_and_goal():
    ns = by_ns(build_markers(scene(predock=Pose2D(-2.0, 0.0, 0.0), goal=Pose2D(-1.0, 0.5, 1.0))))
    assert marker_pose(ns["predock"][0])[:2] == pytest.approx((-2.0, 0.0))
    g = marker_pose(ns["goal"][0])
    assert (g.x, g.y, g.yaw) == pytest.approx((-1.0, 0.5, 1.0))


def estimate(x, y, cov_diag=(0.09, 0.01, 0.0025), boat_yaw=0.0):
    rel = Pose2D(2.0, 0.0, 0.0)
    world = Pose2D(x, y, boat_yaw)
    return DockEstimate(1.0, rel, world, tuple(np.diag(cov_diag).reshape(9)))


def test_estimates_coloured_by_the_filters_verdict_with_the_reason_as_text():
    ok = estimate_view(estimate(3.0, 0.0), FilterUpdate(True, "accepted", "", 0.5))
    bad = estimate_view(estimate(4.0, 1.0), FilterUpdate(False, "chi2", "chi2 25.3 > 11.34", 25.3))
    ns = by_ns(build_markers(scene(estimates=[ok, bad])))
    lists = {colour(m): m for m in ns["estimates"]}
    assert all(m.type == Marker.LINE_LIST and len(m.points) % 2 == 0 for m in lists.values())
    acc = [m for c, m in lists.items() if c == pytest.approx(COLOURS["accepted"][:3])]
    rej = [m for c, m in lists.items() if c == pytest.approx(COLOURS["rejected"][:3])]
    assert len(acc) == 1 and len(rej) == 1
    # The arrow starts where the estimate put the dock; the ellipse goes round it.
    assert (acc[0].points[0].x, acc[0].points[0].y) == pytest.approx((3.0, 0.0))
    assert (rej[0].points[0].x, rej[0].points[0].y) == pytest.approx((4.0, 1.0))
    assert all(p.z > DOCK.freeboard for p in acc[0].points)  # above the blocks' tops
    (reason,) = ns["rejections"]
    assert reason.type == Marker.TEXT_VIEW_FACING and reason.text == "chi2"
    assert math.hypot(reason.pose.position.x - 4.0, reason.pose.position.y - 1.0) < 1.0  # beside its arrow
    ids = [(m.ns, m.id) for m in build_markers(scene(estimates=[ok, bad])).markers[1:]]
    assert len(ids) == len(set(ids))  # rviz replaces markers of one (ns, id): each must be its own


def test_two_sigma_ellipse_follows_the_covariance_rotated_into_the_world():
    # sigma 0.3 m along base_link x, 0.1 m across; the boat faces +y of W (yaw 90 deg).
    v = estimate_view(estimate(0.0, 0.0, boat_yaw=math.pi / 2), FilterUpdate(True, "accepted", "", 0.1))
    ns = by_ns(build_markers(scene(estimates=[v])))
    (lines,) = ns["estimates"]
    pts = np.array([(p.x, p.y) for p in lines.points])[6:]  # after the arrow's three segments
    assert len(pts) == 32
    assert np.abs(pts[:, 1]).max() == pytest.approx(0.6, abs=0.01)  # 2 sigma along W's y
    assert np.abs(pts[:, 0]).max() == pytest.approx(0.2, abs=0.01)
    assert np.allclose(pts[0], pts[-1])  # closed: the last segment ends where the first began


def test_unknown_covariance_draws_no_ellipse():
    v = estimate_view(estimate(0.0, 0.0, cov_diag=(0.0, 0.0, 0.0)), FilterUpdate(True, "accepted", "", 0.1))
    assert v.covariance is None
    ns = by_ns(build_markers(scene(estimates=[v])))
    (lines,) = ns["estimates"]
    assert len(lines.points) == 6  # the arrow alone


def test_ellipse_points_of_a_circle():
    pts = ellipse_points((1.0, 2.0), np.eye(2) * 0.04, sigmas=2.0)
    np.testing.assert_allclose(np.hypot(pts[:, 0] - 1.0, pts[:, 1] - 2.0), 0.4)


def test_status_text_carries_phase_errors_and_counters():
    text = status_text("FINAL", 1.234, math.radians(-12.0), 120, 7,
                       {"back_outs": 1, "holds": 2, "pushes": 0, "reapproaches": 0, "searches": 1}, "FINAL: x")
    assert "FINAL" in text and "1.23 m" in text and "-12.0 deg" in text
    assert "120 accepted" in text and "7 rejected" in text and "holds 2" in text and "back-outs 1" in text
    assert "- m" in status_text("SEARCH", math.nan, math.nan, 0, 0, {})
    ns = by_ns(build_markers(scene(boat=Pose2D(1.0, 1.0, 0.0), status=text)))
    (m,) = ns["status"]
    assert m.type == Marker.TEXT_VIEW_FACING and m.text == text
