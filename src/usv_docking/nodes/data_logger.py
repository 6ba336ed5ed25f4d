"""data_logger_node: auto-labeled image-odometry pairs from the T265, written as a dataset.

Pairs each fisheye image with the odometry sample nearest in time
(message_filters' ApproximateTimeSynchronizer, :mod:`usv_docking.dataset.pairing`),
labels it with the dock pose seen from base_link
(:class:`usv_docking.dataset.labels.PairLabeler`) and appends it to the current
scene folder (:class:`usv_docking.dataset.store.SceneWriter`); see
docs/dataset.md for the format. The synchronizer callback only puts the pair
into a bounded drop-oldest queue; one worker thread labels, PNG-encodes and
writes, and is the only thread that touches the writer.

Subscribes
    ``image`` (sensor_msgs/Image, mono8 848x800, remap to ``/camera/fisheye1/image_raw``),
    ``odom`` (nav_msgs/Odometry, remap to ``/camera/odom/sample``).
Publishes
    ``/diagnostics``: received, kept, each rejection reason, queue drops,
    rows on disk, the scene folder (diagnostic_updater, ``~diagnostic_period`` s, 1).
Services
    ``~mark_dock`` (std_srvs/Trigger): "the boat is docked now": the latest
    odometry pose becomes the dock pose and a new scene folder starts.
    ``~start`` / ``~stop`` (std_srvs/Trigger): start / stop recording (stop
    closes the scene; start continues it).
Parameters (config/data_logger.yaml, config/frames.yaml; defaults in
:data:`usv_docking.dataset.pairing.DEFAULTS`)
    ``~output_dir`` (str, ``~/usv_docking/data``): the dataset folder; scenes are ``scene_NNN`` in it.
    ``~slop`` (s, 0.005): largest image-odometry stamp difference of a pair.
    ``~sync_queue_size`` (messages per input, 150 = 0.75 s of 200 Hz odometry).
    ``~queue_size`` (pairs, 30 = 1 s of images): the worker queue; overflow drops the oldest, counted.
    ``~dock_source`` (first_odometry | param | service, first_odometry): where the dock pose comes from.
    ``~dock_pose`` ([x m, y m, yaw rad] in world_frame; required for dock_source param).
    ``~autostart`` (bool, true): record from start-up; else wait for ``~start``.
    ``~resume`` (bool, false): reopen the newest scene of ``~output_dir`` (repairing it after a crash)
    and continue it with its own dock pose instead of marking a new one.
    ``~flush_interval`` (s, 1.0): the table and image folder are fsync'd at least this often.
    ``~fsync_images`` (bool, true): fsync every image before its rename.
    ``~summary_interval`` (s, 30, wall time): how often one line says what happened to the pairs since
    the last one (kept, each rejection reason, queue drops; a hint when one reason took most); a
    broken input (wrong encoding, NaN odometry, ...) and a full worker queue are also said once when first seen.
    ``~png_level`` (0..9, 1): zlib level of the PNGs.
    ``~filters`` (dict, {}): pair filter thresholds, the fields of
    :class:`usv_docking.dataset.labels.LabelerConfig` (units there and in the YAML).
    ``~world_frame`` (str, camera_odom_frame), ``~base_frame`` (str, base_link),
    ``~base_in_pose_frame`` ([x m, y m, yaw rad], [0, 0, 0]): from frames.yaml.
"""

from __future__ import annotations

import os
import threading
import time

import message_filters
import rospy
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_updater import Updater
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger, TriggerResponse

from usv_docking.dataset.pairing import (
    BAD_INPUT_REASONS,
    DEFAULTS,
    DropOldestQueue,
    LoggerSettings,
    PairRecorder,
    RecorderError,
    make_synchronizer,
)
from usv_docking.dataset.store import DatasetError
from usv_docking.dataset.summary import HINTS, dominant_reason, pair_summary
from usv_docking.dock_memory import DockMemoryError
from usv_docking.nodes.common import ConfigError, run_node

#: The worker wakes at least this often [s] to call the writer's poll (the 1 s fsync promise).
POLL_PERIOD = 0.2
#: How long a service waits for the worker [s].
COMMAND_TIMEOUT = 10.0
#: Default of ``~summary_interval`` [s, wall]: how often what happened to the pairs is logged, in one line.
SUMMARY_INTERVAL = 30.0


class _Command:
    """A service request executed by the worker (the only thread that touches the writer)."""

    def __init__(self, name: str):
        self.name = name
        self.done = threading.Event()
        self.success = False
        self.message = ""


class DataLoggerNode:
    def __init__(self):
        values = {name: rospy.get_param("~" + name, default) for name, default in DEFAULTS.items()}
        self.settings = LoggerSettings.from_dict(values)
        s = self.settings
        topics = {"image": rospy.resolve_name("image"), "odometry": rospy.resolve_name("odom")}
        self.recorder = PairRecorder(s, topics=topics, on_event=lambda line: rospy.loginfo("data_logger: %s", line))
        try:
            os.makedirs(s.output_dir, exist_ok=True)
            if not os.access(s.output_dir, os.W_OK):
                raise ConfigError("~output_dir %s is not writable" % s.output_dir)
        except OSError as e:
            raise ConfigError("~output_dir %s cannot be created: %s" % (s.output_dir, e)) from e
        if s.resume:
            try:
                path = self.recorder.resume_latest()
            except (DatasetError, OSError) as e:
                raise RecorderError("~resume: %s" % e) from e
            if path is None:
                rospy.loginfo("data_logger: ~resume: no scene in %s yet, starting a new one", s.output_dir)
        # Before the worker thread exists; from then on only the worker touches the recorder's writer.
        if s.autostart:
            self.recorder.start()
        else:
            self.recorder.stop()
        self.queue = DropOldestQueue(s.queue_size)
        self._commands = []
        self._commands_lock = threading.Lock()
        self._stopping = threading.Event()
        self._snapshot = self._make_snapshot()
        self._last_pair_wall = None
        self._said = set()  # broken-input reasons already warned about
        self._summary_interval = float(rospy.get_param("~summary_interval", SUMMARY_INTERVAL))
        self._summary_at = self._summary_from = time.monotonic()
        self._summary_counts = {}

        self.updater = Updater()
        self.updater.setHardwareID("none")
        self.updater.add("pairs", self._diagnose)
        # Diagnostics keep publishing even when no messages arrive.
        self._diag_timer = rospy.Timer(rospy.Duration(0.25), lambda _e: self.updater.update(), reset=True)

        self.worker = threading.Thread(target=self._run_worker, name="data_logger_worker", daemon=True)
        self.worker.start()
        rospy.on_shutdown(self._shutdown)

        rospy.Service("~mark_dock", Trigger, lambda _r: self._submit("mark_dock"))
        rospy.Service("~start", Trigger, lambda _r: self._submit("start"))
        rospy.Service("~stop", Trigger, lambda _r: self._submit("stop"))

        # rospy's default buff_size (64 KB) is ten times smaller than one 848x800 image: without a
        # larger one the image subscriber lags. queue_size None: rospy must never drop silently;
        # the only bounded queue is ours, whose drops are counted.
        image_sub = message_filters.Subscriber("image", Image, buff_size=2**24, tcp_nodelay=True)
        odom_sub = message_filters.Subscriber("odom", Odometry, buff_size=2**20, tcp_nodelay=True)
        # Registered before the synchronizer, so they run first for every message.
        image_sub.registerCallback(self._on_image_in)
        odom_sub.registerCallback(self._on_odom_in)
        self.sync = make_synchronizer(image_sub, odom_sub, s.pairing, self._on_pair)
        self._subs = (image_sub, odom_sub)
        rospy.loginfo(
            "data_logger: %s -> %s, slop %.4f s, sync queue %d, dock source %s%s",
            topics["image"],
            s.output_dir,
            s.pairing.slop,
            s.pairing.queue_size,
            s.dock_source,
            ", recording" if s.autostart else ", waiting for ~start",
        )

    # -- subscriber threads: count, enqueue, nothing else ------------------------

    def _on_image_in(self, _msg):
        self.recorder.count("images_in")

    def _on_odom_in(self, msg):
        self.recorder.count("odometry_in")
        self.recorder.observe_odometry(msg)  # the dock memory (first_odometry, mark_dock)

    def _on_pair(self, image_msg, odom_msg):
        if self.queue.put((image_msg, odom_msg)):
            self.recorder.count("queue_drops")
            if self.queue.dropped == 1:  # said once; the summary counts the rest
                rospy.logwarn("data_logger: worker queue full (%d pairs): dropping the oldest pairs, counted in the "
                              "summary every %.0f s: %s" % (self.queue.maxsize, self._summary_interval,
                                                            HINTS["queue_drops"]))

    # -- services ----------------------------------------------------------------

    def _submit(self, name):
        cmd = _Command(name)
        with self._commands_lock:
            self._commands.append(cmd)
        self.queue.wake()
        if not cmd.done.wait(COMMAND_TIMEOUT):
            return TriggerResponse(success=False, message="%s: the worker did not answer in %.0f s" % (name, COMMAND_TIMEOUT))
        return TriggerResponse(success=cmd.success, message=cmd.message)

    def _run_command(self, cmd):
        r = self.recorder
        if self._stopping.is_set():
            return False, "the node is shutting down"
        if cmd.name == "mark_dock":
            try:
                d = r.mark()
            except DockMemoryError as e:
                return False, str(e)
            where = r.scene_path if r.writer is not None else "(the scene starts with ~start)"
            return True, "dock marked at x=%.3f y=%.3f yaw=%.3f; new scene %s" % (d.x, d.y, d.yaw, where)
        if cmd.name == "start":
            r.start()
            if r.writer is None:
                return True, "recording; no dock pose yet (dock source %s)" % self.settings.dock_source
            return True, "recording into %s (%d rows)" % (r.scene_path, r.rows)
        if cmd.name == "stop":
            path = r.scene_path
            r.stop()
            return True, "stopped; %s closed with %d rows" % (path, r.rows) if path else "stopped"
        return False, "unknown command %r" % cmd.name

    # -- worker ---------------------------------------------------------------

    def _run_worker(self):
        try:
            while True:
                self._run_commands()
                if self._stopping.is_set():
                    # Drain what was already paired, then close: a clean shutdown loses nothing.
                    while True:
                        item = self.queue.get(0.0)
                        if item is None:
                            break
                        self._process(item)
                    break
                item = self.queue.get(POLL_PERIOD)
                if item is not None:
                    self._process(item)
                self.recorder.poll(time.monotonic())
                self._snapshot = self._make_snapshot()
        finally:
            if not self._stopping.is_set():
                # Only a bug gets here (every expected error is counted): stop rather than run on without writing.
                rospy.logfatal("data_logger: the worker thread died; shutting down")
                rospy.signal_shutdown("data_logger worker died")
            try:
                self.recorder.close()
            except (DatasetError, OSError) as e:
                rospy.logerr("data_logger: closing the scene failed: %s", e)
            self._snapshot = self._make_snapshot()
            self._run_commands()  # answer anyone still waiting

    def _run_commands(self):
        with self._commands_lock:
            cmds, self._commands = self._commands, []
        if cmds:
            # Pairs queued before the request were captured before it: they belong to the scene
            # (and the recording state) the request ends, so finish them first (at most queue_size).
            for _ in range(len(self.queue)):
                item = self.queue.get(0.0)
                if item is None:
                    break
                self._process(item)
        for cmd in cmds:
            try:
                cmd.success, cmd.message = self._run_command(cmd)
            except (DatasetError, OSError, RecorderError) as e:
                cmd.success, cmd.message = False, "%s failed: %s" % (cmd.name, e)
            rospy.loginfo("data_logger: %s: %s", cmd.name, cmd.message)
            cmd.done.set()

    def _process(self, item):
        image_msg, odom_msg = item
        r = self.recorder
        errors = r.totals().get("write_errors", 0)
        result = r.handle_pair(image_msg, odom_msg, time.monotonic())
        self._last_pair_wall = time.monotonic()
        if result is None:
            return
        if result.reason is not None:
            # Broken input is said once per reason; normal filtering only in the summary.
            if result.reason in BAD_INPUT_REASONS and result.reason not in self._said:
                self._said.add(result.reason)
                rospy.logwarn("data_logger: dropped a pair: %s: %s (further ones counted in the summary)"
                              % (result.reason, HINTS.get(result.reason, "")))
        elif r.totals().get("write_errors", 0) > errors:
            rospy.logerr_throttle(5.0, "data_logger: could not write a pair: %s" % r.last_error)
        self._maybe_summarise()

    def _maybe_summarise(self, force=False):
        """Every ``~summary_interval``: one line of what happened to the pairs since the last one (worker thread)."""
        now = time.monotonic()
        if not force and now - self._summary_at < self._summary_interval:
            return
        totals = self.recorder.totals()
        since = self._summary_counts
        self._summary_at, self._summary_counts = now, totals
        if totals.get("received", 0) + totals.get("queue_drops", 0) == \
                since.get("received", 0) + since.get("queue_drops", 0):
            return
        line = pair_summary(totals, since)
        dom = dominant_reason({k: v - since.get(k, 0) for k, v in totals.items()})
        log = rospy.logwarn if dom and dom[0] in BAD_INPUT_REASONS + ("queue_drops",) else rospy.loginfo
        log("data_logger: last %.0f s: %s", now - self._summary_from, line)
        self._summary_from = now

    def _make_snapshot(self):
        r = self.recorder
        return {
            "counts": r.totals(),
            "rows": r.rows,
            "scene": r.scene_path or "",
            "recording": r.recording,
            "dock_known": r.scene_dock is not None,
            "queue": len(self.queue) if hasattr(self, "queue") else 0,
            "last_error": r.last_error,
        }

    # -- diagnostics (timer thread: reads the worker's snapshot only) ----------------

    def _diagnose(self, stat):
        snap = self._snapshot
        counts = snap["counts"]
        if counts.get("write_errors", 0):
            stat.summary(DiagnosticStatus.ERROR, "write errors: %s" % snap["last_error"])
        elif not snap["recording"]:
            stat.summary(DiagnosticStatus.OK, "stopped")
        elif not snap["dock_known"]:
            stat.summary(DiagnosticStatus.WARN, "no dock pose yet (dock source %s)" % self.settings.dock_source)
        elif counts.get("queue_drops", 0):
            stat.summary(DiagnosticStatus.WARN, "recording; %d pairs dropped (worker too slow)" % counts["queue_drops"])
        elif self._last_pair_wall is None or time.monotonic() - self._last_pair_wall > 2.0:
            stat.summary(DiagnosticStatus.WARN, "recording; no pairs in the last 2 s")
        else:
            stat.summary(DiagnosticStatus.OK, "recording")
        stat.add("scene", snap["scene"])
        stat.add("rows", str(snap["rows"]))
        stat.add("recording", str(snap["recording"]))
        stat.add("queue", str(snap["queue"]))
        for k, v in counts.items():
            stat.add(k, str(v))
        return stat

    def _shutdown(self):
        self._stopping.set()
        self.queue.wake()
        self.worker.join(timeout=15.0)
        snap = self._snapshot
        rospy.loginfo("data_logger: closed; %d rows in %s; in all %s", snap["rows"], snap["scene"] or "-",
                      pair_summary(snap["counts"]))


def _build():
    try:
        return DataLoggerNode()
    except RecorderError:
        raise
    except (DatasetError, OSError) as e:  # e.g. an unreadable output folder at start-up
        raise ConfigError(str(e)) from e


def main():
    run_node("data_logger", _build)
