"""The dock model: config/dock.yaml read and validated, its shape, keypoints and which a camera sees."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usv_docking.dock_model import DockModel, DockModelError, load_dock_model
from usv_docking.fisheye import CameraMount, FisheyeCamera
from usv_docking.geometry import Transform3D, quaternion_from_rpy

pytestmark = pytest.mark.py38

DOCK = load_dock_model()
CAM = FisheyeCamera.t265()
MOUNT = CameraMount(0.45, 0.0, 0.25)


def _optical_T_dock(x, y, yaw):
    """The dock in the optical frame for the boat at (x, y, yaw) in D."""
    dock_T_base = Transform3D.from_quaternion((x, y, 0.0), quaternion_from_rpy(0.0, 0.0, yaw))
    return dock_T_base.compose(MOUNT.base_T_optical).inverse()


def test_the_shipped_dock_is_the_papers_u():
    assert len(DOCK.block_centres()) == 16
    assert DOCK.footprint() == pytest.approx((-0.75, 1.75, -1.25, 1.25))
    assert DOCK.docking_area() == pytest.approx((-0.75, 0.75, -0.75, 0.75))
    assert DOCK.block_size == 0.5 and DOCK.freeboard == 0.3


def test_keypoints_are_the_outline_corners_at_top_and_water_line():
    corners = {tuple(np.round(c, 6)) for c in DOCK.outline_corners()}
    assert corners == {(-0.75, 1.25), (1.75, 1.25), (1.75, -1.25), (-0.75, -1.25),
                       (-0.75, 0.75), (0.75, 0.75), (0.75, -0.75), (-0.75, -0.75)}
    kp = DOCK.keypoints()
    assert kp.shape == (16, 3)
    assert set(kp[:8, 2]) == {0.3} and set(kp[8:, 2]) == {0.0}
    assert len(set(DOCK.keypoint_names())) == 16


def test_another_grid_gets_its_own_corners():
    l_dock = DockModel(1.0, 0.5, ("#.", "##"))
    assert len(l_dock.outline_corners()) == 6  # an L has six corners
    assert len(l_dock.keypoints()) == 12


def test_from_straight_in_front_the_mouth_is_seen_and_the_back_outer_water_corners_are_hidden():
    vis = DOCK.keypoint_visibility(CAM, _optical_T_dock(-4.0, 0.0, 0.0))
    names = DOCK.keypoint_names()
    kp = DOCK.keypoints()
    seen = {n for n, v in zip(names, vis) if v}
    mouth = [n for n, p in zip(names, kp) if p[0] == -0.75]
    assert set(mouth) <= seen
    hidden_back = [n for n, p in zip(names, kp) if p[0] == 1.75 and p[2] == 0.0]
    assert hidden_back and not set(hidden_back) & seen


def test_nothing_is_seen_with_the_dock_behind_the_camera():
    vis = DOCK.keypoint_visibility(CAM, _optical_T_dock(-4.0, 0.0, math.pi))
    assert not vis.any()


def test_bad_files_are_one_clear_error(tmp_path):
    p = tmp_path / "dock.yaml"
    p.write_bytes(b"block_size: 0.5\nfreeboard: 0.3\ngrid: ['#.#']\ncolour: red\n")
    with pytest.raises(DockModelError, match="unknown key"):
        load_dock_model(str(p))
    p.write_bytes(b"block_size: 0.5\nfreeboard: 0.3\ngrid: ['#x#']\n")
    with pytest.raises(DockModelError, match="grid"):
        load_dock_model(str(p))
    p.write_bytes(b"block_size: 0.5\nfreeboard: \xff\xfe\ngrid: ['#.#']\n")
    with pytest.raises(DockModelError, match="cannot read"):
        load_dock_model(str(p))
    p.write_bytes(b"block_size: -1\nfreeboard: 0.3\ngrid: ['#.#']\n")
    with pytest.raises(DockModelError, match="block_size"):
        load_dock_model(str(p))
