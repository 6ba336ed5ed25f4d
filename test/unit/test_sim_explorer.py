"""The simulator's explorer and the offline sim dataset generator."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from usv_docking.geometry import Pose2D, relative_pose, wrap_angle
from usv_docking.sim.explorer import Explorer, ExplorerConfig, generate


def unicycle(explorer, start, seconds, dt=0.05):
    p, poses, speeds = start, [], []
    for k in range(int(seconds / dt)):
        v, w = explorer.command(k * dt, p)
        p = Pose2D.make(p.x + v * math.cos(p.yaw) * dt, p.y + v * math.sin(p.yaw) * dt, p.yaw + w * dt)
        poses.append(p)
        speeds.append(v)
    return poses, speeds


def test_explorer_keeps_the_dock_in_view_and_stays_in_the_area():
    dock = Pose2D.make(3.0, -2.0, 0.7)
    ex = Explorer(dock, seed=4)
    poses, speeds = unicycle(ex, ex.random_start(), 600.0)
    rel = [relative_pose(p, dock) for p in poses]
    bearings = np.array([abs(math.atan2(r.y, r.x)) for r in rel[200:]])  # after the first turn-in
    assert np.percentile(bearings, 95) < math.radians(80), "dock leaves the fisheye's view"
    dist = np.array([math.hypot(p.x - dock.x, p.y - dock.y) for p in poses])
    assert dist.max() < 11.0 and np.median(dist) > 2.0
    # Positions on the open side (-x of D): the boat never wanders behind the dock.
    in_dock = [dock.inverse().compose(p) for p in poses]
    assert np.mean([q.x < 0.5 for q in in_dock]) > 0.97
    sp = np.abs(np.array(speeds))
    moving = sp[sp > 0.02]
    assert 0.1 < moving.mean() < 0.4  # the paper's 0.24 +- 0.16 m/s


def test_explorer_is_seeded():
    dock = Pose2D.make(0.0, 0.0, 0.0)
    a, _ = unicycle(Explorer(dock, seed=1), Pose2D.make(-5, 0, 0), 30.0)
    b, _ = unicycle(Explorer(dock, seed=1), Pose2D.make(-5, 0, 0), 30.0)
    c, _ = unicycle(Explorer(dock, seed=2), Pose2D.make(-5, 0, 0), 30.0)
    assert a == b and a != c


def test_bad_area_rejected():
    with pytest.raises(ValueError):
        ExplorerConfig(min_distance=5.0, max_distance=2.0)


def test_generated_labels_match_ground_truth_within_vio_drift(tmp_path):
    from usv_docking.dataset.store import load_dataset

    scenes = generate(str(tmp_path), pairs=30, seed=7, pairs_per_scene=15, progress=False)
    assert len(scenes) == 2
    ds = load_dataset(str(tmp_path))
    assert not ds.issues
    rows = [r for _s, r in ds.records()]
    assert len(rows) == 30
    for r in rows:
        e = math.hypot(r.label_x - float(r.extras["true_x"]), r.label_y - float(r.extras["true_y"]))
        # A short scene: VIO drift is centimetres (sim_boat.yaml: ~0.5 % of distance, 3 mm/sqrt(s)).
        assert e < 0.15, (r.index, e)
        assert abs(wrap_angle(r.label_yaw - float(r.extras["true_yaw"]))) < math.radians(3)


def test_randomized_background_keeps_labels_and_records_it(tmp_path):
    import yaml

    from usv_docking.dataset.store import load_dataset

    scenes = generate(str(tmp_path), pairs=8, seed=7, pairs_per_scene=8, progress=False, randomize_background=True)
    ds = load_dataset(str(tmp_path))
    assert not ds.issues and len([r for _s, r in ds.records()]) == 8
    with open(os.path.join(scenes[0], "meta.yaml")) as f:
        assert yaml.safe_load(f)["extra"]["randomize_background"] is True


def test_docking_runs_reach_inside_the_dock(tmp_path):
    from usv_docking.dataset.store import load_dataset

    # seed 321, scene 0: from 7.9 m to docked (distance ~0.1 m), the scene ends 3 s after DOCKED
    scenes = generate(str(tmp_path), pairs=60, seed=321, pairs_per_scene=60, progress=False, docking_fraction=1.0)
    assert len(scenes) >= 2  # the first scene ended at DOCKED + 3 s, before 60 pairs
    ds = load_dataset(str(tmp_path))
    assert not ds.issues
    first = [r for s, r in ds.records() if s.path == scenes[0]]
    dist = [math.hypot(float(r.extras["true_x"]), float(r.extras["true_y"])) for r in first]
    assert 15 <= len(first) < 60 and dist[0] > 3.0 and min(dist) < 0.4
    assert sum(d < 2.5 for d in dist) > len(dist) / 2  # near frames kept far more often
    for r in first:
        assert math.hypot(r.label_x - float(r.extras["true_x"]), r.label_y - float(r.extras["true_y"])) < 0.15
    with pytest.raises(ValueError, match="docking_fraction"):
        generate(str(tmp_path / "bad"), pairs=1, docking_fraction=1.5, progress=False)
