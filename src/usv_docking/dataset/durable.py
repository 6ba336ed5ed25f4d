"""Durable file primitives of the dataset: atomic writes, directory fsyncs, the scene lock.

What the writer (:mod:`~usv_docking.dataset.writer`) builds on them, so that
the logger never loses or mislabels data:

* an image is written to ``images/.NNNNNN.png.tmp``, fsync'd, then
  ``os.replace``'d onto its name (:func:`write_file_atomic`), so an image is
  never visible half-written;
* each label row goes to the OS with one ``write`` (:func:`write_all`) as soon
  as its image is in place (a ``kill -9`` loses at most the row being
  written), and the table and the image folder are fsync'd
  (:func:`fsync_dir`) at least every ``flush_interval`` seconds, so a power
  cut loses at most the last second;
* one writer per scene at a time: :class:`SceneLock`, an ``flock`` the kernel
  releases even after ``kill -9``.
"""

from __future__ import annotations

import datetime
import errno
import fcntl
import os
from typing import Optional

from usv_docking.dataset.schema import LOCK_FILE, TMP_SUFFIX, DatasetError

__all__ = [
    "fsync_dir",
    "write_all",
    "tmp_path",
    "write_file_atomic",
    "unique_path",
    "utc_now_iso",
    "SceneLock",
]


def fsync_dir(path: str) -> None:
    """fsync a directory, making the renames and creations in it durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_all(fd: int, data: bytes) -> None:
    """``os.write`` until all of ``data`` is written (a write may take only part)."""
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def tmp_path(path: str) -> str:
    """The hidden temp file beside ``path``: ``DIR/.NAME.tmp``."""
    d, name = os.path.split(path)
    return os.path.join(d, "." + name + TMP_SUFFIX)


def write_file_atomic(path: str, data: bytes, fsync: bool = True) -> None:
    """Write ``data`` to a hidden temp file beside ``path``, fsync it, then rename it onto ``path``.

    Readers see either the old file or the whole new one, never a part. The
    directory entry itself becomes durable at the caller's next directory fsync.
    """
    tmp = tmp_path(path)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        write_all(fd, data)
        if fsync:
            os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)


def unique_path(path: str) -> str:
    """``path`` if free, else ``BASE.1.EXT``, ``BASE.2.EXT``, ...: the first that does not exist."""
    if not os.path.exists(path):
        return path
    base, ext = os.path.splitext(path)
    k = 1
    while os.path.exists("%s.%d%s" % (base, k, ext)):
        k += 1
    return "%s.%d%s" % (base, k, ext)


def utc_now_iso() -> str:
    """The time now in UTC, ISO 8601 to the second (``2024-05-01T12:00:00Z``)."""
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


class SceneLock:
    """An exclusive advisory lock on a scene folder (released by the kernel if the process dies).

    Raises :class:`~usv_docking.dataset.schema.DatasetError` if another process holds it.
    """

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
        """Drop the lock (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)  # closing drops the flock
            self._fd = None
