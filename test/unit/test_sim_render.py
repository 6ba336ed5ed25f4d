"""Simulator rendering: the dock lands on the right pixels, occludes correctly, is visible, and is deterministic.

Needs OpenCV, so not marked py38.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from usv_docking.geometry import Pose2D
from usv_docking.sim.camera import CameraMount, FisheyeCamera, base_transform
from usv_docking.sim.config import load_boat_config, load_world_config
from usv_docking.sim.render import Renderer
from usv_docking.sim.simulation import Simulation
from usv_docking.sim.world import Scene

BOAT = load_boat_config()
WORLD = load_world_config()
# The renderer's geometry is checked on a centred pure-equidistant lens (the paper's 173 deg
# diagonal), where symmetry and the image border are simple to state; the shipped T265
# calibration's image circle has its own test below.
CAM = FisheyeCamera.from_fov(848, 800, 173.0, 423.5, 399.5)
T265 = FisheyeCamera.from_params(BOAT.camera)
MOUNT = CameraMount.from_params(BOAT.camera)
DOCK = Pose2D(2.0, 1.0, 0.6)
QUIET = dataclasses.replace(WORLD.render, noise_std=0.0)


def _renderer(seed=4, params=None, dock=DOCK):
    return Renderer(Scene.random(seed, WORLD, dock_pose=dock), CAM, MOUNT, params or WORLD.render)


@pytest.fixture(scope="module")
def r():
    return _renderer()


def _at(rel_in_dock):
    """base_link pose in W for a pose given in the dock frame D."""
    return DOCK.compose(rel_in_dock)


def _centroid(mask):
    v, u = np.nonzero(mask)
    return float(u.mean()), float(v.mean())


def _dock_vertices_px(pose, layout):
    """Every cube corner above the water, projected with the camera model alone (no renderer code)."""
    pts = []
    h = layout.block_size / 2
    for bx, by in layout.block_centres():
        for sx in (-1, 1):
            for sy in (-1, 1):
                for z in (0.0, layout.freeboard):
                    pts.append(DOCK.transform_point(bx + sx * h, by + sy * h) + (z,))
    cam = MOUNT.points_to_optical(base_transform(pose), np.array(pts))
    return CAM.project(cam[cam[:, 2] > 0])


def test_frame_is_mono8_at_the_t265_size(r):
    img = r.render(_at(Pose2D(-4.0, 0.0, 0.0)), 0.0)
    assert img.shape == (800, 848) and img.dtype == np.uint8
    assert 20 < img.mean() < 235 and img.std() > 5


def test_from_straight_behind_the_opening_the_dock_is_centred_and_symmetric(r):
    mask = r.dock_mask(_at(Pose2D(-4.0, 0.0, 0.0)))
    u, v = _centroid(mask)
    assert u == pytest.approx(CAM.cx, abs=1.0)
    flipped = mask[:, ::-1]  # mirror about the centre column 423.5
    iou = (mask & flipped).sum() / float((mask | flipped).sum())
    assert iou > 0.98
    assert mask.sum() > 2000


def test_yawing_left_moves_the_dock_right_and_vice_versa(r):
    u0, _ = _centroid(r.dock_mask(_at(Pose2D(-4.0, 0.0, 0.0))))
    u_left, _ = _centroid(r.dock_mask(_at(Pose2D(-4.0, 0.0, math.radians(20.0)))))
    u_right, _ = _centroid(r.dock_mask(_at(Pose2D(-4.0, 0.0, math.radians(-20.0)))))
    # 20 deg of yaw is about f * 0.35 rad = 135 px in the image.
    assert u_left > u0 + 100 and u_right < u0 - 100
    assert (u_left - u0) == pytest.approx(u0 - u_right, abs=2.0)


def test_dock_pixels_match_the_projected_cube_corners(r):
    pose = _at(Pose2D(-3.0, 0.8, 0.3))
    mask = r.dock_mask(pose)
    px = _dock_vertices_px(pose, r.scene.dock)
    assert px[:, 0].max() > 847.5  # this view cuts the dock at the right border...
    px = np.clip(px, 0.0, [847.0, 799.0])  # ...where the silhouette must end
    v, u = np.nonzero(mask)
    # Straight edges bulge outward under the fisheye, so the silhouette may
    # exceed the corners' box a little, never fall short of it.
    assert u.min() <= px[:, 0].min() + 1.0 and u.max() >= px[:, 0].max() - 1.0
    assert v.min() <= px[:, 1].min() + 1.0 and v.max() >= px[:, 1].max() - 1.0
    assert u.min() >= px[:, 0].min() - 6.0 and u.max() <= px[:, 0].max() + 6.0
    assert v.min() >= px[:, 1].min() - 6.0 and v.max() <= px[:, 1].max() + 6.0
    # The middle of the back wall's inner face, seen through the opening, is dock.
    inner = np.array([DOCK.transform_point(0.75, 0.0) + (0.15,)])
    pu, pv = CAM.project(MOUNT.points_to_optical(base_transform(pose), inner))[0]
    assert mask[int(round(pv)), int(round(pu))]
    # Water in the middle of the docking area, below the horizon, is not.
    water = np.array([DOCK.transform_point(-0.4, 0.0) + (0.0,)])
    pu, pv = CAM.project(MOUNT.points_to_optical(base_transform(pose), water))[0]
    assert not mask[int(round(pv)) + 3, int(round(pu))]


@pytest.mark.parametrize("distance", [1.5, 3.0, 6.0, 10.0])
def test_dock_is_clearly_visible_from_1_to_10_m(distance):
    r = _renderer(params=QUIET)
    pose = _at(Pose2D(-distance - 0.75, 0.3, 0.1))
    mask = r.dock_mask(pose)
    assert mask.sum() > 400
    with_dock = r.render(pose, 1.0).astype(float)
    without = r.render(pose, 1.0, draw_dock=False).astype(float)
    assert np.abs(with_dock - without)[mask].mean() > 10.0
    assert (with_dock == without)[~mask].mean() > 0.9  # elsewhere only AA edges and the reflection change


def test_dock_at_the_image_border_is_cut_off_there(r):
    pose = _at(Pose2D(-2.5, 0.0, math.radians(-75.0)))  # dock far off to the left
    mask = r.dock_mask(pose)
    px = _dock_vertices_px(pose, r.scene.dock)
    assert px[:, 0].min() < 0.0 < px[:, 0].max()  # the model puts it across the border
    assert mask[:, 0].any() and not mask[:, -1].any()
    img = r.render(pose, 0.0)
    assert img.shape == (800, 848)


def test_the_shipped_lens_is_dark_outside_its_image_circle():
    r = Renderer(Scene.random(4, WORLD, dock_pose=DOCK), T265, MOUNT, QUIET)
    img = r.render(_at(Pose2D(-4.0, 0.0, 0.0)), 0.0)
    th = T265.theta(T265.ray_lut(1).reshape(-1, 3)).reshape(img.shape)
    outside = th > T265.theta_max + 2.0 / T265.fx
    inside = th < T265.theta_max - 2.0 / T265.fx
    assert outside[0, 0] and outside.mean() > 0.1
    assert img[outside].max() == 0
    assert img[inside].mean() > 40


def test_nothing_behind_the_camera_is_drawn(r):
    mask = r.dock_mask(_at(Pose2D(-3.0, 0.0, math.pi)))  # facing away from the dock
    assert mask.sum() == 0


def test_docked_view_wraps_the_camera_in_dock(r):
    mask = r.dock_mask(_at(Pose2D(0.0, 0.0, 0.0)))
    cu, cv = int(round(CAM.cx)), int(round(CAM.cy))
    # Back wall 0.3 m ahead of the lens: from 40 deg below to 9.5 deg above the axis.
    assert mask[cv, cu] and mask[cv + 200, cu] and mask[cv - 40, cu]
    assert not mask[cv - 100, cu]  # sky above the wall
    assert mask[cv, 5] and mask[cv, 842]  # the arms beside the camera


def test_pitching_nose_down_raises_the_dock_in_the_image(r):
    pose = _at(Pose2D(-4.0, 0.0, 0.0))
    _, v0 = _centroid(r.dock_mask(pose))
    _, v1 = _centroid(r.dock_mask(pose, pitch=0.05))
    assert v0 - v1 == pytest.approx(CAM.fx * 0.05, rel=0.15)


def test_same_seed_same_bytes_different_seed_different_scene():
    pose = _at(Pose2D(-4.0, 0.5, 0.2))
    a = _renderer(7).render(pose, 2.5, 0.01, -0.01, 0.003)
    b = _renderer(7).render(pose, 2.5, 0.01, -0.01, 0.003)
    c = _renderer(8).render(pose, 2.5, 0.01, -0.01, 0.003)
    assert a.tobytes() == b.tobytes()
    assert np.abs(a.astype(int) - c.astype(int)).mean() > 5.0


def test_water_moves_with_time_and_sky_does_not(r):
    q = _renderer(params=QUIET)
    pose = _at(Pose2D(-4.0, 0.0, math.pi / 2))  # dock out of the way, to the right-behind
    a = q.render(pose, 0.0, draw_dock=False).astype(int)
    b = q.render(pose, 0.5, draw_dock=False).astype(int)
    sky, water = slice(0, 300), slice(500, 800)
    assert np.array_equal(a[sky], b[sky])
    assert np.abs(a[water] - b[water]).mean() > 1.0


def test_simulation_publishes_frames_at_30_hz_of_simulated_time():
    scene = Scene.random(2, WORLD)
    sim = Simulation(BOAT, WORLD, scene, scene.dock_pose.compose(Pose2D(-5.0, 0.0, 0.0)), seed=2)
    stamps, odom = [], 0
    while sim.t < 1.0 - 1e-9:
        if sim.image_due():
            stamp, img = sim.render_image()
            stamps.append(stamp)
            assert img.shape == (800, 848)
        if sim.odometry_due():
            sim.sample_odometry()
            odom += 1
        sim.step(1650.0, 1650.0, 0.005)
    assert len(stamps) == 30 and odom == 200
    gaps = np.diff(stamps)
    assert gaps.min() >= 0.030 - 1e-9 and gaps.max() <= 0.035 + 1e-9  # 1/30 s on the 5 ms physics grid
    assert np.mean(gaps) == pytest.approx(1.0 / 30.0, abs=1e-3)


def test_background_yaw_offset_turns_the_sky_and_shore_but_not_the_dock():
    q = _renderer(params=QUIET)
    pose = _at(Pose2D(-5.0, 0.0, 0.0))
    mask = q.dock_mask(pose)
    a = q.render(pose, 0.0).astype(int)
    q.background_yaw_offset = math.pi
    b = q.render(pose, 0.0).astype(int)
    q.background_yaw_offset = 2 * math.pi  # a whole turn: the same background again
    c = q.render(pose, 0.0).astype(int)
    q.background_yaw_offset = 0.0
    sky = np.zeros_like(mask)
    sky[:300] = True
    sky &= ~mask
    assert np.abs(a[sky] - b[sky]).mean() > 2.0  # the shoreline and sky moved
    assert np.abs(a[sky] - c[sky]).mean() < 0.5
    assert mask.sum() > 500 and np.array_equal(q.dock_mask(pose), mask)
