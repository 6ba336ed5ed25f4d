"""The docking loop as a library: plant, estimates, PbvsCore, the goal hand-off, the cascade and mixer.

:class:`ClosedLoop` runs one docking trial faster than real time, with time
injected, through the same objects the nodes run:

* the plant (:class:`SimPlant`: the simulator's dynamics, contact and VIO,
  without rendering; any object with the same few methods will do);
* an estimate source (:mod:`usv_docking.loop.estimates`: the oracle's model or
  the NDPE's measured statistics), at its rate and latency, with the boat's
  reported pose at the image stamp as ndpe_node's tf2 lookup gives it;
* :class:`~usv_docking.pbvs.core.PbvsCore` (pbvs_node's filter and supervisor)
  at ``node/rate_hz``;
* the goal hand-off of tf2 (:func:`~usv_docking.pbvs.core.goal_in_base`), stamped
  when pbvs broadcast it, and :class:`~usv_docking.control.cascade.CascadeController`
  (controller_node's, mixer included) at its ``rate_hz`` with the VIO twist; its
  PWM reaches the plant at the next physics step (the serial link and the STM32
  add a few milliseconds that are left out).

A trial ends as docking_trial's does (DOCKED or ABORTED plus ``settle``
seconds, or the timeout) and is judged by the same rule on the true poses
(:func:`~usv_docking.pbvs.success.docking_success`, no contact over
``CONTACT_LIMIT``). :func:`run_start` builds everything for one start of a
start set (:mod:`usv_docking.loop.starts`). No rospy.
"""

from __future__ import annotations

import bisect
import math
import os
import time
from typing import Dict, List, Optional, Tuple

import numpy as np
import yaml

from usv_docking.control.cascade import BodyTwist, CascadeController, ControlInputs, ControllerConfig, Mode, StampedGoal
from usv_docking.geometry import Pose2D, Transform3D, relative_pose
from usv_docking.pbvs.core import PbvsCore, goal_in_base
from usv_docking.pbvs.success import docking_success
from usv_docking.pbvs.supervisor import ABORTED, DOCKED, PHASE_NAMES, RULES, load_pbvs_config
from usv_docking.sim.conditions import with_current, with_wind
from usv_docking.sim.config import load_boat_config, load_world_config
from usv_docking.sim.simulation import Simulation
from usv_docking.sim.variation import PlantVariation
from usv_docking.sim.world import Scene

__all__ = ["CONTACT_LIMIT", "ClosedLoop", "SimPlant", "load_stack_configs", "run_start"]

CONTACT_LIMIT = 0.5  # [m/s] docking_trial's
_CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__))))), "config")


def load_stack_configs(pbvs_yaml: Optional[str] = None, controller_yaml: Optional[str] = None):
    """(PbvsConfig, ControllerConfig) from the shipped ``config/pbvs.yaml`` and ``config/controller.yaml``."""
    with open(pbvs_yaml or os.path.join(_CONFIG, "pbvs.yaml")) as f:
        pbvs = load_pbvs_config(yaml.safe_load(f) or {})
    with open(controller_yaml or os.path.join(_CONFIG, "controller.yaml")) as f:
        ctrl = ControllerConfig.from_params(yaml.safe_load(f) or {})
    return pbvs, ctrl


class SimPlant:
    """The simulator as a plant: physics at ``1 / physics_hz``, VIO as the stack reads it, the truth for judging.

    The reported pose is ``base_link`` in ``camera_odom_frame`` (the VIO sample's
    ``camera_pose_frame`` composed with the mount's static transform, as tf2 does
    for the nodes); a NaN sample updates the twist (the controller reads the topic)
    but not the pose (tf2 refuses NaN transforms); a dropout updates neither.
    """

    def __init__(self, sim: Simulation, physics_hz: float = 200.0):
        self.sim = sim
        self.dt = 1.0 / physics_hz
        self._pose_T_base = sim.mount.base_T_pose.inverse()

    @property
    def t(self) -> float:
        return self.sim.t

    @property
    def dock_pose(self) -> Pose2D:
        return self.sim.dock_pose

    def true_pose(self) -> Pose2D:
        return self.sim.true_pose()

    def step(self, pwm_left: float, pwm_right: float):
        """One physics step; the contacts that began (each with ``impact_speed``)."""
        return self.sim.step(pwm_left, pwm_right, self.dt)

    def odometry(self) -> Optional[Tuple[float, Optional[Pose2D], float, float]]:
        """(stamp, reported W_T_B or None, surge [m/s], yaw rate [rad/s]) when a sample is due and arrives."""
        if not self.sim.odometry_due():
            return None
        s = self.sim.sample_odometry()
        if s is None:
            return None
        pose = None
        if all(math.isfinite(v) for v in tuple(s.position) + tuple(s.orientation)):
            pose = Transform3D.from_quaternion(s.position, s.orientation).compose(self._pose_T_base).to_pose2d()
        return s.time, pose, float(s.linear_velocity[0]), float(s.angular_velocity[2])


class ClosedLoop:
    """One docking trial: ``plant`` driven by the stack from ``model``'s estimates (see the module docstring)."""

    def __init__(self, plant, model, pbvs_config=None, controller_config=None, seed: int = 0,
                 timeout: float = 120.0, settle: float = 3.0, control_hz: Optional[float] = None,
                 on_cycle=None):
        if pbvs_config is None or controller_config is None:
            p, c = load_stack_configs()
            pbvs_config = pbvs_config or p
            controller_config = controller_config or c
        self.plant = plant
        self.model = model
        self.core = PbvsCore(pbvs_config)
        self.ctrl = CascadeController(controller_config)
        self.rng = np.random.RandomState([int(seed), 77])
        self.timeout, self.settle = float(timeout), float(settle)
        self.pbvs_period = 1.0 / pbvs_config.node.rate_hz
        self.control_period = 1.0 / (control_hz or 50.0)
        self.estimate_period = 1.0 / model.rate_hz
        #: called after every supervisor cycle as ``on_cycle(t since start [s], Cycle, loop)`` (tests, traces)
        self.on_cycle = on_cycle

    def run(self) -> Dict:
        plant, core = self.plant, self.core
        neutral = self.ctrl.config.pwm_neutral
        pwm = (neutral, neutral)
        stamps: List[float] = []  # reported poses, for the pose at an image stamp
        poses: List[Pose2D] = []
        twist = None
        in_flight: List[Tuple[float, object]] = []  # (arrival time, estimate)
        goal_world, goal_stamp = None, None
        t0 = plant.t
        next_est, next_pbvs, next_ctrl = t0, t0, t0
        phases: List[str] = []
        contacts: List[Tuple[float, float, bool]] = []  # (t, impact speed, before DOCKED)
        contact_log: List[list] = []  # [t, impact speed, phase, x, y of the contact point in D]
        path: List[Tuple[float, float, float, float]] = []
        end_at, outcome, docked_at = None, "timeout", None
        latencies: List[float] = []
        pending_latency: List[float] = []  # image stamps of estimates fused since the last supervisor cycle
        in_goal: List[float] = []  # ... of those in the last goal, until a control cycle has used it
        sent = 0
        outcomes: List[Tuple[str, float, str]] = []  # (estimate's model_id, true distance [m], filter outcome)
        core.start(t0)
        wall0 = time.monotonic()
        while True:
            t = plant.t - t0
            for e in plant.step(*pwm):
                contacts.append((t, float(e.impact_speed), docked_at is None))
                where = relative_pose(plant.dock_pose, Pose2D(e.point[0], e.point[1], 0.0))
                contact_log.append([round(t, 2), round(float(e.impact_speed), 3), phases[-1] if phases else "",
                                    round(where.x, 2), round(where.y, 2)])
            now = plant.t
            odo = plant.odometry()
            if odo is not None:
                stamp, pose, surge, yaw_rate = odo
                twist = BodyTwist(surge, yaw_rate, stamp)
                if pose is not None:
                    stamps.append(stamp)
                    poses.append(pose)
            if now + 1e-9 >= next_est:
                next_est += self.estimate_period
                if poses:
                    rel = relative_pose(plant.true_pose(), plant.dock_pose)
                    i = bisect.bisect_right(stamps, now) - 1
                    est = self.model.observe(self.rng, now, rel, poses[max(i, 0)])
                    if est is not None:
                        sent += 1
                        in_flight.append((now + self.model.latency, est, rel.distance()))
            while in_flight and in_flight[0][0] <= now + 1e-9:
                _, est, dist = in_flight.pop(0)
                r = core.on_estimate(now, est)
                outcomes.append((est.model_id, dist, r.outcome))
                if r.accepted:
                    pending_latency.append(est.stamp)
            if now + 1e-9 >= next_pbvs:
                next_pbvs += self.pbvs_period
                cyc = core.cycle(now, poses[-1] if poses else None)
                goal_world = cyc.output.goal
                goal_stamp = now
                if goal_world is not None:  # the estimates fused so far are in this goal
                    in_goal.extend(pending_latency)
                    pending_latency = []
                name = PHASE_NAMES[cyc.output.phase]
                if not phases or phases[-1] != name:
                    phases.append(name)
                if end_at is None and cyc.output.phase in (DOCKED, ABORTED):
                    end_at = t
                    outcome = "docked" if cyc.output.phase == DOCKED else "aborted"
                    if cyc.output.phase == DOCKED:
                        docked_at = t
                if self.on_cycle is not None:
                    self.on_cycle(t, cyc, self)
            if now + 1e-9 >= next_ctrl:
                next_ctrl += self.control_period
                g = goal_in_base(poses[-1] if poses else None, goal_world)
                goal = StampedGoal(g, goal_stamp) if g is not None else None
                out = self.ctrl.step(ControlInputs(now=now, mode=Mode.AUTO, goal=goal, twist=twist))
                pwm = (out.pwm_left, out.pwm_right)
                if goal is not None and in_goal:  # the first PWM computed from a goal that used them
                    latencies.extend(now - s for s in in_goal)
                    in_goal = []
            if not path or t - path[-1][0] >= 0.5:
                p = plant.true_pose()
                path.append((round(t, 2), p.x, p.y, p.yaw))
            if end_at is not None and t >= end_at + self.settle:
                break
            if end_at is None and t > self.timeout:
                break
        fs = core.filter.state(plant.t)
        result = {"outcome": outcome, "phases": phases, "time_to_dock_s": end_at if outcome == "docked" else None,
                  "contacts": len(contacts), "max_contact_speed": max((c[1] for c in contacts), default=0.0),
                  "contacts_over_limit": sum(1 for c in contacts if c[1] > CONTACT_LIMIT),
                  "contacts_over_0p3_mps": sum(1 for c in contacts if c[1] > 0.3),
                  "contact_before_docked": any(c[2] for c in contacts),
                  "contact_log": contact_log[:20],
                  "estimates_sent": sent, "accepted_estimates": fs.accepted, "rejected_estimates": fs.rejected,
                  "rejected_by_reason": dict(fs.rejected_by_reason),
                  "latency_ms": [1000.0 * x for x in latencies], "path": path, "outcomes": outcomes,
                  "reason": core.supervisor.reason, "sim_s": plant.t - t0,
                  "wall_s": time.monotonic() - wall0}
        result.update({k: int(core.supervisor.rule_counts.get(k, 0)) for k in RULES})
        truth, dock = plant.true_pose(), plant.dock_pose
        rel = relative_pose(dock, truth)
        judged = docking_success(truth, dock)
        result.update(final_pos_err_m=judged.position_error, final_x_m=rel.x, final_y_m=rel.y,
                      final_yaw_err_deg=math.degrees(abs(judged.yaw_error)), inside_area=bool(judged.inside))
        result["success"] = bool(judged.success and outcome == "docked" and end_at <= self.timeout
                                 and result["contacts_over_limit"] == 0)
        return result


def build_simulation(start: Dict, boat=None, world=None) -> Simulation:
    """The simulator for one start (:mod:`usv_docking.loop.starts`): its scene, wind, current, boat and pose.

    ``boat``, ``world``: configs to start from (the shipped YAML files when None).
    """

    boat = boat if boat is not None else load_boat_config(None)
    world = world if world is not None else load_world_config(None)
    if start.get("wind") is not None:
        world = with_wind(world, float(start["wind"]))
    if start.get("current") is not None:
        world = with_current(world, float(start["current"][0]), float(start["current"][1]))
    if start.get("variation"):

        boat = PlantVariation(**start["variation"]).apply(boat)
    scene = Scene.random(int(start["seed"]), world)
    pose = scene.dock_pose.compose(Pose2D.make(*start["start"]).inverse())
    return Simulation(boat, world, scene, pose, int(start["seed"]), render=False)


def run_start(start: Dict, model, pbvs_config=None, controller_config=None, timeout: float = 120.0,
              keep_path: bool = False, commissioned: bool = False) -> Dict:
    """One start of a start set through :class:`ClosedLoop`; its record (the start's fields included).

    ``commissioned``: the mixer is given the varied boat's thrust curve (``thrust_expo`` and
    ``reverse_ratio``), as the bollard test of docs/commissioning.md measures them; else the
    controller runs as configured, on a boat it does not know.
    """
    if commissioned and start.get("variation"):
        if controller_config is None:
            controller_config = load_stack_configs()[1]
        v = start["variation"]
        controller_config = controller_config.updated({"thrust_expo": float(v["thrust_expo"]),
                                                       "reverse_ratio": float(v["reverse_ratio"])})
    loop = ClosedLoop(SimPlant(build_simulation(start)), model, pbvs_config, controller_config,
                      seed=int(start["seed"]), timeout=timeout)
    r = loop.run()
    if not keep_path:
        r.pop("path")
    r.pop("outcomes")
    r.update({k: start[k] for k in ("seed", "start", "wind", "current", "variation", "distance", "bearing_deg",
                                    "heading_error_deg") if k in start})
    r["estimator"] = getattr(model, "name", "model")
    r["commissioned"] = bool(commissioned and start.get("variation"))
    return r
