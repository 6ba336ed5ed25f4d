"""viz.overlay: the dock drawn at the true pose lands on the rendered dock's pixels, a wrong one does not."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from usv_docking.dock_model import load_dock_model
from usv_docking.geometry import Pose2D, relative_pose
from usv_docking.sim.render import Renderer
from usv_docking.sim.simulation import Simulation
from usv_docking.viz.overlay import BGR, dock_edges, draw_overlay, project_edges

DOCK = load_dock_model()


@pytest.fixture(scope="module")
def frame():
    sim = Simulation.from_files(seed=3, render=False)
    d = sim.dock_pose
    boat = d.compose(Pose2D(-4.0, 0.5, 0.15))  # 4 m out in front of the opening, a little off the axis
    r = Renderer(sim.scene, sim.camera, sim.mount, sim.world_config.render)
    img = r.render(boat)
    mask = r.dock_mask(boat)
    return img, mask, sim.camera, sim.mount.base_T_optical, relative_pose(boat, d)


def colour_mask(out, bgr, tol=40):
    return np.all(np.abs(out.astype(int) - np.array(bgr)) <= tol, axis=2)


def test_edges_are_the_twelve_edges_of_every_box():
    e = dock_edges(DOCK)
    assert e.shape[0] == 12 * len(DOCK.boxes())
    lengths = np.linalg.norm(e[:, -1] - e[:, 0], axis=1)
    assert np.all(lengths > 0) and np.isclose(lengths.min(), DOCK.freeboard)


def test_dock_at_the_true_pose_sits_on_the_rendered_dock(frame):
    img, mask, cam, mount, truth = frame
    assert mask.sum() > 2000  # the dock is in view
    near = cv2.dilate(mask.astype(np.uint8), np.ones((15, 15), np.uint8)) > 0
    near_small = cv2.resize(near.astype(np.uint8), (img.shape[1] // 2, img.shape[0] // 2),
                            interpolation=cv2.INTER_NEAREST) > 0

    def on_dock(pose):
        out = draw_overlay(img, cam, mount, DOCK, estimate=pose)
        drawn = colour_mask(out, BGR["estimate"])
        assert out.shape == (img.shape[0] // 2, img.shape[1] // 2, 3)
        return drawn.sum(), (drawn & near_small).sum() / max(1, drawn.sum())

    n_true, frac_true = on_dock(truth)
    n_off, frac_off = on_dock(truth.compose(Pose2D(0.0, 1.5, 0.3)))  # 1.5 m to the side, turned 17 deg
    assert n_true > 300 and n_off > 100
    assert frac_true > 0.9
    assert frac_off < 0.75 * frac_true


def test_belief_and_keypoints_and_text_are_drawn(frame):
    img, _mask, cam, mount, truth = frame
    plain = draw_overlay(img, cam, mount, DOCK)
    assert colour_mask(plain, BGR["belief"], 20).sum() == 0
    out = draw_overlay(img, cam, mount, DOCK, belief=truth, keypoints=np.array([[400.0, 380.0], [500.0, 420.0]]),
                       scores=np.array([0.9, 0.1]), threshold=0.5, lines=["estimate 3.9 m"])
    assert colour_mask(out, BGR["belief"], 20).sum() > 200
    green = colour_mask(out, BGR["keypoint"], 30)
    ys, xs = np.nonzero(green)
    assert len(xs) > 5 and abs(xs.mean() - 200) < 6 and abs(ys.mean() - 190) < 6  # only the strong one, at /2
    no_text = draw_overlay(img, cam, mount, DOCK, belief=truth, keypoints=np.array([[400.0, 380.0], [500.0, 420.0]]),
                           scores=np.array([0.9, 0.1]), threshold=0.5)
    changed = np.any(out[:30, :160] != no_text[:30, :160], axis=2)
    assert changed.sum() > 100


def test_nothing_behind_the_lens_is_drawn(frame):
    img, _mask, cam, mount, _truth = frame
    behind = Pose2D(-4.0, 0.0, 0.0)  # the dock 4 m astern
    assert project_edges(cam, mount, behind, dock_edges(DOCK)) == []
    with pytest.raises(ValueError):
        draw_overlay(np.zeros((4, 4, 3), np.uint8), cam, mount, DOCK)
