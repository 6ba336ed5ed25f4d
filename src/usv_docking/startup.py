"""Start-up failures the nodes meet on a new boat, each as one message that says what to do.

No rospy: the nodes log what these return. :class:`SilenceWatch` tells a node when an input
it needs (the T265's images or odometry) has not arrived for a while, once, and when it
comes back; the ``*_hint`` functions word the fix.
"""

from __future__ import annotations

import os
from typing import Optional

__all__ = ["SilenceWatch", "encoding_hint", "model_file_hint", "silent_topic_hint"]

#: The encodings the NDPE reads (the T265's fisheye streams are mono8).
NDPE_ENCODINGS = ("mono8", "8UC1")


def silent_topic_hint(topic: str, seconds: float, what: str) -> str:
    """Nothing on ``topic`` for ``seconds``: where it should come from and how to check."""
    return ("no %s on %s for %.0f s. Is the T265 plugged in (`rs-enumerate-devices`) and its driver running "
            "(docking.launch starts it with source:=t265, fisheye1 on)? `rostopic hz %s` shows what arrives; "
            "with source:=topics or bag the publisher is yours. Holding: no thrust without it"
            % (what, topic, seconds, topic))


def encoding_hint(topic: str, encoding: str) -> str:
    """An image stream in an encoding the NDPE does not take."""
    return ("%s is %r; the NDPE takes mono8 (the T265's fisheye1 stream). Remap image to a mono8 fisheye "
            "stream (realsense2_camera's /camera/fisheye1/image_raw), or convert yours to mono8 first "
            "(image_proc, cv_bridge). These frames are skipped" % (topic, encoding))


def model_file_hint(path: Optional[str]) -> str:
    """What to do when ``path`` names no readable checkpoint; empty when the file is there."""
    if not path:
        return ("give docking.launch model:=PATH (the shipped one: $(rospack find usv_docking)/models/ndpe.pt; "
                "your own: docs/commissioning.md, \"Data and model\")")
    if not os.path.exists(path):
        return ("no such file. Give docking.launch model:=PATH to a checkpoint (the shipped one: "
                "$(rospack find usv_docking)/models/ndpe.pt; your own: docs/commissioning.md, \"Data and model\")")
    if not os.access(path, os.R_OK):
        return "the file is not readable by this user (`ls -l %s`)" % path
    return ""


class SilenceWatch:
    """Reports, once each, that an input has been silent for ``timeout`` seconds and that it came back.

    Feed it :meth:`heard` on every message and :meth:`check` from a timer; both take one
    monotonic clock's ``now`` [s]. ``check`` returns ``"silent"`` the first time the input has
    been silent ``timeout`` seconds (since the start or since the last message), ``"back"``
    on the first check after a message ended such a silence, and None otherwise.
    """

    def __init__(self, timeout: float, now: float):
        if not timeout > 0:
            raise ValueError("timeout must be > 0 s, got %r" % (timeout,))
        self.timeout = float(timeout)
        self.last = float(now)
        self.ever = False
        self.reported = False
        self._back = False

    def heard(self, now: float) -> None:
        self.last = float(now)
        self.ever = True
        if self.reported:
            self.reported = False
            self._back = True

    def check(self, now: float) -> Optional[str]:
        if self._back:
            self._back = False
            return "back"
        if not self.reported and now - self.last >= self.timeout:
            self.reported = True
            return "silent"
        return None

    def silent_for(self, now: float) -> float:
        """Seconds since the last message (or the start)."""
        return max(0.0, now - self.last)
