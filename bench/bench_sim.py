#!/usr/bin/env python3
"""Simulator benchmark: render time per frame and closed-loop real-time factor, on ONE core.

Two measurements, each repeated and reduced to medians (the machine is shared
and noisy):

1. **render**: ``Renderer.render`` of 848x800 mono8 frames from a fixed set of
   poses 1-10 m around the dock (straight on, offset, yawed, inside the
   docking area, dock at the image border); median and 99th percentile over
   all frames of all repeats [ms].
2. **closed loop**: the full :class:`~usv_docking.sim.simulation.Simulation`
   (physics at 200 Hz, VIO at 200 Hz, camera at 30 Hz of simulated time) run
   as fast as possible under a scripted PWM profile (approach, turns);
   ``realtime_factor`` = simulated seconds per wall second (median over
   repeats), ``image_hz`` = frames per simulated second.

The process pins itself to one CPU and one thread (``OMP_NUM_THREADS=1``,
``cv2.setNumThreads(1)``, CPU affinity) before numpy/cv2 load. Writes JSON to
``bench/results/sim.json`` (or ``--output``) and prints one summary line last.
"""

from __future__ import annotations

import os

# Before numpy / cv2 are imported: one thread for every BLAS / OpenMP pool.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from typing import Dict, List, Optional, Sequence  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(_ROOT, "src"))

from usv_docking.geometry import Pose2D  # noqa: E402
from usv_docking.sim.camera import CameraMount, FisheyeCamera  # noqa: E402
from usv_docking.sim.config import load_boat_config, load_world_config  # noqa: E402
from usv_docking.sim.render import Renderer  # noqa: E402
from usv_docking.sim.simulation import Simulation  # noqa: E402
from usv_docking.sim.world import Scene  # noqa: E402

DEFAULT_OUTPUT = os.path.join(_ROOT, "bench", "results", "sim.json")
PHYSICS_HZ = 200.0


def pin_one_core() -> Optional[int]:
    """Pin this process to one CPU (the last one allowed); returns it, or None where unsupported."""
    cv2.setNumThreads(1)
    if not hasattr(os, "sched_getaffinity"):
        return None
    cpu = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


def bench_poses() -> List[Pose2D]:
    """Relative dock poses dT = B_T_D the render benchmark cycles through (1-10 m)."""
    poses = []
    for dist in (1.0, 2.0, 3.5, 5.0, 7.5, 10.0):
        for lateral, yaw_deg in ((0.0, 0.0), (0.3 * dist, 25.0), (-0.3 * dist, -40.0), (0.0, 75.0)):
            poses.append(Pose2D.make(dist, lateral, math.radians(yaw_deg)))
    poses.append(Pose2D(0.0, 0.0, 0.0))  # docked: cubes beside and behind the camera
    poses.append(Pose2D(3.0, 2.8, 0.0))  # dock at the image border
    return poses


def bench_render(frames: int, repeats: int, seed: int) -> Dict[str, float]:
    """Per-frame render times [ms] over ``repeats`` runs of ``frames`` frames each."""
    boat, world = load_boat_config(), load_world_config()
    scene = Scene.random(seed, world)
    r = Renderer(scene, FisheyeCamera.from_params(boat.camera), CameraMount.from_params(boat.camera), world.render)
    rels = bench_poses()
    world_poses = [scene.dock_pose.compose(rel.inverse()) for rel in rels]
    for p in world_poses[:5]:  # warm-up: caches, lazy allocations
        r.render(p, 0.0)
    times: List[float] = []
    medians: List[float] = []
    for rep in range(repeats):
        run: List[float] = []
        for k in range(frames):
            pose = world_poses[k % len(world_poses)]
            t = (rep * frames + k) / 30.0
            a = time.perf_counter()
            r.render(pose, t, 0.02 * math.sin(t), 0.015 * math.cos(t), 0.0)
            run.append((time.perf_counter() - a) * 1e3)
        times.extend(run)
        medians.append(float(np.median(run)))
    return {
        "render_ms_median": float(np.median(times)),
        "render_ms_p99": float(np.percentile(times, 99)),
        "render_ms_mean": float(np.mean(times)),
        "render_ms_min": float(np.min(times)),
        "render_ms_run_medians": medians,
        "render_frames": len(times),
    }


def _pwm_profile(t: float) -> Sequence[float]:
    """Scripted thruster PWM [us] (left, right): cruise, turn both ways, slow, reverse."""
    phase = t % 20.0
    if phase < 6.0:
        return 1700.0, 1700.0
    if phase < 9.0:
        return 1600.0, 1800.0  # turn left
    if phase < 12.0:
        return 1800.0, 1600.0  # turn right
    if phase < 17.0:
        return 1580.0, 1560.0
    return 1350.0, 1350.0  # reverse


def bench_closed_loop(sim_seconds: float, repeats: int, seed: int) -> Dict[str, float]:
    """Physics 200 Hz + VIO 200 Hz + camera 30 Hz, as fast as possible."""
    dt = 1.0 / PHYSICS_HZ
    factors: List[float] = []
    image_hz: List[float] = []
    odom_hz: List[float] = []
    step_us: List[float] = []
    for rep in range(repeats):
        scene = Scene.random(seed + rep)
        start = scene.dock_pose.compose(Pose2D(-8.0, 0.5, 0.2))  # 8 m out, heading roughly at the dock
        sim = Simulation.from_files(seed=seed + rep, scene=scene, start_pose=start)
        n_steps = int(round(sim_seconds * PHYSICS_HZ))
        frames = odoms = 0
        physics_wall = 0.0
        wall0 = time.perf_counter()
        for _ in range(n_steps):
            if sim.image_due():
                sim.render_image()
                frames += 1
            if sim.odometry_due():
                sim.sample_odometry()
                odoms += 1
            pl, pr = _pwm_profile(sim.t)
            a = time.perf_counter()
            sim.step(pl, pr, dt)
            physics_wall += time.perf_counter() - a
        wall = time.perf_counter() - wall0
        factors.append(sim.t / wall)
        image_hz.append(frames / sim.t)
        odom_hz.append(odoms / sim.t)
        step_us.append(physics_wall / n_steps * 1e6)
    return {
        "realtime_factor": float(np.median(factors)),
        "realtime_factor_runs": factors,
        "image_hz": float(np.median(image_hz)),
        "odom_hz": float(np.median(odom_hz)),
        "physics_step_us_median": float(np.median(step_us)),
        "physics_hz": PHYSICS_HZ,
        "sim_seconds_per_run": sim_seconds,
    }


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run both benchmarks, write the JSON, print the summary line last."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=120, help="frames per render run [default: 120]")
    p.add_argument("--repeats", type=int, default=5, help="repeats of each measurement [default: 5]")
    p.add_argument("--sim-seconds", type=float, default=10.0, help="simulated seconds per closed-loop run [default: 10]")
    p.add_argument("--seed", type=int, default=1, help="scene seed [default: 1]")
    p.add_argument("--output", "-o", default=DEFAULT_OUTPUT, help="JSON result path [default: bench/results/sim.json]")
    args = p.parse_args(argv)
    if args.frames < 1 or args.repeats < 1 or args.sim_seconds <= 0.0:
        p.error("--frames, --repeats and --sim-seconds must be positive")
    cpu = pin_one_core()
    result: Dict[str, object] = {}
    result.update(bench_render(args.frames, args.repeats, args.seed))
    result.update(bench_closed_loop(args.sim_seconds, args.repeats, args.seed))
    result.update({
        "render_bar_ms": 15.0,
        "render_meets_bar": result["render_ms_median"] <= 15.0,
        "keeps_real_time": result["realtime_factor"] >= 1.0,
        "image_size": [848, 800],
        "threads": 1,
        "cpu": cpu,
        "cpus_on_machine": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "repeats": args.repeats,
        "unix_time": time.time(),
    })
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    with open(args.output, "w") as f:
        json.dump(result, f, indent=2, sort_keys=True)
        f.write("\n")
    print("bench-sim: render %.1f ms median (p99 %.1f), realtime_factor %.2f, image_hz %.1f"
          % (result["render_ms_median"], result["render_ms_p99"], result["realtime_factor"], result["image_hz"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
