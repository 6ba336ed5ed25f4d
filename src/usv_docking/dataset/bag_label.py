"""``dataset_label_bag``: label a rosbag recorded with ``rosbag record``, exactly as the live data_logger would.

Record now, label later::

    rosbag record /camera/fisheye1/image_raw /camera/odom/sample -O run1.bag
    rosrun usv_docking dataset_label_bag run1.bag --out data/ [--dock-source param --dock-pose 3 1 0.5]

The bag's messages go, in bag order (the order ``rosbag record`` received
them), through the live node's synchronizer
(:class:`usv_docking.dataset.pairing.OfflinePairer`: message_filters'
ApproximateTimeSynchronizer with the same ``slop`` and queue size) into the
same :class:`~usv_docking.dataset.pairing.PairRecorder` (labels, filters,
scene folders). The parameters come from the same YAML as the node's
(``config/frames.yaml`` then ``config/data_logger.yaml``); options override them.

Dock sources: ``first_odometry`` (the first confident odometry pose of the
bag: the boat started docked) or ``param`` (``--dock-pose X Y YAW``). One bag
gives one scene, written as a new ``scene_NNN`` under ``--out``.

Exit status: 0 when the bag was labeled (even if every pair was filtered), 1
on bad options, configuration or an unreadable bag.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any, Dict, List, NamedTuple, Optional, Sequence

import yaml

from usv_docking.dataset.labels import LabelError
from usv_docking.dataset.pairing import DEFAULTS, LoggerSettings, OfflinePairer, PairRecorder, RecorderError
from usv_docking.dataset.store import DatasetError
from usv_docking.dock_memory import DockMemoryError

__all__ = ["BagLabelResult", "label_bag", "default_config_paths", "load_settings", "main"]

DEFAULT_IMAGE_TOPIC = "/camera/fisheye1/image_raw"
DEFAULT_ODOM_TOPIC = "/camera/odom/sample"


class BagLabelResult(NamedTuple):
    """What one labeled bag gave."""

    scenes: List[str]  #: scene folders written (one per dock marking; one for these dock sources)
    counts: Dict[str, int]  #: every counter (received, kept, each rejection reason, images_in, ...)
    rows: int  #: rows written


def _config_dir() -> str:
    # Installed or devel: rospkg knows the package; in a plain source checkout, the folder beside src/.
    source_tree = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "..", "config")
    try:
        import rospkg
    except ImportError:
        return os.path.normpath(source_tree)
    try:
        return os.path.join(rospkg.RosPack().get_path("usv_docking"), "config")
    except rospkg.ResourceNotFound:
        return os.path.normpath(source_tree)


def default_config_paths() -> List[str]:
    """``config/frames.yaml`` and ``config/data_logger.yaml`` of this package, in load order."""
    d = _config_dir()
    return [os.path.join(d, "frames.yaml"), os.path.join(d, "data_logger.yaml")]


def load_settings(paths: Sequence[str], overrides: Optional[Dict[str, Any]] = None) -> LoggerSettings:
    """Merge YAML files (later wins; keys the logger does not know are ignored) and ``overrides``; validate."""
    values: Dict[str, Any] = {}
    for path in paths:
        try:
            with open(path, encoding="utf-8") as f:
                data = yaml.safe_load(f) or {}
        except OSError as e:
            raise RecorderError("cannot read %s: %s" % (path, e)) from e
        except yaml.YAMLError as e:
            raise RecorderError("%s is not valid YAML: %s" % (path, e)) from e
        if not isinstance(data, dict):
            raise RecorderError("%s must hold a mapping of parameters" % path)
        values.update({k: v for k, v in data.items() if k in DEFAULTS})
    values.update(overrides or {})
    return LoggerSettings.from_dict(values)


def label_bag(
    bag_path: str,
    settings: LoggerSettings,
    image_topic: str = DEFAULT_IMAGE_TOPIC,
    odom_topic: str = DEFAULT_ODOM_TOPIC,
    progress: bool = True,
) -> BagLabelResult:
    """Pair, label and write one bag into a new scene under ``settings.output_dir``.

    Raises :class:`~usv_docking.dataset.pairing.RecorderError` for a bag that
    cannot be read or holds neither topic.
    """
    import rosbag  # only here: importing it pulls in a good part of ROS

    try:
        bag = rosbag.Bag(bag_path, "r")
    except (OSError, rosbag.ROSBagException) as e:
        raise RecorderError("cannot read bag %s: %s" % (bag_path, e)) from e
    with bag:
        info = bag.get_type_and_topic_info().topics
        missing = [t for t in (image_topic, odom_topic) if t not in info]
        if missing:
            raise RecorderError(
                "bag %s has no messages on %s (topics: %s)" % (bag_path, ", ".join(missing), ", ".join(sorted(info)))
            )
        total = bag.get_message_count(topic_filters=[image_topic, odom_topic])
        recorder = PairRecorder(
            settings,
            topics={"image": image_topic, "odometry": odom_topic},
            extra={"bag": os.path.basename(bag_path)},
        )
        # Offline the disk is not racing a crash: the table's periodic fsync is enough, and a
        # failed run is simply run again, so no per-image fsync.
        recorder.start()
        scenes: List[str] = []

        def on_pair(image_msg: Any, odom_msg: Any) -> None:
            recorder.handle_pair(image_msg, odom_msg, time.monotonic())
            if recorder.scene_path and recorder.scene_path not in scenes:
                scenes.append(recorder.scene_path)

        pairer = OfflinePairer(settings.pairing, on_pair)
        messages = bag.read_messages(topics=[image_topic, odom_topic])
        if progress:
            from tqdm import tqdm

            messages = tqdm(messages, total=total, unit="msg", desc=os.path.basename(bag_path))
        try:
            for topic, msg, _t in messages:
                if topic == odom_topic:
                    recorder.count("odometry_in")
                    recorder.observe_odometry(msg)
                    pairer.add_odometry(msg)
                else:
                    recorder.count("images_in")
                    pairer.add_image(msg)
        except rosbag.ROSBagException as e:
            raise RecorderError("bag %s is unreadable: %s" % (bag_path, e)) from e
        finally:
            rows = recorder.rows
            recorder.close()
    return BagLabelResult(scenes, recorder.totals(), rows)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``dataset_label_bag``: see the module docstring."""
    parser = argparse.ArgumentParser(
        prog="dataset_label_bag",
        description="Label a rosbag (fisheye images + T265 odometry) into a docking dataset, as the data_logger would.",
    )
    parser.add_argument("bag", help="bag file recorded with rosbag record")
    parser.add_argument("--out", required=True, help="dataset folder; a new scene_NNN is written inside it")
    parser.add_argument("--dock-source", choices=("first_odometry", "param"), help="default: the YAML's dock_source")
    parser.add_argument(
        "--dock-pose", nargs=3, type=float, metavar=("X", "Y", "YAW"), help="dock pose W_T_D [m, m, rad]"
    )
    parser.add_argument("--image-topic", default=DEFAULT_IMAGE_TOPIC, help="default: %(default)s")
    parser.add_argument("--odom-topic", default=DEFAULT_ODOM_TOPIC, help="default: %(default)s")
    parser.add_argument(
        "--config",
        action="append",
        metavar="YAML",
        help="parameter file(s), loaded in order (default: config/frames.yaml, config/data_logger.yaml)",
    )
    parser.add_argument("--slop", type=float, help="override the YAML's slop [s]")
    parser.add_argument("--sync-queue-size", type=int, help="override the YAML's sync_queue_size [messages]")
    parser.add_argument("--fsync-images", action="store_true", help="fsync every image (the live node's default)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)

    overrides: Dict[str, Any] = {"output_dir": args.out, "fsync_images": bool(args.fsync_images), "resume": False}
    if args.dock_source is not None:
        overrides["dock_source"] = args.dock_source
    if args.dock_pose is not None:
        overrides["dock_pose"] = list(args.dock_pose)
    if args.slop is not None:
        overrides["slop"] = args.slop
    if args.sync_queue_size is not None:
        overrides["sync_queue_size"] = args.sync_queue_size
    try:
        settings = load_settings(args.config or default_config_paths(), overrides)
        if settings.dock_source == "service":
            raise RecorderError("dock_source service needs a live operator; use --dock-source first_odometry or param")
        result = label_bag(args.bag, settings, args.image_topic, args.odom_topic, progress=not args.no_progress)
    except (RecorderError, LabelError, DockMemoryError, DatasetError) as e:
        print("dataset_label_bag: error: %s" % e, file=sys.stderr)
        return 1
    c = result.counts
    rejected = {k: v for k, v in c.items() if v and k not in ("received", "kept", "images_in", "odometry_in")}
    print(
        "%s: %d images, %d odometry, %d pairs, %d kept -> %s"
        % (args.bag, c["images_in"], c["odometry_in"], c["received"], result.rows, ", ".join(result.scenes) or "-")
    )
    if rejected:
        print("rejected: %s" % ", ".join("%s=%d" % kv for kv in rejected.items()))
    return 0
