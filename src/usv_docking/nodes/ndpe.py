"""ndpe_node: the Neural Dock Pose Estimator on the live fisheye stream.

The image callback only puts the newest frame into a one-slot mailbox (an
older unprocessed frame is dropped and counted: latency never queues up). A
worker thread runs the model (:class:`usv_docking.ndpe.infer.Estimator`),
looks up W_T_B at the image's stamp through tf2, and publishes
W_T_D^ = W_T_B(stamp) * dT^ — the paper's rollout, every frame.

Subscribes
    ``image`` (sensor_msgs/Image; remap to ``/camera/fisheye1/image_raw``),
    queue 1, ``buff_size`` 2**24 (one 848x800 image is ten times rospy's default);
    ``camera_info`` (sensor_msgs/CameraInfo; remap to ``/camera/fisheye1/camera_info``):
    a keypoint model uses the camera's own calibration from it. A camera_info
    that disagrees with the calibration the model was trained around stops the
    estimates (error on /diagnostics) until a usable one arrives.
tf2
    ``~world_frame`` → ``~base_frame`` at the image stamp.
Publishes
    ``~estimate`` (usv_docking/DockPoseEstimate, stamp = image stamp),
    ``~dock_pose`` (geometry_msgs/PoseStamped, for rviz), ``/diagnostics``
    (rate, latency, dropped and bad frames);
    ``~overlay`` (sensor_msgs/Image, bgr8, :mod:`usv_docking.viz.overlay`): only
    while someone subscribes, at most ``~overlay_rate``: the frame at
    ``~overlay_scale`` with the dock model projected through the camera's own
    camera_info at this frame's estimate (cyan) and at pbvs_node's filtered
    belief (orange, from ``pbvs/dock``, subscribed only while the overlay is),
    and the keypoints the estimator detected.
Parameters
    ``~model`` (path to the checkpoint; required), ``~device`` (cpu | cuda |
    auto, cpu), ``~precision`` (auto | fp32 | bf16 | int8, auto: int8 for a
    checkpoint ``ndpe_quantize`` calibrated, its head too unless it was
    calibrated with ``--head fp32``, bf16 where the CPU has it
    natively, else fp32), ``~mc_samples`` (int, -1 = the checkpoint's; 0 = no
    uncertainty), ``~threads`` (int, 0 = torch's default), ``~tf_timeout``
    (s, 0.1), ``~track`` (true: a keypoint estimator looks around its previous
    answer, :meth:`~usv_docking.ndpe.keypoint_estimator.KeypointEstimator.tracked`),
    ``~track_max_gap`` (s, 0.5: only for a frame at most this much newer), ``~world_frame``, ``~base_frame`` (frames.yaml),
    ``~overlay_rate`` (Hz, 10), ``~overlay_scale`` (0.5). The checkpoint
    says what architecture and preprocessing it is.
"""

from __future__ import annotations

import collections
import math
import threading
import time

import numpy as np
import rospy
import tf2_ros
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_updater import Updater
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CameraInfo, Image

from usv_docking.dataset.labels import LabelError, image_from_msg
from usv_docking.dock_model import load_dock_model
from usv_docking.fisheye import T265_CALIBRATION, FisheyeCamera
from usv_docking.geometry import (
    GeometryError,
    Pose2D,
    pose2d_from_pose_msg,
    quaternion_from_yaw,
    transform3d_from_pose_msg,
)
from usv_docking.msg import DockPoseEstimate
from usv_docking.ndpe.estimators import load_estimator
from usv_docking.ndpe.preprocess import NdpeError, PreprocessError
from usv_docking.nodes.common import TF_ERRORS, ConfigError, guarded, param, run_node
from usv_docking.startup import NDPE_ENCODINGS, SilenceWatch, encoding_hint, model_file_hint, silent_topic_hint
from usv_docking.viz.overlay import draw_overlay


def image_array(msg) -> np.ndarray:
    """The message's pixels as (H, W) uint8, with the data logger's own reader (the T265 sends mono8)."""
    if msg.encoding not in NDPE_ENCODINGS:
        raise PreprocessError("unsupported image encoding %r (the NDPE wants mono8)" % msg.encoding)
    try:
        return image_from_msg(msg)
    except LabelError as e:
        raise PreprocessError(str(e)) from e


class NdpeNode:
    def __init__(self):
        path = param("model", None, str)
        mc = param("mc_samples", -1, int)
        threads = param("threads", 0, int)
        try:
            self.est = load_estimator(path, device=param("device", "cpu", str), mc_samples=None if mc < 0 else mc,
                                      precision=param("precision", "auto", str),
                                      num_threads=threads if threads > 0 else None)
        except NdpeError as e:
            hint = model_file_hint(path)
            raise ConfigError("cannot use model %s: %s%s" % (path, e, ". " + hint if hint else "")) from e
        self.world_frame = param("world_frame", "camera_odom_frame", str)
        self.base_frame = param("base_frame", "base_link", str)
        self.tf_timeout = rospy.Duration(param("tf_timeout", 0.1, float))
        self.tf_buffer = tf2_ros.Buffer(cache_time=rospy.Duration(10.0))
        self.tf_listener = tf2_ros.TransformListener(self.tf_buffer)
        self.cond = threading.Condition()
        self.slot = None
        self.camera_key = None  # the last camera_info's (K, D, size)
        self.camera_error = None  # why the last camera_info was refused (no estimates meanwhile)
        self.counts = collections.Counter()
        self.image_watch = SilenceWatch(param("startup_timeout", 10.0, float), time.monotonic())
        self.bad_encodings = set()  # each said once
        self.latency = collections.deque(maxlen=200)
        self.predict_s = collections.deque(maxlen=200)  # wall time of each frame's predict [s]
        self.done = collections.deque(maxlen=200)  # wall times of published estimates
        self.pub = rospy.Publisher("~estimate", DockPoseEstimate, queue_size=5)
        self.pose_pub = rospy.Publisher("~dock_pose", PoseStamped, queue_size=5)
        self.overlay_pub = rospy.Publisher("~overlay", Image, queue_size=1)
        self.overlay_period = 1.0 / max(0.1, param("overlay_rate", 10.0, float))
        self.overlay_scale = min(1.0, max(0.05, param("overlay_scale", 0.5, float)))
        self.overlay_next = 0.0
        self.overlay_camera = None  # (camera_info key, FisheyeCamera)
        self.overlay_mount = None  # base_T_optical from tf
        self.overlay_dock = getattr(self.est, "dock", None) or load_dock_model()
        self.info_msg = None
        self.track_max_gap = param("track_max_gap", 0.5, float)
        if hasattr(self.est, "track"):
            self.est.track = param("track", True, bool)
        self.last_stamp = None  # the previous frame's stamp [s]
        self.belief_sub = None  # pbvs/dock, subscribed while ~overlay is
        self.belief = None
        self.diag = Updater()
        self.diag.setHardwareID("ndpe:%s" % self.est.model_id)
        self.diag.add("ndpe", self.diagnose)
        rospy.Timer(rospy.Duration(1.0), lambda _e: self.diag.update(), reset=True)
        self.draw = guarded("ndpe", self.overlay)  # an overlay bug never stops the estimates
        self.worker = threading.Thread(target=self.work, name="ndpe_worker", daemon=True)
        self.worker.start()
        rospy.Subscriber("image", Image, self.on_image, queue_size=1, buff_size=2 ** 24)
        rospy.Subscriber("camera_info", CameraInfo, self.on_camera_info, queue_size=1)  # the overlay's, too
        rospy.loginfo("ndpe: model %s (%s) on %s, %s (head %s)", self.est.model_id, self.est.arch,
                      param("device", "cpu", str), self.est.precision, self.est.head_precision)

    def on_camera_info(self, msg):
        self.info_msg = msg
        key = (tuple(msg.K), tuple(msg.D), msg.width, msg.height, msg.distortion_model)
        if key == self.camera_key or not hasattr(self.est, "set_camera_info"):
            return
        with self.cond:  # the worker reads the camera between frames
            self.camera_key = key
            try:
                self.est.set_camera_info(msg)
                self.camera_error = None
                rospy.loginfo("ndpe: using the camera's calibration fx %.1f fy %.1f cx %.1f cy %.1f D %s",
                              msg.K[0], msg.K[4], msg.K[2], msg.K[5], list(msg.D))
            except NdpeError as e:
                self.camera_error = str(e)
                rospy.logerr("ndpe: %s; no estimates until a usable camera_info arrives" % e)

    def on_image(self, msg):
        with self.cond:
            self.image_watch.heard(time.monotonic())
            if self.slot is not None:
                self.counts["dropped"] += 1  # the worker is busy: keep only the newest frame
            self.slot = msg
            self.cond.notify()

    def work(self):
        while not rospy.is_shutdown():
            with self.cond:
                while self.slot is None and not rospy.is_shutdown():
                    self.cond.wait(0.5)
                    self.report_images()
                msg, self.slot = self.slot, None
            if msg is not None:
                seen = None
                try:
                    seen = self.process(msg)
                except Exception as e:  # noqa: BLE001 - the worker must outlive any bug on one frame: no estimate from it
                    self.counts["errors"] += 1
                    rospy.logerr_throttle(5.0, "ndpe: frame failed (%d so far), no estimate: %s: %s"
                                          % (self.counts["errors"], type(e).__name__, e))
                self.draw(msg, seen)

    def report_images(self):
        """Once: no image for ``~startup_timeout`` s (the T265 silent); once: images again. Under self.cond."""
        what = self.image_watch.check(time.monotonic())
        if what == "silent":
            rospy.logerr("ndpe: %s", silent_topic_hint(rospy.resolve_name("image"), self.image_watch.timeout,
                                                        "image"))
        elif what == "back":
            rospy.loginfo("ndpe: images arriving on %s", rospy.resolve_name("image"))

    def overlay(self, msg, seen):
        """``~overlay`` for this frame, only while someone subscribes (the belief's subscription only then)."""
        if self.overlay_pub.get_num_connections() == 0:
            if self.belief_sub is not None:
                self.belief_sub.unregister()
                self.belief_sub, self.belief = None, None
            return
        if self.belief_sub is None:
            self.belief_sub = rospy.Subscriber("pbvs/dock", PoseStamped, guarded("ndpe", self.on_belief), queue_size=1)
        now = time.monotonic()
        if seen is None or now < self.overlay_next:
            return
        self.overlay_next = now + self.overlay_period
        img, rel = seen
        camera = self.camera_for_overlay()
        if camera is None or (camera.width, camera.height) != (img.shape[1], img.shape[0]):
            rospy.logwarn_throttle(10.0, "ndpe: no camera_info matching the %dx%d frames: no overlay"
                                   % (img.shape[1], img.shape[0]))
            return
        mount = self.mount_for_overlay(msg.header.frame_id)
        if mount is None:
            return
        belief = None
        if self.belief is not None:
            for when in (msg.header.stamp, rospy.Time(0)):  # at the frame's stamp, else the latest
                try:
                    tf = self.tf_buffer.lookup_transform(self.world_frame, self.base_frame, when, rospy.Duration(0.0))
                    belief = transform3d_from_pose_msg(tf.transform).to_pose2d().inverse().compose(self.belief)
                    break
                except TF_ERRORS:
                    continue
        det = getattr(self.est, "last_detections", None)
        thr = float(getattr(self.est, "pnp", {}).get("score_threshold", 0.5))
        lines = ["estimate %.2f m %+.0f deg (cyan)" % (math.hypot(rel.x, rel.y), math.degrees(rel.yaw))
                 if rel is not None else "no estimate on this frame",
                 "filtered belief (orange)" if belief is not None else "no filtered belief"]
        if det is not None:
            lines.append("keypoints %d of %d above %.2f (green)" % (int((det[1] >= thr).sum()), len(det[1]), thr))
        out = draw_overlay(img, camera, mount, self.overlay_dock, estimate=rel, belief=belief,
                           keypoints=None if det is None else det[0], scores=None if det is None else det[1],
                           threshold=thr, scale=self.overlay_scale, lines=lines)
        m = Image()
        m.header = msg.header
        m.height, m.width = out.shape[:2]
        m.encoding = "bgr8"
        m.step = 3 * m.width
        m.data = out.tobytes()
        self.overlay_pub.publish(m)

    def on_belief(self, msg):
        self.belief = pose2d_from_pose_msg(msg.pose)

    def camera_for_overlay(self):
        """The camera of the latest camera_info (the estimator's own model of it when it has none)."""
        info = self.info_msg
        if info is None:
            return getattr(self.est, "camera", None)
        key = (tuple(info.K), tuple(info.D), info.width, info.height, info.distortion_model)
        if self.overlay_camera is None or self.overlay_camera[0] != key:
            trained = getattr(self.est, "trained_camera", None)
            fov = 2 * trained.theta_max if trained is not None else math.radians(T265_CALIBRATION["fov_deg"])
            try:
                self.overlay_camera = (key, FisheyeCamera.from_camera_info(info, fov=fov))
            except ValueError as e:
                rospy.logwarn_throttle(10.0, "ndpe: camera_info unusable for the overlay: %s" % e)
                self.overlay_camera = (key, None)
        return self.overlay_camera[1]

    def mount_for_overlay(self, optical_frame):
        """base_T_optical from tf (the camera's own mount; static, looked up once)."""
        if self.overlay_mount is None:
            try:
                tf = self.tf_buffer.lookup_transform(self.base_frame, optical_frame, rospy.Time(0), rospy.Duration(0.0))
                self.overlay_mount = transform3d_from_pose_msg(tf.transform)
            except TF_ERRORS as e:
                fallback = getattr(self.est, "base_T_optical", None)
                if fallback is None:
                    rospy.logwarn_throttle(10.0, "ndpe: no %s in %s for the overlay: %s"
                                           % (optical_frame, self.base_frame, e))
                return fallback
        return self.overlay_mount

    def process(self, msg):
        """One frame: publish its estimate; (the frame, B_T_D^ or None) for the overlay, None if unread."""
        self.counts["frames"] += 1
        if self.camera_error is not None:
            self.counts["camera_refused"] += 1
            return None
        if msg.encoding not in NDPE_ENCODINGS:
            self.counts["bad_frames"] += 1
            if msg.encoding not in self.bad_encodings:
                self.bad_encodings.add(msg.encoding)
                rospy.logerr("ndpe: %s", encoding_hint(rospy.resolve_name("image"), msg.encoding))
            return None
        stamp = msg.header.stamp.to_sec()
        if self.last_stamp is not None and not 0.0 <= stamp - self.last_stamp <= self.track_max_gap \
                and hasattr(self.est, "reset_track"):
            self.est.reset_track()  # a gap or a jump back: the previous answer says nothing about this frame
        self.last_stamp = stamp
        try:
            img = image_array(msg)
            t0 = time.perf_counter()
            e = self.est.predict(img, encoding=msg.encoding)
            self.predict_s.append(time.perf_counter() - t0)
            if e is not None and "look" in e[4]:
                self.counts["look_" + e[4]["look"]] += 1
            if e is None:  # the dock is not seen well enough: no estimate, nothing to warn about
                self.counts["not_visible"] += 1
                return img, None
            x, y, yaw, cov, _info = e
            rel = Pose2D.make(x, y, yaw)
        except (PreprocessError, GeometryError) as e:
            self.counts["bad_frames"] += 1
            rospy.logwarn_throttle(2.0, "ndpe: skipped a frame (%d so far): %s" % (self.counts["bad_frames"], e))
            return None
        try:
            tf = self.tf_buffer.lookup_transform(self.world_frame, self.base_frame, msg.header.stamp, self.tf_timeout)
            world_T_base = transform3d_from_pose_msg(tf.transform).to_pose2d()
        except TF_ERRORS as e:
            self.counts["no_pose"] += 1
            rospy.logwarn_throttle(2.0, "ndpe: no %s pose at the image stamp: %s" % (self.base_frame, e))
            return img, rel
        except GeometryError as e:
            self.counts["no_pose"] += 1
            rospy.logwarn_throttle(2.0, "ndpe: bad boat pose: %s" % e)
            return img, rel
        world = world_T_base.compose(rel)
        out = DockPoseEstimate()
        out.header.stamp = msg.header.stamp
        out.header.frame_id = self.world_frame
        out.base_frame = self.base_frame
        out.relative.x, out.relative.y, out.relative.theta = rel
        out.world.x, out.world.y, out.world.theta = world
        out.covariance = [float(v) for v in np.asarray(cov, dtype=float).reshape(9)]
        out.latency = max(0.0, (rospy.Time.now() - msg.header.stamp).to_sec())
        out.model_id = self.est.model_id
        self.pub.publish(out)
        p = PoseStamped()
        p.header = out.header
        p.pose.position.x, p.pose.position.y = world.x, world.y
        o = p.pose.orientation
        o.x, o.y, o.z, o.w = quaternion_from_yaw(world.yaw)
        self.pose_pub.publish(p)
        self.counts["estimates"] += 1
        self.latency.append(out.latency)
        self.done.append(time.monotonic())
        return img, rel

    def diagnose(self, stat):
        c = self.counts
        if len(self.done) >= 2 and time.monotonic() - self.done[-1] < 2.0:
            hz = (len(self.done) - 1) / max(1e-6, self.done[-1] - self.done[0])
            stat.summary(DiagnosticStatus.OK, "%.1f Hz" % hz)
            stat.add("rate [Hz]", "%.2f" % hz)
        else:
            stat.summary(DiagnosticStatus.WARN, "no estimates in the last 2 s")
        if self.latency:
            lat = np.asarray(self.latency)
            stat.add("latency p50 [s]", "%.3f" % np.percentile(lat, 50))
            stat.add("latency p99 [s]", "%.3f" % np.percentile(lat, 99))
        if self.predict_s:
            stat.add("predict p50 [ms]", "%.1f" % (1e3 * np.percentile(np.asarray(self.predict_s), 50)))
        if self.camera_error is not None:
            stat.summary(DiagnosticStatus.ERROR, "camera_info refused: %s" % self.camera_error)
        for k in ("frames", "estimates", "dropped", "bad_frames", "no_pose", "not_visible", "camera_refused", "errors"):
            stat.add(k, str(c[k]))
        for k in sorted(c):
            if k.startswith("look_"):
                stat.add("answers from the %s look" % k[5:].replace("_", " "), str(c[k]))
        stat.add("model", self.est.model_id)
        stat.add("precision", self.est.precision)
        stat.add("head precision", self.est.head_precision)
        return stat


def main():
    run_node("ndpe", NdpeNode)
