"""The error type every configuration check of the package raises (or derives from).

A node that meets one while it starts logs it in one line and exits 1
(:func:`usv_docking.nodes.common.run_node`); any other exception there is a bug
and shows its traceback. Each library keeps its own subclass (``SimConfigError``,
``ControlConfigError``, ...), so its callers can still catch just its errors.
"""

from __future__ import annotations

__all__ = ["ConfigurationError"]


class ConfigurationError(ValueError):
    """Parameters or a configuration file that cannot be used: a missing, unknown or out-of-range value."""
