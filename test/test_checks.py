"""Suite-level checks: lint, the boat's Python 3.8, and every rostest, each as a test.

They run in the same pytest session as the library tests so `make test` ends
on one summary line.
"""

from __future__ import annotations

import glob
import os
import re
import shutil
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VENV38_PY = os.path.join(ROOT, ".venv38", "bin", "python")
# Run by their own drivers: ndpe.test takes model:=PATH (test/test_ndpe_node.py runs it on a generated
# checkpoint and on models/ndpe.pt); bad_input_docking.test's output is read for tracebacks
# (test/test_bad_input_docking.py), and dock_action.test's too (test/test_dock_action.py).
OWN_DRIVER = ("ndpe.test", "bad_input_docking.test", "dock_action.test")
ROSTESTS = sorted(t for t in glob.glob(os.path.join(ROOT, "test", "rostest", "*.test"))
                  if os.path.basename(t) not in OWN_DRIVER)


def run(cmd, timeout, **kw):
    return subprocess.run(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          text=True, timeout=timeout, **kw)


def test_ruff_lint():
    ruff = shutil.which("ruff") or os.path.join(os.path.dirname(sys.executable), "ruff")
    r = run([ruff, "check", "--no-cache", "."], timeout=120)
    assert r.returncode == 0, r.stdout


needs_py38 = pytest.mark.skipif(not os.path.exists(VENV38_PY), reason="no Python 3.8 interpreter on this machine")


@needs_py38
def test_every_file_compiles_under_python38():
    r = run([VENV38_PY, "tools/py38_check.py"], timeout=120)
    assert r.returncode == 0, r.stdout


@needs_py38
def test_pure_library_tests_pass_under_python38():
    # The modules the boat runs with its numpy 1.17 / pyserial 3.4, really run there.
    env = dict(os.environ, PYTHONPATH=os.path.join(ROOT, "src"), PYTHONDONTWRITEBYTECODE="1")
    r = run([VENV38_PY, "-m", "pytest", "-q", "-m", "py38", "-p", "no:cacheprovider", "test/unit"],
            timeout=600, env=env)
    assert r.returncode == 0, r.stdout[-6000:]
    assert " passed" in r.stdout, r.stdout[-2000:]


@pytest.mark.parametrize("launch", ROSTESTS, ids=[os.path.basename(t) for t in ROSTESTS])
def test_rostest(launch):
    # Not --text: with it rostest's overall result is not reliable.
    r = run(["rostest", "usv_docking", os.path.basename(launch)], timeout=600)
    out = re.sub(r"\x1b\[[0-9;]*m", "", r.stdout)
    tail = out[-8000:]
    assert r.returncode == 0, tail
    assert "* RESULT: SUCCESS" in out, tail
