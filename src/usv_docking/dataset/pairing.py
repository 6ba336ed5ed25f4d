"""The one image-odometry pairing and recording pipeline, shared by the live data_logger and the bag labeler.

Pairing is message_filters' :class:`~message_filters.ApproximateTimeSynchronizer`
(Python) over two inputs, image first and odometry second, with a ``slop`` [s]
and a per-input ``queue_size`` [messages]. The live node connects it to two
``message_filters.Subscriber``; the offline labeler (:mod:`usv_docking.dataset.bag_label`)
connects the *same class with the same parameters* to two
:class:`message_filters.SimpleFilter` sources and feeds them the bag's
messages in bag order (:class:`OfflinePairer`). So a bag labeled later gives
the pairs the logger would have written live.

What happens to a pair is :class:`PairRecorder`'s job, the same object in
both tools: the label maths and filters of :class:`~usv_docking.dataset.labels.PairLabeler`,
the dock pose of :class:`~usv_docking.dock_memory.DockMemory`, one scene folder
per dock marking (:func:`~usv_docking.dataset.store.next_scene_dir`) written by
:class:`~usv_docking.dataset.store.SceneWriter`, and counters for everything
dropped. :class:`LoggerSettings` validates the parameters of both tools (the
keys of ``config/data_logger.yaml`` plus ``config/frames.yaml``) once.

message_filters imports rospy, so this module does too; it is the only dataset
module that does. Nothing here needs a ROS master: the offline path only needs
rospy's clock initialised, which :class:`OfflinePairer` does (wall clock).
"""

from __future__ import annotations

import collections
import math
import os
import re
import threading
import time
from typing import Any, Callable, Deque, Dict, List, Mapping, NamedTuple, Optional, Sequence, Tuple

import message_filters
import rospy

from usv_docking.dataset.labels import (
    REASON_BAD_ENCODING,
    REASON_BAD_IMAGE_SIZE,
    REASON_ODOM_INVALID,
    REASON_ODOM_NONFINITE,
    REASON_SKEW,
    LabelerConfig,
    LabelError,
    LabelResult,
    PairLabeler,
    check_odometry,
    odometry_sample_from_msg,
)
from usv_docking.dataset.store import DEFAULT_PNG_LEVEL, DatasetError, SceneMeta, SceneWriter, next_scene_dir
from usv_docking.dock_memory import DOCK_SOURCES, DockMemory, pose_from_param
from usv_docking.errors import ConfigurationError
from usv_docking.geometry import GeometryError, Pose2D

__all__ = [
    "RecorderError",
    "PairingConfig",
    "make_synchronizer",
    "OfflinePairer",
    "DropOldestQueue",
    "LoggerSettings",
    "DEFAULTS",
    "META_SOURCE",
    "EXTRA_COUNTERS",
    "PairRecorder",
    "latest_scene_dir",
    "BAD_INPUT_REASONS",
    "format_counts",
]


class RecorderError(ConfigurationError):
    """A logger/labeler configuration that cannot be used (bad parameter, scene that cannot be resumed)."""


# ----------------------------------------------------------------------------
# Pairing


class PairingConfig(NamedTuple):
    """Parameters of the ApproximateTimeSynchronizer (identical live and offline)."""

    #: Largest |image stamp - odometry stamp| of a pair [s]. 5 ms = one odometry period at
    #: 200 Hz: the nearest odometry sample is at most 2.5 ms away, one lost sample still pairs.
    slop: float = 0.005
    #: Messages kept per input while waiting for a partner. 150 covers 0.75 s of 200 Hz
    #: odometry, more than the T265 image latency; it also bounds the image queue (150 x 0.68 MB).
    queue_size: int = 150

    def validated(self) -> "PairingConfig":
        """Self if the values are usable, else :class:`RecorderError` naming the parameter."""
        slop, q = self.slop, self.queue_size
        if isinstance(slop, bool) or not isinstance(slop, (int, float)) or not (math.isfinite(slop) and 0 < slop <= 1):
            raise RecorderError("~slop must be in (0, 1] s, got %r" % (slop,))
        if isinstance(q, bool) or not isinstance(q, int) or q < 1:
            raise RecorderError("~sync_queue_size must be an integer >= 1, got %r" % (q,))
        return PairingConfig(float(slop), int(q))


def make_synchronizer(
    image_input: Any, odom_input: Any, config: PairingConfig, callback: Callable[[Any, Any], None]
) -> message_filters.ApproximateTimeSynchronizer:
    """The synchronizer both tools use: ``callback(image_msg, odom_msg)`` for every pair.

    The inputs are message_filters filters (``Subscriber`` live, ``SimpleFilter`` offline).
    """
    config = config.validated()
    sync = message_filters.ApproximateTimeSynchronizer([image_input, odom_input], config.queue_size, config.slop)
    sync.registerCallback(callback)
    return sync


class OfflinePairer:
    """Feeds recorded messages, in bag order, through the live node's synchronizer.

    ``on_pair(image_msg, odom_msg)`` is called synchronously from
    :meth:`add_image` / :meth:`add_odometry` when a pair forms.
    """

    def __init__(self, config: PairingConfig, on_pair: Callable[[Any, Any], None]):
        # The synchronizer reads rospy's clock (only to detect time jumping back); without
        # init_node that clock is uninitialised, so use the wall clock, as an unnamed node would.
        if not rospy.rostime.is_rostime_initialized():
            rospy.rostime.set_rostime_initialized(True)
        self.image_input = message_filters.SimpleFilter()
        self.odom_input = message_filters.SimpleFilter()
        self.sync = make_synchronizer(self.image_input, self.odom_input, config, on_pair)

    def add_image(self, msg: Any) -> None:
        """One sensor_msgs/Image, in the order it was recorded."""
        self.image_input.signalMessage(msg)

    def add_odometry(self, msg: Any) -> None:
        """One nav_msgs/Odometry, in the order it was recorded."""
        self.odom_input.signalMessage(msg)


class DropOldestQueue:
    """A bounded, thread-safe FIFO that drops its oldest item when full (and counts it).

    The subscriber side puts and never blocks; the worker gets with a timeout.
    """

    def __init__(self, maxsize: int):
        if maxsize < 1:
            raise RecorderError("queue size must be >= 1, got %r" % (maxsize,))
        self.maxsize = int(maxsize)
        self._items: Deque[Any] = collections.deque()
        self._cond = threading.Condition()
        self.dropped = 0  #: items dropped because the queue was full

    def put(self, item: Any) -> bool:
        """Append ``item``; True if the oldest item had to be dropped to make room."""
        with self._cond:
            dropped = len(self._items) >= self.maxsize
            if dropped:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self._cond.notify()
            return dropped

    def get(self, timeout: float) -> Optional[Any]:
        """The oldest item, or None after ``timeout`` [s] without one."""
        with self._cond:
            if not self._items:
                self._cond.wait(timeout)
            return self._items.popleft() if self._items else None

    def wake(self) -> None:
        """Wake a waiting :meth:`get` (e.g. to shut down)."""
        with self._cond:
            self._cond.notify_all()

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)


# ----------------------------------------------------------------------------
# Settings (config/data_logger.yaml + config/frames.yaml)

#: Every parameter of the data_logger (and, where it applies, of dataset_label_bag)
#: with its default; config/data_logger.yaml holds the same values with units.
DEFAULTS: Dict[str, Any] = {
    "output_dir": "~/usv_docking/data",
    "slop": PairingConfig().slop,
    "sync_queue_size": PairingConfig().queue_size,
    "queue_size": 30,
    "dock_source": "first_odometry",
    "dock_pose": None,
    "autostart": True,
    "resume": False,
    "flush_interval": 1.0,
    "fsync_images": True,
    "png_level": DEFAULT_PNG_LEVEL,
    "filters": {},
    # From config/frames.yaml.
    "world_frame": "camera_odom_frame",
    "base_frame": "base_link",
    "base_in_pose_frame": [0.0, 0.0, 0.0],
}


def _as_bool(name: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise RecorderError("~%s must be true or false, got %r" % (name, v))
    return v


def _as_int(name: str, v: Any, lo: int, hi: Optional[int] = None) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo or (hi is not None and v > hi):
        rng = ">= %d" % lo if hi is None else "in %d .. %d" % (lo, hi)
        raise RecorderError("~%s must be an integer %s, got %r" % (name, rng, v))
    return int(v)


def _as_positive(name: str, v: Any, unit: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
        raise RecorderError("~%s must be a positive number [%s], got %r" % (name, unit, v))
    return float(v)


class LoggerSettings(NamedTuple):
    """Validated parameters of the data_logger node and the bag labeler (see :data:`DEFAULTS`)."""

    output_dir: str
    pairing: PairingConfig
    queue_size: int
    dock_source: str
    dock_pose: Optional[Pose2D]
    autostart: bool
    resume: bool
    flush_interval: float
    fsync_images: bool
    png_level: int
    filters: LabelerConfig
    world_frame: str
    base_frame: str
    mount: Pose2D  #: ~base_in_pose_frame: P_T_B, base_link in camera_pose_frame

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "LoggerSettings":
        """Validate a mapping of parameter values (missing keys take :data:`DEFAULTS`).

        Raises :class:`RecorderError` (or the libraries' ValueError subclasses:
        LabelError, DockMemoryError) with a message that names the parameter.
        """
        v = dict(DEFAULTS)
        v.update({k: values[k] for k in values if k in DEFAULTS})
        output_dir = v["output_dir"]
        if not isinstance(output_dir, str) or not output_dir.strip():
            raise RecorderError("~output_dir must be a non-empty path, got %r" % (output_dir,))
        pairing = PairingConfig(v["slop"], v["sync_queue_size"]).validated()
        source = v["dock_source"]
        if source not in DOCK_SOURCES:
            raise RecorderError("~dock_source must be one of %s, got %r" % (", ".join(DOCK_SOURCES), source))
        dock: Optional[Pose2D] = None
        if v["dock_pose"] is not None:
            dock = pose_from_param(v["dock_pose"], "dock_pose")
        elif source == "param":
            raise RecorderError("~dock_source param needs ~dock_pose [x m, y m, yaw rad]")
        filters = v["filters"]
        if filters is None:
            filters = {}
        if not isinstance(filters, Mapping):
            raise RecorderError("~filters must be a mapping of filter thresholds, got %r" % (filters,))
        try:
            labeler_config = LabelerConfig.from_dict(filters)
        except TypeError as e:  # a value of the wrong type inside the dataclass checks
            raise RecorderError("~filters: %s" % e) from e
        for name in ("world_frame", "base_frame"):
            if not isinstance(v[name], str) or not v[name]:
                raise RecorderError("~%s must be a frame name, got %r" % (name, v[name]))
        return cls(
            output_dir=os.path.abspath(os.path.expanduser(output_dir)),
            pairing=pairing,
            queue_size=_as_int("queue_size", v["queue_size"], 1),
            dock_source=source,
            dock_pose=dock,
            autostart=_as_bool("autostart", v["autostart"]),
            resume=_as_bool("resume", v["resume"]),
            flush_interval=_as_positive("flush_interval", v["flush_interval"], "s"),
            fsync_images=_as_bool("fsync_images", v["fsync_images"]),
            png_level=_as_int("png_level", v["png_level"], 0, 9),
            filters=labeler_config,
            world_frame=v["world_frame"],
            base_frame=v["base_frame"],
            mount=pose_from_param(v["base_in_pose_frame"], "base_in_pose_frame"),
        )


# ----------------------------------------------------------------------------
# Recording

#: meta.yaml's ``dock_source`` for each DockMemory source (docs/dataset.md's vocabulary).
META_SOURCE = {"first_odometry": "first_pose", "param": "parameter", "service": "service"}

#: Counters kept beside the labeler's (received, kept and one per rejection reason).
EXTRA_COUNTERS = (
    "images_in",  # images that reached the synchronizer
    "odometry_in",  # odometry messages that reached the synchronizer
    "queue_drops",  # pairs dropped because the worker queue was full
    "not_recording",  # pairs that arrived while recording was stopped
    "write_errors",  # kept pairs that could not be written (disk full, ...)
)

#: How often [s] the counters are rewritten into meta.yaml while a scene is open: as often as
#: the table is fsync'd, so a kill -9 loses no more of the counts than of the rows.
META_INTERVAL = 1.0

_SCENE_RE = re.compile(r"^scene_(\d+)$")


def latest_scene_dir(root: str) -> Optional[str]:
    """The scene folder with the highest number under ``root`` (the one to resume), or None."""
    best: Optional[Tuple[int, str]] = None
    if os.path.isdir(root):
        for name in os.listdir(root):
            m = _SCENE_RE.match(name)
            if m and os.path.isdir(os.path.join(root, name)):
                n = int(m.group(1))
                if best is None or n > best[0]:
                    best = (n, name)
    return os.path.join(root, best[1]) if best is not None else None


def _same_pose(a: Pose2D, b: Pose2D, tol: float = 1e-9) -> bool:
    return abs(a.x - b.x) <= tol and abs(a.y - b.y) <= tol and abs(math.remainder(a.yaw - b.yaw, 2 * math.pi)) <= tol


class PairRecorder:
    """Labels synchronised pairs and writes them into one scene folder per dock marking.

    Threading: :meth:`observe_odometry` and :meth:`count` may be called from any
    thread (the live node calls them from the subscriber threads); everything
    else, and so every use of the :class:`SceneWriter`, from one thread only.

    :param settings: validated parameters (dock source and pose, mount, filters, writer options).
    :param topics: resolved topic names for meta.yaml (``image``, ``odometry``).
    :param extra: more free-form entries for meta.yaml's ``extra`` (e.g. the bag's name).
    :param on_event: called with a human-readable line whenever a scene opens or closes.
    """

    def __init__(
        self,
        settings: LoggerSettings,
        topics: Optional[Mapping[str, str]] = None,
        extra: Optional[Mapping[str, Any]] = None,
        on_event: Optional[Callable[[str], None]] = None,
    ):
        self.settings = settings
        self.topics = dict(topics) if topics is not None else None
        self.extra = dict(extra or {})
        self.on_event = on_event or (lambda _line: None)
        self.labeler = PairLabeler(settings.filters, camera_T_base=settings.mount)
        self.memory = DockMemory(settings.mount, settings.dock_source, settings.dock_pose)
        self._dock_lock = threading.Lock()
        self._source = META_SOURCE[settings.dock_source]  # meta source of the next dock change
        self._dock_seq = 0  # memory.scene of the dock the current scene uses
        self._scene_source = self._source  # meta source of the current scene
        self._count_lock = threading.Lock()
        self._extra_counts: Dict[str, int] = collections.OrderedDict((k, 0) for k in EXTRA_COUNTERS)
        self.recording = False
        self.writer: Optional[SceneWriter] = None
        self.scene_path: Optional[str] = None  #: the current scene folder (None until one is opened)
        self.scene_dock: Optional[Pose2D] = None
        self._scene_base: Dict[str, int] = {}  # counts the scene had before this process (resume)
        self._scene_snapshot: Dict[str, int] = {}  # totals when this process opened the scene
        self._last_meta = -math.inf
        self._rows_closed = 0  # rows of the current scene while its writer is closed (stopped)
        self.last_error: Optional[str] = None

    # -- counters -------------------------------------------------------------

    def count(self, name: str, by: int = 1) -> None:
        """Add to one of :data:`EXTRA_COUNTERS` (thread-safe)."""
        with self._count_lock:
            self._extra_counts[name] = self._extra_counts.get(name, 0) + by

    def totals(self) -> Dict[str, int]:
        """Every counter since start: the labeler's (received, kept, one per reason) and :data:`EXTRA_COUNTERS`."""
        out = self.labeler.counters.as_dict()
        with self._count_lock:
            out.update(self._extra_counts)
        return out

    def scene_counts(self) -> Dict[str, int]:
        """The counters of the current scene (what was counted before a resume included) and its rows."""
        now = self.totals()
        out = {k: int(self._scene_base.get(k, 0)) + now[k] - self._scene_snapshot.get(k, 0) for k in now}
        out["rows"] = self.rows
        return out

    # -- dock -----------------------------------------------------------------

    def observe_odometry(self, msg: Any) -> None:
        """Every odometry message, before the synchronizer sees it: the dock memory's input.

        ``first_odometry`` takes the first confident, finite pose as the dock;
        :meth:`mark` uses the latest. Bad odometry is skipped here (the pair
        filters count it).
        """
        try:
            sample = odometry_sample_from_msg(msg)
        except (GeometryError, LabelError):
            return
        if check_odometry(sample, self.settings.filters) is not None:
            return
        with self._dock_lock:
            try:
                self.memory.update(sample.pose)
            except GeometryError:
                return

    def mark(self) -> Pose2D:
        """Mark "the boat is docked now": the latest odometry's base_link pose becomes W_T_D; a new scene starts.

        Raises :class:`~usv_docking.dock_memory.DockMemoryError` if no usable odometry was seen yet.
        """
        with self._dock_lock:
            dock = self.memory.mark()
            self._source = META_SOURCE["service"]
        self._sync_dock()
        return dock

    def _sync_dock(self) -> None:
        # A new dock marking (first odometry, mark(), resume) ends the scene and starts the next.
        with self._dock_lock:
            seq, dock, source = self.memory.scene, self.memory.world_T_dock, self._source
        if dock is None or seq == self._dock_seq:
            return
        self._close_writer()
        self._dock_seq = seq
        self.scene_dock = dock
        self.scene_path = None
        self._scene_source = source
        self._scene_base = {}
        self._rows_closed = 0
        self.labeler.set_dock(dock)
        if self.recording:
            self._ensure_writer(None)

    # -- scenes ---------------------------------------------------------------

    def _expected_shape(self) -> Optional[Tuple[int, int]]:
        cfg = self.settings.filters
        if cfg.image_width is None or cfg.image_height is None:
            return None
        return int(cfg.image_height), int(cfg.image_width)

    def _meta(self, shape: Tuple[int, int]) -> SceneMeta:
        s = self.settings
        extra = dict(self.extra)
        extra.update(
            {
                "filters": s.filters.to_dict(),
                "pairing": {"slop": s.pairing.slop, "sync_queue_size": s.pairing.queue_size},
            }
        )
        frames = {
            "world": s.world_frame,
            "odom_child": "camera_pose_frame",
            "base": s.base_frame,
            "image": "camera_fisheye1_optical_frame",
        }
        assert self.scene_dock is not None
        return SceneMeta(
            dock_pose=self.scene_dock,
            image_width=shape[1],
            image_height=shape[0],
            image_encoding=s.filters.image_encoding,
            camera_T_base=s.mount,
            dock_source=self._scene_source,
            frames=frames,
            topics=self.topics,
            extra=extra,
        )

    def _ensure_writer(self, shape: Optional[Tuple[int, int]]) -> Optional[SceneWriter]:
        """The open writer of the current scene, opening (a new or the current) one if needed.

        A new scene needs the image size: from the filters, else ``shape`` (the first kept image).
        """
        if self.writer is not None:
            return self.writer
        if self.scene_dock is None:
            return None
        if self.scene_path is not None and os.path.isdir(self.scene_path):
            self._open(self.scene_path, None)  # continue the current scene after a stop/start
            return self.writer
        shape = self._expected_shape() or shape
        if shape is None:
            return None
        path = next_scene_dir(self.settings.output_dir)
        self._open(path, self._meta(shape))
        return self.writer

    def _open(self, path: str, meta: Optional[SceneMeta]) -> None:
        s = self.settings
        self._adopt(
            SceneWriter(
                path, meta=meta, flush_interval=s.flush_interval, fsync_images=s.fsync_images, png_level=s.png_level
            )
        )

    def _adopt(self, writer: SceneWriter) -> None:
        self.writer = writer
        self.scene_path = writer.path
        self._scene_snapshot = self.totals()
        self._scene_base = {k: v for k, v in writer.meta.counts.items() if isinstance(v, int)}
        self._last_meta = -math.inf
        report = writer.repair_report
        repaired = " (repaired: %s)" % (report,) if report is not None and report.changed else ""
        dock = writer.meta.dock_pose
        self.on_event(
            "scene %s open: dock x=%.3f y=%.3f yaw=%.3f, %d rows, next index %d%s"
            % (writer.path, dock.x, dock.y, dock.yaw, writer.rows, writer.next_index, repaired)
        )

    def _close_writer(self) -> None:
        if self.writer is None:
            return
        counts = self.scene_counts()
        writer, self.writer = self.writer, None
        self._rows_closed = writer.rows
        try:
            writer.close(counts)
        finally:
            self.on_event("scene %s closed: %d rows" % (writer.path, writer.rows))

    def resume_latest(self) -> Optional[str]:
        """Re-open the newest scene under ``output_dir``, its dock pose taken from its meta.yaml.

        This is the ``kill -9`` recovery path: the :class:`SceneWriter` repairs
        the scene and continues its numbering; the dock is not re-marked.
        Returns the scene folder, or None when there is none to resume.
        Raises :class:`RecorderError` if the scene cannot be continued with
        these settings (another mount or image size, locked, unreadable).
        """
        path = latest_scene_dir(self.settings.output_dir)
        if path is None:
            return None
        try:
            writer = SceneWriter(
                path,
                meta=None,
                flush_interval=self.settings.flush_interval,
                fsync_images=self.settings.fsync_images,
                png_level=self.settings.png_level,
            )
        except (DatasetError, OSError) as e:
            raise RecorderError("~resume: cannot reopen %s: %s" % (path, e)) from e
        meta = writer.meta
        why = None
        if not _same_pose(meta.camera_T_base, self.settings.mount):
            why = "it was written with mount %s, ~base_in_pose_frame is %s" % (
                tuple(meta.camera_T_base),
                tuple(self.settings.mount),
            )
        shape = self._expected_shape()
        if shape is not None and (meta.image_height, meta.image_width) != shape:
            why = "its images are %dx%d, ~filters expects %dx%d" % (
                meta.image_width,
                meta.image_height,
                shape[1],
                shape[0],
            )
        if why is not None:
            writer.close()
            raise RecorderError("~resume: cannot continue %s: %s" % (path, why))
        with self._dock_lock:
            self.memory.mark(meta.dock_pose)
            self._source = meta.dock_source
            self._dock_seq = self.memory.scene
        self.scene_dock = meta.dock_pose
        self._scene_source = meta.dock_source
        self.labeler.set_dock(meta.dock_pose)
        # Kept open: start() continues it, stop() closes it.
        self._adopt(writer)
        return path

    # -- recording --------------------------------------------------------------

    def start(self) -> None:
        """Start (or continue) recording into the current scene."""
        self.recording = True
        self._sync_dock()
        self._ensure_writer(None)

    def stop(self) -> None:
        """Stop recording: flush and close the scene (``closed: true``); :meth:`start` continues it."""
        self.recording = False
        self._close_writer()

    def handle_pair(self, image_msg: Any, odom_msg: Any, now: Optional[float] = None) -> Optional[LabelResult]:
        """Label one synchronised pair and write it if it passes the filters.

        Returns the labeler's result (None while not recording). Bad input is
        counted by the labeler; a pair that cannot be written (disk full) is
        counted as ``write_errors`` and its error kept in :attr:`last_error`.
        """
        now = time.monotonic() if now is None else now
        if not self.recording:
            self.count("not_recording")
            return None
        self._sync_dock()
        result = self.labeler.process_msgs(image_msg, odom_msg)
        if result.ok:
            assert result.image is not None and result.pair is not None
            try:
                writer = self._ensure_writer(result.image.shape)
                if writer is None:
                    raise DatasetError("no scene is open")
                writer.append(result.image, result.pair, now=now)
            except (DatasetError, OSError) as e:
                self.count("write_errors")
                self.last_error = str(e)
        self.poll(now)
        return result

    def poll(self, now: Optional[float] = None) -> None:
        """Keep the durability promise when no pairs arrive (fsync at least every flush_interval) and
        rewrite meta.yaml's counts every :data:`META_INTERVAL`. Call at >= 2 Hz."""
        now = time.monotonic() if now is None else now
        if self.writer is None:
            return
        try:
            self.writer.poll(now)
            if now - self._last_meta >= META_INTERVAL:
                self._last_meta = now
                self.writer.update_counts(self.scene_counts())
        except (DatasetError, OSError) as e:
            self.count("write_errors")
            self.last_error = str(e)

    @property
    def rows(self) -> int:
        """Rows of the current scene on disk."""
        if self.writer is not None:
            return self.writer.rows
        return self._rows_closed

    def close(self) -> None:
        """Flush and close the current scene with its counters (the recorder can be started again)."""
        self.recording = False
        self._close_writer()


#: Rejection reasons that mean broken input (warned about); the others are normal filtering (info).
BAD_INPUT_REASONS = (
    REASON_BAD_ENCODING,
    REASON_BAD_IMAGE_SIZE,
    REASON_ODOM_NONFINITE,
    REASON_ODOM_INVALID,
    REASON_SKEW,
)


def format_counts(counts: Mapping[str, int], names: Sequence[str] = ()) -> str:
    """``name=value`` pairs (non-zero ones, or ``names``) for a log line."""
    keys: List[str] = list(names) if names else [k for k, v in counts.items() if v]
    return ", ".join("%s=%d" % (k, counts.get(k, 0)) for k in keys)
