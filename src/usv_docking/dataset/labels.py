"""Auto-labeling maths and pair filters, shared by the live data_logger node and the bag labeler.

One image and one odometry sample that the synchroniser paired become one
labeled pair (the paper's ``(I, dT)_t``):

* the odometry gives ``W_T_P``, the pose of ``camera_pose_frame`` in the world
  (``camera_odom_frame``), reduced to SE(2);
* the static mount gives ``P_T_B``, the pose of ``base_link`` in
  ``camera_pose_frame``;
* the scene gives ``W_T_D``, the dock pose (the pose ``base_link`` had when the
  boat sat docked);
* the label is ``dT = B_T_D = (W_T_P * P_T_B)^-1 * W_T_D``: (x [m], y [m],
  yaw [rad]) of the dock in ``base_link``.

Before a pair is labeled it passes a chain of filters (image encoding and
size, odometry finiteness and confidence, time skew, distance, minimum motion
since the last kept pair). A rejected pair is never silent: the filter names a
reason and :class:`FilterCounters` counts it, so the node can publish the
counters on ``/diagnostics``.

Time: image and odometry stamps are integer nanoseconds (``header.stamp``
converted by :func:`stamp_to_ns`), so the label table keeps the exact stamps.

Nothing here imports rospy or cv_bridge: ROS messages are read by duck typing,
so the live node, the offline bag labeler (whose messages are genpy classes
too) and plain pytest all call the same functions::

    labeler = PairLabeler(LabelerConfig(), camera_T_base=mount, world_T_dock=dock)
    result = labeler.process_msgs(image_msg, odom_msg)   # or .process(image, enc, stamp_ns, sample)
    if result.ok:
        writer.append(result.image, result.pair, now=time.monotonic())
    # else: result.reason is one of REASONS and labeler.counters counted it
"""

from __future__ import annotations

import collections
import dataclasses
import math
from typing import Any, Dict, Iterable, Mapping, NamedTuple, Optional, Sequence, Tuple

import numpy as np

from usv_docking.errors import ConfigurationError
from usv_docking.geometry import (
    GeometryError,
    Pose2D,
    pose2d_from_odometry,
    relative_pose,
    wrap_angle,
)

__all__ = [
    "LabelConfigError",
    "LabelError",
    "REASON_BAD_ENCODING",
    "REASON_BAD_IMAGE_SIZE",
    "REASON_ODOM_NONFINITE",
    "REASON_ODOM_INVALID",
    "REASON_ODOM_LOW_CONFIDENCE",
    "REASON_NO_DOCK",
    "REASON_SKEW",
    "REASON_TOO_FAR",
    "REASON_MIN_MOTION",
    "REASONS",
    "IDENTITY_POSE",
    "OdometrySample",
    "PairLabel",
    "LabelResult",
    "LabelerConfig",
    "FilterCounters",
    "MotionGate",
    "stamp_to_ns",
    "base_pose",
    "dock_pose_from_odometry",
    "base_speed",
    "label_pair",
    "check_image",
    "check_odometry",
    "check_skew",
    "check_distance",
    "image_from_msg",
    "odometry_sample_from_msg",
    "PairLabeler",
]


class LabelError(ValueError):
    """A labeler configuration or input that cannot be used at all (not a per-pair rejection)."""


class LabelConfigError(LabelError, ConfigurationError):
    """A labeler configuration (filter threshold, unknown key) that cannot be used."""


# Rejection reasons: the names of the counters, stable because they end up on
# /diagnostics and in meta.yaml.
REASON_BAD_ENCODING = "bad_encoding"
REASON_BAD_IMAGE_SIZE = "bad_image_size"
REASON_ODOM_NONFINITE = "odom_nonfinite"
REASON_ODOM_INVALID = "odom_invalid"
REASON_ODOM_LOW_CONFIDENCE = "odom_low_confidence"
REASON_NO_DOCK = "no_dock_pose"
REASON_SKEW = "skew_too_large"
REASON_TOO_FAR = "too_far"
REASON_MIN_MOTION = "too_little_motion"

#: Every rejection reason, in the order the filters run.
REASONS = (
    REASON_BAD_ENCODING,
    REASON_BAD_IMAGE_SIZE,
    REASON_ODOM_NONFINITE,
    REASON_ODOM_INVALID,
    REASON_ODOM_LOW_CONFIDENCE,
    REASON_NO_DOCK,
    REASON_SKEW,
    REASON_TOO_FAR,
    REASON_MIN_MOTION,
)

#: The identity transform (the default mount: base_link at camera_pose_frame).
IDENTITY_POSE = Pose2D(0.0, 0.0, 0.0)

# Indices of x, y and yaw (rotation about z) on the diagonal of the row-major
# 6x6 pose covariance of nav_msgs/Odometry (order x, y, z, rot x, rot y, rot z).
_COV_X, _COV_Y, _COV_YAW = 0, 7, 35


class OdometrySample(NamedTuple):
    """One odometry message reduced to what labeling needs.

    ``pose`` is ``W_T_P`` (camera_pose_frame in the world) and may hold NaN:
    the filters, not the constructor, reject it, so that a NaN burst is counted.
    """

    stamp_ns: int
    pose: Pose2D
    #: (vx [m/s], vy [m/s], wz [rad/s]) of camera_pose_frame, in camera_pose_frame (the T265's convention).
    twist: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: Row-major 6x6 pose covariance (36 values) or None when the source has none.
    covariance: Optional[Sequence[float]] = None


class PairLabel(NamedTuple):
    """A labeled image-odometry pair: one row of the label table (without its image)."""

    stamp_ns: int  #: image stamp [ns]
    odom_stamp_ns: int  #: odometry stamp [ns]
    label: Pose2D  #: dT = B_T_D: the dock in base_link [m, m, rad]
    odom_pose: Pose2D  #: W_T_P as received (camera_pose_frame in the world) [m, m, rad]
    speed: float  #: planar speed of base_link [m/s]
    yaw_rate: float  #: yaw rate [rad/s]
    distance: float  #: distance base_link to dock, |label translation| [m]
    skew: float  #: image stamp minus odometry stamp [s]


class LabelResult(NamedTuple):
    """What :meth:`PairLabeler.process` returns: a pair to write, or the reason it was dropped."""

    pair: Optional[PairLabel]
    reason: Optional[str]
    #: The image as a 2-D uint8 array (for process_msgs: decoded from the message), None if rejected early.
    image: Optional[np.ndarray] = None

    @property
    def ok(self) -> bool:
        """True when the pair passed every filter and should be written."""
        return self.pair is not None


@dataclasses.dataclass
class LabelerConfig:
    """Filter thresholds of the labeler (one field per ``~param`` of the data_logger node).

    Set a threshold to ``None`` (or the motion thresholds to 0) to switch that filter off.
    """

    #: The only image encoding accepted (the T265 fisheye is mono8).
    image_encoding: str = "mono8"
    #: Expected image size [px]; None accepts any size (a scene still keeps one size).
    image_width: Optional[int] = 848
    image_height: Optional[int] = 800
    #: Largest accepted x and y pose variance [m^2]. realsense-ros 2.3 writes
    #: linear_accel_cov * 10^(3 - tracker_confidence) on the diagonal, i.e. 0.01 at
    #: high, 0.1 at medium, 1 at low confidence with the default 0.01: 0.05 keeps high only.
    max_position_variance: Optional[float] = 0.05
    #: Largest accepted yaw variance [rad^2] (same scaling as above).
    max_yaw_variance: Optional[float] = 0.05
    #: Accept odometry whose covariance is marked unknown (ROS convention: first element -1) or absent.
    allow_unknown_covariance: bool = True
    #: Largest |image stamp - odometry stamp| [s]; the synchroniser's slop already bounds it.
    max_abs_skew: Optional[float] = 0.05
    #: Largest distance base_link to dock [m] kept (the explorer drives out to 10 m).
    max_distance: Optional[float] = 12.0
    #: A pair is kept only if base_link moved at least this far [m] ...
    min_translation: float = 0.05
    #: ... or turned at least this much [rad] since the last kept pair (both 0: filter off).
    min_yaw: float = 0.05

    def __post_init__(self) -> None:
        """Validate ranges once, so a bad parameter fails at start-up and not per pair."""
        for name in ("max_position_variance", "max_yaw_variance", "max_abs_skew", "max_distance"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise LabelConfigError("%s must be a positive number or None, got %r" % (name, v))
        for name in ("min_translation", "min_yaw"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise LabelConfigError("%s must be >= 0, got %r" % (name, v))
        for name in ("image_width", "image_height"):
            v = getattr(self, name)
            if v is not None and (int(v) != v or v <= 0):
                raise LabelConfigError("%s must be a positive integer or None, got %r" % (name, v))
        if not self.image_encoding:
            raise LabelConfigError("image_encoding must not be empty")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "LabelerConfig":
        """Build from a parameter dict (e.g. ``rospy.get_param('~filters')``); unknown keys are an error."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise LabelConfigError(
                "unknown labeler parameter(s): %s (known: %s)" % (", ".join(unknown), ", ".join(sorted(known)))
            )
        return cls(**dict(values))

    def to_dict(self) -> Dict[str, Any]:
        """Plain dict (for meta.yaml)."""
        return dataclasses.asdict(self)


class FilterCounters:
    """Named counters of received, kept and rejected pairs (one per reason)."""

    def __init__(self, reasons: Iterable[str] = REASONS):
        # Pre-populated so /diagnostics shows every counter from the start, zeros included.
        self._counts: "collections.OrderedDict[str, int]" = collections.OrderedDict()
        for name in ("received", "kept") + tuple(reasons):
            self._counts[name] = 0

    def increment(self, name: str, by: int = 1) -> None:
        """Add ``by`` to the counter ``name`` (created on first use)."""
        self._counts[name] = self._counts.get(name, 0) + by

    def __getitem__(self, name: str) -> int:
        return self._counts.get(name, 0)

    @property
    def rejected(self) -> int:
        """Pairs rejected for any reason."""
        return sum(v for k, v in self._counts.items() if k not in ("received", "kept"))

    def as_dict(self) -> Dict[str, int]:
        """A copy of every counter, in a stable order."""
        return dict(self._counts)

    def reset(self) -> None:
        """Zero every counter."""
        for k in self._counts:
            self._counts[k] = 0

    def __repr__(self) -> str:
        return "FilterCounters(%s)" % ", ".join("%s=%d" % kv for kv in self._counts.items())


def stamp_to_ns(stamp: Any) -> int:
    """Integer nanoseconds of a ROS time (rospy/genpy Time: ``secs``/``nsecs``), an int [ns] or a float [s]."""
    if isinstance(stamp, bool):
        raise LabelError("not a stamp: %r" % (stamp,))
    if isinstance(stamp, (int, np.integer)):
        return int(stamp)
    if isinstance(stamp, float):
        if not math.isfinite(stamp):
            raise LabelError("stamp is not finite: %r" % (stamp,))
        return int(round(stamp * 1e9))
    secs = getattr(stamp, "secs", None)
    nsecs = getattr(stamp, "nsecs", None)
    if secs is None or nsecs is None:
        raise LabelError("not a stamp: %r" % (stamp,))
    return int(secs) * 1000000000 + int(nsecs)


def base_pose(world_T_camera: Pose2D, camera_T_base: Pose2D) -> Pose2D:
    """``W_T_B = W_T_P * P_T_B``: base_link in the world from the odometry pose and the mount."""
    return world_T_camera.compose(camera_T_base)


def dock_pose_from_odometry(world_T_camera: Pose2D, camera_T_base: Pose2D) -> Pose2D:
    """The dock pose ``W_T_D`` when the boat sits docked now (the paper's scene start).

    The dock frame is defined as the pose base_link has when docked, so it is
    simply the current ``W_T_B``.
    """
    return base_pose(world_T_camera, camera_T_base)


def base_speed(twist: Sequence[float], camera_T_base: Pose2D) -> float:
    """Planar speed [m/s] of base_link's origin from the twist of camera_pose_frame.

    ``twist`` is (vx, vy, wz) of camera_pose_frame expressed in camera_pose_frame.
    The mount is rigid, so ``v_B = v_P + w x r_PB`` with ``r_PB`` the mount
    translation; a boat turning on the spot still has a speed at base_link.
    """
    vx, vy, wz = (float(v) for v in twist)
    return math.hypot(vx - wz * camera_T_base.y, vy + wz * camera_T_base.x)


def label_pair(
    world_T_camera: Pose2D,
    camera_T_base: Pose2D,
    world_T_dock: Pose2D,
    image_stamp_ns: int = 0,
    odom_stamp_ns: int = 0,
    twist: Sequence[float] = (0.0, 0.0, 0.0),
) -> PairLabel:
    """Label one pair: ``dT = (W_T_P * P_T_B)^-1 * W_T_D`` plus distance, speed and skew.

    Raises :class:`~usv_docking.geometry.GeometryError` on non-finite poses.
    """
    world_T_camera = Pose2D.make(*world_T_camera)
    label = relative_pose(base_pose(world_T_camera, camera_T_base), world_T_dock)
    return PairLabel(
        stamp_ns=int(image_stamp_ns),
        odom_stamp_ns=int(odom_stamp_ns),
        label=label,
        odom_pose=world_T_camera,
        speed=base_speed(twist, camera_T_base),
        yaw_rate=float(twist[2]),
        distance=label.distance(),
        skew=(int(image_stamp_ns) - int(odom_stamp_ns)) / 1e9,
    )


# ----------------------------------------------------------------------------
# Filters: each returns None (pass) or a reason from REASONS.


def check_image(image: Any, encoding: str, config: LabelerConfig) -> Optional[str]:
    """Reject an image of the wrong encoding, or not a 2-D uint8 array of the configured size."""
    if encoding != config.image_encoding:
        return REASON_BAD_ENCODING
    if not isinstance(image, np.ndarray) or image.ndim != 2 or image.dtype != np.uint8:
        return REASON_BAD_IMAGE_SIZE
    h, w = image.shape
    if (config.image_height is not None and h != config.image_height) or (
        config.image_width is not None and w != config.image_width
    ):
        return REASON_BAD_IMAGE_SIZE
    if h == 0 or w == 0:
        return REASON_BAD_IMAGE_SIZE
    return None


def check_odometry(sample: OdometrySample, config: LabelerConfig) -> Optional[str]:
    """Reject non-finite odometry and odometry whose covariance says the tracker is unsure.

    Low confidence means the x or y variance above ``max_position_variance`` or
    the yaw variance above ``max_yaw_variance`` (the T265 inflates all of them
    by a factor of ten per confidence level lost).
    """
    values = tuple(sample.pose) + tuple(sample.twist)
    if not all(math.isfinite(float(v)) for v in values):
        return REASON_ODOM_NONFINITE
    cov = sample.covariance
    if cov is None or len(cov) == 0:
        return None if config.allow_unknown_covariance else REASON_ODOM_LOW_CONFIDENCE
    if len(cov) != 36:
        return REASON_ODOM_INVALID
    if float(cov[0]) == -1.0:
        return None if config.allow_unknown_covariance else REASON_ODOM_LOW_CONFIDENCE
    var_x, var_y, var_yaw = float(cov[_COV_X]), float(cov[_COV_Y]), float(cov[_COV_YAW])
    if not (math.isfinite(var_x) and math.isfinite(var_y) and math.isfinite(var_yaw)):
        return REASON_ODOM_NONFINITE
    if var_x < 0 or var_y < 0 or var_yaw < 0:
        return REASON_ODOM_INVALID
    if config.max_position_variance is not None and max(var_x, var_y) > config.max_position_variance:
        return REASON_ODOM_LOW_CONFIDENCE
    if config.max_yaw_variance is not None and var_yaw > config.max_yaw_variance:
        return REASON_ODOM_LOW_CONFIDENCE
    return None


def check_skew(skew: float, config: LabelerConfig) -> Optional[str]:
    """Reject a pair whose image and odometry stamps are further apart than ``max_abs_skew`` [s]."""
    if config.max_abs_skew is not None and abs(skew) > config.max_abs_skew:
        return REASON_SKEW
    return None


def check_distance(distance: float, config: LabelerConfig) -> Optional[str]:
    """Reject a pair whose dock is further away than ``max_distance`` [m]."""
    if config.max_distance is not None and distance > config.max_distance:
        return REASON_TOO_FAR
    return None


class MotionGate:
    """Minimum-motion filter: keeps a pair only if base_link moved or turned enough since the last kept one.

    Without it a boat standing still would add thousands of copies of the same
    pair. Stateful: :meth:`check` asks, :meth:`accept` records a kept pair.
    """

    def __init__(self, min_translation: float, min_yaw: float):
        self.min_translation = float(min_translation)
        self.min_yaw = float(min_yaw)
        self._last: Optional[Pose2D] = None

    @property
    def enabled(self) -> bool:
        """False when both thresholds are zero."""
        return self.min_translation > 0.0 or self.min_yaw > 0.0

    def check(self, world_T_base: Pose2D) -> Optional[str]:
        """``None`` if the pose is far enough from the last kept one, else :data:`REASON_MIN_MOTION`."""
        if self._last is None or not self.enabled:
            return None
        moved = math.hypot(world_T_base.x - self._last.x, world_T_base.y - self._last.y)
        turned = abs(wrap_angle(world_T_base.yaw - self._last.yaw))
        # A zero threshold would pass everything; treat it as "this criterion is off" instead.
        if self.min_translation > 0.0 and moved >= self.min_translation:
            return None
        if self.min_yaw > 0.0 and turned >= self.min_yaw:
            return None
        return REASON_MIN_MOTION

    def accept(self, world_T_base: Pose2D) -> None:
        """Record ``world_T_base`` as the last kept pose."""
        self._last = world_T_base

    def reset(self) -> None:
        """Forget the last kept pose (a new scene starts)."""
        self._last = None


# ----------------------------------------------------------------------------
# ROS message adapters (duck typed: rospy, genpy from rosbag, or test doubles).


def image_from_msg(msg: Any) -> np.ndarray:
    """A sensor_msgs/Image with mono8 data as a read-only (height, width) uint8 view, without cv_bridge.

    Honours ``step`` (row padding). Raises :class:`LabelError` if the data is
    shorter than ``step * height`` or ``step < width``.
    """
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = msg.data
    n = len(data)
    if h <= 0 or w <= 0 or step < w or n < step * h:
        raise LabelError("image data of %d bytes does not hold %dx%d with step %d" % (n, w, h, step))
    buf = np.frombuffer(data, dtype=np.uint8, count=step * h)
    return buf.reshape(h, step)[:, :w]


def odometry_sample_from_msg(msg: Any) -> OdometrySample:
    """An :class:`OdometrySample` from a nav_msgs/Odometry.

    A NaN anywhere in the pose gives a NaN pose (rejected and counted by
    :func:`check_odometry`); a finite but non-unit quaternion raises
    :class:`~usv_docking.geometry.GeometryError`.
    """
    stamp_ns = stamp_to_ns(msg.header.stamp)
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    twist = (float(lin.x), float(lin.y), float(ang.z))
    raw = (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
    if all(math.isfinite(float(v)) for v in raw):
        pose = pose2d_from_odometry(msg)
    else:
        nan = float("nan")
        pose = Pose2D(nan, nan, nan)
    cov = getattr(msg.pose, "covariance", None)
    return OdometrySample(stamp_ns, pose, twist, tuple(float(c) for c in cov) if cov is not None else None)


class PairLabeler:
    """Filters and labels synchronised (image, odometry) pairs; the one code path for live and bag labeling.

    :param config: filter thresholds.
    :param camera_T_base: the mount ``P_T_B`` (base_link in camera_pose_frame).
    :param world_T_dock: the dock pose ``W_T_D``; None until the scene's dock is marked
        (pairs are then rejected as :data:`REASON_NO_DOCK`).
    """

    def __init__(
        self,
        config: Optional[LabelerConfig] = None,
        camera_T_base: Pose2D = IDENTITY_POSE,
        world_T_dock: Optional[Pose2D] = None,
        counters: Optional[FilterCounters] = None,
    ):
        self.config = config if config is not None else LabelerConfig()
        self.camera_T_base = Pose2D.make(*camera_T_base)
        self.world_T_dock = Pose2D.make(*world_T_dock) if world_T_dock is not None else None
        self.counters = counters if counters is not None else FilterCounters()
        self.motion = MotionGate(self.config.min_translation, self.config.min_yaw)

    def set_dock(self, world_T_dock: Pose2D) -> None:
        """Start a new scene with dock pose ``W_T_D``: the motion gate forgets the last kept pair."""
        self.world_T_dock = Pose2D.make(*world_T_dock)
        self.motion.reset()

    def set_mount(self, camera_T_base: Pose2D) -> None:
        """Change the mount ``P_T_B`` (e.g. once tf provides it)."""
        self.camera_T_base = Pose2D.make(*camera_T_base)

    def dock_from_sample(self, odom: OdometrySample) -> Pose2D:
        """``W_T_D`` if the boat is docked at this odometry sample; raises GeometryError on NaN."""
        return dock_pose_from_odometry(Pose2D.make(*odom.pose), self.camera_T_base)

    def _reject(self, reason: str, image: Optional[np.ndarray] = None) -> LabelResult:
        self.counters.increment(reason)
        return LabelResult(None, reason, image)

    def process(self, image: Any, encoding: str, image_stamp_ns: int, odom: OdometrySample) -> LabelResult:
        """Run every filter and label the pair.

        A returned pair is assumed kept (the motion gate records it), so write
        every ``ok`` result. Stamps are integer nanoseconds (see :func:`stamp_to_ns`).
        """
        self.counters.increment("received")
        reason = check_image(image, encoding, self.config)
        if reason is not None:
            return self._reject(reason)
        reason = check_odometry(odom, self.config)
        if reason is not None:
            return self._reject(reason, image)
        if self.world_T_dock is None:
            return self._reject(REASON_NO_DOCK, image)
        image_stamp_ns = stamp_to_ns(image_stamp_ns)
        skew = (image_stamp_ns - int(odom.stamp_ns)) / 1e9
        reason = check_skew(skew, self.config)
        if reason is not None:
            return self._reject(reason, image)
        try:
            pair = label_pair(
                odom.pose, self.camera_T_base, self.world_T_dock, image_stamp_ns, odom.stamp_ns, odom.twist
            )
        except GeometryError:
            return self._reject(REASON_ODOM_INVALID, image)
        reason = check_distance(pair.distance, self.config)
        if reason is not None:
            return self._reject(reason, image)
        world_T_base = base_pose(pair.odom_pose, self.camera_T_base)
        reason = self.motion.check(world_T_base)
        if reason is not None:
            return self._reject(reason, image)
        self.motion.accept(world_T_base)
        self.counters.increment("kept")
        return LabelResult(pair, None, image)

    def process_msgs(self, image_msg: Any, odom_msg: Any) -> LabelResult:
        """:meth:`process` on a sensor_msgs/Image and a nav_msgs/Odometry (live callback or bag)."""
        encoding = str(image_msg.encoding)
        if encoding != self.config.image_encoding:
            self.counters.increment("received")
            return self._reject(REASON_BAD_ENCODING)
        try:
            image = image_from_msg(image_msg)
        except LabelError:
            self.counters.increment("received")
            return self._reject(REASON_BAD_IMAGE_SIZE)
        try:
            odom = odometry_sample_from_msg(odom_msg)
        except GeometryError:
            self.counters.increment("received")
            return self._reject(REASON_ODOM_INVALID, image)
        return self.process(image, encoding, stamp_to_ns(image_msg.header.stamp), odom)
