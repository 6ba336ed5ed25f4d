"""Helpers every node shares: parameters read once and validated, clean fatal exits."""

from __future__ import annotations

import sys

import rospy
import tf2_ros

#: The tf2 look-up failures a node expects (no transform yet, a broken tree, a
#: stamp outside the buffer), caught by name: anything else is a bug.
TF_ERRORS = (tf2_ros.LookupException, tf2_ros.ConnectivityException, tf2_ros.ExtrapolationException)


class ConfigError(ValueError):
    """A node's configuration cannot be used; the node logs it once and exits non-zero."""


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


def run_node(name: str, build, anonymous: bool = False) -> None:
    """Init the node, call ``build()`` (which wires it), then run it; configuration errors exit 1.

    The object ``build()`` returns is run by its ``run()`` method if it has
    one (a node with its own loop, like the simulator), else by ``rospy.spin()``.

    ``build`` reads its parameters and raises :class:`ConfigError` (or a
    library's ValueError subclass) on bad configuration: the node logs one
    clear error and exits non-zero rather than respawning into a crash loop.
    """
    rospy.init_node(name, anonymous=anonymous)
    try:
        node = build()
    except ValueError as e:  # ConfigError and the libraries' configuration errors
        rospy.logfatal("%s: %s", rospy.get_name(), e)
        sys.exit(1)
    run = getattr(node, "run", None)
    if callable(run):
        run()
    else:
        rospy.spin()
