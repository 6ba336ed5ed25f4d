"""The scene format: file names, the ``labels.csv`` columns and rows, ``meta.yaml``'s content.

Layout (one folder per scene; a dataset is a folder of scene folders)::

    data/
      scene_000/
        meta.yaml          dock pose, mount, frames, topics, image size, software version, counts
        labels.csv         one header row, then one row per pair (UTF-8, "\\n" line ends)
        images/000000.png  the image as received: mono8, lossless 8-bit grey PNG
        images/000001.png
        quarantine/        only after a repair: orphan images and dropped rows, kept for forensics
      scene_001/ ...

``labels.csv`` columns (:data:`COLUMNS`, in this order; extra columns such as
``augmentation`` may follow)::

    index          int    row number, also the image number (images/%06d.png)
    image          str    image path relative to the scene folder
    stamp_ns       int    image stamp [ns since the epoch]
    label_x        float  dT = B_T_D: the dock in base_link, x [m]
    label_y        float  ... y [m]
    label_yaw      float  ... yaw [rad], in (-pi, pi]
    odom_x         float  W_T_P as received: camera_pose_frame in the world, x [m]
    odom_y         float  ... y [m]
    odom_yaw       float  ... yaw [rad]
    speed          float  planar speed of base_link [m/s]
    distance       float  |(label_x, label_y)| [m]
    skew           float  image stamp - odometry stamp [s]
    odom_stamp_ns  int    odometry stamp [ns]
    yaw_rate       float  yaw rate [rad/s]

Load it with pandas::

    import pandas as pd
    df = pd.read_csv("data/scene_000/labels.csv")
    df["path"] = "data/scene_000/" + df["image"]

This module holds the types and the text of a row (:class:`SceneMeta`,
:class:`LabelRecord`, :func:`format_row`, :func:`parse_row`); reading and
writing files is :mod:`~usv_docking.dataset.reader` and
:mod:`~usv_docking.dataset.writer`.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from typing import Any, Dict, List, Mapping, NamedTuple, Optional, Sequence, Tuple

import usv_docking
from usv_docking.dataset.labels import IDENTITY_POSE, PairLabel
from usv_docking.geometry import GeometryError, Pose2D

__all__ = [
    "FORMAT",
    "COLUMNS",
    "LABELS_FILE",
    "META_FILE",
    "IMAGES_DIR",
    "QUARANTINE_DIR",
    "LOCK_FILE",
    "TMP_SUFFIX",
    "IMAGE_RE",
    "MAX_META_BYTES",
    "MAX_META_DEPTH",
    "DatasetError",
    "DatasetIssue",
    "image_name",
    "SceneMeta",
    "LabelRecord",
    "Header",
    "csv_line",
    "format_row",
    "parse_header",
    "parse_row",
]

#: Written into meta.yaml; bump when the table changes incompatibly.
FORMAT = "usv_docking.dataset/1"
LABELS_FILE = "labels.csv"
META_FILE = "meta.yaml"
IMAGES_DIR = "images"
QUARANTINE_DIR = "quarantine"
LOCK_FILE = ".lock"

#: Required columns of labels.csv, in the order the writer writes them.
COLUMNS = (
    "index",
    "image",
    "stamp_ns",
    "label_x",
    "label_y",
    "label_yaw",
    "odom_x",
    "odom_y",
    "odom_yaw",
    "speed",
    "distance",
    "skew",
    "odom_stamp_ns",
    "yaw_rate",
)
_INT_COLUMNS = ("index", "stamp_ns", "odom_stamp_ns")
_FLOAT_COLUMNS = tuple(c for c in COLUMNS if c not in _INT_COLUMNS and c != "image")
_ANGLE_COLUMNS = ("label_yaw", "odom_yaw")
_NONNEGATIVE_COLUMNS = ("speed", "distance")

#: An image file name the writer makes (``%06d.png``, more digits past a million).
IMAGE_RE = re.compile(r"^(\d{6,})\.png$")
#: Largest meta.yaml read [bytes]; a scene's is about 1 KiB, plus ~0.2 KiB per repair.
MAX_META_BYTES = 1 << 20
#: Deepest nesting of mappings and lists read from meta.yaml; the writer's is 3. PyYAML's pure
#: Python composer recurses per level (RecursionError near 300, the C one crashes the process) and
#: its scanner is quadratic in the depth of flow collections, so deeper text is refused first.
MAX_META_DEPTH = 32
#: Suffix of the hidden temp files written before a rename (``.NAME.tmp``); a repair removes strays.
TMP_SUFFIX = ".tmp"


class DatasetError(Exception):
    """A dataset, scene or file that cannot be used (bad header, unreadable meta, locked scene, ...)."""


class DatasetIssue(NamedTuple):
    """One problem found while reading a scene: where (file, line) and what."""

    path: str
    line: int  #: 1-based line number in ``path`` (the header is line 1); 0 when not about a line
    #: short category: truncated, column_count, bad_value, label_mismatch, missing_image, duplicate, bad_image, meta, orphan
    kind: str
    message: str
    raw: str = ""  #: the offending line's text, when there is one

    def __str__(self) -> str:
        where = "%s:%d" % (self.path, self.line) if self.line else self.path
        return "%s: %s" % (where, self.message)


def image_name(index: int) -> str:
    """Relative path of image ``index`` in its scene: ``images/%06d.png``."""
    return "%s/%06d.png" % (IMAGES_DIR, index)




# ----------------------------------------------------------------------------
# meta.yaml


def _default_frames() -> Dict[str, str]:
    return {
        "world": "camera_odom_frame",
        "odom_child": "camera_pose_frame",
        "base": "base_link",
        "image": "camera_fisheye1_optical_frame",
    }


def _default_topics() -> Dict[str, str]:
    return {"image": "/camera/fisheye1/image_raw", "odometry": "/camera/odom/sample"}


def _pose_to_dict(p: Pose2D) -> Dict[str, float]:
    return {"x": float(p.x), "y": float(p.y), "yaw": float(p.yaw)}


def _pose_from_dict(d: Any, what: str) -> Pose2D:
    try:
        return Pose2D.make(d["x"], d["y"], d["yaw"])
    except (KeyError, TypeError, ValueError, GeometryError) as e:
        raise DatasetError("%s must be a mapping with finite x, y, yaw: %r" % (what, d)) from e


class SceneMeta:
    """The content of ``meta.yaml``: what a scene's labels mean.

    :param dock_pose: ``W_T_D`` [m, m, rad] in ``frames['world']``.
    :param image_width, image_height: the size every image of the scene has [px].
    :param camera_T_base: the mount ``P_T_B`` used for the labels.
    :param dock_source: how the dock was set: ``first_pose``, ``service``, ``parameter``, ...
    :param extra: free-form mapping (filter thresholds, augmentation, bag name, ...).
    """

    def __init__(
        self,
        dock_pose: Pose2D,
        image_width: int,
        image_height: int,
        image_encoding: str = "mono8",
        camera_T_base: Pose2D = IDENTITY_POSE,
        dock_source: str = "unknown",
        frames: Optional[Mapping[str, str]] = None,
        topics: Optional[Mapping[str, str]] = None,
        software_version: str = usv_docking.__version__,
        created: str = "",
        scene: str = "",
        counts: Optional[Mapping[str, int]] = None,
        closed: bool = False,
        repairs: Optional[Sequence[Mapping[str, Any]]] = None,
        extra: Optional[Mapping[str, Any]] = None,
    ):
        self.dock_pose = Pose2D.make(*dock_pose)
        self.image_width = int(image_width)
        self.image_height = int(image_height)
        if self.image_width <= 0 or self.image_height <= 0:
            raise DatasetError("image size must be positive, got %dx%d" % (self.image_width, self.image_height))
        self.image_encoding = str(image_encoding)
        self.camera_T_base = Pose2D.make(*camera_T_base)
        self.dock_source = str(dock_source)
        self.frames = dict(frames) if frames is not None else _default_frames()
        self.topics = dict(topics) if topics is not None else _default_topics()
        self.software_version = str(software_version)
        self.created = str(created)
        self.scene = str(scene)
        self.counts: Dict[str, int] = dict(counts or {})
        self.closed = bool(closed)
        self.repairs: List[Dict[str, Any]] = [dict(r) for r in (repairs or [])]
        self.extra: Dict[str, Any] = dict(extra or {})

    def to_dict(self) -> Dict[str, Any]:
        """The YAML mapping, in a readable key order."""
        return {
            "format": FORMAT,
            "scene": self.scene,
            "created": self.created,
            "software_version": self.software_version,
            "dock_pose": _pose_to_dict(self.dock_pose),
            "dock_source": self.dock_source,
            "camera_T_base": _pose_to_dict(self.camera_T_base),
            "frames": dict(self.frames),
            "topics": dict(self.topics),
            "image": {"width": self.image_width, "height": self.image_height, "encoding": self.image_encoding},
            "counts": dict(self.counts),
            "closed": self.closed,
            "repairs": [dict(r) for r in self.repairs],
            "extra": dict(self.extra),
        }

    @classmethod
    def from_dict(cls, d: Any) -> "SceneMeta":
        """Parse and validate a mapping read from meta.yaml; raises :class:`DatasetError`."""
        if not isinstance(d, dict):
            raise DatasetError("meta.yaml must hold a mapping")
        fmt = d.get("format")
        if fmt != FORMAT:
            raise DatasetError("meta.yaml format is %r, this software reads %r" % (fmt, FORMAT))
        image = d.get("image")
        if not isinstance(image, dict) or "width" not in image or "height" not in image:
            raise DatasetError("meta.yaml needs image: {width, height, encoding}")
        try:
            return cls(
                dock_pose=_pose_from_dict(d.get("dock_pose"), "dock_pose"),
                image_width=int(image["width"]),
                image_height=int(image["height"]),
                image_encoding=image.get("encoding", "mono8"),
                camera_T_base=_pose_from_dict(d.get("camera_T_base", {"x": 0, "y": 0, "yaw": 0}), "camera_T_base"),
                dock_source=d.get("dock_source", "unknown"),
                frames=d.get("frames") or None,
                topics=d.get("topics") or None,
                software_version=d.get("software_version", ""),
                created=d.get("created", ""),
                scene=d.get("scene", ""),
                counts=d.get("counts") or {},
                closed=d.get("closed", False),
                repairs=d.get("repairs") or [],
                extra=d.get("extra") or {},
            )
        except (TypeError, ValueError, OverflowError) as e:  # OverflowError: int(.inf)
            raise DatasetError("meta.yaml has a bad value: %s" % e) from e

    def compatible_with(self, other: "SceneMeta", tol: float = 1e-9) -> Optional[str]:
        """None if ``other`` describes the same scene (dock, mount, image format), else why not."""

        def same(a: Pose2D, b: Pose2D) -> bool:
            return (
                abs(a.x - b.x) <= tol
                and abs(a.y - b.y) <= tol
                and abs(math.remainder(a.yaw - b.yaw, 2 * math.pi)) <= tol
            )

        if not same(self.dock_pose, other.dock_pose):
            return "dock pose %s differs from the scene's %s" % (tuple(other.dock_pose), tuple(self.dock_pose))
        if not same(self.camera_T_base, other.camera_T_base):
            return "mount %s differs from the scene's %s" % (tuple(other.camera_T_base), tuple(self.camera_T_base))
        if (self.image_width, self.image_height, self.image_encoding) != (
            other.image_width,
            other.image_height,
            other.image_encoding,
        ):
            return "image format %dx%d %s differs from the scene's %dx%d %s" % (
                other.image_width,
                other.image_height,
                other.image_encoding,
                self.image_width,
                self.image_height,
                self.image_encoding,
            )
        return None


# ----------------------------------------------------------------------------
# labels.csv rows


class LabelRecord(NamedTuple):
    """One validated row of labels.csv (units as in :data:`COLUMNS`)."""

    index: int
    image: str
    stamp_ns: int
    label_x: float
    label_y: float
    label_yaw: float
    odom_x: float
    odom_y: float
    odom_yaw: float
    speed: float
    distance: float
    skew: float
    odom_stamp_ns: int
    yaw_rate: float
    line: int  #: line number in labels.csv
    extras: Dict[str, str]  #: values of columns beyond :data:`COLUMNS`

    def to_pair(self) -> PairLabel:
        """The row as the :class:`~usv_docking.dataset.labels.PairLabel` it was written from."""
        return PairLabel(
            stamp_ns=self.stamp_ns,
            odom_stamp_ns=self.odom_stamp_ns,
            label=Pose2D(self.label_x, self.label_y, self.label_yaw),
            odom_pose=Pose2D(self.odom_x, self.odom_y, self.odom_yaw),
            speed=self.speed,
            yaw_rate=self.yaw_rate,
            distance=self.distance,
            skew=self.skew,
        )


def _fmt_float(v: float) -> str:
    # repr is the shortest text that reads back to the same float.
    return repr(float(v))


def format_row(index: int, pair: PairLabel, extras: Sequence[str]) -> str:
    """The labels.csv line (with its "\\n") of row ``index``; raises :class:`DatasetError` for a non-finite value."""
    values = [
        str(int(index)),
        image_name(index),
        str(int(pair.stamp_ns)),
        _fmt_float(pair.label.x),
        _fmt_float(pair.label.y),
        _fmt_float(pair.label.yaw),
        _fmt_float(pair.odom_pose.x),
        _fmt_float(pair.odom_pose.y),
        _fmt_float(pair.odom_pose.yaw),
        _fmt_float(pair.speed),
        _fmt_float(pair.distance),
        _fmt_float(pair.skew),
        str(int(pair.odom_stamp_ns)),
        _fmt_float(pair.yaw_rate),
    ]
    floats = [pair.label.x, pair.label.y, pair.label.yaw, pair.odom_pose.x, pair.odom_pose.y, pair.odom_pose.yaw]
    floats += [pair.speed, pair.distance, pair.skew, pair.yaw_rate]
    if not all(math.isfinite(float(v)) for v in floats):
        raise DatasetError("refusing to write a non-finite label row: %r" % (pair,))
    return csv_line(values + [str(e) for e in extras])


def csv_line(values: Sequence[str]) -> str:
    """One CSV line ending in "\\n"; raises :class:`DatasetError` for a field with a line break."""
    for v in values:
        if "\n" in v or "\r" in v:
            raise DatasetError("a label field may not contain a line break: %r" % v)
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(values)
    return buf.getvalue()


class Header(NamedTuple):
    """A parsed labels.csv header: the column names, their positions, the extra columns."""

    names: List[str]
    pos: Dict[str, int]
    extras: List[str]


def parse_header(line: str, path: str) -> Header:
    """Parse the header line of ``path``; raises :class:`DatasetError` if required columns are missing."""
    try:
        names = next(csv.reader([line]))
    except csv.Error as e:  # Python < 3.11: "line contains NUL"
        raise DatasetError("%s:1: header is not CSV: %s" % (path, e)) from e
    names = [n.strip() for n in names]
    if len(set(names)) != len(names):
        raise DatasetError("%s:1: duplicate column names in header %r" % (path, names))
    missing = [c for c in COLUMNS if c not in names]
    if missing:
        raise DatasetError("%s:1: header lacks column(s) %s" % (path, ", ".join(missing)))
    pos = {n: i for i, n in enumerate(names)}
    return Header(names, pos, [n for n in names if n not in COLUMNS])


def parse_row(
    fields: List[str], header: Header, line: int, path: str
) -> Tuple[Optional[LabelRecord], Optional[DatasetIssue]]:
    """Validate one row's fields: (the record, None) or (None, the issue with its line number)."""
    raw = ",".join(fields)
    if len(fields) != len(header.names):
        return None, DatasetIssue(
            path, line, "column_count", "expected %d fields, got %d" % (len(header.names), len(fields)), raw
        )
    values: Dict[str, Any] = {}
    for name in _INT_COLUMNS:
        s = fields[header.pos[name]].strip()
        try:
            values[name] = int(s)
        except ValueError:
            return None, DatasetIssue(path, line, "bad_value", "%s: %r is not an integer" % (name, s), raw)
    for name in _FLOAT_COLUMNS:
        s = fields[header.pos[name]].strip()
        try:
            v = float(s)
        except ValueError:
            return None, DatasetIssue(path, line, "bad_value", "%s: %r is not a number" % (name, s), raw)
        if not math.isfinite(v):
            return None, DatasetIssue(path, line, "bad_value", "%s: %r is not finite" % (name, s), raw)
        values[name] = v
    if values["index"] < 0:
        return None, DatasetIssue(path, line, "bad_value", "index: %d is negative" % values["index"], raw)
    for name in _ANGLE_COLUMNS:
        if abs(values[name]) > math.pi + 1e-9:
            return None, DatasetIssue(
                path, line, "bad_value", "%s: %r is outside [-pi, pi]" % (name, values[name]), raw
            )
    for name in _NONNEGATIVE_COLUMNS:
        if values[name] < 0:
            return None, DatasetIssue(path, line, "bad_value", "%s: %r is negative" % (name, values[name]), raw)
    d = math.hypot(values["label_x"], values["label_y"])
    if abs(d - values["distance"]) > 1e-6 + 1e-9 * d:
        return None, DatasetIssue(
            path, line, "bad_value", "distance %r does not match |label| %r" % (values["distance"], d), raw
        )
    image = fields[header.pos["image"]].strip()
    norm = os.path.normpath(image) if image else ""
    if not image or os.path.isabs(image) or norm.startswith("..") or "\\" in image:
        return None, DatasetIssue(path, line, "bad_value", "image: %r is not a path inside the scene" % image, raw)
    extras = {n: fields[header.pos[n]] for n in header.extras}
    return LabelRecord(image=image, line=line, extras=extras, **values), None


