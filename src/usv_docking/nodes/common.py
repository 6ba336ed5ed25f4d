"""Helpers every node shares: parameters read once and validated, clean fatal exits, guarded callbacks."""

from __future__ import annotations

import functools
import sys
import threading
from typing import Any, Callable, Optional

import rospy
import tf2_ros

from usv_docking.errors import ConfigurationError

#: The tf2 look-up failures a node expects (no transform yet, a broken tree, a
#: stamp outside the buffer), caught by name: anything else is a bug.
TF_ERRORS = (tf2_ros.LookupException, tf2_ros.ConnectivityException, tf2_ros.ExtrapolationException)


class ConfigError(ConfigurationError):
    """A node's configuration cannot be used; the node logs it once and exits non-zero."""


#: What :func:`run_node` reports as bad configuration: :class:`ConfigurationError`, which every
#: library's configuration error derives from.
CONFIG_ERRORS = (ConfigurationError,)


def param(name: str, default=None, kind=None):
    """Read private parameter ``~name`` once; ``kind`` (e.g. float) converts and validates it."""
    value = rospy.get_param("~" + name, default)
    if value is None:
        raise ConfigError("missing required parameter ~%s" % name)
    if kind is not None:
        try:
            value = kind(value)
        except (TypeError, ValueError) as e:
            raise ConfigError("parameter ~%s=%r is not a valid %s" % (name, value, kind.__name__)) from e
    return value


def guarded(where: str, callback: Callable[..., Any], safe_state: Optional[Callable[[], Any]] = None,
            period: float = 5.0) -> Callable[..., Any]:
    """``callback`` wrapped so that no exception escapes it: for subscribers and rospy.Timer bodies.

    An exception escaping a rospy.Timer callback ends that timer's thread for
    good (the node looks alive and does nothing), and one escaping a
    subscriber callback is only printed by rospy. Here it is logged
    (``rospy.logerr_throttle`` every ``period`` s, with how many so far; rospy
    keys the throttle by the calling line, so all guarded callbacks share it),
    ``safe_state()`` is called (e.g. no goal, neutral thrust), and the
    callback returns None, so the next message or tick runs normally. A
    failing ``safe_state`` is named in the same log line, never raised.
    """
    name = getattr(callback, "__name__", "callback")
    lock = threading.Lock()
    failures = [0]

    @functools.wraps(callback)
    def run(*args: Any, **kwargs: Any) -> Any:
        try:
            return callback(*args, **kwargs)
        except Exception as e:  # noqa: BLE001 - a callback thread must outlive any bug: log, go safe, go on
            with lock:
                failures[0] += 1
                n = failures[0]
            then = "dropped"
            if safe_state is not None:
                then = "safe state"
                try:
                    safe_state()
                except Exception as e2:  # noqa: BLE001
                    then = "safe state failed too (%s: %s)" % (type(e2).__name__, e2)
            try:
                rospy.logerr_throttle(period, "%s: %s failed (%d so far), %s: %s: %s" % (
                    where, name, n, then, type(e).__name__, e))
            except Exception:  # noqa: BLE001 - the log itself (e.g. at shutdown) must not end the thread
                pass
        return None

    return run


def run_node(name: str, build, anonymous: bool = False) -> None:
    """Init the node, call ``build()`` (which wires it), then run it; configuration errors exit 1.

    The object ``build()`` returns is run by its ``run()`` method if it has
    one (a node with its own loop, like the simulator), else by ``rospy.spin()``.

    ``build`` reads its parameters and raises :class:`ConfigError` (or a
    library's configuration error, see :data:`CONFIG_ERRORS`) on bad
    configuration: the node logs one clear error and exits 1 rather than
    respawning into a crash loop. Any other exception is a bug: it propagates
    and Python prints its traceback once (exit status 1 too).
    """
    rospy.init_node(name, anonymous=anonymous)
    try:
        node = build()
    except CONFIG_ERRORS as e:
        rospy.logfatal("%s: %s", rospy.get_name(), e)
        sys.exit(1)
    run = getattr(node, "run", None)
    if callable(run):
        run()
    else:
        rospy.spin()
