"""What the operator's view costs: pbvs_node's ~markers and ndpe_node's ~overlay, in % of one core.

Two measurements, both written to bench/results/viz.json:

1. The library on its own (median of many calls): building one cycle's MarkerArray
   (the dock, the hull, 30 recent estimates with ellipses, the status text) and
   serialising it, and drawing one overlay on a rendered 848 x 800 fisheye frame and
   packing it into an Image. At 10 Hz that is the cost with rviz subscribed.
2. The nodes end to end: pbvs_node and ndpe_node (models/ndpe.pt) on the scripted
   docking of the rviz test (test/rviz_scene.py, frames at 10 Hz), their CPU time read
   from /proc over a window with nobody subscribed to ~markers and ~overlay, then over
   one with a subscriber to both (this process). The difference is what the drawing
   costs; with nobody subscribed the nodes only check ``get_num_connections()``.

    python bench/bench_viz.py [--window 20]      (make bench-viz)
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from io import BytesIO

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "test"))
OUT = os.path.join(ROOT, "bench", "results", "viz.json")


def median_ms(fn, n):
    fn()
    ts = []
    for _ in range(n):
        t0 = time.process_time()
        fn()
        ts.append(time.process_time() - t0)
    return 1e3 * float(np.median(ts))


def library():
    from genpy import Time
    from sensor_msgs.msg import Image

    from usv_docking.dock_model import load_dock_model
    from usv_docking.geometry import Pose2D, relative_pose
    from usv_docking.pbvs.dock_filter import DockEstimate, FilterUpdate
    from usv_docking.pbvs.success import HullGeometry
    from usv_docking.sim.render import Renderer
    from usv_docking.sim.simulation import Simulation
    from usv_docking.viz.markers import MarkerScene, build_markers, estimate_view, status_text
    from usv_docking.viz.overlay import draw_overlay

    dock = load_dock_model()
    rng = np.random.default_rng(0)
    ests = [estimate_view(DockEstimate(1.0, Pose2D(3.0, 0.1, 0.0), Pose2D(5 + rng.normal(0, .1), 1.0, 0.1),
                                       (0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.002)),
                          FilterUpdate(k % 5 != 0, "accepted" if k % 5 else "chi2", "", 1.0)) for k in range(30)]
    rules = {"back_outs": 0, "holds": 0, "pushes": 0, "reapproaches": 0, "searches": 1}

    def markers():
        scene = MarkerScene("camera_odom_frame", Time(10, 0), dock, HullGeometry(), belief=Pose2D(5, 1, 0.1),
                            truth=Pose2D(5.1, 1, 0.1), boat=Pose2D(2, 0.5, 0.2), predock=Pose2D(1.75, 0.7, 0.1),
                            goal=Pose2D(2.5, 0.6, 0.1), estimates=ests,
                            status=status_text("FINAL", 1.2, 0.05, 120, 8, rules, "FINAL: 1.2 m to go"))
        build_markers(scene).serialize(BytesIO())

    sim = Simulation.from_files(seed=3, render=False)
    boat = sim.dock_pose.compose(Pose2D(-3.0, 0.3, 0.1))
    img = Renderer(sim.scene, sim.camera, sim.mount, sim.world_config.render).render(boat)
    rel = relative_pose(boat, sim.dock_pose)
    kp, sc = rng.uniform(100, 700, (16, 2)), rng.uniform(0, 1, 16)

    def overlay():
        out = draw_overlay(img, sim.camera, sim.mount.base_T_optical, dock, estimate=rel,
                           belief=rel.compose(Pose2D(0.1, 0.05, 0.02)), keypoints=kp, scores=sc, threshold=0.4,
                           lines=["estimate 3.0 m", "belief", "keypoints 9 of 16"])
        m = Image(height=out.shape[0], width=out.shape[1], encoding="bgr8", step=3 * out.shape[1],
                  data=out.tobytes())
        m.serialize(BytesIO())

    mk, ov = median_ms(markers, 200), median_ms(overlay, 100)
    return {"markers_ms": round(mk, 3), "overlay_ms": round(ov, 3),
            "markers_10hz_core_pct": round(mk, 2), "overlay_10hz_core_pct": round(ov, 2),
            "note": "median CPU time of one call (process_time); at 10 Hz, ms per call = % of one core"}


def cpu_seconds(pid):
    with open("/proc/%d/stat" % pid) as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def end_to_end(window):
    from rosmaster import rosmaster

    model = os.path.join(ROOT, "models", "ndpe.pt")
    procs = {}
    with rosmaster() as env:
        try:
            for args in (["load", os.path.join(ROOT, "config", "pbvs.yaml"), "/pbvs"],
                         ["load", os.path.join(ROOT, "config", "frames.yaml"), "/pbvs"],
                         ["set", "/pbvs/node/autostart", "true"],
                         ["load", os.path.join(ROOT, "config", "frames.yaml"), "/ndpe"], ["set", "/ndpe/model", model]):
                subprocess.run(["rosparam"] + args, env=env, check=True, timeout=30)
            null = subprocess.DEVNULL
            procs["scene"] = subprocess.Popen([sys.executable, os.path.join(ROOT, "test", "rviz_scene.py"),
                                               "_image_rate:=10"], env=env, stdout=null, stderr=null)
            procs["pbvs"] = subprocess.Popen(["rosrun", "usv_docking", "pbvs_node", "__name:=pbvs",
                                              "estimate:=/estimator/estimate"], env=env, stdout=null, stderr=null)
            procs["ndpe"] = subprocess.Popen(["rosrun", "usv_docking", "ndpe_node", "__name:=ndpe",
                                              "image:=/camera/fisheye1/image_raw",
                                              "camera_info:=/camera/fisheye1/camera_info"], env=env,
                                             stdout=null, stderr=null)
            os.environ.update({k: env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOSTNAME")})
            import rospy
            from sensor_msgs.msg import Image
            from visualization_msgs.msg import MarkerArray

            rospy.init_node("bench_viz", anonymous=True, disable_signals=True)
            # The scene renders only while someone takes its frames: wait for ndpe_node to, then for its warm-up.
            import rosgraph

            master, t_wait = rosgraph.Master("/bench_viz"), time.monotonic()
            while not any(topic == "/camera/fisheye1/image_raw" and "/ndpe" in subs
                          for topic, subs in master.getSystemState()[1]):
                if time.monotonic() - t_wait > 180:
                    raise RuntimeError("ndpe_node did not subscribe to the frames in 180 s")
                time.sleep(1.0)
            time.sleep(8.0)

            def measure(subscribe):
                counts = {"markers": 0, "overlay": 0}
                subs = []
                if subscribe:
                    subs = [rospy.Subscriber("/pbvs/markers", MarkerArray,
                                             lambda _m: counts.__setitem__("markers", counts["markers"] + 1)),
                            rospy.Subscriber("/ndpe/overlay", Image,
                                             lambda _m: counts.__setitem__("overlay", counts["overlay"] + 1),
                                             buff_size=2 ** 22)]
                    time.sleep(3.0)
                    counts.update(markers=0, overlay=0)
                c0 = {n: cpu_seconds(procs[n].pid) for n in ("pbvs", "ndpe")}
                t0 = time.monotonic()
                time.sleep(window)
                dt = time.monotonic() - t0
                out = {n + "_core_pct": round(100 * (cpu_seconds(procs[n].pid) - c0[n]) / dt, 1)
                       for n in ("pbvs", "ndpe")}
                out.update({k + "_hz": round(v / dt, 1) for k, v in counts.items()})
                for s in subs:
                    s.unregister()
                time.sleep(2.0)
                return out

            idle = measure(False)
            busy = measure(True)
            idle2 = measure(False)
        finally:
            for p in procs.values():
                p.terminate()
            for p in procs.values():
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
    return {"nobody_subscribed": idle, "subscribed": busy, "nobody_subscribed_again": idle2,
            "window_s": window,
            "drawing_core_pct": {n: round(busy[n + "_core_pct"] - 0.5 * (idle[n + "_core_pct"]
                                                                           + idle2[n + "_core_pct"]), 1)
                                 for n in ("pbvs", "ndpe")}}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--window", type=float, default=20.0, help="seconds per CPU measurement [20]")
    a = p.parse_args(argv)
    from usv_docking.hostinfo import machine_description

    lib = library()
    e2e = end_to_end(a.window)
    out = {"library": lib, "nodes": e2e, "machine": machine_description(),
           "command": "python bench/bench_viz.py --window %g" % a.window}
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    with open(OUT, "w") as f:
        json.dump(out, f, indent=1)
    d = e2e["drawing_core_pct"]
    print("bench-viz: markers %.2f ms, overlay %.2f ms per call (10 Hz: %.1f %% + %.1f %% of a core); nodes: "
          "drawing with a subscriber pbvs %+.1f %%, ndpe %+.1f %% of a core (markers %.1f Hz, overlay %.1f Hz) -> %s"
          % (lib["markers_ms"], lib["overlay_ms"], lib["markers_10hz_core_pct"], lib["overlay_10hz_core_pct"],
             d["pbvs"], d["ndpe"], e2e["subscribed"]["markers_hz"], e2e["subscribed"]["overlay_hz"],
             os.path.relpath(OUT, ROOT)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
