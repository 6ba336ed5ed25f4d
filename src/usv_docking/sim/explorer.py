"""The simulator's data-collection explorer, and an offline sim dataset generator.

:class:`Explorer` plays the teleoperator of the paper's collection procedure:
it drives the boat around the pre-docking area in varied random motions —
waypoints on the open side of the dock out to ``max_distance``, speeds drawn
like the paper's data (0.24 ± 0.16 m/s), headings kept within
``max_dock_bearing`` of the dock so the dock stays in the fisheye's view
(waypoints away from the dock are reached astern).
It outputs a cmd_vel-like (v [m/s], ω [rad/s]); time is passed in, no rospy.

:func:`generate` runs it against :class:`~usv_docking.sim.simulation.Simulation`
in-process (no ROS, so it is fast) and writes scenes with the *same*
:class:`~usv_docking.dataset.labels.PairLabeler` and
:class:`~usv_docking.dataset.store.SceneWriter` the live data logger uses, from
the simulated VIO odometry (drift included), scene after scene until N pairs
are written. Each scene also records the true label (``true_x``, ``true_y``,
``true_yaw``) so the label error VIO drift causes can be measured.
"""

from __future__ import annotations

import argparse
import math
import os
from typing import Dict, List, Optional, Tuple

import numpy as np

from usv_docking.control.cascade import (
    BodyTwist,
    CascadeController,
    ControlInputs,
    ManualCommand,
    Mode,
    StampedGoal,
)
from usv_docking.dataset.labels import LabelerConfig, OdometrySample, PairLabeler
from usv_docking.dataset.store import SceneMeta, SceneWriter, next_scene_dir
from usv_docking.geometry import Pose2D, relative_pose, wrap_angle
from usv_docking.pbvs.dock_filter import DockEstimate, DockFilter
from usv_docking.pbvs.supervisor import ABORTED, DOCKED, DockingSupervisor, sync_filter
from usv_docking.sim.config import SimConfigError, load_boat_config, load_world_config
from usv_docking.sim.simulation import Simulation
from usv_docking.sim.world import Scene

__all__ = ["DockingDriver", "Explorer", "ExplorerConfig", "generate"]


class ExplorerConfig:
    """Where and how the explorer drives (all in the dock frame D; opening at −x).

    :param min_distance, max_distance: waypoint range from the dock origin [m].
    :param max_bearing: waypoints within ± this of the dock's −x axis [rad].
    :param speed_mean, speed_std, speed_min, speed_max: waypoint speed draw [m/s].
    :param max_dock_bearing: the boat's heading stays within ± this of the
        bearing to the dock [rad] (the fisheye sees about ±86°).
    :param yaw_gain: heading-error gain [1/s]; ``max_yaw_rate`` its limit [rad/s].
    :param reach_radius: a waypoint within this is reached [m]; ``waypoint_timeout`` [s].
    """

    def __init__(self, min_distance: float = 1.0, max_distance: float = 10.0, max_bearing: float = math.radians(60),
                 speed_mean: float = 0.24, speed_std: float = 0.16, speed_min: float = 0.05, speed_max: float = 0.6,
                 max_dock_bearing: float = math.radians(65), yaw_gain: float = 1.0, max_yaw_rate: float = 0.5,
                 reach_radius: float = 0.4, waypoint_timeout: float = 40.0):
        self.min_distance = float(min_distance)
        self.max_distance = float(max_distance)
        self.max_bearing = float(max_bearing)
        self.speed_mean, self.speed_std = float(speed_mean), float(speed_std)
        self.speed_min, self.speed_max = float(speed_min), float(speed_max)
        self.max_dock_bearing = float(max_dock_bearing)
        self.yaw_gain, self.max_yaw_rate = float(yaw_gain), float(max_yaw_rate)
        self.reach_radius, self.waypoint_timeout = float(reach_radius), float(waypoint_timeout)
        if not 0.0 < self.min_distance < self.max_distance:
            raise SimConfigError("explorer needs 0 < min_distance < max_distance")


class Explorer:
    """Random waypoint wandering in front of the dock that keeps the dock in view."""

    def __init__(self, world_T_dock: Pose2D, seed: int = 0, config: Optional[ExplorerConfig] = None):
        self.dock = world_T_dock
        self.config = config if config is not None else ExplorerConfig()
        self.rng = np.random.RandomState(seed)
        self.waypoint: Optional[Tuple[float, float]] = None
        self.speed = self.config.speed_mean
        self.since = 0.0

    def random_start(self) -> Pose2D:
        """A start pose in the area, facing roughly towards the dock (world frame)."""
        x, y = self._sample_point()
        bearing = math.atan2(self.dock.y - y, self.dock.x - x)
        return Pose2D.make(x, y, bearing + self.rng.uniform(-0.6, 0.6))

    def _sample_point(self) -> Tuple[float, float]:
        c = self.config
        r = self.rng.uniform(c.min_distance, c.max_distance)
        b = self.rng.uniform(-c.max_bearing, c.max_bearing)
        return self.dock.transform_point(-r * math.cos(b), r * math.sin(b))

    def _new_waypoint(self, t: float) -> None:
        c = self.config
        self.waypoint = self._sample_point()
        self.speed = float(np.clip(self.rng.normal(c.speed_mean, c.speed_std), c.speed_min, c.speed_max))
        self.since = t

    def command(self, t: float, world_T_base: Pose2D) -> Tuple[float, float]:
        """(v [m/s], ω [rad/s]) for the boat at ``world_T_base`` at time ``t`` [s]."""
        c = self.config
        if (self.waypoint is None or t - self.since > c.waypoint_timeout
                or math.hypot(self.waypoint[0] - world_T_base.x, self.waypoint[1] - world_T_base.y) < c.reach_radius):
            self._new_waypoint(t)
        wx, wy = self.waypoint  # type: ignore[misc]
        to_wp = math.atan2(wy - world_T_base.y, wx - world_T_base.x)
        to_dock = math.atan2(self.dock.y - world_T_base.y, self.dock.x - world_T_base.x)
        # Keep the dock in view: the heading may stray at most max_dock_bearing
        # from it. A waypoint that lies away from the dock is reached astern,
        # bow still towards the dock, as a teleoperator backing off would.
        sign = 1.0
        off = wrap_angle(to_wp - to_dock)
        if abs(off) > c.max_dock_bearing:
            sign = -1.0
            off = wrap_angle(to_wp + math.pi - to_dock)
        off = max(-c.max_dock_bearing, min(c.max_dock_bearing, off))
        err = wrap_angle(to_dock + off - world_T_base.yaw)
        omega = max(-c.max_yaw_rate, min(c.max_yaw_rate, c.yaw_gain * err))
        v = sign * self.speed * max(0.0, math.cos(err))
        return v, omega


class DockingDriver:
    """Docks the boat the way the stack does, from a known dock pose: the views of a docking run.

    The teleoperated explorer of the paper rarely goes closer than about 1.5 m, so a network
    trained only on its views has never seen the last metre of a docking, the part the
    servo depends on. This driver runs the stack's own :class:`DockFilter`,
    :class:`DockingSupervisor` and :class:`CascadeController` in-process, on the true dock
    pose moved by a small random error (``offset_sigma``: (x, y [m], yaw [rad]) per run), so
    the runs spread around the ideal path the way a real approach does.
    Time and poses are passed in (simulator world frame); no rospy.
    """

    def __init__(self, dock: Pose2D, seed: int = 0, offset_sigma: Tuple[float, float, float] = (0.1, 0.1, 0.06)):
        rng = np.random.default_rng([int(seed), 91])
        dx, dy, dyaw = (float(rng.normal(0.0, s)) for s in offset_sigma)
        self.dock = dock.compose(Pose2D.make(dx, dy, dyaw))  # what this run believes
        self.filter = DockFilter()
        self.supervisor = DockingSupervisor()
        self.ctrl = CascadeController()
        self.phase = self.supervisor.phase
        self._goal: Optional[Pose2D] = None
        self._next_estimate = 0.0
        self._next_supervisor = 0.0
        self._started = False

    def step(self, t: float, world_T_base: Pose2D, surge: float, yaw_rate: float):
        """The :class:`~usv_docking.control.cascade.ControlOutput` for now (50 Hz callers)."""
        if not self._started:
            self.supervisor.start(t)
            self._started = True
        if t >= self._next_estimate:  # the estimator's 30 Hz, with the oracle's small covariance
            self._next_estimate = t + 1.0 / 30.0
            rel = world_T_base.inverse().compose(self.dock)
            cov = (0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0004)
            self.filter.update(t, DockEstimate(t, rel, self.dock, cov))
        if t >= self._next_supervisor:  # pbvs_node's 20 Hz
            self._next_supervisor = t + 1.0 / 20.0
            out = self.supervisor.update(t, world_T_base, self.filter.state(t))
            sync_filter(self.supervisor, self.filter, t)
            self.phase, self._goal = out.phase, out.goal
        goal = None
        if self._goal is not None:
            goal = StampedGoal(world_T_base.inverse().compose(self._goal), t)
        return self.ctrl.step(ControlInputs(now=t, mode=Mode.AUTO, goal=goal, twist=BodyTwist(surge, yaw_rate, t)))


def generate(out_dir: str, pairs: int, seed: int = 0, pairs_per_scene: int = 400, max_scene_seconds: float = 240.0,
             boat_yaml: Optional[str] = None, world_yaml: Optional[str] = None, labeler_config: Optional[Dict] = None,
             progress: bool = True, randomize_background: bool = False, docking_fraction: float = 0.0,
             near_distance: float = 2.5, near_keep: float = 0.06, far_keep: float = 0.012) -> List[str]:
    """Write a simulated dataset of ``pairs`` image–label pairs into scene folders under ``out_dir``.

    Scene ``k`` uses simulator seed ``seed + k`` (a new dock placement, look
    and shoreline). The dock pose is marked in the VIO frame at the start,
    as the paper's operator does; labels then come from VIO, drift included.
    ``randomize_background``: every frame's background (sky, sun, shoreline)
    is rotated by a random azimuth, so the shoreline says nothing about the
    boat's pose and a model trained on the data has to find the dock (domain
    randomisation; without it a network memorises each scene's shoreline and
    fails on new ones). Returns the scene folders written.

    ``docking_fraction`` of the scenes (drawn per scene) are docking runs instead of
    exploration: :class:`DockingDriver` docks the boat from the random start, and a frame is
    kept with probability ``near_keep`` within ``near_distance`` [m] of the dock and
    ``far_keep`` beyond it, so the last metres and the views from inside the dock are
    well covered. Such a scene ends 3 s after DOCKED, on ABORTED, or at ``pairs_per_scene``.
    """
    if not 0.0 <= docking_fraction <= 1.0:
        raise ValueError("docking_fraction must be in [0, 1], got %r" % (docking_fraction,))
    try:  # tqdm here: only the generator shows progress, and it is optional
        from tqdm import tqdm
    except ImportError:  # progress is optional
        tqdm = None

    boat = load_boat_config(boat_yaml)
    world = load_world_config(world_yaml)
    cfg = LabelerConfig.from_dict(labeler_config or {})
    os.makedirs(out_dir, exist_ok=True)
    bar = tqdm(total=pairs, desc="sim pairs", unit="pair") if (progress and tqdm is not None) else None
    written, scenes, k = 0, [], 0
    dt = 1.0 / 200.0
    while written < pairs:
        scene = Scene.random(seed + k, world)
        explorer = Explorer(scene.dock_pose, seed=seed + k)
        sim = Simulation(boat, world, scene, start_pose=explorer.random_start(), seed=seed + k)
        ctrl = CascadeController()
        mount = Pose2D.make(*sim.mount.base_T_pose.inverse().to_pose2d())  # base_link in camera_pose_frame
        labeler = PairLabeler(cfg, camera_T_base=mount)
        bg_rng = np.random.default_rng([seed + k, 77])
        mode_rng = np.random.default_rng([seed + k, 78])
        driver = DockingDriver(scene.dock_pose, seed=seed + k) if mode_rng.uniform() < docking_fraction else None
        docked_at = None
        next_ctrl = 0.0
        writer = None
        odom = None
        target = min(pairs_per_scene, pairs - written)
        kept = 0
        while kept < target and sim.t < max_scene_seconds:
            if driver is None:
                v, w = explorer.command(sim.t, sim.true_pose())
                out = ctrl.step(ControlInputs(now=sim.t, mode=Mode.MANUAL, manual=ManualCommand(v, w, sim.t)))
            elif sim.t >= next_ctrl:  # controller_node's 50 Hz
                next_ctrl = sim.t + 0.02
                vel = sim.true_velocity()
                out = driver.step(sim.t, sim.true_pose(), vel[0], vel[2])
                if driver.phase == DOCKED and docked_at is None:
                    docked_at = sim.t
                if driver.phase == ABORTED or (docked_at is not None and sim.t - docked_at > 3.0):
                    break
            sim.step(out.pwm_left, out.pwm_right, dt)
            if sim.odometry_due():
                s = sim.sample_odometry()
                if s is not None:
                    odom = s
            if writer is None and odom is not None and sim.odometry_origin() is not None:
                # W (VIO frame) T D = (sim_world T O)^-1 * sim_world T D: the dock marked in VIO.
                origin = sim.odometry_origin().to_pose2d()
                dock_vio = relative_pose(origin, scene.dock_pose)
                labeler.set_dock(dock_vio)
                meta = SceneMeta(dock_vio, 848, 800, camera_T_base=mount, dock_source="sim_marked_at_start",
                                 frames={"world": "camera_odom_frame", "base": "base_link"},
                                 topics={"image": "/camera/fisheye1/image_raw", "odom": "/camera/odom/sample"},
                                 extra={"sim_seed": seed + k, "generator": "usv_docking.sim.explorer",
                                        "filters": cfg.to_dict(), "randomize_background": bool(randomize_background)})
                path = next_scene_dir(out_dir)
                writer = SceneWriter(path, meta, extra_columns=("true_x", "true_y", "true_yaw"), fsync_images=False)
                scenes.append(path)
            if writer is None or not sim.image_due() or odom is None:
                continue
            if driver is not None:
                rel = sim.dock_relative_pose()
                p_keep = near_keep if math.hypot(rel.x, rel.y) < near_distance else far_keep
                if bg_rng.uniform() >= p_keep:
                    sim.take_image_slot()
                    continue
            if randomize_background and sim.renderer is not None:
                sim.renderer.background_yaw_offset = float(bg_rng.uniform(0.0, 2.0 * math.pi))
            stamp, img = sim.render_image()
            sample = OdometrySample(int(round(odom.time * 1e9)), odom.pose2d() if odom.is_finite() else
                                    Pose2D(math.nan, math.nan, math.nan),
                                    (odom.linear_velocity[0], odom.linear_velocity[1], odom.angular_velocity[2]),
                                    list(odom.pose_covariance))
            res = labeler.process(img, "mono8", int(round(stamp * 1e9)), sample)
            if res.ok:
                truth = sim.dock_relative_pose()
                writer.append(img, res.pair, extras=("%.6f" % truth.x, "%.6f" % truth.y, "%.6f" % truth.yaw))
                kept += 1
                if bar is not None:
                    bar.update(1)
        if writer is not None:
            writer.close(counts=labeler.counters.as_dict())
        written += kept
        k += 1
    if bar is not None:
        bar.close()
    return scenes


def main(argv=None) -> int:
    """CLI: ``sim_dataset OUT --pairs N [--seed S] [--pairs-per-scene M]``."""
    p = argparse.ArgumentParser(prog="sim_dataset", description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="dataset folder to write scene_NNN folders into")
    p.add_argument("--pairs", type=int, default=2000, help="image-label pairs in all [default: 2000]")
    p.add_argument("--seed", type=int, default=0, help="first scene's simulator seed [default: 0]")
    p.add_argument("--pairs-per-scene", type=int, default=400, help="pairs per scene [default: 400]")
    p.add_argument("--boat-config", default=None)
    p.add_argument("--world-config", default=None)
    p.add_argument("--randomize-background", action="store_true",
                   help="rotate every frame's sky and shoreline by a random azimuth (training data: the model "
                        "must find the dock, not memorise the shore)")
    p.add_argument("--docking-fraction", type=float, default=0.0,
                   help="fraction of scenes that are docking runs (the stack docks the boat from a known dock "
                        "pose; frames within 2.5 m kept 8x as often): views of the last metres and from "
                        "inside the dock, which exploration rarely reaches [default: 0]")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    scenes = generate(a.out, a.pairs, a.seed, a.pairs_per_scene, boat_yaml=a.boat_config, world_yaml=a.world_config,
                      progress=not a.quiet, randomize_background=a.randomize_background,
                      docking_fraction=a.docking_fraction)
    print("sim_dataset: %d scenes in %s" % (len(scenes), a.out))
    return 0
