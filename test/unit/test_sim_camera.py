"""Simulator camera: equidistant projection by hand, round trips, ray tables, mount, camera_info."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usv_docking.geometry import Pose2D
from usv_docking.sim.camera import CameraMount, FisheyeCamera, base_transform
from usv_docking.sim.config import load_boat_config

pytestmark = pytest.mark.py38

# A camera with round numbers, so the expected pixels can be worked out by hand.
CAM = FisheyeCamera(848, 800, 300.0, 300.0, 424.0, 400.0)
# Typical T265 fisheye1 Kannala-Brandt coefficients (monotonic over the sensor).
KB = FisheyeCamera(848, 800, 285.0, 286.0, 421.3, 398.7, (-0.0048, 0.039, -0.037, 0.006))


def test_known_points_land_on_hand_computed_pixels():
    # (1, 0, 1): 45 deg right of the axis -> r = 300 * pi/4 = 235.619 px to the right.
    # (0, -2, 2 sqrt 3): 30 deg up (y is down) -> r = 300 * pi/6 = 157.080 px up.
    # (1, 1, 0): 90 deg off axis, down-right diagonal -> r = 300 * pi/2 = 471.239 px at 45 deg.
    pts = np.array([[1.0, 0.0, 1.0], [0.0, -2.0, 2.0 * math.sqrt(3.0)], [1.0, 1.0, 0.0], [0.0, 0.0, 5.0]])
    px = CAM.project(pts)
    d = 471.238898 / math.sqrt(2.0)
    expected = np.array([[659.619449, 400.0], [424.0, 242.920367], [424.0 + d, 400.0 + d], [424.0, 400.0]])
    np.testing.assert_allclose(px, expected, atol=1e-5)


def test_distortion_coefficients_change_the_radius_as_the_model_says():
    cam = FisheyeCamera(848, 800, 300.0, 300.0, 424.0, 400.0, (0.1, 0.0, 0.0, 0.0))
    theta = math.pi / 4
    r = 300.0 * theta * (1 + 0.1 * theta ** 2)
    np.testing.assert_allclose(cam.project(np.array([[1.0, 0.0, 1.0]]))[0], [424.0 + r, 400.0], atol=1e-9)


def test_papers_173_degree_diagonal_gives_386_px_equidistant():
    cam = FisheyeCamera.from_fov(848, 800, 173.0, 423.5, 399.5)
    assert cam.fx == pytest.approx(math.hypot(424.0, 400.0) / math.radians(86.5), rel=1e-9)
    assert cam.fx == pytest.approx(386.1, abs=0.1)
    assert math.degrees(cam.diagonal_fov()) == pytest.approx(173.0, abs=1e-6)


def test_shipped_camera_is_a_t265_calibration_with_an_image_circle_inside_the_frame():
    cam = FisheyeCamera.from_params(load_boat_config().camera)
    assert (cam.width, cam.height) == (848, 800)
    assert 270 < cam.fx < 300 and 270 < cam.fy < 300 and any(cam.distortion)
    assert math.degrees(2 * cam.theta_max) == pytest.approx(163.0)
    # The circle's edge: straight up from the principal point lies on the sensor, the corners do not.
    edge = cam.project(np.array([[0.0, -math.sin(cam.theta_max), math.cos(cam.theta_max)]]))[0]
    assert 0.0 < edge[1] < cam.cy - 300
    corner_ray = cam.unproject(np.array([[0.0, 0.0]]))
    assert cam.theta(corner_ray)[0] > cam.theta_max
    assert not cam.in_view(corner_ray * 5.0)[0] and cam.in_view(np.array([[0.0, 0.0, 5.0]]))[0]


def test_projection_beyond_the_lens_field_of_view_stays_monotonic():
    cam = FisheyeCamera.from_params(load_boat_config().camera)
    th = np.linspace(0.0, math.radians(175.0), 400)
    r = cam.distort(th)
    assert np.all(np.diff(r) > 0)  # nothing behind the circle folds back into it
    np.testing.assert_allclose(cam.undistort(r), th, atol=1e-9)


def test_a_calibration_that_bends_back_inside_its_field_of_view_is_refused():
    with pytest.raises(ValueError, match="not monotonic"):
        FisheyeCamera(848, 800, 285.0, 285.0, 424.0, 400.0, (0.0, 0.0, -0.2, 0.0), fov=math.radians(170.0))


@settings(max_examples=200, deadline=None)
@given(u=st.floats(-0.5, 847.5), v=st.floats(-0.5, 799.5), kb=st.booleans())
def test_project_inverts_unproject_over_the_whole_sensor(u, v, kb):
    cam = KB if kb else CAM
    ray = cam.unproject(np.array([[u, v]]))
    assert np.linalg.norm(ray) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(cam.project(ray * 3.7)[0], [u, v], atol=1e-6)


@settings(max_examples=200, deadline=None)
@given(theta=st.floats(0.0, 1.55), phi=st.floats(-math.pi, math.pi), dist=st.floats(0.1, 100.0))
def test_unproject_inverts_project_for_directions_in_front(theta, phi, dist):
    p = dist * np.array([math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)])
    for cam in (CAM, KB):
        ray = cam.unproject(cam.project(p[None, :]))[0]
        np.testing.assert_allclose(ray, p / dist, atol=1e-7)


def test_points_behind_the_lens_project_outside_the_image():
    px = CAM.project(np.array([[0.0, 1.0, -1.0], [1.0, 0.0, -0.01]]))
    assert np.all(np.isfinite(px))
    assert not CAM.in_image(px).any()
    assert np.isnan(CAM.project(np.array([[0.0, 0.0, 0.0]]))).all()


def test_ray_lut_matches_unproject_and_resize_pixel_centres():
    lut = CAM.ray_lut()
    assert lut.shape == (800, 848, 3) and lut.dtype == np.float32
    for u, v in ((0, 0), (847, 799), (424, 400), (100, 700)):
        np.testing.assert_allclose(lut[v, u], CAM.unproject(np.array([[u, v]]))[0], atol=1e-6)
    # A coarse grid with a margin: cell j's centre is j*step + (step-1)/2, starting a cell outside.
    u, v = CAM.pixel_grid(4, margin=1)
    assert u[0] == -2.5 and u[1] == 1.5 and len(u) == 212 + 2 and len(v) == 200 + 2
    coarse = CAM.ray_lut(4, margin=1)
    np.testing.assert_allclose(coarse[1, 1], CAM.unproject(np.array([[1.5, 1.5]]))[0], atol=1e-6)
    with pytest.raises(ValueError):
        CAM.pixel_grid(5)


def test_camera_info_carries_the_intrinsics_used():
    cam = FisheyeCamera.from_params(load_boat_config().camera)
    info = cam.camera_info()
    assert info.distortion_model == "equidistant"
    assert (info.width, info.height) == (848, 800)
    assert info.D == list(cam.distortion)
    assert info.K == [cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0]
    assert info.P[:3] == [cam.fx, 0.0, cam.cx] and info.P[5:7] == [cam.fy, cam.cy]
    np.testing.assert_allclose(np.array(info.K).reshape(3, 3), cam.K)


def test_default_mount_looks_forward_level_with_optical_axes():
    mount = CameraMount.from_params(load_boat_config().camera)
    T = mount.base_T_optical
    np.testing.assert_allclose(T.t, [0.45, 0.0, 0.25])
    np.testing.assert_allclose(T.R[:, 2], [1.0, 0.0, 0.0], atol=1e-12)  # optical z = forward
    np.testing.assert_allclose(T.R[:, 0], [0.0, -1.0, 0.0], atol=1e-12)  # optical x = right
    np.testing.assert_allclose(T.R[:, 1], [0.0, 0.0, -1.0], atol=1e-12)  # optical y = down


def test_world_point_ahead_of_a_yawed_boat_projects_to_the_principal_point():
    mount = CameraMount(0.45, 0.0, 0.25)
    cam = CAM
    boat = base_transform(Pose2D(2.0, -1.0, math.pi / 2))  # facing world +y
    # A point 3 m ahead of the camera at camera height, and one 45 deg to its left.
    ahead = np.array([[2.0, -1.0 + 0.45 + 3.0, 0.25]])
    left = np.array([[2.0 - 3.0, -1.0 + 0.45 + 3.0, 0.25]])
    px = cam.project(mount.points_to_optical(boat, np.vstack([ahead, left])))
    np.testing.assert_allclose(px[0], [424.0, 400.0], atol=1e-9)
    np.testing.assert_allclose(px[1], [424.0 - 300.0 * math.pi / 4, 400.0], atol=1e-9)


def test_nose_down_pitch_moves_a_horizon_point_up_in_the_image():
    mount = CameraMount(0.45, 0.0, 0.25)
    far = np.array([[1000.0, 0.0, 0.25]])
    level = CAM.project(mount.points_to_optical(base_transform(Pose2D(0.0, 0.0, 0.0)), far))[0]
    pitched = CAM.project(mount.points_to_optical(base_transform(Pose2D(0.0, 0.0, 0.0), pitch=0.05), far))[0]
    assert level[1] == pytest.approx(400.0, abs=0.1)
    assert pitched[1] == pytest.approx(400.0 - 300.0 * 0.05, abs=0.2)
