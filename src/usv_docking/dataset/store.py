"""The dataset on disk: durable scene writer, repairing re-open, validating reader.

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

Durability (the logger must never lose or mislabel data):

* an image is written to ``images/.NNNNNN.png.tmp``, fsync'd, then
  ``os.replace``'d onto its name, so an image is never visible half-written;
* each label row goes to the OS with one ``write`` as soon as its image is in
  place (a ``kill -9`` loses at most the row being written), and the table and
  the image folder are fsync'd at least every ``flush_interval`` seconds
  (time passed in), so a power cut loses at most the last second;
* re-opening a scene with :class:`SceneWriter` (or ``dataset_check --repair``)
  repairs it: a truncated last line and rows whose image is missing or
  unusable (empty, truncated, wrong size: :func:`check_png_file`) are
  dropped, images without a row and the unusable ones are moved to
  ``quarantine/``, stray temp files are removed, all counted; numbering
  continues after the highest index seen.

The reader (:func:`load_scene`, :func:`load_dataset`) never fails on a bad
row: it skips it and reports a :class:`DatasetIssue` with the file and line
number. Only an unusable table (no header, missing required columns) raises
:class:`DatasetError`.

PNG encoding and decoding are implemented here with zlib and numpy (8-bit
grey only) so that the writer needs neither cv2 nor PIL, runs on the boat's
Python 3.8, and produces byte-identical files for identical images on every
machine. The files are standard PNGs that any reader opens.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import errno
import fcntl
import io
import math
import os
import re
import struct
import sys
import time
import zlib
from typing import Any, Dict, Iterator, List, Mapping, NamedTuple, Optional, Sequence, Tuple

import numpy as np
import yaml

import usv_docking
from usv_docking.dataset.labels import IDENTITY_POSE, PairLabel
from usv_docking.geometry import GeometryError, Pose2D, relative_pose

__all__ = [
    "FORMAT",
    "COLUMNS",
    "LABELS_FILE",
    "META_FILE",
    "IMAGES_DIR",
    "QUARANTINE_DIR",
    "DatasetError",
    "DatasetIssue",
    "encode_png",
    "decode_png",
    "read_png",
    "check_png_file",
    "verify_png_file",
    "write_file_atomic",
    "image_name",
    "SceneMeta",
    "LabelRecord",
    "Scene",
    "LoadedDataset",
    "RepairReport",
    "SceneWriter",
    "find_scenes",
    "load_scene",
    "load_dataset",
    "repair_scene",
    "next_scene_dir",
    "main",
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
_FLOAT_COLUMNS = (
    "label_x",
    "label_y",
    "label_yaw",
    "odom_x",
    "odom_y",
    "odom_yaw",
    "speed",
    "distance",
    "skew",
    "yaw_rate",
)
_ANGLE_COLUMNS = ("label_yaw", "odom_yaw")
_NONNEGATIVE_COLUMNS = ("speed", "distance")

#: zlib level of the logger's PNGs: 1 costs ~9 ms per 848x800 image and is within 3 % of level 6's size.
DEFAULT_PNG_LEVEL = 1

_IMAGE_RE = re.compile(r"^(\d{6,})\.png$")
#: Largest meta.yaml read [bytes]; a scene's is about 1 KiB, plus ~0.2 KiB per repair.
MAX_META_BYTES = 1 << 20
#: Deepest nesting of mappings and lists read from meta.yaml; the writer's is 3. PyYAML's pure
#: Python composer recurses per level (RecursionError near 300, the C one crashes the process) and
#: its scanner is quadratic in the depth of flow collections, so deeper text is refused first.
MAX_META_DEPTH = 32
_TMP_SUFFIX = ".tmp"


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


# ----------------------------------------------------------------------------
# PNG (8-bit grey) with zlib and numpy.

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_chunk(tag: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + tag + body + struct.pack(">I", zlib.crc32(tag + body) & 0xFFFFFFFF)


def encode_png(image: np.ndarray, level: int = DEFAULT_PNG_LEVEL) -> bytes:
    """Lossless 8-bit grey PNG of a 2-D uint8 array.

    Each row gets the None, Sub or Up filter, whichever has the smallest sum of
    absolute residuals (libpng's heuristic without Average/Paeth, vectorised).
    Deterministic: the same image and level give the same bytes everywhere.
    """
    img = np.ascontiguousarray(image)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise DatasetError("encode_png needs a 2-D uint8 image, got %s %s" % (img.dtype, img.shape))
    h, w = img.shape
    if h == 0 or w == 0:
        raise DatasetError("cannot encode an empty image")
    sub = np.empty_like(img)
    sub[:, 0] = img[:, 0]
    np.subtract(img[:, 1:], img[:, :-1], out=sub[:, 1:])  # uint8 arithmetic wraps mod 256, as PNG wants
    up = np.empty_like(img)
    up[0] = img[0]
    np.subtract(img[1:], img[:-1], out=up[1:])
    scores = np.stack([np.abs(a.view(np.int8).astype(np.int32)).sum(axis=1) for a in (img, sub, up)])
    ftype = np.argmin(scores, axis=0).astype(np.uint8)
    rows = np.empty((h, w + 1), dtype=np.uint8)
    rows[:, 0] = ftype
    sel = ftype[:, None]
    rows[:, 1:] = np.where(sel == 0, img, np.where(sel == 1, sub, up))
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    return b"".join(
        (
            _PNG_SIGNATURE,
            _png_chunk(b"IHDR", ihdr),
            _png_chunk(b"IDAT", zlib.compress(rows.tobytes(), level)),
            _png_chunk(b"IEND", b""),
        )
    )


def _unfilter_slow(ftype: int, line: np.ndarray, prev: np.ndarray) -> np.ndarray:
    # Average and Paeth depend on the reconstructed left neighbour: a per-pixel loop.
    # Our writer never emits them; this is for PNGs written by other tools.
    out = [0] * len(line)
    for x in range(len(line)):
        a = out[x - 1] if x > 0 else 0
        b = int(prev[x])
        if ftype == 3:
            pred = (a + b) // 2
        else:
            c = int(prev[x - 1]) if x > 0 else 0
            p = a + b - c
            pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
            pred = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
        out[x] = (int(line[x]) + pred) & 0xFF
    return np.array(out, dtype=np.uint8)


def decode_png(data: bytes) -> np.ndarray:
    """Decode an 8-bit grey, non-interlaced PNG into a (height, width) uint8 array.

    Checks every chunk's CRC, so a truncated or corrupted file raises
    :class:`DatasetError`; so does any other PNG flavour (colour, 16-bit).
    """
    if not data.startswith(_PNG_SIGNATURE):
        raise DatasetError("not a PNG file")
    pos, n = len(_PNG_SIGNATURE), len(data)
    ihdr: Optional[Tuple[int, ...]] = None
    idat: List[bytes] = []
    while True:
        if pos + 12 > n:
            raise DatasetError("truncated PNG (no IEND chunk)")
        length, tag = struct.unpack(">I4s", data[pos : pos + 8])
        end = pos + 8 + length
        if end + 4 > n:
            raise DatasetError("truncated PNG (chunk %r)" % tag)
        body = data[pos + 8 : end]
        (crc,) = struct.unpack(">I", data[end : end + 4])
        if zlib.crc32(tag + body) & 0xFFFFFFFF != crc:
            raise DatasetError("PNG chunk %r has a bad CRC" % tag)
        pos = end + 4
        if tag == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", body)
        elif tag == b"IDAT":
            idat.append(body)
        elif tag == b"IEND":
            break
    if ihdr is None:
        raise DatasetError("PNG has no IHDR chunk")
    w, h, depth, ctype, _comp, _filt, interlace = ihdr
    if depth != 8 or ctype != 0 or interlace != 0:
        raise DatasetError(
            "unsupported PNG: bit depth %d, colour type %d, interlace %d (want 8, 0, 0)" % (depth, ctype, interlace)
        )
    try:
        raw = zlib.decompress(b"".join(idat))
    except zlib.error as e:
        raise DatasetError("PNG data does not decompress: %s" % e) from e
    if len(raw) != h * (w + 1):
        raise DatasetError("PNG data has %d bytes, expected %d" % (len(raw), h * (w + 1)))
    rows = np.frombuffer(raw, dtype=np.uint8).reshape(h, w + 1)
    out = np.empty((h, w), dtype=np.uint8)
    prev = np.zeros(w, dtype=np.uint8)
    for r in range(h):
        ftype, line = int(rows[r, 0]), rows[r, 1:]
        if ftype == 0:
            out[r] = line
        elif ftype == 1:
            out[r] = np.cumsum(line, dtype=np.uint8)  # wraps mod 256
        elif ftype == 2:
            np.add(line, prev, out=out[r])
        elif ftype in (3, 4):
            out[r] = _unfilter_slow(ftype, line, prev)
        else:
            raise DatasetError("PNG row %d has unknown filter type %d" % (r, ftype))
        prev = out[r]
    return out


def read_png(path: str) -> np.ndarray:
    """:func:`decode_png` of a file."""
    with open(path, "rb") as f:
        return decode_png(f.read())


_IEND_CHUNK = _png_chunk(b"IEND", b"")
#: How far from the end of a PNG its IEND chunk may sit (other tools may append a few bytes).
_IEND_SEARCH = 1024


def check_png_file(path: str, width: Optional[int] = None, height: Optional[int] = None) -> Optional[str]:
    """Why the PNG at ``path`` is unusable without decoding it, or None if it looks whole.

    Reads only its first 33 and last ~1 KiB bytes: not empty, the PNG
    signature, an IHDR chunk first with a good CRC saying 8-bit grey,
    non-interlaced and (when given) ``width`` x ``height`` [px], and an IEND
    chunk at the end (a file cut short has none). Catches a zero-byte,
    truncated or wrong-size image in microseconds; a corrupted middle needs
    :func:`verify_png_file`.
    """
    try:
        with open(path, "rb") as f:
            head = f.read(33)
            size = f.seek(0, os.SEEK_END)
            f.seek(max(len(head), size - _IEND_SEARCH))
            tail = f.read()
    except OSError as e:
        return "cannot read: %s" % (e.strerror or e)
    if size == 0:
        return "empty file"
    if not head.startswith(_PNG_SIGNATURE):
        return "not a PNG file"
    if len(head) < 33 or head[8:16] != struct.pack(">I", 13) + b"IHDR":
        return "truncated PNG (no IHDR chunk)"
    (crc,) = struct.unpack(">I", head[29:33])
    if zlib.crc32(head[12:29]) & 0xFFFFFFFF != crc:
        return "PNG chunk b'IHDR' has a bad CRC"
    w, h, depth, ctype, _comp, _filt, interlace = struct.unpack(">IIBBBBB", head[16:29])
    if depth != 8 or ctype != 0 or interlace != 0:
        return "unsupported PNG: bit depth %d, colour type %d, interlace %d (want 8, 0, 0)" % (depth, ctype, interlace)
    if width is not None and height is not None and (w, h) != (width, height):
        return "is %dx%d, meta.yaml says %dx%d" % (w, h, width, height)
    if _IEND_CHUNK not in tail:
        return "truncated PNG (no IEND chunk)"
    return None


def verify_png_file(path: str, width: Optional[int] = None, height: Optional[int] = None) -> Optional[str]:
    """:func:`check_png_file`, then decode it all (every chunk's CRC, the pixel data): why it is bad, or None.

    About 10-15 ms per 848x800 image with :func:`decode_png`; OpenCV's
    ``imdecode`` measured about as fast (11 against 14 ms on a busy host),
    not worth a dependency the boat's Python lacks.
    """
    why = check_png_file(path, width, height)
    if why is not None:
        return why
    try:
        img = read_png(path)
    except OSError as e:
        return "cannot read: %s" % (e.strerror or e)
    except DatasetError as e:
        return str(e)
    if width is not None and height is not None and img.shape != (height, width):
        return "is %dx%d, meta.yaml says %dx%d" % (img.shape[1], img.shape[0], width, height)
    return None


# ----------------------------------------------------------------------------
# Durable file primitives.


def _fsync_dir(path: str) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _tmp_path(path: str) -> str:
    d, name = os.path.split(path)
    return os.path.join(d, "." + name + _TMP_SUFFIX)


def write_file_atomic(path: str, data: bytes, fsync: bool = True) -> None:
    """Write ``data`` to a hidden temp file beside ``path``, fsync it, then rename it onto ``path``.

    Readers see either the old file or the whole new one, never a part. The
    directory entry itself becomes durable at the caller's next directory fsync.
    """
    tmp = _tmp_path(path)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        _write_all(fd, data)
        if fsync:
            os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)


def image_name(index: int) -> str:
    """Relative path of image ``index`` in its scene: ``images/%06d.png``."""
    return "%s/%06d.png" % (IMAGES_DIR, index)


def _utc_now_iso() -> str:
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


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


def _read_meta(scene_dir: str) -> SceneMeta:
    path = os.path.join(scene_dir, META_FILE)
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as e:
        raise DatasetError("%s: cannot read: %s" % (path, e)) from e
    if len(raw) > MAX_META_BYTES:
        raise DatasetError("%s: %d bytes, more than the %d a meta.yaml may have" % (path, len(raw), MAX_META_BYTES))
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        raise DatasetError("%s:%d: not UTF-8 text (byte 0x%02x at offset %d)" % (path, line, raw[e.start], e.start)) from e
    try:
        depth = _yaml_depth(text, MAX_META_DEPTH)
        if depth > MAX_META_DEPTH:
            raise DatasetError("%s: nests mappings or lists deeper than %d levels" % (path, MAX_META_DEPTH))
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = ":%d" % (mark.line + 1) if mark is not None else ""
        raise DatasetError("%s%s: not valid YAML: %s" % (path, line, e)) from e
    try:
        return SceneMeta.from_dict(data)
    except DatasetError as e:
        raise DatasetError("%s: %s" % (path, e)) from e


_FLOW_BRACKETS = re.compile(r"[\[\]{}]")


def _yaml_depth(text: str, limit: int) -> int:
    """How deep ``text``'s collections nest, as far as it tells past ``limit``.

    First the brackets of flow collections, counted without parsing (a bracket inside a string
    counts too, so text with more than ``limit`` unclosed ones is refused), as PyYAML's scanner
    would spend quadratic time on them; then the block structure from PyYAML's event stream,
    which neither recurses nor builds anything.

    :raises yaml.YAMLError: not valid YAML (found as far as it read).
    """
    depth = deepest = 0
    for m in _FLOW_BRACKETS.finditer(text):
        depth = depth + 1 if m.group() in "[{" else max(0, depth - 1)
        if depth > deepest:
            deepest = depth
            if deepest > limit:
                return deepest
    depth = deepest = 0
    for event in yaml.parse(text, Loader=yaml.SafeLoader):
        if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
            depth += 1
            deepest = max(deepest, depth)
            if deepest > limit:
                break
        elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
            depth -= 1
    return deepest


def _write_meta(scene_dir: str, meta: SceneMeta) -> None:
    text = yaml.safe_dump(meta.to_dict(), sort_keys=False, default_flow_style=False)
    write_file_atomic(os.path.join(scene_dir, META_FILE), text.encode("utf-8"))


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


def _format_row(index: int, pair: PairLabel, extras: Sequence[str]) -> str:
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
    return _csv_line(values + [str(e) for e in extras])


def _csv_line(values: Sequence[str]) -> str:
    for v in values:
        if "\n" in v or "\r" in v:
            raise DatasetError("a label field may not contain a line break: %r" % v)
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(values)
    return buf.getvalue()


class _Header(NamedTuple):
    names: List[str]
    pos: Dict[str, int]
    extras: List[str]


def _parse_header(line: str, path: str) -> _Header:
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
    return _Header(names, pos, [n for n in names if n not in COLUMNS])


def _parse_row(
    fields: List[str], header: _Header, line: int, path: str
) -> Tuple[Optional[LabelRecord], Optional[DatasetIssue]]:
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


class Scene:
    """A loaded scene: its meta (None if unreadable), valid records, and the issues found."""

    def __init__(
        self,
        path: str,
        meta: Optional[SceneMeta],
        header: List[str],
        records: List[LabelRecord],
        issues: List[DatasetIssue],
        raw_lines: Dict[int, str],
    ):
        self.path = path
        self.name = os.path.basename(os.path.normpath(path))
        self.meta = meta
        self.header = header
        self.extra_columns = [n for n in header if n not in COLUMNS]
        self.records = records
        self.issues = issues
        self._raw_lines = raw_lines

    def __len__(self) -> int:
        return len(self.records)

    def image_path(self, record: LabelRecord) -> str:
        """Absolute-or-relative path of ``record``'s image (joined onto the scene path)."""
        return os.path.join(self.path, record.image)

    def column(self, name: str) -> np.ndarray:
        """One column of the valid records as a numpy array (float, int or object)."""
        if name in LabelRecord._fields:
            return np.array([getattr(r, name) for r in self.records])
        if name in self.extra_columns:
            return np.array([r.extras[name] for r in self.records], dtype=object)
        raise KeyError(name)

    def __repr__(self) -> str:
        return "Scene(%r, %d rows, %d issues)" % (self.path, len(self.records), len(self.issues))


def _read_table(scene_dir: str) -> Tuple[Optional[_Header], List[Tuple[int, str]], List[DatasetIssue]]:
    """Split labels.csv into (header, [(line, text)], issues for undecodable/truncated lines)."""
    path = os.path.join(scene_dir, LABELS_FILE)
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise DatasetError("%s: cannot read: %s" % (path, e)) from e
    if not data:
        return None, [], []
    chunks = data.split(b"\n")
    issues: List[DatasetIssue] = []
    # A file written by SceneWriter ends with "\n": a non-empty last chunk is a line cut by a crash.
    tail = chunks.pop()
    lines: List[Tuple[int, str]] = []
    for i, chunk in enumerate(chunks, start=1):
        try:
            text = chunk.decode("utf-8").rstrip("\r")
        except UnicodeDecodeError:
            issues.append(DatasetIssue(path, i, "bad_value", "line is not UTF-8 text", repr(chunk[:80])))
            continue
        lines.append((i, text))
    if tail:
        n = len(chunks) + 1
        issues.append(
            DatasetIssue(
                path, n, "truncated", "last line has no line end (write cut short?)", tail.decode("utf-8", "replace")
            )
        )
    if not lines:
        return None, [], issues
    if lines[0][0] != 1:
        raise DatasetError("%s:1: header line is not UTF-8 text" % path)
    header = _parse_header(lines[0][1], path)
    return header, lines[1:], issues


#: How far a stored label may be from the one recomputed from its odometry columns and meta.yaml [m, rad].
LABEL_TOLERANCE = 1e-6


def _label_mismatch(rec: LabelRecord, meta: SceneMeta) -> Optional[str]:
    # The label is a function of the row's odometry pose and the scene's mount and dock:
    # recomputing it catches a row (or a meta.yaml) that was edited or written with the wrong mount.
    try:
        world_T_base = Pose2D.make(rec.odom_x, rec.odom_y, rec.odom_yaw).compose(meta.camera_T_base)
        want = relative_pose(world_T_base, meta.dock_pose)
    except GeometryError as e:
        return "odometry pose is unusable: %s" % e
    dyaw = abs(math.remainder(rec.label_yaw - want.yaw, 2 * math.pi))
    if (
        abs(rec.label_x - want.x) > LABEL_TOLERANCE
        or abs(rec.label_y - want.y) > LABEL_TOLERANCE
        or dyaw > LABEL_TOLERANCE
    ):
        return (
            "label (%.6f, %.6f, %.6f) does not follow from the odometry and meta.yaml's dock and mount (%.6f, %.6f, %.6f)"
            % (
                rec.label_x,
                rec.label_y,
                rec.label_yaw,
                want.x,
                want.y,
                want.yaw,
            )
        )
    return None


def load_scene(path: str, check_images: bool = True, verify_images: bool = False, progress: bool = False) -> Scene:
    """Read and validate one scene folder.

    Bad rows are skipped and reported in ``Scene.issues`` with their line
    numbers: wrong column count, non-numeric / non-finite / out-of-range
    values, duplicate index, a truncated last line, a label that does not
    follow from the row's odometry and meta.yaml's dock and mount
    (``label_mismatch``), and (``check_images``) a
    missing image file or one whose header says it is unusable
    (:func:`check_png_file`: empty, truncated, not 8-bit grey, not meta.yaml's
    size; microseconds per image); ``verify_images`` also decodes every image
    (:func:`verify_png_file`, slow: ~10 ms per 848x800 image).

    Raises :class:`DatasetError` only when the table is unusable (missing, no
    header, required columns missing).
    """
    table_path = os.path.join(path, LABELS_FILE)
    if not os.path.isfile(table_path):
        raise DatasetError("%s: no %s (not a scene folder?)" % (path, LABELS_FILE))
    issues: List[DatasetIssue] = []
    meta: Optional[SceneMeta] = None
    try:
        meta = _read_meta(path)
    except DatasetError as e:
        issues.append(DatasetIssue(os.path.join(path, META_FILE), 0, "meta", str(e)))
    header, lines, table_issues = _read_table(path)
    issues.extend(table_issues)
    if header is None:
        raise DatasetError("%s: empty table (no header line)" % table_path)
    records: List[LabelRecord] = []
    raw_lines: Dict[int, str] = {}
    seen: Dict[int, int] = {}
    seen_images: Dict[str, int] = {}
    iterator: Any = lines
    if progress and verify_images:
        try:
            from tqdm import tqdm
        except ImportError:  # a progress bar is a nicety, not a dependency of the boat's install
            pass
        else:
            iterator = tqdm(lines, desc=os.path.basename(path), unit="row")
    for line_no, text in iterator:
        if not text.strip():
            issues.append(DatasetIssue(table_path, line_no, "column_count", "empty line", text))
            continue
        try:
            fields = next(csv.reader([text]))
        except csv.Error as e:
            issues.append(DatasetIssue(table_path, line_no, "bad_value", "not CSV: %s" % e, text))
            continue
        rec, issue = _parse_row(fields, header, line_no, table_path)
        if issue is not None:
            issues.append(issue._replace(raw=text))
            continue
        assert rec is not None
        if rec.index in seen:
            issues.append(
                DatasetIssue(
                    table_path, line_no, "duplicate", "index %d already on line %d" % (rec.index, seen[rec.index]), text
                )
            )
            continue
        if rec.image in seen_images:
            issues.append(
                DatasetIssue(
                    table_path,
                    line_no,
                    "duplicate",
                    "image %s already on line %d" % (rec.image, seen_images[rec.image]),
                    text,
                )
            )
            continue
        if meta is not None:
            why = _label_mismatch(rec, meta)
            if why is not None:
                issues.append(DatasetIssue(table_path, line_no, "label_mismatch", why, text))
                continue
        img_path = os.path.join(path, rec.image)
        if check_images or verify_images:
            if not os.path.isfile(img_path):
                issues.append(
                    DatasetIssue(table_path, line_no, "missing_image", "image %s does not exist" % rec.image, text)
                )
                continue
            size = (meta.image_width, meta.image_height) if meta is not None else (None, None)
            why = (verify_png_file if verify_images else check_png_file)(img_path, *size)
            if why is not None:
                issues.append(DatasetIssue(table_path, line_no, "bad_image", "image %s: %s" % (rec.image, why), text))
                continue
        seen[rec.index] = line_no
        seen_images[rec.image] = line_no
        records.append(rec)
        raw_lines[line_no] = text
    return Scene(path, meta, header.names, records, issues, raw_lines)


def find_scenes(root: str) -> List[str]:
    """Scene folders under ``root``: ``root`` itself if it holds labels.csv, else its sub-folders that do (sorted)."""
    if os.path.isfile(os.path.join(root, LABELS_FILE)):
        return [root]
    if not os.path.isdir(root):
        raise DatasetError("%s: no such dataset folder" % root)
    out = []
    for name in sorted(os.listdir(root)):
        p = os.path.join(root, name)
        if os.path.isfile(os.path.join(p, LABELS_FILE)):
            out.append(p)
    return out


class LoadedDataset:
    """Several scenes read together, with every issue found."""

    def __init__(self, scenes: List[Scene], issues: List[DatasetIssue]):
        self.scenes = scenes
        self.issues = issues

    def __len__(self) -> int:
        return sum(len(s) for s in self.scenes)

    def records(self) -> Iterator[Tuple[Scene, LabelRecord]]:
        """Every valid (scene, record), scene by scene, in table order."""
        for s in self.scenes:
            for r in s.records:
                yield s, r

    def column(self, name: str) -> np.ndarray:
        """One column over all scenes."""
        parts = [s.column(name) for s in self.scenes if len(s)]
        return np.concatenate(parts) if parts else np.array([])


def load_dataset(
    paths: Any, check_images: bool = True, verify_images: bool = False, strict: bool = False, progress: bool = False
) -> LoadedDataset:
    """Load every scene under one or several dataset (or scene) folders.

    A scene whose table is unusable is skipped and reported as an issue (line
    0), unless ``strict``, which raises :class:`DatasetError` instead.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    scenes: List[Scene] = []
    issues: List[DatasetIssue] = []
    for root in paths:
        root = os.fspath(root)
        found = find_scenes(root)
        if not found:
            msg = "no scene folders (with %s) found" % LABELS_FILE
            if strict:
                raise DatasetError("%s: %s" % (root, msg))
            issues.append(DatasetIssue(root, 0, "meta", msg))
        for p in found:
            try:
                s = load_scene(p, check_images=check_images, verify_images=verify_images, progress=progress)
            except DatasetError as e:
                if strict:
                    raise
                issues.append(DatasetIssue(p, 0, "meta", str(e)))
                continue
            scenes.append(s)
            issues.extend(s.issues)
    return LoadedDataset(scenes, issues)


# ----------------------------------------------------------------------------
# Repair and the writer.


class RepairReport(NamedTuple):
    """What a repair did to a scene (all counts; issues hold the details with line numbers)."""

    path: str
    rows_kept: int
    rows_dropped: int  #: rows removed for any reason, the truncated line and missing images included
    truncated_lines: int
    missing_images: int  #: rows dropped because their image file was missing
    orphan_images: int  #: images without a row, moved to quarantine/
    temp_files_removed: int
    next_index: int
    issues: List[DatasetIssue]
    bad_images: int = 0  #: rows dropped because their image is unusable; those images moved to quarantine/

    @property
    def changed(self) -> bool:
        """True if the repair modified anything on disk."""
        return bool(self.rows_dropped or self.orphan_images or self.temp_files_removed or self.bad_images)

    def as_dict(self) -> Dict[str, int]:
        """The counts (for meta.yaml's ``repairs`` list)."""
        return {
            "rows_kept": self.rows_kept,
            "rows_dropped": self.rows_dropped,
            "truncated_lines": self.truncated_lines,
            "missing_images": self.missing_images,
            "bad_images": self.bad_images,
            "orphan_images": self.orphan_images,
            "temp_files_removed": self.temp_files_removed,
            "next_index": self.next_index,
        }

    def __str__(self) -> str:
        return (
            "%s: kept %d rows, dropped %d (%d truncated, %d without image, %d with a bad image), moved %d orphan "
            "images, removed %d temp files"
            % (
                self.path,
                self.rows_kept,
                self.rows_dropped,
                self.truncated_lines,
                self.missing_images,
                self.bad_images,
                self.orphan_images,
                self.temp_files_removed,
            )
        )


class _SceneLock:
    """An exclusive advisory lock on a scene folder (released by the kernel if the process dies)."""

    def __init__(self, scene_dir: str):
        self.path = os.path.join(scene_dir, LOCK_FILE)
        self._fd: Optional[int] = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            os.close(self._fd)
            self._fd = None
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise DatasetError("%s is being written by another process" % scene_dir) from e
            raise

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing drops the flock
            self._fd = None


def _unique_path(path: str) -> str:
    if not os.path.exists(path):
        return path
    base, ext = os.path.splitext(path)
    k = 1
    while os.path.exists("%s.%d%s" % (base, k, ext)):
        k += 1
    return "%s.%d%s" % (base, k, ext)


def _issue_image(issue: DatasetIssue) -> Optional[str]:
    """The image path (normalised, relative to the scene) named by a row issue's raw line, if any."""
    try:
        fields = next(csv.reader([issue.raw]))
    except (csv.Error, StopIteration):
        return None
    return os.path.normpath(fields[1].strip()) if len(fields) > 1 and fields[1].strip() else None


def _repair_locked(scene_dir: str, now_iso: str, verify_images: bool = False) -> RepairReport:
    table_path = os.path.join(scene_dir, LABELS_FILE)
    images_dir = os.path.join(scene_dir, IMAGES_DIR)
    temp_removed = 0
    for d in (scene_dir, images_dir):
        if not os.path.isdir(d):
            continue
        for name in os.listdir(d):
            if name.startswith(".") and name.endswith(_TMP_SUFFIX):
                os.remove(os.path.join(d, name))
                temp_removed += 1
    scene = load_scene(scene_dir, check_images=True, verify_images=verify_images)
    row_issues = [i for i in scene.issues if i.path == table_path and i.line > 0]
    truncated = sum(1 for i in row_issues if i.kind == "truncated")
    missing = sum(1 for i in row_issues if i.kind == "missing_image")
    referenced = {os.path.normpath(r.image) for r in scene.records}
    # The images of rows dropped as bad_image go to quarantine/ with them (counted apart from orphans).
    bad = {_issue_image(i) for i in row_issues if i.kind == "bad_image"} - {None} - referenced
    max_index = max((r.index for r in scene.records), default=-1)
    # Dropped rows keep their numbers reserved too (their image might sit in quarantine).
    for i in row_issues:
        m = re.match(r"^\s*(\d+)\s*,", i.raw)
        if m:
            max_index = max(max_index, int(m.group(1)))
    quarantine = os.path.join(scene_dir, QUARANTINE_DIR)
    if os.path.isdir(quarantine):
        # Numbers of images moved aside by an earlier repair stay taken.
        for name in os.listdir(quarantine):
            m = re.match(r"^(\d{6,})(\.\d+)?\.png$", name)
            if m:
                max_index = max(max_index, int(m.group(1)))
    orphans: List[str] = []
    bad_images: List[str] = []
    if os.path.isdir(images_dir):
        for name in sorted(os.listdir(images_dir)):
            m = _IMAGE_RE.match(name)
            rel = os.path.normpath(os.path.join(IMAGES_DIR, name))
            if m:
                max_index = max(max_index, int(m.group(1)))
            if rel not in referenced and os.path.isfile(os.path.join(images_dir, name)):
                (bad_images if rel in bad else orphans).append(name)
    if orphans or bad_images or row_issues:
        os.makedirs(quarantine, exist_ok=True)
    for name in orphans + bad_images:
        os.replace(os.path.join(images_dir, name), _unique_path(os.path.join(quarantine, name)))
    issues = list(scene.issues)
    for name in orphans:
        issues.append(
            DatasetIssue(
                os.path.join(images_dir, name), 0, "orphan", "image without a row: moved to %s/" % QUARANTINE_DIR
            )
        )
    if row_issues:
        # Keep the dropped lines, with why, next to the orphan images.
        with open(os.path.join(quarantine, "dropped_rows.txt"), "a", encoding="utf-8") as f:
            for i in row_issues:
                f.write("%s line %d: %s: %s\n" % (now_iso, i.line, i.message, i.raw))
            f.flush()
            os.fsync(f.fileno())
        # Rewrite the table from the good rows' original text (no float re-formatting).
        header = _csv_line(scene.header)
        body = "".join(scene._raw_lines[r.line] + "\n" for r in scene.records)
        write_file_atomic(table_path, (header + body).encode("utf-8"))
    for d in (images_dir, quarantine, scene_dir):
        if os.path.isdir(d):
            _fsync_dir(d)
    return RepairReport(
        path=scene_dir,
        rows_kept=len(scene.records),
        rows_dropped=len(row_issues),
        truncated_lines=truncated,
        missing_images=missing,
        orphan_images=len(orphans),
        temp_files_removed=temp_removed,
        next_index=max_index + 1,
        issues=issues,
        bad_images=len(bad_images),
    )


def repair_scene(scene_dir: str, verify_images: bool = False) -> RepairReport:
    """Repair a scene in place (what re-opening with :class:`SceneWriter` does); see the module docstring.

    Rows whose image is unusable are dropped and the image moved to
    ``quarantine/``: by its header (:func:`check_png_file`) always, by
    decoding it all (:func:`verify_png_file`, slow) with ``verify_images``.
    Raises :class:`DatasetError` if another process is writing the scene or its table is unusable.
    """
    lock = _SceneLock(scene_dir)
    try:
        report = _repair_locked(scene_dir, _utc_now_iso(), verify_images=verify_images)
        if report.changed:
            try:
                meta = _read_meta(scene_dir)
            except DatasetError:
                meta = None
            if meta is not None:
                meta.counts["rows"] = report.rows_kept
                meta.repairs.append(dict(report.as_dict(), time=_utc_now_iso()))
                _write_meta(scene_dir, meta)
                _fsync_dir(scene_dir)
        return report
    finally:
        lock.release()


class SceneWriter:
    """Appends (image, label) pairs to one scene folder, durably; re-opening a scene repairs it.

    :param path: the scene folder (created if needed).
    :param meta: required for a new scene; for an existing one it must be
        compatible (same dock, mount, image format), else :class:`DatasetError`.
        None re-opens an existing scene with its own meta.
    :param extra_columns: names of columns after :data:`COLUMNS` (e.g. ``augmentation``);
        must match the existing header when re-opening.
    :param flush_interval: the table and image folder are fsync'd when this many
        seconds [s] have passed since the last fsync (checked on every append and
        :meth:`poll`; call :meth:`poll` at >= 1 Hz when no pairs arrive).
    :param fsync_images: fsync each image before it is renamed into place; off
        only for offline tools that can simply re-run.
    :param png_level: zlib level of the PNGs (0-9).

    Only one writer per scene at a time (an flock on ``.lock``, released by the
    kernel even after ``kill -9``). Not thread-safe: call from one thread.
    """

    def __init__(
        self,
        path: str,
        meta: Optional[SceneMeta] = None,
        extra_columns: Sequence[str] = (),
        flush_interval: float = 1.0,
        fsync_images: bool = True,
        png_level: int = DEFAULT_PNG_LEVEL,
    ):
        if not (flush_interval >= 0 and math.isfinite(flush_interval)):
            raise DatasetError("flush_interval must be >= 0 s, got %r" % (flush_interval,))
        self.path = os.fspath(path)
        self.name = os.path.basename(os.path.normpath(self.path))
        self.flush_interval = float(flush_interval)
        self.fsync_images = bool(fsync_images)
        self.png_level = int(png_level)
        self.extra_columns = list(extra_columns)
        for c in self.extra_columns:
            if c in COLUMNS or not c or "," in c:
                raise DatasetError("bad extra column name %r" % c)
        #: What re-opening repaired (all zeros for a new or a cleanly closed scene).
        self.repair_report: Optional[RepairReport] = None
        self._fd: Optional[int] = None
        self._dirty = False
        self._images_dirty = False
        self._last_sync = -math.inf
        self.fsync_count = 0  #: how many times the table was fsync'd (for tests and diagnostics)

        os.makedirs(self.path, exist_ok=True)
        self._lock: Optional[_SceneLock] = _SceneLock(self.path)
        try:
            self._open(meta)
        except BaseException:
            self._lock.release()
            self._lock = None
            raise

    # -- opening ------------------------------------------------------------

    def _open(self, meta: Optional[SceneMeta]) -> None:
        table = os.path.join(self.path, LABELS_FILE)
        meta_path = os.path.join(self.path, META_FILE)
        images = os.path.join(self.path, IMAGES_DIR)
        for p, what in ((images, "a folder"), (table, "a file"), (meta_path, "a file")):
            if os.path.lexists(p) and not (os.path.isdir(p) if what == "a folder" else os.path.isfile(p)):
                raise DatasetError("%s: %s is not %s: cannot continue this scene" % (self.path, p, what))
        os.makedirs(images, exist_ok=True)
        existing: Optional[SceneMeta] = _read_meta(self.path) if os.path.isfile(meta_path) else None
        if existing is None and meta is None:
            raise DatasetError("%s: a new scene needs a SceneMeta" % self.path)
        if existing is not None and meta is not None:
            why = existing.compatible_with(meta)
            if why is not None:
                raise DatasetError("%s: cannot continue this scene: %s" % (self.path, why))
        self.meta = existing if existing is not None else meta
        assert self.meta is not None
        if not self.meta.scene:
            self.meta.scene = self.name
        if not self.meta.created:
            self.meta.created = _utc_now_iso()

        header_line = _csv_line(list(COLUMNS) + self.extra_columns)
        if os.path.isfile(table) and os.path.getsize(table) > 0:
            with open(table, "rb") as f:
                first = f.readline().decode("utf-8", "replace").rstrip("\r\n")
            found = _parse_header(first, table)
            if found.extras != self.extra_columns:
                raise DatasetError(
                    "%s: extra columns %s differ from the writer's %s" % (table, found.extras, self.extra_columns)
                )
            if found.names != list(COLUMNS) + self.extra_columns:
                # The reader copes with any order; appending rows in another order would not.
                raise DatasetError("%s: columns %s are not in the writer's order" % (table, found.names))
        else:
            write_file_atomic(table, header_line.encode("utf-8"))
        # Always repair, even a scene whose table was just created: images left without a
        # table must be moved aside, never overwritten by a numbering that restarts at 0.
        report = _repair_locked(self.path, _utc_now_iso())
        self.repair_report = report
        self.next_index = report.next_index
        self.rows = report.rows_kept
        if report.changed:
            self.meta.repairs.append(dict(report.as_dict(), time=_utc_now_iso()))
        self.meta.closed = False
        self.meta.counts["rows"] = self.rows
        _write_meta(self.path, self.meta)
        _fsync_dir(os.path.join(self.path, IMAGES_DIR))
        _fsync_dir(self.path)
        self._fd = os.open(table, os.O_WRONLY | os.O_APPEND)

    # -- writing ------------------------------------------------------------

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._fd is None

    def _check_open(self) -> None:
        if self._fd is None:
            raise DatasetError("%s: writer is closed" % self.path)

    def append(
        self, image: np.ndarray, pair: PairLabel, now: Optional[float] = None, extras: Sequence[str] = ()
    ) -> int:
        """Write one image and its label row; returns the row's index.

        When this returns, the image is in place under its final name and the
        row is in the OS (survives the process being killed); both reach the
        disk by the next fsync, at most ``flush_interval`` after ``now``.

        :param now: monotonic time [s] for the flush policy (default ``time.monotonic()``).
        :param extras: one value per extra column.
        """
        self._check_open()
        img = np.asarray(image)
        if img.shape != (self.meta.image_height, self.meta.image_width) or img.dtype != np.uint8:
            raise DatasetError(
                "%s: image %s %s does not match the scene's %dx%d mono8"
                % (self.path, img.dtype, img.shape, self.meta.image_width, self.meta.image_height)
            )
        return self.append_encoded(encode_png(img, self.png_level), pair, now=now, extras=extras)

    def append_encoded(
        self, png: bytes, pair: PairLabel, now: Optional[float] = None, extras: Sequence[str] = ()
    ) -> int:
        """:meth:`append` for an image already PNG-encoded (by a worker process); the caller vouches for its size."""
        self._check_open()
        assert self._fd is not None
        if len(extras) != len(self.extra_columns):
            raise DatasetError("%s: %d extra values for columns %s" % (self.path, len(extras), self.extra_columns))
        index = self.next_index
        line = _format_row(index, pair, [str(e) for e in extras]).encode("utf-8")
        write_file_atomic(os.path.join(self.path, image_name(index)), png, fsync=self.fsync_images)
        self._images_dirty = True
        # One write() per row: a kill can only cut the row being written, which the repair drops.
        _write_all(self._fd, line)
        self.next_index = index + 1
        self.rows += 1
        self._dirty = True
        self.poll(now)
        return index

    def poll(self, now: Optional[float] = None) -> bool:
        """fsync if rows are pending and ``flush_interval`` has passed since the last fsync; True if it did."""
        if self._fd is None or not self._dirty:
            return False
        now = time.monotonic() if now is None else float(now)
        if now - self._last_sync < self.flush_interval:
            return False
        self._sync()
        self._last_sync = now
        return True

    def _sync(self) -> None:
        assert self._fd is not None
        # Image names first, so a durable row never points at a lost rename.
        if self._images_dirty:
            _fsync_dir(os.path.join(self.path, IMAGES_DIR))
            self._images_dirty = False
        os.fsync(self._fd)
        self.fsync_count += 1
        self._dirty = False

    def flush(self) -> None:
        """fsync the table and image folder now."""
        self._check_open()
        if self._dirty or self._images_dirty:
            self._sync()

    def update_counts(self, counts: Mapping[str, int]) -> None:
        """Merge counters (e.g. the labeler's filter counts) into meta.yaml's ``counts`` and rewrite it atomically."""
        self._check_open()
        self.meta.counts.update({str(k): int(v) for k, v in counts.items()})
        self.meta.counts["rows"] = self.rows
        _write_meta(self.path, self.meta)

    def close(self, counts: Optional[Mapping[str, int]] = None) -> None:
        """Flush, record the final counts in meta.yaml (``closed: true``) and release the scene."""
        if self._fd is None:
            return
        try:
            self.flush()
            if counts:
                self.meta.counts.update({str(k): int(v) for k, v in counts.items()})
            self.meta.counts["rows"] = self.rows
            self.meta.closed = True
            _write_meta(self.path, self.meta)
            _fsync_dir(self.path)
        finally:
            os.close(self._fd)
            self._fd = None
            if self._lock is not None:
                self._lock.release()
                self._lock = None

    def __enter__(self) -> "SceneWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return "SceneWriter(%r, rows=%d, next_index=%d)" % (self.path, self.rows, self.next_index)


def next_scene_dir(root: str, prefix: str = "scene_") -> str:
    """The next free scene folder under ``root``: ``scene_000``, ``scene_001``, ... (not created)."""
    pat = re.compile(r"^%s(\d+)$" % re.escape(prefix))
    highest = -1
    if os.path.isdir(root):
        for name in os.listdir(root):
            m = pat.match(name)
            if m:
                highest = max(highest, int(m.group(1)))
    return os.path.join(root, "%s%03d" % (prefix, highest + 1))


# ----------------------------------------------------------------------------
# dataset_check


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``dataset_check``: validate (and with ``--repair`` repair) dataset folders.

    Prints one line per issue (``file:line: message``) and a summary per
    scene. Every image is decoded and checked against meta.yaml's size unless
    ``--fast`` (then only its header and length are). Exit status 0 when no
    issues remain, 1 when some do, 2 when a scene cannot be read at all.
    """
    parser = argparse.ArgumentParser(
        prog="dataset_check",
        description="Validate docking dataset folders: report bad rows with their line numbers; optionally repair.",
    )
    parser.add_argument("paths", nargs="+", help="dataset folders (of scene folders) or scene folders")
    parser.add_argument(
        "--repair",
        action="store_true",
        help="repair in place: drop bad rows, quarantine orphan images and those of rows with a bad image",
    )
    parser.add_argument(
        "--fast",
        action="store_true",
        help="check each image's header and length only, do not decode it (decoding takes ~10 ms per image)",
    )
    parser.add_argument("--decode", action="store_true", help=argparse.SUPPRESS)  # the default now; kept for scripts
    parser.add_argument("--quiet", action="store_true", help="print only the summary")
    args = parser.parse_args(argv)
    verify = not args.fast
    progress = verify and sys.stderr.isatty()

    status = 0
    total_rows = 0
    total_issues = 0
    for root in args.paths:
        try:
            scene_dirs = find_scenes(root)
        except DatasetError as e:
            print("error: %s" % e, file=sys.stderr)
            status = 2
            continue
        if not scene_dirs:
            print("error: %s: no scene folders found" % root, file=sys.stderr)
            status = 2
        for scene_dir in scene_dirs:
            try:
                if args.repair:
                    report = repair_scene(scene_dir, verify_images=verify)
                    print(str(report))
                # After a repair every kept image was just decoded: the header check suffices.
                scene = load_scene(
                    scene_dir, check_images=True, verify_images=verify and not args.repair, progress=progress
                )
            except DatasetError as e:
                print("error: %s" % e, file=sys.stderr)
                status = 2
                continue
            if not args.quiet:
                for issue in scene.issues:
                    print(str(issue))
            # Images without a row are not an error of the table, but worth telling.
            orphans = _orphan_images(scene)
            if orphans and not args.quiet:
                for name in orphans:
                    print(
                        "%s: image without a row (dataset_check --repair moves it aside)"
                        % os.path.join(scene_dir, IMAGES_DIR, name)
                    )
            n_issues = len(scene.issues) + len(orphans)
            total_rows += len(scene)
            total_issues += n_issues
            print("%s: %d rows, %d issues" % (scene_dir, len(scene), n_issues))
            if n_issues and status == 0:
                status = 1
    print("total: %d rows, %d issues" % (total_rows, total_issues))
    return status


def _orphan_images(scene: Scene) -> List[str]:
    images_dir = os.path.join(scene.path, IMAGES_DIR)
    if not os.path.isdir(images_dir):
        return []
    referenced = {os.path.normpath(r.image) for r in scene.records}
    # Rows that were reported bad still name their image: not an orphan of the table.
    for i in scene.issues:
        m = re.match(r"^[^,]*,([^,]*)", i.raw)
        if m:
            referenced.add(os.path.normpath(m.group(1).strip()))
    # Regular files only: what a repair moves aside (a folder of that name is not an image).
    return [
        n
        for n in sorted(os.listdir(images_dir))
        if _IMAGE_RE.match(n) and os.path.normpath(os.path.join(IMAGES_DIR, n)) not in referenced
        and os.path.isfile(os.path.join(images_dir, n))
    ]
