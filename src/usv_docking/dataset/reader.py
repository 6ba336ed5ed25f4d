"""The validating reader: :func:`load_scene`, :func:`load_dataset`, :func:`find_scenes`.

The reader never fails on a bad row: it skips it and reports a
:class:`~usv_docking.dataset.schema.DatasetIssue` with the file and line
number. Only an unusable table (no header, missing required columns) raises
:class:`~usv_docking.dataset.schema.DatasetError`.
"""

from __future__ import annotations

import csv
import math
import os
import re
from typing import Any, Dict, Iterator, List, Optional, Tuple

import numpy as np
import yaml

from usv_docking.dataset.png import check_png_file, verify_png_file
from usv_docking.dataset.schema import (
    COLUMNS,
    LABELS_FILE,
    MAX_META_BYTES,
    MAX_META_DEPTH,
    META_FILE,
    DatasetError,
    DatasetIssue,
    Header,
    LabelRecord,
    SceneMeta,
    parse_header,
    parse_row,
)
from usv_docking.geometry import GeometryError, Pose2D, relative_pose

__all__ = [
    "LABEL_TOLERANCE",
    "Scene",
    "LoadedDataset",
    "read_meta",
    "find_scenes",
    "load_scene",
    "load_dataset",
]



def _read_bytes(path: str) -> bytes:
    """The whole file; an OSError becomes one DatasetError naming the path."""
    try:
        with open(path, "rb") as f:
            return f.read()
    except OSError as e:
        raise DatasetError("%s: cannot read: %s" % (path, e)) from e

def read_meta(scene_dir: str) -> SceneMeta:
    """Read and validate ``scene_dir/meta.yaml``; raises :class:`DatasetError` naming the file (and line).

    Refuses a file over :data:`MAX_META_BYTES`, text that is not UTF-8, and
    collections nested deeper than :data:`MAX_META_DEPTH` before PyYAML parses it.
    """
    path = os.path.join(scene_dir, META_FILE)
    raw = _read_bytes(path)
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
        #: The text of each record's line, by line number (a repair rewrites the table from it, unformatted).
        self.raw_lines = raw_lines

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


def _read_table(scene_dir: str) -> Tuple[Optional[Header], List[Tuple[int, str]], List[DatasetIssue]]:
    """Split labels.csv into (header, [(line, text)], issues for undecodable/truncated lines)."""
    path = os.path.join(scene_dir, LABELS_FILE)
    data = _read_bytes(path)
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
    header = parse_header(lines[0][1], path)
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
        meta = read_meta(path)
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
        rec, issue = parse_row(fields, header, line_no, table_path)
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

