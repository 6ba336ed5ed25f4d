"""The offline bag labeler gives the same pairs as the live data_logger on the same bag.

The bag is written with the rosbag Python API the way ``rosbag record`` writes
one: every message under its receive time, interleaved in receive order, the
images arriving 20 ms after their stamp and the odometry 2 ms after its own.

The stamps make the pairing unambiguous: odometry k is stamped T0 + k * 5 ms,
each image 1 ms after the odometry sample of its tick, and the slop is 2 ms.
So exactly one odometry sample (1 ms away; the next ones are 4 and 6 ms away)
lies within the slop of each image, and at most one image (they are >= 30 ms
apart) within the slop of each odometry sample: whatever order the two TCP
streams of the live node deliver them in, the synchronizer forms the same
pairs, in the same order, as it does on the bag order offline.
"""

from __future__ import annotations

import hashlib
import math
import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

rospy = pytest.importorskip("rospy")
rosbag = pytest.importorskip("rosbag")
from nav_msgs.msg import Odometry  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

from usv_docking.dataset.bag_label import default_config_paths, label_bag, load_settings, main  # noqa: E402
from usv_docking.dataset.labels import LabelerConfig  # noqa: E402
from usv_docking.dataset.pairing import (  # noqa: E402
    DEFAULTS,
    DropOldestQueue,
    LoggerSettings,
    OfflinePairer,
    PairingConfig,
    RecorderError,
)
from usv_docking.dataset.store import load_scene  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from rosmaster import rosmaster  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
IMAGE_TOPIC = "/camera/fisheye1/image_raw"
ODOM_TOPIC = "/camera/odom/sample"
T0_NS = 1_700_000_000 * 10**9
W, H = 64, 48
SLOP = 0.002
DOCK = [0.3, -0.2, 0.1]
# The bag's images are small (fast test); everything else is config/data_logger.yaml's.
OVERRIDES = {
    "slop": SLOP,
    "filters": dict(yaml.safe_load(open(os.path.join(ROOT, "config", "data_logger.yaml")))["filters"],
                    image_width=W, image_height=H),
}


def _stamp(ns):
    return rospy.Time(ns // 10**9, ns % 10**9)


def _odometry(ns, x, y, yaw, vx=0.0, wz=0.0, nan=False, variance=0.01):
    m = Odometry()
    m.header.stamp = _stamp(ns)
    m.header.frame_id = "camera_odom_frame"
    m.child_frame_id = "camera_pose_frame"
    m.pose.pose.position.x = float("nan") if nan else x
    m.pose.pose.position.y = y
    m.pose.pose.orientation.z, m.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    m.pose.covariance[0] = m.pose.covariance[7] = m.pose.covariance[35] = variance
    m.twist.twist.linear.x, m.twist.twist.angular.z = vx, wz
    return m


def _image(ns, i, encoding="mono8"):
    m = Image()
    m.header.stamp = _stamp(ns)
    m.header.frame_id = "camera_fisheye1_optical_frame"
    m.height, m.width, m.encoding = H, W, encoding
    m.step = W * (3 if encoding == "rgb8" else 1)
    m.data = bytes(((i * 7 + r * 3 + c) % 256) for r in range(H) for c in range(m.step))
    return m


def write_bag(path, seconds=3.0):
    """A bag as rosbag record writes it; returns the image stamps (ns) in the bag."""
    msgs = []
    n = int(seconds * 200)
    images = []
    for k in range(n):
        ns = T0_NS + k * 5_000_000
        t = k * 0.005
        moving = t > 0.5  # docked and still for 0.5 s (the motion filter drops those duplicates)
        tm = max(0.0, t - 0.5)
        x, y, yaw = 1.2 * tm, 0.3 * math.sin(tm), 0.2 * tm
        nan = 300 <= k <= 302  # a NaN burst around the image of tick 300
        low = 400 <= k <= 402  # a low-confidence burst (medium tracker confidence)
        odom = _odometry(ns, x, y, yaw, 1.2 if moving else 0.0, 0.2 if moving else 0.0, nan=nan,
                         variance=0.1 if low else 0.01)
        msgs.append((ns + 2_000_000, ODOM_TOPIC, odom))
        if k == 0 or (k * 30) // 200 != ((k - 1) * 30) // 200:
            i = len(images)
            ins = ns + 1_000_000
            enc = "rgb8" if i == 40 else "mono8"
            msgs.append((ins + 20_000_000, IMAGE_TOPIC, _image(ins, i, enc)))
            images.append(ins)
    msgs.sort(key=lambda m: m[0])
    with rosbag.Bag(path, "w") as bag:
        for t_ns, topic, msg in msgs:
            bag.write(topic, msg, t=_stamp(t_ns))
    return images


def _rows(scene):
    return [(r.stamp_ns, r.odom_stamp_ns, r.label_x, r.label_y, r.label_yaw, r.odom_x, r.odom_y, r.odom_yaw,
             r.speed, r.yaw_rate, r.skew) for r in scene.records]


def _image_digests(scene):
    out = []
    for r in scene.records:
        with open(scene.image_path(r), "rb") as f:
            out.append(hashlib.sha256(f.read()).hexdigest())
    return out


@pytest.fixture(scope="module")
def bag_path(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("bag") / "run.bag")
    write_bag(path)
    return path


@pytest.fixture(scope="module")
def overrides_yaml(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("cfg") / "overrides.yaml")
    with open(path, "w") as f:
        yaml.safe_dump(OVERRIDES, f)
    return path


@pytest.fixture(scope="module")
def offline(bag_path, overrides_yaml, tmp_path_factory):
    """The CLI, run as the user runs it."""
    out = str(tmp_path_factory.mktemp("offline"))
    cmd = ["rosrun", "usv_docking", "dataset_label_bag", bag_path, "--out", out, "--dock-source", "param",
           "--dock-pose"] + [str(v) for v in DOCK] + ["--config"] + default_config_paths()[:1] + [
           "--config", default_config_paths()[1], "--config", overrides_yaml, "--no-progress"]
    r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=120)
    assert r.returncode == 0, r.stdout
    return load_scene(os.path.join(out, "scene_000"), verify_images=True), r.stdout


def test_offline_labels_the_bag(offline):
    scene, stdout = offline
    assert scene.issues == []
    assert "kept" in stdout and "scene_000" in stdout, stdout
    c = scene.meta.counts
    assert c["bad_encoding"] == 1
    assert c["odom_nonfinite"] == 1
    assert c["odom_low_confidence"] == 1
    assert c["too_little_motion"] >= 10  # the docked, still start
    assert c["received"] == c["images_in"] == 90, "every image of the bag pairs"
    assert c["kept"] == c["rows"] == len(scene) > 30
    assert scene.meta.dock_source == "parameter"
    assert tuple(scene.meta.dock_pose) == pytest.approx(DOCK)
    assert scene.meta.extra["bag"] == "run.bag"
    assert scene.meta.extra["pairing"] == {"slop": SLOP, "sync_queue_size": DEFAULTS["sync_queue_size"]}
    # The mount comes from config/frames.yaml, the same file the node loads.
    frames = yaml.safe_load(open(default_config_paths()[0]))
    assert tuple(scene.meta.camera_T_base) == pytest.approx(frames["base_in_pose_frame"])
    for r in scene.records:
        assert r.stamp_ns - r.odom_stamp_ns == 1_000_000  # the unique odometry within the slop


def test_live_node_gives_the_same_pairs(bag_path, offline, tmp_path):
    """rosbag play into the real data_logger_node under a test master: same pairs, labels, images, counts."""
    off_scene, _ = offline
    out = str(tmp_path / "live")
    with rosmaster() as env:
        import rosgraph

        master = rosgraph.Master("/test_bag_labeler", master_uri=env["ROS_MASTER_URI"])
        params = {}
        for path in default_config_paths():
            params.update(yaml.safe_load(open(path)))
        params.update(OVERRIDES, output_dir=out, dock_source="param", dock_pose=DOCK)
        for k, v in params.items():
            master.setParam("/data_logger/" + k, v)
        node = subprocess.Popen(
            ["rosrun", "usv_docking", "data_logger_node", "__name:=data_logger", "image:=" + IMAGE_TOPIC,
             "odom:=" + ODOM_TOPIC], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            play = subprocess.run(["rosbag", "play", "--wait-for-subscribers", "-q", bag_path], env=env,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=120)
            assert play.returncode == 0, play.stdout
            table = os.path.join(out, "scene_000", "labels.csv")
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:
                if os.path.exists(table) and sum(1 for _ in open(table)) - 1 >= len(off_scene):
                    break
                time.sleep(0.1)
            time.sleep(0.5)
        finally:
            node.send_signal(signal.SIGINT)
            log, _ = node.communicate(timeout=30)
    assert node.returncode == 0, log
    live = load_scene(os.path.join(out, "scene_000"), verify_images=True)
    assert live.issues == []
    assert _rows(live) == _rows(off_scene), log
    assert _image_digests(live) == _image_digests(off_scene)
    for key in ("received", "kept", "bad_encoding", "odom_nonfinite", "odom_low_confidence", "too_little_motion",
                "images_in", "odometry_in", "rows"):
        assert live.meta.counts[key] == off_scene.meta.counts[key], key
    assert live.meta.counts["queue_drops"] == 0


def test_first_odometry_dock_is_the_first_confident_pose(bag_path, tmp_path):
    settings = load_settings(default_config_paths(), dict(OVERRIDES, output_dir=str(tmp_path), fsync_images=False,
                                                          dock_source="first_odometry"))
    result = label_bag(bag_path, settings, progress=False)
    scene = load_scene(result.scenes[0])
    assert scene.issues == []
    assert scene.meta.dock_source == "first_pose"
    # The bag starts still at the origin; base_link hangs base_in_pose_frame below camera_pose_frame.
    mount = settings.mount
    assert tuple(scene.meta.dock_pose) == pytest.approx((mount.x, mount.y, mount.yaw))
    assert result.rows == len(scene)


def test_cli_errors_are_one_line_and_exit_1(bag_path, tmp_path, capsys):
    assert main([bag_path, "--out", str(tmp_path), "--dock-source", "param", "--no-progress"]) == 1
    assert "needs ~dock_pose" in capsys.readouterr().err
    assert main([bag_path, "--out", str(tmp_path), "--image-topic", "/nope", "--no-progress"]) == 1
    assert "no messages on /nope" in capsys.readouterr().err
    assert main([str(tmp_path / "missing.bag"), "--out", str(tmp_path), "--no-progress"]) == 1
    assert "cannot read bag" in capsys.readouterr().err


def test_config_yaml_matches_the_code_defaults():
    """config/data_logger.yaml documents every parameter with the defaults the node uses."""
    data = yaml.safe_load(open(os.path.join(ROOT, "config", "data_logger.yaml")))
    assert set(data) == set(DEFAULTS) - {"dock_pose", "world_frame", "base_frame", "base_in_pose_frame"}
    for k, v in data.items():
        if k != "filters":
            assert v == DEFAULTS[k], k
    assert LabelerConfig.from_dict(data["filters"]) == LabelerConfig()
    assert set(data["filters"]) == set(LabelerConfig().to_dict())
    LoggerSettings.from_dict(data)


@pytest.mark.parametrize("values,message", [
    ({"slop": 0}, "~slop must be in (0, 1]"),
    ({"sync_queue_size": 0}, "~sync_queue_size must be an integer >= 1"),
    ({"queue_size": 2.5}, "~queue_size must be an integer"),
    ({"dock_source": "gps"}, "~dock_source must be one of"),
    ({"dock_source": "param"}, "needs ~dock_pose"),
    ({"filters": [1]}, "~filters must be a mapping"),
    ({"png_level": 12}, "~png_level must be an integer in 0 .. 9"),
    ({"autostart": "yes"}, "~autostart must be true or false"),
    ({"flush_interval": -1}, "~flush_interval must be a positive number"),
])
def test_bad_settings_are_named(values, message):
    with pytest.raises(ValueError, match=None) as e:
        LoggerSettings.from_dict(values)
    assert message in str(e.value)


def test_offline_pairer_is_the_approximate_time_synchronizer():
    pairs = []
    p = OfflinePairer(PairingConfig(slop=0.002, queue_size=10), lambda i, o: pairs.append((i, o)))
    odoms = [_odometry(T0_NS + k * 5_000_000, 0, 0, 0) for k in range(6)]
    img = _image(T0_NS + 2 * 5_000_000 + 1_000_000, 0)
    p.add_image(img)  # before its odometry, as a slow image stream delivers it
    for o in odoms:
        p.add_odometry(o)
    assert pairs == [(img, odoms[2])]
    with pytest.raises(RecorderError):
        PairingConfig(slop=0.0).validated()


def test_drop_oldest_queue_counts_what_it_drops():
    q = DropOldestQueue(2)
    assert not q.put(1) and not q.put(2)
    assert q.put(3)  # 1 dropped
    assert q.dropped == 1 and len(q) == 2
    assert q.get(0.0) == 2 and q.get(0.0) == 3 and q.get(0.0) is None


def test_resume_takes_the_scenes_dock_and_refuses_another_mount(bag_path, tmp_path):
    """PairRecorder.resume_latest (the node's ~resume): same dock, numbering continued; wrong mount refused."""
    from usv_docking.dataset.pairing import PairRecorder

    base = dict(OVERRIDES, output_dir=str(tmp_path), fsync_images=False, dock_source="param", dock_pose=DOCK)
    first = label_bag(bag_path, load_settings(default_config_paths(), base), progress=False)
    # Resuming under first_odometry must not mark a new dock.
    rec = PairRecorder(load_settings(default_config_paths(), dict(base, dock_source="first_odometry")))
    assert rec.resume_latest() == first.scenes[0]
    assert tuple(rec.scene_dock) == pytest.approx(DOCK)
    rec.start()
    assert rec.writer is not None and rec.writer.next_index == first.rows
    rec.close()
    assert sorted(os.listdir(str(tmp_path))) == ["scene_000"]
    other = PairRecorder(load_settings(default_config_paths(), dict(base, base_in_pose_frame=[0.1, 0.0, 0.0])))
    with pytest.raises(RecorderError, match="mount"):
        other.resume_latest()
    empty = PairRecorder(load_settings(default_config_paths(), dict(base, output_dir=str(tmp_path / "none"))))
    assert empty.resume_latest() is None
