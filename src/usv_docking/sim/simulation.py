"""The whole simulated world behind one object: boat physics, camera frames, VIO, ground truth.

A ROS node (or a test, or the benchmark) drives it with time passed in::

    sim = Simulation.from_files(seed=3)
    while running:
        events = sim.step(pwm_left, pwm_right, 1.0 / 200.0)   # physics
        if sim.odometry_due():
            odom = sim.sample_odometry()     # VioSample or None (dropout)
        if sim.image_due():
            stamp, image = sim.render_image()  # mono8 848x800 at simulated time `stamp`

Frames (REP-105): the world W is the simulator's frame; the odometry is
reported in ``camera_odom_frame`` (``sim.vio.origin`` gives ``W_T_O`` once the
first sample was taken); ``camera_pose_frame`` is the T265 on the bow;
``base_link`` the hull centre at the water line; the dock frame D as in
:mod:`usv_docking.sim.world`. No rospy.
"""

from __future__ import annotations

import math
from typing import List, Optional, Tuple

import numpy as np

from usv_docking.geometry import Pose2D, Transform3D, relative_pose
from usv_docking.sim.camera import CameraInfo, CameraMount, FisheyeCamera, base_transform
from usv_docking.sim.config import BoatConfig, WorldConfig, load_boat_config, load_world_config
from usv_docking.sim.dynamics import BoatSimulator, BoatState, ContactEvent
from usv_docking.sim.vio import VioSample, VioSimulator
from usv_docking.sim.world import Scene

__all__ = ["Simulation"]

_EPS_T = 1e-9  # [s] slack when comparing simulated times against sample schedules
_RATE_DT = 1e-3  # [s] half-width of the central difference for wave attitude rates
_ORIGIN = Pose2D(0.0, 0.0, 0.0)


class Simulation:
    """Boat + scene + camera + VIO with a common simulated clock (starts at t = 0).

    ``scene`` fixes the dock pose and the look; ``start_pose`` is base_link's
    initial pose in W; ``seed`` drives wind gusts, wave phases and VIO noise.
    ``render=False`` skips building the renderer (physics-only runs).
    ``start_time`` [s] starts the clock there instead of 0 (a new scene in a
    running simulator: ROS time must not go backwards); the VIO starts afresh.
    """

    def __init__(self, boat: BoatConfig, world: WorldConfig, scene: Scene,
                 start_pose: Pose2D = _ORIGIN, seed: int = 0, render: bool = True, start_time: float = 0.0):
        self.boat_config = boat
        self.world_config = world
        self.scene = scene
        self.camera = FisheyeCamera.from_params(boat.camera)
        self.mount = CameraMount.from_params(boat.camera)
        self.boat = BoatSimulator(boat, world, scene.dock_pose, BoatState.at(start_pose), seed, scene.dock)
        self.vio = VioSimulator(boat.vio, seed)
        self.renderer = None
        if render:
            from usv_docking.sim.render import Renderer  # cv2 only where images are wanted

            self.renderer = Renderer(scene, self.camera, self.mount, world.render)
        self.image_period = 1.0 / boat.camera.rate_hz
        self.odometry_period = 1.0 / boat.vio.rate_hz
        self.boat.t = float(start_time)
        self._next_image = float(start_time)
        self._next_odom = float(start_time)
        self.contact_events: List[ContactEvent] = []

    @classmethod
    def from_files(cls, boat_yaml: Optional[str] = None, world_yaml: Optional[str] = None, seed: int = 0,
                   start_pose: Pose2D = _ORIGIN, scene: Optional[Scene] = None,
                   render: bool = True) -> "Simulation":
        """Load both YAML files (shipped defaults when None) and build; ``scene`` defaults to ``Scene.random(seed)``."""
        boat = load_boat_config(boat_yaml)
        world = load_world_config(world_yaml)
        if scene is None:
            scene = Scene.random(seed, world)
        return cls(boat, world, scene, start_pose, seed, render)

    # ---------------------------------------------------------------- clock

    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return self.boat.t

    def step(self, pwm_left: float, pwm_right: float, dt: float) -> List[ContactEvent]:
        """Advance the physics by ``dt`` [s] with thruster PWM [us] held; returns contacts that began.

        Events are also appended to :attr:`contact_events`.
        """
        events = self.boat.step(pwm_left, pwm_right, dt)
        self.contact_events.extend(events)
        return events

    def image_due(self) -> bool:
        """Whether a camera frame is due (every ``1 / camera.rate_hz`` of simulated time)."""
        return self.t + _EPS_T >= self._next_image

    def render_image(self) -> Tuple[float, np.ndarray]:
        """(stamp [s], mono8 image) at the current time; schedules the next frame on the fixed grid."""
        img = self.render()
        return self.take_image_slot(), img

    def take_image_slot(self) -> float:
        """Mark the due frame as taken (the stamp, now) and schedule the next one on the fixed grid.

        :meth:`render_image` calls it; a caller that renders elsewhere (another
        thread, or not at all) calls it instead so the schedule stays right.
        """
        stamp = self.t
        while self._next_image <= stamp + _EPS_T:
            self._next_image += self.image_period
        return stamp

    def odometry_due(self) -> bool:
        """Whether an odometry sample is due (every ``1 / vio.rate_hz`` of simulated time)."""
        return self.t + _EPS_T >= self._next_odom

    def sample_odometry(self) -> Optional[VioSample]:
        """The VIO report of ``camera_pose_frame`` now (None during a dropout)."""
        stamp = self.t
        while self._next_odom <= stamp + _EPS_T:
            self._next_odom += self.odometry_period
        lin, ang = self.camera_pose_twist()
        return self.vio.sample(stamp, self.world_T_camera_pose(), lin, ang)

    # --------------------------------------------------------- observations

    def render(self, draw_dock: bool = True) -> np.ndarray:
        """The fisheye1 image now (with the current wave attitude)."""
        if self.renderer is None:
            raise RuntimeError("Simulation was built with render=False")
        return self.renderer.render_transform(self.world_T_base(), self.t, draw_dock)

    def camera_info(self) -> CameraInfo:
        """camera_info values for the intrinsics the images are rendered with."""
        return self.camera.camera_info()

    # --------------------------------------------------------- ground truth

    @property
    def state(self) -> BoatState:
        """Full true boat state (pose in W, body velocity, thrusts)."""
        return self.boat.state

    def true_pose(self) -> Pose2D:
        """True base_link pose in W (SE(2))."""
        return self.boat.pose()

    def true_velocity(self) -> Tuple[float, float, float]:
        """True body velocity (u [m/s], v [m/s], r [rad/s]) of base_link over ground."""
        s = self.boat.state
        return s.u, s.v, s.r

    @property
    def dock_pose(self) -> Pose2D:
        """True dock pose ``W_T_D``."""
        return self.scene.dock_pose

    def dock_relative_pose(self) -> Pose2D:
        """The paper's label ``dT = B_T_D`` from the true poses."""
        return relative_pose(self.true_pose(), self.scene.dock_pose)

    def attitude(self) -> Tuple[float, float, float]:
        """Wave roll [rad], pitch [rad], heave [m] of the hull now."""
        return self.boat.waves.attitude(self.t)

    def world_T_base(self) -> Transform3D:
        """True ``W_T_B`` in 3-D, wave roll/pitch/heave included."""
        roll, pitch, heave = self.attitude()
        return base_transform(self.true_pose(), roll, pitch, heave)

    def world_T_camera_pose(self) -> Transform3D:
        """True pose of ``camera_pose_frame`` in W."""
        return self.mount.world_T_pose(self.world_T_base())

    def world_T_optical(self) -> Transform3D:
        """True pose of ``camera_fisheye1_optical_frame`` in W."""
        return self.mount.world_T_optical(self.world_T_base())

    def camera_pose_twist(self) -> Tuple[Tuple[float, float, float], Tuple[float, float, float]]:
        """True (linear [m/s], angular [rad/s]) velocity of camera_pose_frame in its own axes.

        Rigid-body transfer of base_link's twist to the mount point; the wave
        roll/pitch/heave rates are included (small-angle approximation).
        """
        s = self.boat.state
        w = self.boat.waves
        a0, a1 = w.attitude(self.t - _RATE_DT), w.attitude(self.t + _RATE_DT)
        droll, dpitch, dheave = ((b - a) / (2.0 * _RATE_DT) for a, b in zip(a0, a1))
        px, py, pz = (float(c) for c in self.mount.base_T_pose.t)
        omega = np.array([droll, dpitch, s.r])
        # v + omega x p, the velocity of the mount point, in base_link.
        v_base = np.array([s.u + dpitch * pz - s.r * py, s.v + s.r * px - droll * pz, dheave + droll * py - dpitch * px])
        R = self.mount.base_T_pose.R
        lin = R.T @ v_base
        ang = R.T @ omega
        return (float(lin[0]), float(lin[1]), float(lin[2])), (float(ang[0]), float(ang[1]), float(ang[2]))

    def wind_velocity(self) -> Tuple[float, float]:
        """Air velocity (vx, vy) [m/s] in W now, gusts included."""
        return self.boat.wind.velocity()

    def in_contact(self) -> bool:
        """Whether the hull touched the dock in the last substep."""
        return self.boat.contact.in_contact

    def odometry_origin(self) -> Optional[Transform3D]:
        """``W_T_O`` (camera_odom_frame in W); None until the first odometry sample."""
        return self.vio.origin

    def image_count_expected(self, seconds: float) -> int:
        """Frames a run of ``seconds`` simulated seconds yields (for rate checks)."""
        return int(math.floor(seconds / self.image_period + _EPS_T)) + 1
