#!/usr/bin/env python3
"""make bench-identify: identify on a step test recorded in the simulator, against the simulator's own values.

1. ``roslaunch usv_docking step_test.launch source:=sim`` (its own master, simulated time at
   ``--realtime-factor``, no camera, no wind; the boat heading across the current, the dock 60 m
   behind) records build/bench/identify_step_test.bag.
2. :func:`usv_docking.control.identify.fit` fits it; the overlay goes to build/bench/identify.yaml.
3. The true values come from config/sim_boat.yaml (hull damping, thrust, lag) in the mixer's units
   (:func:`true_values`); the bar: alpha, beta and the thrust curve (surge_quadratic,
   yaw_quadratic, reverse_ratio, pwm_deadband) each within 10 %.
4. With ``--verify`` (default on) the step test runs again with the identified overlay loaded:
   the MANUAL speed of every surge step against its cmd_vel, before and after.

Writes bench/results/identify.json and docs/img/identify_fit.png (the fit against the data, the
true curves dashed); the last line printed is the summary.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "src"))

import yaml  # noqa: E402

from usv_docking.control.identify import PwmMap, fit, plot_fit, read_bag, write_overlay  # noqa: E402
from usv_docking.geometry import Pose2D  # noqa: E402
from usv_docking.hostinfo import machine_description  # noqa: E402
from usv_docking.loopback import free_port, master_env  # noqa: E402
from usv_docking.sim.config import load_boat_config, load_world_config  # noqa: E402
from usv_docking.sim.world import Scene  # noqa: E402

BAR = 0.10
GATED = ("alpha", "beta", "surge_quadratic", "yaw_quadratic", "reverse_ratio", "pwm_deadband")


def true_values(pwm: PwmMap, boat=None, world=None):
    """The simulated boat's parameters in the mixer's units (identify's module docstring)."""
    boat = boat if boat is not None else load_boat_config()
    world = world if world is not None else load_world_config()
    h, p = boat.hull, boat.thrusters
    n, db = p.pwm_neutral, p.pwm_deadband
    # Thrust [N] at effort +1 / -1 through the mixer's map (its deadband compensation set to the ESC's).
    f_ahead = p.max_thrust_forward * (pwm.forward_span - db) / (p.pwm_max - n - db)
    f_astern = p.reverse_ratio * p.max_thrust_forward * (pwm.reverse_span - db) / (n - db - p.pwm_min)
    # The apparent wind of the boat's own speed adds to the quadratic surge drag (no wind blowing).
    air = 0.5 * world.wind.air_density * h.wind_coefficient_surge * h.windage_area_frontal
    d1, d2 = h.damping_surge_linear, h.damping_surge_quadratic + air
    g1, g2 = h.damping_yaw_linear, h.damping_yaw_quadratic
    alpha, beta = f_ahead / d1, p.lateral_offset * f_ahead / g1
    q_v, q_w, rr = d2 / d1, g2 / g1, f_astern / f_ahead

    def steady(drive, slope, q):
        return (-1.0 + math.sqrt(1.0 + 4.0 * q * slope * drive)) / (2.0 * q)

    return {"alpha": alpha, "beta": beta, "surge_quadratic": q_v, "yaw_quadratic": q_w, "reverse_ratio": rr,
            "pwm_deadband": db, "thruster_time_constant": p.time_constant,
            "yaw_rate_limit": steady(1.0 + rr, beta, q_w), "top_speed": steady(2.0, alpha, q_v)}


def start_across_current(seed: int, distance: float = 60.0):
    """start_dock_relative for sim.launch: heading across the current, the dock ``distance`` m behind."""
    world = load_world_config()
    dock = Scene.random(seed, world).dock_pose
    yaw = world.current.to_direction + math.pi / 2.0
    boat = Pose2D.make(dock.x + distance * math.cos(yaw), dock.y + distance * math.sin(yaw), yaw)
    rel = boat.inverse().compose(dock)
    return [round(rel.x, 4), round(rel.y, 4), round(rel.yaw, 6)]


def record(bag: str, rtf: float, seed: int, overlay: str = "", timeout: float = 600.0) -> float:
    """Run step_test.launch in the simulator on its own master; the wall seconds it took."""
    if os.path.exists(bag):
        os.remove(bag)
    port = free_port()
    env = master_env(port)
    start = start_across_current(seed)
    cmd = ["roslaunch", "-p", str(port), "usv_docking", "step_test.launch", "source:=sim",
           "realtime_factor:=%g" % rtf, "seed:=%d" % seed, "bag:=%s" % bag,
           "port:=/tmp/usv_docking_bench_identify_%d/stm32" % port,
           "start:=[%s]" % ", ".join(repr(x) for x in start)]
    if overlay:
        cmd.append("controller_config:=%s" % overlay)
    log = os.path.splitext(bag)[0] + ".log"
    t0 = time.monotonic()
    print("bench-identify: %s (log %s)" % (" ".join(cmd), log), flush=True)
    with open(log, "w") as f:
        proc = subprocess.Popen(cmd, env=env, stdout=f, stderr=subprocess.STDOUT)
        try:
            rc = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.send_signal(2)
            proc.wait(timeout=30)
            raise SystemExit("bench-identify: the step test did not end within %.0f s (log %s)" % (timeout, log)) from None
    if rc != 0 or not os.path.exists(bag):
        raise SystemExit("bench-identify: step_test.launch exited %s without %s (log %s)" % (rc, bag, log))
    return time.monotonic() - t0


def manual_speeds(bag: str):
    """Every surge step's cmd_vel against the surge it settled at (mean of its last 2 s)."""
    import rosbag

    cmd, odom = [], []
    with rosbag.Bag(bag) as b:
        for topic, msg, _t in b.read_messages(topics=["/cmd_vel", "/camera/odom/sample"]):
            if topic == "/cmd_vel":
                cmd.append((_t.to_sec(), msg.linear.x, msg.angular.z))
            else:
                odom.append((msg.header.stamp.to_sec(), msg.twist.twist.linear.x))
    cmd, odom = np.array(cmd), np.array(odom)
    out = []
    change = np.flatnonzero(np.any(np.diff(cmd[:, 1:], axis=0) != 0, axis=1)) + 1
    edges = np.concatenate([[0], change, [len(cmd)]])
    for a, b in zip(edges[:-1], edges[1:]):
        v, w = cmd[a, 1], cmd[a, 2]
        if v == 0.0 or w != 0.0:
            continue
        t1 = cmd[b - 1, 0]
        k = (odom[:, 0] > t1 - 2.0) & (odom[:, 0] <= t1)
        meas = float(np.mean(odom[k, 1]))
        out.append({"cmd_vel": float(v), "surge": round(meas, 4), "ratio": round(meas / v, 3)})
    return out


def applied_modes(bag: str):
    """How often /stm32_sim/applied said each mode while thrust was applied (PWM off neutral)."""
    import rosbag

    names = {0: "STOP", 1: "MANUAL", 2: "AUTO"}
    counts = {}
    with rosbag.Bag(bag) as b:
        for _topic, msg, _t in b.read_messages(topics=["/stm32_sim/applied"]):
            if msg.left_pwm != 1500 or msg.right_pwm != 1500:
                name = names.get(msg.mode, str(msg.mode))
                counts[name] = counts.get(name, 0) + 1
    return counts


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--realtime-factor", type=float, default=4.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-verify", action="store_true", help="skip the second step test with the overlay")
    ap.add_argument("--json", default=os.path.join(ROOT, "bench", "results", "identify.json"))
    ap.add_argument("--png", default=os.path.join(ROOT, "docs", "img", "identify_fit.png"))
    a = ap.parse_args()
    out_dir = os.path.join(ROOT, "build", "bench")
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(ROOT, "config", "controller.yaml")) as f:
        ctrl = yaml.safe_load(f)
    pwm = PwmMap.from_params(ctrl)
    truth = true_values(pwm)

    bag = os.path.join(out_dir, "identify_step_test.bag")
    wall = record(bag, a.realtime_factor, a.seed)
    data = read_bag(bag)
    t0 = time.monotonic()
    res = fit(data, pwm)
    fit_s = time.monotonic() - t0
    overlay = os.path.join(out_dir, "identify.yaml")
    write_overlay(overlay, res, "build/bench/identify_step_test.bag")
    plot_fit(a.png, data, res, truth=truth)
    fitted = res.summary()
    rows = {}
    for k, true in truth.items():
        got = fitted[k]
        rows[k] = {"fitted": round(got, 4), "true": round(true, 4), "relative_error": round((got - true) / true, 4)}
    worst = max(abs(rows[k]["relative_error"]) for k in GATED)
    results = {
        "bar_relative_error": BAR,
        "gated": list(GATED),
        "passes": bool(worst <= BAR),
        "worst_gated_relative_error": round(worst, 4),
        "parameters": rows,
        "fit_quality": {k: round(fitted[k], 4) for k in ("r2_surge", "r2_yaw", "rms_surge", "rms_yaw")},
        "notes": res.notes,
        "overlay": res.controller_params(),
        "step_test": {"realtime_factor": a.realtime_factor, "seed": a.seed, "wall_s": round(wall, 1),
                      "sim_s": round(float(data.odom_t.max() - data.odom_t.min()), 1),
                      "commands": int(len(data.command_t)), "odometry": int(len(data.odom_t)),
                      "start_dock_relative": start_across_current(a.seed), "wind_speed": 0.0,
                      "command_topic": data.command_topic,
                      "current_speed": load_world_config().current.speed},
        "fit_s": round(fit_s, 2),
        "manual_speed": {"config/controller.yaml": manual_speeds(bag)},
        "applied_mode_while_thrusting": applied_modes(bag),
        "command": "make bench-identify",
        "figure": os.path.relpath(a.png, ROOT),
        "machine": machine_description(),
        "unix_time": time.time(),
    }
    for k, r in rows.items():
        print("bench-identify: %-22s fitted %8.4f  true %8.4f  error %+6.1f %%"
              % (k, r["fitted"], r["true"], 100 * r["relative_error"]), flush=True)
    if not a.no_verify:
        bag2 = os.path.join(out_dir, "identify_step_test_verify.bag")
        record(bag2, a.realtime_factor, a.seed, overlay=overlay)
        results["manual_speed"]["with the identified overlay"] = manual_speeds(bag2)
    print("bench-identify: /stm32_sim/applied mode while thrusting: %s" % results["applied_mode_while_thrusting"])
    for name, speeds in results["manual_speed"].items():
        print("bench-identify: MANUAL speed, %s: %s" % (name, ", ".join(
            "%.2f -> %.2f m/s" % (s["cmd_vel"], s["surge"]) for s in speeds)), flush=True)
    os.makedirs(os.path.dirname(a.json), exist_ok=True)
    with open(a.json, "w") as f:
        json.dump(results, f, indent=2, sort_keys=True)
        f.write("\n")
    print("bench-identify: %s; worst gated error %.1f %% (bar %.0f %%); wrote %s and %s"
          % ("PASS" if results["passes"] else "FAIL", 100 * worst, 100 * BAR, os.path.relpath(a.json, ROOT),
             os.path.relpath(a.png, ROOT)))
    return 0 if results["passes"] else 1


if __name__ == "__main__":
    sys.exit(main())
