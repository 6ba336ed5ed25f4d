"""A real ROS master for tests that run nodes as subprocesses (not through rostest)."""

from __future__ import annotations

import contextlib
import os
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


def launch_to_end(args, log_path, timeout: float):
    """``roslaunch -p PORT ARGS...`` on its own master, waited until it ends by itself: (exit code, log text).

    A launch still running after ``timeout`` s is killed and fails the test, naming the log.
    """
    port = free_port()
    env = dict(os.environ, ROS_MASTER_URI="http://localhost:%d" % port, ROS_IP="127.0.0.1", ROS_HOSTNAME="localhost")
    with open(log_path, "w") as log:
        proc = subprocess.Popen(["roslaunch", "-p", str(port)] + list(args), env=env, stdout=log,
                                stderr=subprocess.STDOUT)
        try:
            rc = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            raise AssertionError("%s did not end by itself; log: %s" % (" ".join(args[:2]), log_path)) from None
    with open(log_path) as f:
        return rc, f.read(), env
