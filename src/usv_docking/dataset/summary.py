"""What happened to the pairs of a collection, in one line: counts by reason, and a hint when one dominates.

The data logger logs :func:`pair_summary` every ``~summary_interval`` and when it closes,
instead of a line per dropped or rejected pair. No rospy.
"""

from __future__ import annotations

from typing import Dict, Mapping, Optional, Tuple

from usv_docking.dataset.labels import (
    REASON_BAD_ENCODING,
    REASON_BAD_IMAGE_SIZE,
    REASON_MIN_MOTION,
    REASON_NO_DOCK,
    REASON_ODOM_INVALID,
    REASON_ODOM_LOW_CONFIDENCE,
    REASON_ODOM_NONFINITE,
    REASON_SKEW,
    REASON_TOO_FAR,
    REASONS,
)

__all__ = ["DOMINANT_FRACTION", "HINTS", "dominant_reason", "pair_summary"]

#: A reason "dominates" when it took more than this fraction of the pairs.
DOMINANT_FRACTION = 0.5

QUEUE_DROPS = "queue_drops"

#: What to do when a reason dominates (config/data_logger.yaml names the filters).
HINTS: Dict[str, str] = {
    REASON_MIN_MOTION: ("normal when the boat moves slowly: a pair is kept only after base_link moved "
                        "filters/min_translation (0.05 m) or turned filters/min_yaw (0.05 rad) since the last kept "
                        "one; at 0.24 m/s and 30 Hz that is about 1 frame in 6. Lower both in "
                        "config/data_logger.yaml for more, more alike, pairs"),
    REASON_TOO_FAR: "the boat was farther from the dock than filters/max_distance (12 m): stay closer or raise it",
    REASON_ODOM_LOW_CONFIDENCE: ("the T265 tracked with less than high confidence (pose variance over "
                                 "filters/max_position_variance): give it light and texture, start slowly"),
    REASON_NO_DOCK: ("no dock pose yet: with dock_source first_odometry the first confident odometry marks it; "
                     "call /data_logger/mark_dock with the boat in the dock"),
    REASON_BAD_ENCODING: "the images are not mono8: start the T265 with enable_fisheye1 (docking.launch does)",
    REASON_BAD_IMAGE_SIZE: "the images are not 848x800: filters/image_width and image_height say what is expected",
    REASON_ODOM_NONFINITE: "the odometry has NaN or inf in it: the T265 lost tracking; restart it",
    REASON_ODOM_INVALID: "the odometry is malformed (a quaternion that is not unit length)",
    REASON_SKEW: "images and odometry are too far apart in time: check the T265's clock and the slop",
    QUEUE_DROPS: ("the worker (labelling, PNG encoding, fsync) is slower than the camera: lower png_level, set "
                  "fsync_images false, or write to a faster disk"),
}


def dominant_reason(counts: Mapping[str, int]) -> Optional[Tuple[str, float]]:
    """The reason (or queue_drops) that took more than :data:`DOMINANT_FRACTION` of the pairs, with its fraction."""
    total = _pairs(counts)
    if total <= 0:
        return None
    for name in REASONS + (QUEUE_DROPS,):
        f = counts.get(name, 0) / float(total)
        if f > DOMINANT_FRACTION:
            return name, f
    return None


def _pairs(counts: Mapping[str, int]) -> int:
    """Every pair the synchronizer made: the labeler's received ones and the queue's drops."""
    return int(counts.get("received", 0)) + int(counts.get(QUEUE_DROPS, 0))


def pair_summary(counts: Mapping[str, int], since: Optional[Mapping[str, int]] = None) -> str:
    """``N pairs: K kept (p %); rejected: reason n (p %), ...; dropped n (p %)`` plus ``Hint: ...`` when one reason dominates.

    ``counts``: the recorder's totals (``received``, ``kept``, one per reason, ``queue_drops``);
    ``since``: an earlier snapshot, to summarise only what came after it.
    """
    c = {k: int(v) - int((since or {}).get(k, 0)) for k, v in counts.items()}
    total = _pairs(c)
    if total <= 0:
        return "no pairs"

    def pct(n):
        return "%d (%.0f %%)" % (n, 100.0 * n / total)

    parts = ["%d pairs: %s kept" % (total, pct(c.get("kept", 0)))]
    rejected = [(name, c.get(name, 0)) for name in REASONS if c.get(name, 0) > 0]
    rejected.sort(key=lambda kv: -kv[1])
    if rejected:
        parts.append("rejected: " + ", ".join("%s %s" % (name, pct(n)) for name, n in rejected))
    if c.get(QUEUE_DROPS, 0):
        parts.append("dropped (worker queue full) %s" % pct(c[QUEUE_DROPS]))
    line = "; ".join(parts)
    dom = dominant_reason(c)
    if dom is not None:
        line += ". Hint: mostly %s: %s" % (dom[0], HINTS.get(dom[0], ""))
    return line
