"""sim_node's camera feed options (what bench-ndpe uses): ``~camera_rate`` sets the frame rate, and
``~camera_replay`` N renders N frames, then publishes those same frames again in a loop."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

sys.path.insert(0, os.path.dirname(__file__))
from rosmaster import rosmaster  # noqa: E402

LISTEN = textwrap.dedent("""
    import hashlib, json, time
    import rospy
    from sensor_msgs.msg import Image
    got = []
    rospy.init_node("feed_listener")
    rospy.Subscriber("/camera/fisheye1/image_raw", Image,
                     lambda m: got.append((m.header.stamp.to_sec(), hashlib.sha1(m.data).hexdigest(),
                                           m.width, m.height, m.encoding, m.header.seq)),
                     queue_size=100, buff_size=2 ** 26)
    deadline = time.monotonic() + 60
    while len(got) < 25 and time.monotonic() < deadline:
        time.sleep(0.05)
    print(json.dumps(got))
""")


def test_replayed_frames_loop_at_the_set_rate():
    with rosmaster() as env:
        sim = subprocess.Popen(["rosrun", "usv_docking", "sim_node", "_camera_replay:=4", "_camera_rate:=60",
                                "_realtime_factor:=1.0"], env=env, stdout=subprocess.DEVNULL,
                               stderr=subprocess.STDOUT)
        try:
            out = subprocess.run([sys.executable, "-c", LISTEN], env=env, capture_output=True, text=True,
                                 timeout=120)
        finally:
            sim.terminate()
            sim.wait(timeout=30)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert len(got) >= 25, out.stderr[-2000:]
    stamps = [g[0] for g in got]
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    # 60 Hz of simulated time, on the 200 Hz physics grid (15 or 20 ms apart; a frame or two can be
    # lost while the subscription connects).
    assert all(d > 0.0 for d in gaps), gaps
    assert sum(1 for d in gaps if 0.0149 < d < 0.0201) >= 0.8 * len(gaps), gaps
    assert abs(sorted(gaps)[len(gaps) // 2] - 1.0 / 60.0) < 0.004, gaps
    assert all(g[2:5] == [848, 800, "mono8"] for g in got)
    # After the first 4 frames (rendered), the stream repeats them: 4 distinct images in a cycle of 4.
    # The publisher's sequence number places each frame in the cycle, so a frame lost on a loaded box
    # does not shift the comparison.
    hashes = [g[1] for g in got]
    assert len(set(hashes)) == 4
    by_slot: dict = {}
    for g in got:
        by_slot.setdefault(g[5] % 4, set()).add(g[1])
    assert all(len(h) == 1 for h in by_slot.values()), by_slot
    assert len(by_slot) == 4
