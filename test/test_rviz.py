"""config/docking.rviz in a real rviz under Xvfb, on a real pbvs_node and ndpe_node, judged by its pixels.

test/rviz_scene.py scripts a docking (the boat waits at the pre-dock point, drives
in and stops inside the docking area, with estimates, ground truth and rendered
fisheye frames); pbvs_node draws its markers on it and ndpe_node (models/ndpe.pt)
its overlay. Once pbvs_node says DOCKED and the overlay has been published, the
screen is grabbed (imagemagick ``import``) and looked at: the dock's orange and
the hull's blue inside the 3-D view, the status text's yellow, and an overlay panel that shows a fisheye frame with the dock
drawn on it (not rviz's "No Image"). With ``USV_DOCKING_SAVE_SCREENSHOT=1`` the
screenshot is also written to docs/img/rviz_docking.png (the README's picture).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from rosmaster import free_port, rosmaster  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, "config", "docking.rviz")
MODEL = os.path.join(ROOT, "models", "ndpe.pt")
DOCS_IMG = os.path.join(ROOT, "docs", "img", "rviz_docking.png")

pytestmark = pytest.mark.skipif(not (shutil.which("rviz") and shutil.which("Xvfb") and shutil.which("import")),
                                reason="rviz/Xvfb/imagemagick not installed")

# Where rviz puts its panels in the 1280 x 800 window of config/docking.rviz (no window manager under
# Xvfb: the window sits at 0, 0): the left dock (overlay panel above the display list) and the 3-D view.
LEFT_DOCK_X = 340
VIEW = (slice(70, 770), slice(370, 1260))


def near(img, rgb, tol):
    return np.all(np.abs(img[..., :3].astype(int) - np.array(rgb)) <= tol, axis=-1)


def topic_value(env, topic, timeout=10.0):
    """One field of one message (``rostopic echo -n 1``), or None."""
    try:
        r = subprocess.run(["rostopic", "echo", "-n", "1", topic], env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.DEVNULL, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None
    return r.stdout.split("\n---")[0].strip() or None


def stop(procs):
    for p in reversed(procs):
        p.terminate()
    for p in reversed(procs):
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()


@pytest.mark.skipif(not os.path.exists(MODEL), reason="models/ndpe.pt not shipped")
def test_docking_rviz_shows_dock_hull_estimates_and_overlay(tmp_path):
    import cv2

    display = ":%d" % (90 + free_port() % 500)
    xvfb = subprocess.Popen(["Xvfb", display, "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    procs = []
    try:
        time.sleep(1.0)
        with rosmaster() as env:
            def param(*args):
                subprocess.run(["rosparam"] + list(args), env=env, check=True, timeout=30)

            param("load", os.path.join(ROOT, "config", "pbvs.yaml"), "/pbvs")
            param("load", os.path.join(ROOT, "config", "frames.yaml"), "/pbvs")
            param("set", "/pbvs/node/autostart", "true")
            param("load", os.path.join(ROOT, "config", "frames.yaml"), "/ndpe")
            param("set", "/ndpe/model", MODEL)

            def start(name, args, extra_env=None):
                log = open(str(tmp_path / (name + ".log")), "w")
                procs.append(subprocess.Popen(args, env=dict(env, **(extra_env or {})), stdout=log,
                                              stderr=subprocess.STDOUT))

            start("scene", [sys.executable, os.path.join(ROOT, "test", "rviz_scene.py")])
            start("pbvs", ["rosrun", "usv_docking", "pbvs_node", "__name:=pbvs", "estimate:=/estimator/estimate"])
            start("ndpe", ["rosrun", "usv_docking", "ndpe_node", "__name:=ndpe", "image:=/camera/fisheye1/image_raw",
                           "camera_info:=/camera/fisheye1/camera_info"])
            start("rviz", ["rviz", "-d", CONFIG], dict(DISPLAY=display, LIBGL_ALWAYS_SOFTWARE="1"))
            deadline = time.monotonic() + 150
            docked = overlay = False
            while time.monotonic() < deadline and not (docked and overlay):
                assert all(p.poll() is None for p in procs), {
                    n: (tmp_path / (n + ".log")).read_text()[-2000:] for n in ("scene", "pbvs", "ndpe", "rviz")}
                docked = docked or topic_value(env, "/pbvs/state/phase") == "5"
                overlay = overlay or topic_value(env, "/ndpe/overlay/width") == "424"
                time.sleep(1.0)
            assert docked, (tmp_path / "pbvs.log").read_text()[-3000:]
            assert overlay, (tmp_path / "ndpe.log").read_text()[-3000:]
            time.sleep(4.0)  # rviz draws the latest markers and image
            shot = tmp_path / "rviz.png"
            subprocess.run(["import", "-window", "root", str(shot)], env=dict(env, DISPLAY=display), check=True,
                           timeout=30)
            rviz_log = (tmp_path / "rviz.log").read_text()
            stop(procs)
            procs = []
    finally:
        stop(procs)
        xvfb.terminate()
        xvfb.wait(timeout=10)

    img = cv2.cvtColor(cv2.imread(str(shot)), cv2.COLOR_BGR2RGB)
    assert img.shape[:2] == (800, 1280)
    view = img[VIEW]
    from usv_docking.viz.markers import COLOURS

    def rgb(name):
        return tuple(int(255 * c) for c in COLOURS[name][:3])

    # The dock's blocks at the belief (lit boxes: the top faces keep the colour, the sides darken).
    dock_px = near(view, rgb("belief"), 60)
    assert dock_px.sum() > 3000, "dock marker colour not in the 3-D view (%d px)" % dock_px.sum()
    ys, xs = np.nonzero(dock_px)
    # The hull (translucent blue) inside the dock's bounding box in the picture.
    hull_px = (view[..., 2] > 170) & (view[..., 0] < 140) & (view[..., 1] < 190) & (view[..., 1] > 60)
    hy, hx = np.nonzero(hull_px)
    assert hull_px.sum() > 500, "hull not seen (%d px)" % hull_px.sum()
    assert xs.min() < np.median(hx) < xs.max() and ys.min() < np.median(hy) < ys.max(), "hull not inside the dock"
    # The status text (yellow).
    text_px = near(view, rgb("status"), 50)
    assert text_px.sum() > 150, "status text not seen (%d px)" % text_px.sum()
    # The overlay panel: a fisheye frame (dark corners, grey water and sky), with the dock drawn on it.
    left = img[60:780, :LEFT_DOCK_X]
    grey = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    drawn = near(left, (255, 140, 0), 50) | near(left, (0, 255, 255), 50)  # the overlay's belief / estimate
    assert drawn.sum() > 40, "no dock drawn in the overlay panel (%d px)" % drawn.sum()
    dy, dx = np.nonzero(drawn)
    patch = grey[max(0, dy.min() - 40):dy.max() + 40, max(0, dx.min() - 40):dx.max() + 40]
    assert patch.std() > 15 and (patch > 250).mean() < 0.3, "overlay panel blank or 'No Image'"
    # No errors of ours in rviz's log (Debian's rviz asks rospack for media_export, which Debian lacks).
    ours = [ln for ln in rviz_log.splitlines() if ("ERROR" in ln.upper() or "[ WARN]" in ln)
            and "media_export" not in ln and "librospack" not in ln]
    assert not ours, "\n".join(ours)
    if os.environ.get("USV_DOCKING_SAVE_SCREENSHOT") == "1":
        os.makedirs(os.path.dirname(DOCS_IMG), exist_ok=True)
        shutil.copyfile(str(shot), DOCS_IMG)
