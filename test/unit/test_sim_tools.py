"""The simulator's tools: the sim_gallery CLI and the benchmark (smoke runs). Needs OpenCV."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import cv2
import pytest

from usv_docking.geometry import Pose2D, relative_pose
from usv_docking.sim import gallery

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ENV = dict(os.environ, PYTHONPATH=os.path.join(ROOT, "src") + os.pathsep + os.environ.get("PYTHONPATH", ""))


def test_parse_poses_and_the_boat_pose_that_sees_them():
    poses = gallery.parse_poses("1, 0, 0; 4,1.5,-30 ;")
    assert poses == [Pose2D(1.0, 0.0, 0.0), Pose2D.make(4.0, 1.5, math.radians(-30.0))]
    dock = Pose2D(3.0, -1.0, 2.0)
    for rel in poses:
        assert relative_pose(gallery.boat_pose_for(dock, rel), dock) == pytest.approx(tuple(rel), abs=1e-12)
    with pytest.raises(ValueError, match="pose 2"):
        gallery.parse_poses("1,0,0; 2,0")


def test_gallery_writes_a_labelled_grid(tmp_path):
    out = tmp_path / "g" / "gallery.png"
    rc = gallery.main(["--seed", "3", "--poses", "1,0,0; 3,1,20; 8,0,0", "--cols", "2", "--scale", "0.25",
                       "--output", str(out), "--quiet"])
    assert rc == 0
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (2 * (200 + 28), 2 * 212)
    assert img[230:, 212:].min() == 255  # the fourth cell is empty
    assert img[:28, :200].min() < 100  # a label was drawn


def test_gallery_rejects_bad_arguments(tmp_path, capsys):
    assert gallery.main(["--poses", "nonsense", "--output", str(tmp_path / "x.png")]) == 2
    assert "sim_gallery:" in capsys.readouterr().err
    bad = tmp_path / "boat.yaml"
    bad.write_text("hull: {}\n")
    assert gallery.main(["--boat-config", str(bad), "--output", str(tmp_path / "x.png")]) == 2


def test_sim_gallery_script_help():
    res = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "sim_gallery"), "--help"],
                         env=ENV, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0
    assert "--poses" in res.stdout and "relative" in res.stdout


def test_benchmark_smoke_run_writes_json_and_a_summary_line_last(tmp_path):
    out = tmp_path / "sim.json"
    res = subprocess.run([sys.executable, os.path.join(ROOT, "bench", "bench_sim.py"), "--frames", "3", "--repeats",
                          "1", "--sim-seconds", "0.2", "--output", str(out)],
                         env=ENV, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    last = res.stdout.strip().splitlines()[-1]
    assert last.startswith("bench-sim: render ") and "realtime_factor" in last and "image_hz" in last
    data = json.loads(out.read_text())
    for key in ("render_ms_median", "render_ms_p99", "realtime_factor", "image_hz"):
        assert isinstance(data[key], float) and data[key] > 0.0
    assert data["image_hz"] == pytest.approx(30.0, abs=2.5)  # 6 frames in 0.2 s
    assert data["threads"] == 1
