"""Simulator world: the paper's U dock in frame D and the seeded scene randomisation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from usv_docking.geometry import Pose2D, relative_pose
from usv_docking.sim.config import load_world_config
from usv_docking.sim.world import DockLayout, Scene

pytestmark = pytest.mark.py38

LAYOUT = DockLayout(0.5, 0.3)


def _inside_any_block(x, y, layout=LAYOUT):
    h = layout.block_size / 2.0
    c = layout.block_centres()
    return bool(np.any((np.abs(c[:, 0] - x) < h) & (np.abs(c[:, 1] - y) < h)))


def test_dock_is_16_cubes_in_a_2_5_m_footprint():
    c = LAYOUT.block_centres()
    assert c.shape == (16, 2)
    assert len({(round(x, 6), round(y, 6)) for x, y in c}) == 16
    x0, x1, y0, y1 = LAYOUT.footprint()
    assert (x1 - x0, y1 - y0) == pytest.approx((2.5, 2.5))


def test_docking_area_is_free_1_5_m_square_around_the_origin_and_open_at_negative_x():
    x0, x1, y0, y1 = LAYOUT.docking_area()
    assert (x0, x1, y0, y1) == pytest.approx((-0.75, 0.75, -0.75, 0.75))
    for x in np.linspace(x0 + 0.01, x1 - 0.01, 15):
        for y in np.linspace(y0 + 0.01, y1 - 0.01, 15):
            assert not _inside_any_block(x, y)
    # The way in from -x is free, the way in from +x is blocked by the back wall.
    assert not any(_inside_any_block(x, 0.0) for x in np.linspace(-3.0, 0.0, 61))
    assert any(_inside_any_block(x, 0.0) for x in np.linspace(3.0, 0.0, 61))
    # The walls close the other three sides.
    assert _inside_any_block(0.0, 1.0) and _inside_any_block(0.0, -1.0) and _inside_any_block(1.2, 0.0)


def test_docked_hull_fits_without_touching():
    # The hull is 1.1 x 0.78 m centred on base_link, which sits at D's origin when docked.
    for x in np.linspace(-0.55, 0.55, 23):
        for y in np.linspace(-0.39, 0.39, 9):
            assert not _inside_any_block(x, y)
    assert 0.75 - 0.55 == pytest.approx(0.2)  # 20 cm to the back wall


def test_contact_rectangles_are_exactly_the_union_of_the_cubes():
    rects = LAYOUT.contact_rectangles()
    area = sum((x1 - x0) * (y1 - y0) for x0, x1, y0, y1 in rects)
    assert area == pytest.approx(16 * 0.25)
    for cx, cy in LAYOUT.block_centres():
        assert sum(x0 < cx < x1 and y0 < cy < y1 for x0, x1, y0, y1 in rects) == 1
    assert len(rects) == 3  # back wall + the two arms, no internal edges along a wall


def test_only_outside_faces_are_kept():
    faces = LAYOUT.exposed_faces()
    # 16 tops + 26 sides: the U's boundary is 2.5 (back) + 2 x 2.5 (sides) + 2 x 0.5
    # (arm ends) + 3 x 1.5 (inside the docking area) = 13 m of 0.5 m faces.
    assert sum(s == "top" for _, s in faces) == 16
    assert sum(s != "top" for _, s in faces) == 26


def test_scene_is_deterministic_per_seed_and_differs_across_seeds():
    cfg = load_world_config()
    a, b, c = Scene.random(11, cfg), Scene.random(11, cfg), Scene.random(12, cfg)
    assert a == b
    assert a.dock_pose != c.dock_pose
    assert a.water_gray != c.water_gray and a.shore_features != c.shore_features


def test_scene_dock_pose_is_drawn_within_the_configured_ranges():
    cfg = load_world_config()
    lo, hi = cfg.dock.distance
    yaws = []
    for seed in range(60):
        p = Scene.random(seed, cfg).dock_pose
        assert lo <= math.hypot(p.x, p.y) <= hi
        yaws.append(p.yaw)
    assert max(yaws) - min(yaws) > math.pi  # yaw really varies


def test_fixing_the_dock_pose_leaves_the_look_unchanged():
    a = Scene.random(5, dock_pose=Pose2D(1.0, 2.0, 0.3))
    b = Scene.random(5, dock_pose=Pose2D(-4.0, 0.0, 2.0))
    assert dataclasses.replace(a, dock_pose=b.dock_pose) == b


def test_ranges_of_the_look_are_respected():
    cfg = load_world_config()
    s = cfg.scene
    for seed in range(30):
        sc = Scene.random(seed, cfg)
        assert s.water_gray[0] <= sc.water_gray <= s.water_gray[1]
        assert s.dock_gray[0] <= sc.dock_gray <= s.dock_gray[1]
        assert s.brightness[0] <= sc.brightness <= s.brightness[1]
        assert sc.sky_zenith_gray <= sc.sky_horizon_gray


def test_default_scene_puts_the_dock_5_m_ahead_of_the_origin():
    sc = Scene.default()
    assert relative_pose(Pose2D(0.0, 0.0, 0.0), sc.dock_pose) == pytest.approx((5.0, 0.0, 0.0))
    w = sc.block_centres_world()
    np.testing.assert_allclose(w, sc.dock.block_centres() + [5.0, 0.0])
    assert np.linalg.norm(sc.sun_direction()) == pytest.approx(1.0)
