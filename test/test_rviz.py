"""config/docking.rviz loads in a real rviz under Xvfb, with no errors of ours, and renders."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time

import pytest

sys.path.insert(0, os.path.dirname(__file__))
from rosmaster import free_port, rosmaster  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, "config", "docking.rviz")

pytestmark = pytest.mark.skipif(not (shutil.which("rviz") and shutil.which("Xvfb")), reason="rviz/Xvfb not installed")


def test_docking_rviz_loads_without_errors(tmp_path):
    display = ":%d" % (90 + free_port() % 500)
    xvfb = subprocess.Popen(["Xvfb", display, "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(1.0)
        with rosmaster() as env:
            env = dict(env, DISPLAY=display, LIBGL_ALWAYS_SOFTWARE="1")
            log = tmp_path / "rviz.log"
            with open(str(log), "w") as f:
                rviz = subprocess.Popen(["rviz", "-d", CONFIG], env=env, stdout=f, stderr=subprocess.STDOUT)
                try:
                    deadline = time.monotonic() + 60
                    text = ""
                    while time.monotonic() < deadline and rviz.poll() is None:
                        time.sleep(1.0)
                        text = log.read_text()
                        if "Loading" in text or time.monotonic() > deadline - 50:
                            break
                    time.sleep(5.0)  # let it build every display
                    assert rviz.poll() is None, "rviz exited: %s" % log.read_text()
                    shot = tmp_path / "rviz.png"
                    subprocess.run(["import", "-window", "root", str(shot)], env=env, check=True, timeout=30)
                    assert shot.stat().st_size > 20000, "screenshot looks empty"
                finally:
                    rviz.terminate()
                    try:
                        rviz.wait(timeout=10)
                    except subprocess.TimeoutExpired:
                        rviz.kill()
            text = log.read_text()
            # Debian's rviz asks rospack for media_export, which Debian does not package: not ours.
            ours = [ln for ln in text.splitlines() if ("ERROR" in ln.upper() or "[ WARN]" in ln)
                    and "media_export" not in ln and "librospack" not in ln]
            assert not ours, "\n".join(ours)
    finally:
        xvfb.terminate()
        xvfb.wait(timeout=10)
