"""DockMemory: where W_T_D comes from and the labels it yields."""

from __future__ import annotations

import math

import pytest

from usv_docking.dock_memory import DockMemory, DockMemoryError, pose_from_param
from usv_docking.geometry import Pose2D

pytestmark = pytest.mark.py38

MOUNT = Pose2D.make(-0.5, 0.0, 0.0)  # base_link 0.5 m behind the camera pose


def test_first_odometry_marks_the_dock():
    m = DockMemory(MOUNT, "first_odometry")
    assert not m.known
    fix = m.update(Pose2D.make(0.0, 0.0, 0.0))
    assert m.known and m.scene == 1
    assert fix.world_T_dock == pytest.approx((-0.5, 0.0, 0.0))
    assert fix.relative == pytest.approx((0.0, 0.0, 0.0))
    # Camera pose at (2, 1) facing +y: base at (2, 0.5); the dock is 0.5 m
    # behind and 2.5 m to the left, rotated -90 deg.
    fix = m.update(Pose2D.make(2.0, 1.0, math.pi / 2))
    assert fix.world_T_base == pytest.approx((2.0, 0.5, math.pi / 2))
    assert fix.relative == pytest.approx((-0.5, 2.5, -math.pi / 2))
    assert m.scene == 1  # later odometry does not re-mark


def test_param_source_uses_given_pose():
    m = DockMemory(Pose2D.identity(), "param", Pose2D.make(10.0, 0.0, math.pi))
    fix = m.update(Pose2D.make(4.0, 0.0, 0.0))
    # Dock 6 m ahead, facing back towards the boat.
    assert fix.relative == pytest.approx((6.0, 0.0, math.pi))


def test_service_source_waits_for_mark_and_mark_starts_new_scene():
    m = DockMemory(Pose2D.identity(), "service")
    assert m.update(Pose2D.make(1.0, 1.0, 0.0)) is None
    assert m.mark() == Pose2D.make(1.0, 1.0, 0.0)
    assert m.scene == 1
    fix = m.update(Pose2D.make(0.0, 1.0, 0.0))
    assert fix.relative == pytest.approx((1.0, 0.0, 0.0))
    m.mark()
    assert m.scene == 2
    assert m.update(Pose2D.make(0.0, 1.0, 0.0)).relative == pytest.approx((0.0, 0.0, 0.0))


def test_bad_configuration_is_a_clear_error():
    with pytest.raises(DockMemoryError, match="one of"):
        DockMemory(Pose2D.identity(), "gps")
    with pytest.raises(DockMemoryError, match="explicit dock pose"):
        DockMemory(Pose2D.identity(), "param")
    with pytest.raises(DockMemoryError, match="no odometry"):
        DockMemory(Pose2D.identity(), "service").mark()
    with pytest.raises(DockMemoryError, match="dock_pose"):
        pose_from_param([1.0, 2.0], "dock_pose")
    with pytest.raises(DockMemoryError, match="dock_pose"):
        pose_from_param([1.0, "x", 0.0], "dock_pose")
    with pytest.raises(DockMemoryError):
        pose_from_param([float("nan"), 0.0, 0.0], "dock_pose")
    assert pose_from_param([1, 2, 3], "p") == Pose2D.make(1, 2, 3)
