"""A private ROS master on loopback: a free port and the environment that points at it.

For whatever starts its own master beside others on one machine (docking_trial, the benches,
the tests), so that runs never share state. No rospy.
"""

from __future__ import annotations

import contextlib
import os
import socket
from typing import Dict, Mapping, Optional

__all__ = ["free_port", "master_env"]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free now (the kernel's pick)."""
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def master_env(port: int, base: Optional[Mapping[str, str]] = None) -> Dict[str, str]:
    """``base`` (default: this process's environment) with ROS pointed at a master on ``port`` on loopback."""
    env = dict(os.environ if base is None else base)
    env.update(ROS_MASTER_URI="http://localhost:%d" % port, ROS_IP="127.0.0.1", ROS_HOSTNAME="localhost")
    return env
