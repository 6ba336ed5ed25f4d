"""Shared pytest configuration.

Under the boat's Python 3.8 (.venv38, which has only numpy, pyyaml, pyserial,
pytest and hypothesis), only test modules marked ``pytestmark = pytest.mark.py38``
are collected; the others need ROS, OpenCV or torch.
"""

import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
SRC = os.path.join(os.path.dirname(HERE), "src")
if SRC not in sys.path:
    # After the catkin devel space, so usv_docking.msg stays importable.
    sys.path.append(SRC)

BOAT_PYTHON = sys.version_info[:2] == (3, 8)


def pytest_ignore_collect(collection_path, config):
    if not BOAT_PYTHON:
        return None
    p = str(collection_path)
    if os.path.isdir(p):
        return None
    if not p.endswith(".py") or os.path.basename(p) == "conftest.py":
        return None
    with open(p, encoding="utf-8") as f:
        return "pytest.mark.py38" not in f.read()
