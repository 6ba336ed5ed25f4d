"""sim_node: the simulated water world, speaking exactly the T265's topics.

One loop, on simulated time: integrate the boat at ``~physics_rate`` (200 Hz)
with the thruster PWM last received, publish ``/clock``, the VIO odometry at
200 Hz with its tf, and the fisheye image at 30 Hz. It paces itself to
``~realtime_factor``; on a busy machine it simply runs slower, and since the
stack runs on ``/use_sim_time`` nothing else changes.

Publishes (relative names: a namespace keeps boats apart)
    ``/clock`` (rosgraph_msgs/Clock);
    ``camera/fisheye1/image_raw`` (sensor_msgs/Image, mono8, 848x800, frame
    ``camera_fisheye1_optical_frame``), ``camera/fisheye1/camera_info``
    (``equidistant``, the intrinsics used to render);
    ``camera/odom/sample`` (nav_msgs/Odometry, ``camera_odom_frame`` ->
    ``camera_pose_frame``, twist in the child frame, realsense-ros covariance)
    and its tf; static tf ``camera_pose_frame`` -> ``base_link`` ->
    ``camera_fisheye1_optical_frame`` from the simulated mount;
    ground truth, never used by the stack: ``sim/ground_truth/odom`` (base_link
    in ``sim_world``), ``sim/ground_truth/dock`` (geometry_msgs/PoseStamped),
    ``sim/contact`` (usv_docking/ContactEvent).
Subscribes
    ``thrust`` (usv_docking/ThrustCommand): PWM setpoints [µs], as the STM32
    applies them (remap to ``stm32_sim/applied``) or straight from a
    controller; older than ``~thrust_timeout`` (sim time) means neutral.
Parameters
    ``~boat_config``, ``~world_config`` (paths; the package's
    config/sim_boat.yaml and config/sim_world.yaml by default), ``~seed``
    (int, 0: scene look, dock pose, wind gusts, VIO noise), ``~start_pose``
    ([x m, y m, yaw rad] of base_link in sim_world, [0, 0, 0]), or
    ``~start_dock_relative`` ([x m, y m, yaw rad]: start where the dock is
    seen at this pose from base_link, the label dT; overrides start_pose),
    ``~realtime_factor`` (1.0; 0 = as fast as possible), ``~physics_rate``
    (Hz, 200), ``~camera`` (bool, true), ``~thrust_timeout`` (s, 0.5),
    ``~ground_truth_rate`` (Hz, 50), ``~wind_speed`` (m/s, the YAML's mean when
    unset or negative; gusts scale with it), ``~current_speed`` (m/s, the YAML's
    when negative, -1) flowing toward ``~current_direction`` (rad in sim_world, 0),
    ``~plant_variation`` (a mapping of
    :class:`usv_docking.sim.variation.PlantVariation` fields, e.g.
    ``{mass_scale: 1.2, thrust_expo: 0.6}``; empty: the shipped boat; the boat
    the run really has is written back as ``~conditions``, with its wind and
    current), ``~frame_prefix`` (str, ""; prepended to
    every frame id, for several boats on one master), ``~publish_clock`` (bool,
    true; false: a second boat's simulator on the same master follows the
    ``/clock`` the first one publishes instead of pacing itself),
    ``~camera_rate`` (Hz, -1 = sim_boat.yaml's 30), ``~camera_replay`` (int,
    0; N > 0: render the first N frames, then publish those again in a loop
    instead of rendering, so that a consumer of the image stream, bench-ndpe's
    ndpe_node, is measured without the renderer on the same cores; the images
    then no longer follow the boat).
Services
    ``~new_scene`` (std_srvs/Trigger): replace the world with the next seeded
    scene (seed + 1, + 2, ...: another dock, shoreline and look) with the
    boat docked in it, as if the T265 had been restarted at the new dock (its
    odometry starts again at the origin); simulated time runs on. The data
    collector (``collect_cycler``) uses it for scene after scene in one launch.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from typing import Optional

import rospy
import tf2_ros
from geometry_msgs.msg import PoseStamped, TransformStamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger, TriggerResponse

from usv_docking.dock_memory import pose_from_param
from usv_docking.geometry import Transform3D
from usv_docking.msg import ContactEvent, ThrustCommand
from usv_docking.nodes.common import ConfigError, param, run_node
from usv_docking.sim.conditions import with_current, with_wind
from usv_docking.sim.config import SimConfigError, load_boat_config, load_world_config
from usv_docking.sim.simulation import Simulation
from usv_docking.sim.variation import PlantVariation
from usv_docking.sim.world import Scene

NEUTRAL = 1500.0


def stamp(t: float) -> rospy.Time:
    return rospy.Time.from_sec(t)


def transform_msg(parent: str, child: str, tf: Transform3D, t: rospy.Time) -> TransformStamped:
    m = TransformStamped()
    m.header.stamp = t
    m.header.frame_id = parent
    m.child_frame_id = child
    m.transform.translation.x, m.transform.translation.y, m.transform.translation.z = (float(v) for v in tf.t)
    q = tf.quaternion()
    m.transform.rotation.x, m.transform.rotation.y, m.transform.rotation.z, m.transform.rotation.w = q
    return m


def odometry_msg(sample, odom_frame: str, pose_frame: str) -> Odometry:
    """nav_msgs/Odometry of one VIO sample, as realsense-ros publishes it."""
    m = Odometry()
    m.header.stamp = stamp(sample.time)
    m.header.frame_id = odom_frame
    m.child_frame_id = pose_frame
    p, q = m.pose.pose.position, m.pose.pose.orientation
    p.x, p.y, p.z = sample.position
    q.x, q.y, q.z, q.w = sample.orientation
    m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z = sample.linear_velocity
    m.twist.twist.angular.x, m.twist.twist.angular.y, m.twist.twist.angular.z = sample.angular_velocity
    m.pose.covariance = list(sample.pose_covariance)
    m.twist.covariance = list(sample.twist_covariance)
    return m


def odometry_tf(m: Odometry, sample):
    """The odometry's tf, or None during a NaN burst (tf2 rejects NaN; the topic still shows it)."""
    if not sample.is_finite():
        return None
    tf = TransformStamped()
    tf.header = m.header
    tf.child_frame_id = m.child_frame_id
    tf.transform.translation.x, tf.transform.translation.y, tf.transform.translation.z = sample.position
    r = tf.transform.rotation
    r.x, r.y, r.z, r.w = sample.orientation
    return tf


def image_msg(img, frame: str, t: rospy.Time) -> Image:
    """sensor_msgs/Image, mono8, of a (H, W) uint8 array."""
    m = Image()
    m.header.stamp = t
    m.header.frame_id = frame
    m.height, m.width = img.shape
    m.encoding = "mono8"
    m.is_bigendian = 0
    m.step = m.width
    m.data = img.tobytes()
    return m


def current_from_params(world, speed: float, to_direction: float):
    """``world`` with ``~current_speed`` [m/s] toward ``~current_direction`` [rad]; a negative speed keeps the file's."""
    if not (math.isfinite(speed) and math.isfinite(to_direction)):
        raise ConfigError("~current_speed and ~current_direction must be finite (m/s, negative: the world file's; "
                          "rad, the direction it flows toward), got %r and %r" % (speed, to_direction))
    return with_current(world, speed, to_direction) if speed >= 0.0 else world


def plant_variation_from_param(value) -> Optional[PlantVariation]:
    """``~plant_variation``: a mapping of :class:`PlantVariation` fields, or None for an empty one (the shipped boat)."""
    fields = ", ".join(f.name for f in dataclasses.fields(PlantVariation))
    if value in ({}, "", None):
        return None
    if not isinstance(value, dict):
        raise ConfigError("~plant_variation must be a mapping of %s (empty: the shipped boat), got %r" % (fields, value))
    unknown = sorted(set(value) - {f.name for f in dataclasses.fields(PlantVariation)})
    if unknown:
        raise ConfigError("~plant_variation: unknown field(s) %s (known: %s)" % (", ".join(map(str, unknown)), fields))
    try:
        return PlantVariation(**value)
    except SimConfigError as e:
        raise ConfigError("~plant_variation: %s" % e) from e


def conditions_record(boat, world, variation: Optional[PlantVariation]) -> dict:
    """The water and the boat a run has (``~conditions``): wind, current, the varied plant's values."""
    h, t = boat.hull, boat.thrusters
    return {"wind_speed": float(world.wind.mean_speed), "current_speed": float(world.current.speed),
            "current_direction": float(world.current.to_direction), "mass": float(h.mass),
            "yaw_inertia": float(h.yaw_inertia), "damping_yaw_linear": float(h.damping_yaw_linear),
            "thrust_expo": float(t.thrust_expo), "reverse_ratio": float(t.reverse_ratio),
            "thruster_time_constant": float(t.time_constant),
            "variation": {k: v for k, v in variation.as_dict().items() if v is not None} if variation else {}}


class SimNode:
    def __init__(self):
        seed = param("seed", 0, int)
        start = pose_from_param(param("start_pose", [0.0, 0.0, 0.0]), "start_pose")
        self.rtf = param("realtime_factor", 1.0, float)
        rate = param("physics_rate", 200.0, float)
        if not (self.rtf >= 0.0 and math.isfinite(self.rtf)):
            raise ConfigError("~realtime_factor must be >= 0 (0: as fast as possible), got %r" % self.rtf)
        if not (rate > 0.0 and math.isfinite(rate)):
            raise ConfigError("~physics_rate must be > 0 Hz, got %r" % rate)
        self.dt = 1.0 / rate
        self.camera = param("camera", True, bool)
        self.publish_clock = param("publish_clock", True, bool)
        self.thrust_timeout = param("thrust_timeout", 0.5, float)
        self.gt_period = 1.0 / param("ground_truth_rate", 50.0, float)
        prefix = param("frame_prefix", "", str)
        self.f = {k: prefix + k for k in ("camera_odom_frame", "camera_pose_frame", "base_link",
                                          "camera_fisheye1_optical_frame", "sim_world")}
        boat = load_boat_config(param("boat_config", "") or None)
        world = load_world_config(param("world_config", "") or None)
        wind = param("wind_speed", -1.0, float)
        if wind >= 0.0 and math.isfinite(wind):  # a trial's wind, overriding the YAML's mean (gusts scale with it)
            world = with_wind(world, wind)
        world = current_from_params(world, param("current_speed", -1.0, float),
                                    param("current_direction", 0.0, float))
        variation = plant_variation_from_param(rospy.get_param("~plant_variation", {}))
        if variation is not None:
            try:
                boat = variation.apply(boat)
            except SimConfigError as e:  # a varied value outside sim_boat.yaml's range
                raise ConfigError("~plant_variation: %s" % e) from e
        camera_rate = param("camera_rate", -1.0, float)
        if camera_rate > 0.0 and math.isfinite(camera_rate):  # overriding sim_boat.yaml's camera.rate_hz
            boat = dataclasses.replace(boat, camera=dataclasses.replace(boat.camera, rate_hz=camera_rate))
        elif camera_rate != -1.0:
            raise ConfigError("~camera_rate must be > 0 Hz (or -1: sim_boat.yaml's), got %r" % camera_rate)
        # ~camera_replay N > 0: render the first N frames, then publish those again in a loop instead
        # of rendering (the images stop following the boat). For measuring what consumes the image
        # stream (bench-ndpe) without the renderer's CPU on the same cores: a camera driver's frame
        # costs a copy, a rendered one ~12 ms.
        self.replay = param("camera_replay", 0, int)
        if self.replay < 0:
            raise ConfigError("~camera_replay must be >= 0 frames (0: render every frame), got %r" % self.replay)
        self.replay_frames: list = []
        self.replay_next = 0
        scene = Scene.random(seed, world)
        relative = param("start_dock_relative", "")
        if relative != "":
            # W_T_B = W_T_D * (B_T_D)^-1: start where the dock is seen at `relative`.
            start = scene.dock_pose.compose(pose_from_param(relative, "start_dock_relative").inverse())
        self.boat_config, self.world_config, self.seed = boat, world, seed
        self.sim = Simulation(boat, world, scene, start_pose=start, seed=seed, render=self.camera)
        self.scene_index = 0
        self.scene_request = None  # (threading.Event, [response]) handed from the service to the loop
        self.lock = threading.Lock()
        self.pwm = (NEUTRAL, NEUTRAL)
        self.pwm_time = -math.inf
        self.bad_thrust = 0
        self.clock_pub = rospy.Publisher("/clock", Clock, queue_size=10)
        self.image_pub = rospy.Publisher("camera/fisheye1/image_raw", Image, queue_size=2)
        self.info_pub = rospy.Publisher("camera/fisheye1/camera_info", CameraInfo, queue_size=2)
        self.odom_pub = rospy.Publisher("camera/odom/sample", Odometry, queue_size=50)
        self.gt_odom_pub = rospy.Publisher("sim/ground_truth/odom", Odometry, queue_size=10)
        self.gt_dock_pub = rospy.Publisher("sim/ground_truth/dock", PoseStamped, queue_size=1, latch=True)
        self.contact_pub = rospy.Publisher("sim/contact", ContactEvent, queue_size=20)
        self.tf = tf2_ros.TransformBroadcaster()
        self.static_tf = tf2_ros.StaticTransformBroadcaster()
        rospy.Subscriber("thrust", ThrustCommand, self.on_thrust, queue_size=5)
        rospy.Service("~new_scene", Trigger, self.on_new_scene)
        self.info = self.camera_info_msg()
        # What this run's water and boat are, for the record (docking_trial keeps it): ~conditions.
        self.conditions = conditions_record(boat, world, variation)
        rospy.set_param("~conditions", self.conditions)
        rospy.loginfo("sim: seed %d, dock at %s, start %s, realtime factor %s, camera %s, wind %.2f m/s, "
                      "current %.2f m/s toward %.2f rad, plant %s",
                      seed, tuple(round(v, 2) for v in self.sim.dock_pose), tuple(start), self.rtf, self.camera,
                      world.wind.mean_speed, world.current.speed, world.current.to_direction,
                      "varied %s" % variation.as_dict() if variation is not None else "as shipped")

    def camera_info_msg(self) -> CameraInfo:
        ci = self.sim.camera_info()
        m = CameraInfo()
        m.header.frame_id = self.f["camera_fisheye1_optical_frame"]
        m.width, m.height = ci.width, ci.height
        m.distortion_model = ci.distortion_model
        m.D, m.K, m.R, m.P = list(ci.D), list(ci.K), list(ci.R), list(ci.P)
        return m

    def on_thrust(self, msg):
        left, right = msg.left_pwm, msg.right_pwm
        if not (math.isfinite(left) and math.isfinite(right)):
            self.bad_thrust += 1
            rospy.logwarn_throttle(2.0, "sim: dropped non-finite thrust command (%d so far)" % self.bad_thrust)
            return
        with self.lock:
            self.pwm = (left, right)
            self.pwm_time = self.sim.t

    def on_new_scene(self, _req):
        """Service thread: ask the loop to swap the world at a step boundary, wait for it."""
        done, box = threading.Event(), []
        with self.lock:
            if self.scene_request is not None:
                return TriggerResponse(success=False, message="a new scene is already being built")
            self.scene_request = (done, box)
        if not done.wait(30.0):
            return TriggerResponse(success=False, message="the simulator loop did not answer within 30 s")
        return box[0]

    def _swap_scene(self):
        """Loop thread: the next seeded scene, the boat docked in it, the clock running on."""
        with self.lock:
            request, self.scene_request = self.scene_request, None
        if request is None:
            return
        done, box = request
        try:
            self.scene_index += 1
            seed = self.seed + self.scene_index
            scene = Scene.random(seed, self.world_config)
            self.sim = Simulation(self.boat_config, self.world_config, scene, start_pose=scene.dock_pose,
                                  seed=seed, render=self.camera, start_time=self.sim.t)
            with self.lock:
                self.pwm, self.pwm_time = (NEUTRAL, NEUTRAL), -math.inf
            self.publish_static()
            d = self.sim.dock_pose
            msg = "scene %d (seed %d): dock at (%.2f, %.2f, %.2f), boat docked" % (
                self.scene_index, seed, d.x, d.y, d.yaw)
            rospy.loginfo("sim: new %s", msg)
            box.append(TriggerResponse(success=True, message=msg))
        except Exception as e:  # noqa: BLE001 — answer the caller rather than kill the loop
            rospy.logerr("sim: new scene failed: %s", e)
            box.append(TriggerResponse(success=False, message="new scene failed: %s" % e))
        finally:
            done.set()

    # -- publishing --------------------------------------------------------------

    def publish_static(self):
        m = self.sim.mount
        t = stamp(self.sim.t)
        self.static_tf.sendTransform([
            transform_msg(self.f["camera_pose_frame"], self.f["base_link"], m.base_T_pose.inverse(), t),
            transform_msg(self.f["base_link"], self.f["camera_fisheye1_optical_frame"], m.base_T_optical, t),
        ])
        d = self.sim.dock_pose
        dock = PoseStamped()
        dock.header.stamp = t
        dock.header.frame_id = self.f["sim_world"]
        tf = Transform3D.from_pose2d(d)
        dock.pose.position.x, dock.pose.position.y = d.x, d.y
        (dock.pose.orientation.x, dock.pose.orientation.y,
         dock.pose.orientation.z, dock.pose.orientation.w) = tf.quaternion()
        self.gt_dock_pub.publish(dock)

    def publish_odometry(self, sample):
        m = odometry_msg(sample, self.f["camera_odom_frame"], self.f["camera_pose_frame"])
        self.odom_pub.publish(m)
        tf = odometry_tf(m, sample)
        if tf is not None:
            self.tf.sendTransform(tf)

    def publish_image(self, t_img: float, img):
        self.image_pub.publish(image_msg(img, self.f["camera_fisheye1_optical_frame"], stamp(t_img)))
        self.info.header.stamp = stamp(t_img)
        self.info_pub.publish(self.info)

    def publish_ground_truth(self):
        t = stamp(self.sim.t)
        m = Odometry()
        m.header.stamp = t
        m.header.frame_id = self.f["sim_world"]
        m.child_frame_id = self.f["base_link"]
        tf = self.sim.world_T_base()
        p, q = m.pose.pose.position, m.pose.pose.orientation
        p.x, p.y, p.z = (float(v) for v in tf.t)
        q.x, q.y, q.z, q.w = tf.quaternion()
        u, v, r = self.sim.true_velocity()
        m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.angular.z = u, v, r
        self.gt_odom_pub.publish(m)

    def publish_contact(self, e):
        m = ContactEvent()
        m.header.stamp = stamp(e.time)
        m.header.frame_id = self.f["sim_world"]
        m.impact_speed = e.impact_speed
        m.point.x, m.point.y = e.point
        m.normal.x, m.normal.y = e.normal
        m.block = int(e.block)
        m.depth = e.depth
        self.contact_pub.publish(m)
        rospy.loginfo_throttle(1.0, "sim: hull contact at %.2f m/s (block %d)" % (e.impact_speed, e.block))

    # -- the loop ------------------------------------------------------------------

    def run(self):
        if self.publish_clock:
            self.clock_pub.publish(Clock(clock=stamp(self.sim.t)))
        self.publish_static()
        wall0, sim0 = time.monotonic(), self.sim.t
        next_gt = 0.0
        while not rospy.is_shutdown():
            if not self.publish_clock and self.sim.t + self.dt > rospy.get_time() + 1e-9:
                time.sleep(0.0005)  # follower: wait for the other simulator's /clock
                continue
            if self.scene_request is not None:
                self._swap_scene()
            with self.lock:
                fresh = self.sim.t - self.pwm_time <= self.thrust_timeout
                left, right = self.pwm if fresh else (NEUTRAL, NEUTRAL)
            for e in self.sim.step(left, right, self.dt):
                self.publish_contact(e)
            if self.publish_clock:
                self.clock_pub.publish(Clock(clock=stamp(self.sim.t)))
            if self.sim.odometry_due():
                sample = self.sim.sample_odometry()
                if sample is not None:  # None: a simulated USB dropout
                    self.publish_odometry(sample)
            if self.camera and self.sim.image_due():
                if self.replay and len(self.replay_frames) >= self.replay:
                    t_img, img = self.sim.take_image_slot(), self.replay_frames[self.replay_next]
                    self.replay_next = (self.replay_next + 1) % self.replay
                else:
                    t_img, img = self.sim.render_image()
                    if self.replay:
                        self.replay_frames.append(img)
                self.publish_image(t_img, img)
            if self.sim.t >= next_gt:
                next_gt = self.sim.t + self.gt_period
                self.publish_ground_truth()
            if self.rtf > 0.0 and self.publish_clock:
                ahead = (self.sim.t - sim0) / self.rtf - (time.monotonic() - wall0)
                if ahead > 0.0:
                    time.sleep(ahead)
                elif ahead < -1.0:
                    # Far behind (a busy machine): stop trying to catch up, the world just runs slower.
                    wall0, sim0 = time.monotonic(), self.sim.t


def main():
    run_node("sim", SimNode)
