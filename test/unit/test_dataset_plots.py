"""PNG outputs (stats box plots) and the command-line executables."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

# Not part of the boat's py38 suite: skip cleanly where these are not installed.
cv2 = pytest.importorskip("cv2")
pytest.importorskip("matplotlib")
from test_dataset_fixtures import write_scene  # noqa: E402

from usv_docking.dataset.stats import compute_stats, plot_stats  # noqa: E402
from usv_docking.dataset.store import load_dataset  # noqa: E402

ROOT = os.path.abspath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("plots")
    write_scene(str(root / "scene_000"), 20, seed=0)
    write_scene(str(root / "scene_001"), 10, seed=1)
    return str(root)


def test_stats_box_plot_png(dataset, tmp_path):
    path = plot_stats(compute_stats(load_dataset(dataset)), str(tmp_path / "stats.png"))
    img = cv2.imread(path)
    assert img is not None and img.shape[0] > 100 and img.shape[1] > 200
    assert img.std() > 0  # something was drawn


def _run(script, *args):
    env = dict(os.environ, PYTHONPATH=os.path.join(ROOT, "src"))
    return subprocess.run(
        [sys.executable, os.path.join(ROOT, "scripts", script)] + list(args),
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.mark.parametrize("script", ["dataset_check", "dataset_stats", "dataset_augment"])
def test_cli_help(script):
    r = _run(script, "--help")
    assert r.returncode == 0 and "usage: %s" % script in r.stdout


def test_cli_stats_plot_and_check(dataset, tmp_path):
    png = str(tmp_path / "box.png")
    r = _run("dataset_stats", dataset, "--plot", png)
    assert r.returncode == 0, r.stderr
    assert "30 pairs" in r.stdout and cv2.imread(png) is not None
    r = _run("dataset_check", dataset)
    assert r.returncode == 0 and "total: 30 rows, 0 issues" in r.stdout
