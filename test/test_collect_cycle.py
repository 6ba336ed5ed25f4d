"""collect.launch sim:=true pairs:=N: scene after scene in one launch, which then ends by itself.

The real launch file (roslaunch, its own master): simulator, simulated STM32,
controller in MANUAL, explorer, data logger and collect_cycler_node. Checked on
disk: the launch exits 0 on its own with N pairs in all, split over several
scene folders; each scene has its own dock (the simulator's next seeded scene)
and its labels start where the boat starts, docked (a dock marked from the old
scene's odometry, or old images paired with new odometry, would show as a far
first label); every scene loads and validates.
"""

from __future__ import annotations

import glob
import math
import os
import sys

import pandas
import yaml

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from rosmaster import launch_to_end  # noqa: E402


def test_collect_launch_cycles_scenes_until_n_pairs(tmp_path):
    from usv_docking.dataset.store import load_scene

    out = tmp_path / "data"
    rc, text, _env = launch_to_end(["usv_docking", "collect.launch", "sim:=true", "seed:=5", "pairs:=45",
                                    "pairs_per_scene:=20", "output_dir:=%s" % out], tmp_path / "launch.log", 400)
    assert rc == 0, text[-3000:]
    assert "collect_cycler: done" in text, text[-3000:]
    # A normal end reads as one: no roslaunch "REQUIRED process has died", no traceback.
    assert "has died" not in text and "Traceback" not in text, text[-3000:]
    assert "ending the launch" in text and str(out) in text
    # What happened to the pairs is summed up by reason, not logged pair by pair.
    closed = [ln for ln in text.splitlines() if "data_logger: closed;" in ln]
    assert len(closed) == 1 and " pairs: " in closed[0] and "kept" in closed[0], closed
    assert "filtered a pair" not in text and text.count("dropped the oldest") <= 1

    scenes = sorted(glob.glob(str(out / "scene_*")))
    # 45 pairs at 20 per scene: 2 or 3 scenes (the logger reports rows once a second, so a scene
    # may run a few rows over before the switch).
    assert 2 <= len(scenes) <= 3, scenes
    rows, docks = [], []
    for path in scenes:
        scene = load_scene(path)
        assert not scene.issues, (path, scene.issues)
        with open(os.path.join(path, "meta.yaml")) as f:
            docks.append(yaml.safe_load(f)["dock_pose"])
        df = pandas.read_csv(os.path.join(path, "labels.csv"))
        assert len(df) == len(scene.records) > 0, path
        rows.append(len(df))
        # The boat starts docked in every scene: the first labels are close.
        first = df.iloc[0]
        assert math.hypot(float(first["label_x"]), float(first["label_y"])) < 1.5, (path, first)
    assert 45 <= sum(rows) <= 45 + 15 * len(rows) and min(rows[:-1]) >= 20, rows
    # Every scene's dock was marked afresh from its own VIO, which restarts at the origin.
    for d in docks:
        assert math.hypot(d["x"], d["y"]) < 1.0, docks  # base_link is 0.45 m from the tracked camera pose
