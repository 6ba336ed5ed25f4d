"""sim_record: record a short simulated run straight to a rosbag (no master needed).

Runs the simulator in-process — the explorer driving, as in data collection,
or the boat drifting with neutral thrust — and writes exactly what sim_node
publishes: ``/camera/fisheye1/image_raw``, ``/camera/fisheye1/camera_info``,
``/camera/odom/sample``, ``/tf`` (odometry), ``/tf_static`` (mount),
``/clock`` and the ground truth ``/sim/ground_truth/odom``. The bag labels
with ``dataset_label_bag`` and replays with ``rosbag play --clock``.
"""

from __future__ import annotations

import argparse

import rosbag
from rosgraph_msgs.msg import Clock
from tf2_msgs.msg import TFMessage

from usv_docking.control.cascade import CascadeController, ControlInputs, ManualCommand, Mode
from usv_docking.nodes.sim import image_msg, odometry_msg, odometry_tf, stamp, transform_msg
from usv_docking.sim.config import load_boat_config, load_world_config
from usv_docking.sim.explorer import Explorer
from usv_docking.sim.simulation import Simulation
from usv_docking.sim.world import Scene


def record(path: str, seconds: float, seed: int = 0, explore: bool = True, progress: bool = True) -> int:
    """Write ``seconds`` of simulated time to ``path``; returns the number of images written."""
    boat, world = load_boat_config(None), load_world_config(None)
    scene = Scene.random(seed, world)
    explorer = Explorer(scene.dock_pose, seed=seed)
    sim = Simulation(boat, world, scene, start_pose=explorer.random_start(), seed=seed)
    ctrl = CascadeController()
    info = sim.camera_info()
    images = 0
    try:
        from tqdm import tqdm
        bar = tqdm(total=int(seconds * 30), desc="frames", unit="frame") if progress else None
    except ImportError:
        bar = None
    with rosbag.Bag(path, "w") as bag:
        t0 = stamp(0.0)
        m = sim.mount
        bag.write("/tf_static", TFMessage([transform_msg("camera_pose_frame", "base_link", m.base_T_pose.inverse(), t0),
                                           transform_msg("base_link", "camera_fisheye1_optical_frame",
                                                         m.base_T_optical, t0)]), t0)
        while sim.t < seconds:
            if explore:
                v, w = explorer.command(sim.t, sim.true_pose())
                out = ctrl.step(ControlInputs(now=sim.t, mode=Mode.MANUAL, manual=ManualCommand(v, w, sim.t)))
                sim.step(out.pwm_left, out.pwm_right, 1.0 / 200.0)
            else:
                sim.step(1500.0, 1500.0, 1.0 / 200.0)
            t = stamp(sim.t)
            bag.write("/clock", Clock(clock=t), t)
            if sim.odometry_due():
                s = sim.sample_odometry()
                if s is not None:
                    od = odometry_msg(s, "camera_odom_frame", "camera_pose_frame")
                    bag.write("/camera/odom/sample", od, t)
                    tf = odometry_tf(od, s)
                    if tf is not None:
                        bag.write("/tf", TFMessage([tf]), t)
            if sim.image_due():
                t_img, img = sim.render_image()
                bag.write("/camera/fisheye1/image_raw", image_msg(img, "camera_fisheye1_optical_frame",
                                                                   stamp(t_img)), t)
                ci = _camera_info(info, stamp(t_img))
                bag.write("/camera/fisheye1/camera_info", ci, t)
                truth = sim.world_T_base()
                gt = odometry_msg(_Truth(sim, truth), "sim_world", "base_link")
                bag.write("/sim/ground_truth/odom", gt, t)
                images += 1
                if bar is not None:
                    bar.update(1)
    if bar is not None:
        bar.close()
    return images


def _camera_info(ci, t):
    from sensor_msgs.msg import CameraInfo

    m = CameraInfo()
    m.header.stamp = t
    m.header.frame_id = "camera_fisheye1_optical_frame"
    m.width, m.height, m.distortion_model = ci.width, ci.height, ci.distortion_model
    m.D, m.K, m.R, m.P = list(ci.D), list(ci.K), list(ci.R), list(ci.P)
    return m


class _Truth:
    """Shaped like a VioSample so odometry_msg can write the ground truth."""

    def __init__(self, sim, tf):
        self.time = sim.t
        self.position = tuple(float(v) for v in tf.t)
        self.orientation = tf.quaternion()
        u, v, r = sim.true_velocity()
        self.linear_velocity, self.angular_velocity = (u, v, 0.0), (0.0, 0.0, r)
        self.pose_covariance = self.twist_covariance = [0.0] * 36


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="sim_record", description=__doc__.split("\n\n")[0])
    p.add_argument("bag", help="rosbag to write")
    p.add_argument("--seconds", type=float, default=20.0, help="simulated seconds [20]")
    p.add_argument("--seed", type=int, default=0, help="scene seed [0]")
    p.add_argument("--drift", action="store_true", help="neutral thrust instead of the explorer")
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    n = record(a.bag, a.seconds, a.seed, explore=not a.drift, progress=not a.quiet)
    print("sim_record: %d images, %.1f s of simulated time -> %s" % (n, a.seconds, a.bag))
    return 0


__all__ = ["record", "main"]
