#!/usr/bin/env python3
"""make bench-control: the 50 Hz control loop and the UART link, on this machine.

Two measurements, each repeated and reported as medians:

1. The real ``controller_node`` inside ``sim.launch`` (simulator rendering the
   fisheye at 30 Hz, simulated STM32 on a pty): wall-clock intervals between
   consecutive ``/controller/command`` messages (the loop publishes every
   cycle) -> ``loop_hz``, ``period_ms_p50/p99``, ``jitter_ms`` (standard
   deviation of the period); and the link's own round trip (command sequence
   -> telemetry echo) from ``/diagnostics``.
2. Command-to-MCU latency, one way: :class:`SerialLink` sends a new PWM
   setpoint every 20 ms to :class:`McuSim` over a real pty while a second
   process renders simulator frames; the latency is the time from
   ``send_command`` to the MCU applying it (its ``on_pwm`` callback), on one
   monotonic clock.

Writes bench/results/control.json; the last line printed is the summary.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import statistics
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "src"))
sys.path.insert(0, os.path.join(ROOT, "test"))

from usv_docking.stm32.link import SerialLink  # noqa: E402
from usv_docking.stm32.mcu_sim import McuSim  # noqa: E402

REPEATS = int(os.environ.get("BENCH_REPEATS", "3"))
NODE_SECONDS = float(os.environ.get("BENCH_SECONDS", "20"))
LINK_COMMANDS = 500


def pct(xs, q):
    return float(np.percentile(np.asarray(xs, dtype=float), q))


def render_forever(stop):
    """A second process rendering simulator frames at 30 Hz wall, like sim_node does."""
    from usv_docking.sim.simulation import Simulation

    sim = Simulation.from_files(seed=1)
    t_next = time.monotonic()
    while not stop.is_set():
        sim.step(1500.0, 1500.0, 1.0 / 30.0)
        sim.render()
        t_next += 1.0 / 30.0
        time.sleep(max(0.0, t_next - time.monotonic()))


def link_latency_once(tmpdir):
    """One-way latencies [ms] from send_command to the MCU applying it, and the link's RTT p50/p99."""
    applied = []  # (pwm_left, monotonic time) as the MCU applied them
    sim = McuSim(os.path.join(tmpdir, "tty"), on_pwm=lambda left, _right, now: applied.append((left, now)))
    path = sim.start()
    link = SerialLink(path, 115200, reconnect_interval=0.05)
    sends = []  # (pwm_left, monotonic time)
    try:
        t_next = time.monotonic()
        for k in range(LINK_COMMANDS + 25):
            link.poll(time.monotonic())
            pwm = 1600 + (k % 200)  # a new setpoint every cycle, so every command shows as a change
            t = time.monotonic()
            link.send_command(pwm, 1500, True, t)
            if k >= 25:  # after arming and warm-up
                sends.append((pwm, t))
            t_next += 0.02
            time.sleep(max(0.0, t_next - time.monotonic()))
        time.sleep(0.1)
        rtt = (link.rtt_percentile(50), link.rtt_percentile(99))
    finally:
        link.close()
        sim.stop()
    lat = []
    for pwm, t_send in sends:
        t_app = next((t for v, t in applied if v == pwm and t >= t_send), None)
        if t_app is not None and t_app - t_send < 1.0:
            lat.append((t_app - t_send) * 1e3)
    return lat, rtt


def node_loop_once(env):
    """Start sim.launch under a fresh master; return command periods [ms] and the link's RTT."""
    import rospy
    from diagnostic_msgs.msg import DiagnosticArray

    from usv_docking.msg import ThrustCommand

    port = os.path.join(env["ROS_HOME"], "bench_control", "tty")
    log = open(os.path.join(env["ROS_HOME"], "bench_control.log"), "w")
    launch = subprocess.Popen(["roslaunch", "usv_docking", "sim.launch", "port:=" + port],
                              env=env, stdout=log, stderr=subprocess.STDOUT)
    arrivals = []
    diag = {}
    try:
        os.environ.update(env)
        rospy.init_node("bench_control", anonymous=True, disable_signals=True)
        rospy.Subscriber("/controller/command", ThrustCommand, lambda m: arrivals.append(time.monotonic()),
                         queue_size=100)

        def on_diag(msg):
            for s in msg.status:
                if s.name.endswith("controller"):
                    diag.update({kv.key: kv.value for kv in s.values})

        rospy.Subscriber("/diagnostics", DiagnosticArray, on_diag, queue_size=10)
        deadline = time.monotonic() + 60
        while len(arrivals) < 50 and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(2.0)  # past start-up
        arrivals.clear()
        time.sleep(NODE_SECONDS)
        periods = list(np.diff(np.asarray(arrivals)) * 1e3)
        rtt = (float(diag.get("link rtt p50 [ms]", "nan")), float(diag.get("link rtt p99 [ms]", "nan")))
        rospy.signal_shutdown("bench done")
    finally:
        launch.terminate()
        try:
            launch.wait(timeout=20)
        except subprocess.TimeoutExpired:
            launch.kill()
    return periods, rtt


def main():
    from rosmaster import rosmaster

    results = {"repeats": REPEATS, "node_seconds": NODE_SECONDS, "link_commands": LINK_COMMANDS}
    # 1. the real node, in its own process (rospy can init only once per process)
    per_run = []
    with rosmaster() as env:
        env = dict(env, ROS_HOME=os.environ.get("ROS_HOME", os.path.join(ROOT, "build", "ros_home")))
        ctx = multiprocessing.get_context("spawn")
        for i in range(REPEATS):
            with ctx.Pool(1) as pool:
                periods, rtt = pool.apply(node_loop_once, (env,))
            per_run.append({"n": len(periods), "period_ms_p50": pct(periods, 50), "period_ms_p99": pct(periods, 99),
                            "jitter_ms": float(np.std(periods)), "loop_hz": 1e3 / float(np.mean(periods)),
                            "link_rtt_ms_p50": rtt[0], "link_rtt_ms_p99": rtt[1]})
            print("node run %d: %s" % (i + 1, json.dumps(per_run[-1])), flush=True)
    for key in per_run[0]:
        if key != "n":
            results[key] = statistics.median(r[key] for r in per_run)
    results["node_runs"] = per_run

    # 2. one-way command -> MCU latency over the pty, with the renderer loading a core
    stop = multiprocessing.Event()
    renderer = multiprocessing.Process(target=render_forever, args=(stop,), daemon=True)
    renderer.start()
    link_runs = []
    try:
        import tempfile

        for i in range(REPEATS):
            with tempfile.TemporaryDirectory() as d:
                lat, rtt = link_latency_once(d)
            link_runs.append({"n": len(lat), "p50": pct(lat, 50), "p99": pct(lat, 99), "max": max(lat)})
            print("link run %d: %s" % (i + 1, json.dumps(link_runs[-1])), flush=True)
    finally:
        stop.set()
        renderer.join(timeout=10)
    results["link_latency_ms_p50"] = statistics.median(r["p50"] for r in link_runs)
    results["link_latency_ms_p99"] = statistics.median(r["p99"] for r in link_runs)
    results["link_runs"] = link_runs
    results["machine"] = {"cpus": os.cpu_count(), "python": sys.version.split()[0]}
    os.makedirs(os.path.join(ROOT, "bench", "results"), exist_ok=True)
    with open(os.path.join(ROOT, "bench", "results", "control.json"), "w") as f:
        json.dump(results, f, indent=2)
    print("bench-control: loop %.1f Hz, period p50 %.1f ms p99 %.1f ms, jitter %.2f ms; "
          "link command->MCU p50 %.2f ms p99 %.2f ms (rtt p50 %.2f ms)"
          % (results["loop_hz"], results["period_ms_p50"], results["period_ms_p99"], results["jitter_ms"],
             results["link_latency_ms_p50"], results["link_latency_ms_p99"], results["link_rtt_ms_p50"]))


if __name__ == "__main__":
    main()
