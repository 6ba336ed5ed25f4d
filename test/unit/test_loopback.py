"""loopback: a free port for a private ROS master, and the environment that points at it."""

from __future__ import annotations

import contextlib
import socket

import pytest

from usv_docking.loopback import free_port, master_env

pytestmark = pytest.mark.py38


def test_free_port_can_be_listened_on():
    port = free_port()
    assert 1024 <= port <= 65535
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as s:
        s.bind(("127.0.0.1", port))
        s.listen(1)
        client = socket.create_connection(("127.0.0.1", port), timeout=2.0)
        client.close()


def test_master_env_points_ros_at_loopback_and_keeps_the_rest():
    env = master_env(11411, {"PATH": "/bin", "ROS_MASTER_URI": "http://robot:11311", "ROS_IP": "10.0.0.5"})
    assert env == {"PATH": "/bin", "ROS_MASTER_URI": "http://localhost:11411", "ROS_IP": "127.0.0.1",
                   "ROS_HOSTNAME": "localhost"}
    base = {"A": "1"}
    master_env(1, base)
    assert base == {"A": "1"}  # the caller's mapping is not changed
