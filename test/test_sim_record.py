"""sim_record writes a bag with the T265's topics that the bag labeler turns into a dataset."""

from __future__ import annotations

import os
import subprocess

import rosbag

from usv_docking.dataset.store import load_dataset
from usv_docking.nodes.sim_record import record


def test_recorded_bag_has_the_t265_topics_and_labels(tmp_path):
    bag_path = str(tmp_path / "sim.bag")
    n = record(bag_path, 3.0, seed=2, progress=False)
    assert n == 91  # 30 Hz over 3 s, the first frame at t = 0
    with rosbag.Bag(bag_path) as bag:
        info = bag.get_type_and_topic_info().topics
        assert info["/camera/fisheye1/image_raw"].msg_type == "sensor_msgs/Image"
        assert info["/camera/odom/sample"].message_count >= 590
        assert info["/camera/fisheye1/camera_info"].message_count == n
        _, img, _ = next(bag.read_messages(topics=["/camera/fisheye1/image_raw"]))
        assert (img.encoding, img.width, img.height) == ("mono8", 848, 800)
    out = str(tmp_path / "data")
    # Labeled later with the same pairing and label code as the live logger; the dock is
    # given explicitly (this run does not start docked).
    r = subprocess.run(["rosrun", "usv_docking", "dataset_label_bag", bag_path, "--out", out, "--dock-source", "param",
                        "--dock-pose", "4.0", "0.0", "0.0", "--no-progress"],
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=300,
                       env=dict(os.environ))
    assert r.returncode == 0, r.stdout
    ds = load_dataset(out)
    assert not ds.issues
    assert len(ds) > 5
