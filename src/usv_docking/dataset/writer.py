"""The durable scene writer (:class:`SceneWriter`) and the repair it runs on re-opening a scene.

Re-opening a scene with :class:`SceneWriter` (or ``dataset_check --repair``,
:func:`repair_scene`) repairs it: a truncated last line and rows whose image
is missing or unusable (empty, truncated, wrong size:
:func:`~usv_docking.dataset.png.check_png_file`) are dropped, images without a
row and the unusable ones are moved to ``quarantine/``, stray temp files are
removed, all counted; numbering continues after the highest index seen. The
file-level promises (atomic images, one ``write`` per row, fsync at least
every ``flush_interval``) are :mod:`~usv_docking.dataset.durable`'s.
"""

from __future__ import annotations

import csv
import math
import os
import re
import time
from typing import Any, Dict, List, Mapping, NamedTuple, Optional, Sequence

import numpy as np
import yaml

from usv_docking.dataset.durable import SceneLock, fsync_dir, unique_path, utc_now_iso, write_all, write_file_atomic
from usv_docking.dataset.labels import PairLabel
from usv_docking.dataset.png import DEFAULT_PNG_LEVEL, encode_png
from usv_docking.dataset.reader import load_scene, read_meta
from usv_docking.dataset.schema import (
    COLUMNS,
    IMAGE_RE,
    IMAGES_DIR,
    LABELS_FILE,
    META_FILE,
    QUARANTINE_DIR,
    TMP_SUFFIX,
    DatasetError,
    DatasetIssue,
    SceneMeta,
    csv_line,
    format_row,
    image_name,
    parse_header,
)

__all__ = [
    "RepairReport",
    "SceneWriter",
    "repair_scene",
    "next_scene_dir",
    "write_meta",
]


def write_meta(scene_dir: str, meta: SceneMeta) -> None:
    """Write ``scene_dir/meta.yaml`` atomically (:func:`~usv_docking.dataset.durable.write_file_atomic`)."""
    text = yaml.safe_dump(meta.to_dict(), sort_keys=False, default_flow_style=False)
    write_file_atomic(os.path.join(scene_dir, META_FILE), text.encode("utf-8"))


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
            if name.startswith(".") and name.endswith(TMP_SUFFIX):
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
            m = IMAGE_RE.match(name)
            rel = os.path.normpath(os.path.join(IMAGES_DIR, name))
            if m:
                max_index = max(max_index, int(m.group(1)))
            if rel not in referenced and os.path.isfile(os.path.join(images_dir, name)):
                (bad_images if rel in bad else orphans).append(name)
    if orphans or bad_images or row_issues:
        os.makedirs(quarantine, exist_ok=True)
    for name in orphans + bad_images:
        os.replace(os.path.join(images_dir, name), unique_path(os.path.join(quarantine, name)))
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
        header = csv_line(scene.header)
        body = "".join(scene.raw_lines[r.line] + "\n" for r in scene.records)
        write_file_atomic(table_path, (header + body).encode("utf-8"))
    for d in (images_dir, quarantine, scene_dir):
        if os.path.isdir(d):
            fsync_dir(d)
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
    lock = SceneLock(scene_dir)
    try:
        report = _repair_locked(scene_dir, utc_now_iso(), verify_images=verify_images)
        if report.changed:
            try:
                meta = read_meta(scene_dir)
            except DatasetError:
                meta = None
            if meta is not None:
                meta.counts["rows"] = report.rows_kept
                meta.repairs.append(dict(report.as_dict(), time=utc_now_iso()))
                write_meta(scene_dir, meta)
                fsync_dir(scene_dir)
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
        self._lock: Optional[SceneLock] = SceneLock(self.path)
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
        existing: Optional[SceneMeta] = read_meta(self.path) if os.path.isfile(meta_path) else None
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
            self.meta.created = utc_now_iso()

        header_line = csv_line(list(COLUMNS) + self.extra_columns)
        if os.path.isfile(table) and os.path.getsize(table) > 0:
            with open(table, "rb") as f:
                first = f.readline().decode("utf-8", "replace").rstrip("\r\n")
            found = parse_header(first, table)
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
        report = _repair_locked(self.path, utc_now_iso())
        self.repair_report = report
        self.next_index = report.next_index
        self.rows = report.rows_kept
        if report.changed:
            self.meta.repairs.append(dict(report.as_dict(), time=utc_now_iso()))
        self.meta.closed = False
        self.meta.counts["rows"] = self.rows
        write_meta(self.path, self.meta)
        fsync_dir(os.path.join(self.path, IMAGES_DIR))
        fsync_dir(self.path)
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
        line = format_row(index, pair, [str(e) for e in extras]).encode("utf-8")
        write_file_atomic(os.path.join(self.path, image_name(index)), png, fsync=self.fsync_images)
        self._images_dirty = True
        # One write() per row: a kill can only cut the row being written, which the repair drops.
        write_all(self._fd, line)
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
            fsync_dir(os.path.join(self.path, IMAGES_DIR))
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
        write_meta(self.path, self.meta)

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
            write_meta(self.path, self.meta)
            fsync_dir(self.path)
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


