"""A real ROS master for tests that run nodes as subprocesses (not through rostest)."""

from __future__ import annotations

import contextlib
import socket
import subprocess
import time

from usv_docking.loopback import free_port, master_env  # free_port: re-exported for the tests


@contextlib.contextmanager
def rosmaster(timeout: float = 20.0):
    """Start `rosmaster --core` on a free loopback port; yield an env dict pointing at it."""
    port = free_port()
    env = master_env(port)
    proc = subprocess.Popen(["rosmaster", "--core", "-p", str(port)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + timeout
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError("rosmaster did not start on port %d" % port) from None
                time.sleep(0.1)
        yield env
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
