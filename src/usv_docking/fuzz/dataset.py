"""Fuzz target ``dataset``: random corruptions of a small generated scene through the reader, the check and the repair.

A scene of :data:`_ROWS` 32x24 images is written once with
:class:`~usv_docking.dataset.store.SceneWriter` (on a RAM disk where there is
one, as fsync is not what is tested). Each case copies it, applies one to
three corruptions (:data:`CORRUPTIONS`: images empty, cut, flipped, garbage,
another size, colour, deleted or a folder; labels.csv torn, empty, deleted,
flipped, with garbage or non-UTF-8 lines, duplicated rows, bad values, a
damaged header, NUL bytes or CRLF; meta.yaml non-UTF-8, garbage, empty,
deleted, cut, flipped, with wrong types, nested ten thousand deep or an alias
bomb; a stray temp file, orphan images, ``images`` as a file) and runs:

1. the reader: :func:`~usv_docking.dataset.store.load_dataset` (header checks,
   the default) and :func:`~usv_docking.dataset.store.load_scene` with
   ``verify_images`` (what ``dataset_check`` decodes);
2. ``dataset_check`` itself (:func:`usv_docking.dataset.store.main`, its
   output captured), then, alternately, ``dataset_check --repair`` or the
   logger's resume (:class:`~usv_docking.dataset.store.SceneWriter` re-opening
   the scene), then the reader with ``verify_images`` again.

Bars: no exception but :class:`~usv_docking.dataset.store.DatasetError`
escapes the reader, the repair or the writer, and none at all escapes
``dataset_check``; with a readable meta.yaml, no record whose image differs
from the one written (a damaged image passing the default, decoding check),
before or after the repair; ``dataset_check`` never exits 0 while a damaged
image lies in ``images/``; after ``--repair`` no row issue is left, and a
scene with a readable meta.yaml and table checks clean.
"""

from __future__ import annotations

import contextlib
import io
import os
import random
import shutil
import struct
import tempfile
import zlib
from typing import Callable, Dict, List, Optional, Set

import numpy as np
import yaml

from usv_docking.dataset import store
from usv_docking.dataset.labels import label_pair
from usv_docking.dataset.reader import read_meta
from usv_docking.dataset.schema import IMAGE_RE
from usv_docking.dataset.store import IMAGES_DIR, LABELS_FILE, META_FILE, DatasetError, SceneMeta, SceneWriter
from usv_docking.fuzz.core import Report
from usv_docking.geometry import Pose2D

__all__ = ["fuzz_dataset", "CORRUPTIONS"]

_CASES = {"full": 2000, "smoke": 100}
_ROWS = 8
_W, _H = 32, 24
_BAD_VALUES = ("nan", "inf", "-inf", "1e400", "-1e309", "9" * 400, "", "abc", '"', "0x10", "-0", "1e-400", " 3 ",
               "\t", "1_000", "１２")


class _Case:
    """One copy of the scene being corrupted; knows which images no longer hold what was written."""

    def __init__(self, scene: str, pristine: Dict[str, bytes], rng: random.Random):
        self.scene = scene
        self.rng = rng
        self.pristine = pristine
        self.images = os.path.join(scene, IMAGES_DIR)
        self.labels = os.path.join(scene, LABELS_FILE)
        self.meta = os.path.join(scene, META_FILE)
        self.applied: List[str] = []

    def image(self) -> str:
        return os.path.join(self.images, self.rng.choice(sorted(self.pristine)))

    def damaged_images(self) -> Set[str]:
        """Names of regular files in images/ that are not an image as written (orphans included)."""
        if not os.path.isdir(self.images):
            return set()
        out = set()
        for name in os.listdir(self.images):
            p = os.path.join(self.images, name)
            if IMAGE_RE.match(name) and os.path.isfile(p):
                with open(p, "rb") as f:
                    if f.read() != self.pristine.get(name):
                        out.add(name)
        return out


def _read(path: str) -> bytes:
    with open(path, "rb") as f:
        return f.read()


def _write(path: str, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)


def _remove(path: str) -> None:
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path)
    elif os.path.lexists(path):
        os.remove(path)


def _flip(data: bytes, rng: random.Random, bits: int) -> bytes:
    if not data:
        return data
    out = bytearray(data)
    for _ in range(bits):
        i = rng.randrange(len(out))
        out[i] ^= 1 << rng.randrange(8)
    return bytes(out)


def _garbage(rng: random.Random, n: int) -> bytes:
    return rng.getrandbits(8 * n).to_bytes(n, "little") if n else b""


def _if_exists(path: str, fn: Callable[[bytes], bytes]) -> None:
    if os.path.isfile(path):
        _write(path, fn(_read(path)))


def _insert(data: bytes, what: bytes, rng: random.Random) -> bytes:
    i = rng.randrange(len(data) + 1)
    return data[:i] + what + data[i:]


def _colour_png(data: bytes) -> bytes:
    """The same PNG with IHDR saying colour type 2 (RGB), its CRC recomputed: well formed, unsupported."""
    body = bytearray(data[12:29])
    body[9] = 2
    return data[:12] + bytes(body) + struct.pack(">I", zlib.crc32(bytes(body)) & 0xFFFFFFFF) + data[33:]


def _edit_lines(c: _Case, fn: Callable[[List[bytes]], None]) -> None:
    def edit(data: bytes) -> bytes:
        lines = data.split(b"\n")
        fn(lines)
        return b"\n".join(lines)

    _if_exists(c.labels, edit)


def _duplicate_row(lines: List[bytes], rng: random.Random) -> None:
    if len(lines) > 2:
        lines.insert(rng.randrange(1, len(lines)), lines[rng.randrange(1, len(lines))])


def _bad_value(c: _Case) -> None:
    def edit(lines: List[bytes]) -> None:
        rows = [i for i in range(1, len(lines)) if lines[i]]
        if rows:
            i = c.rng.choice(rows)
            fields = lines[i].split(b",")
            fields[c.rng.randrange(len(fields))] = c.rng.choice(_BAD_VALUES).encode("utf-8")
            lines[i] = b",".join(fields)

    _edit_lines(c, edit)


def _meta_types(c: _Case) -> None:
    """meta.yaml with one field replaced by a value of the wrong type or out of range."""
    try:
        d = yaml.safe_load(_read(c.meta).decode("utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return
    if not isinstance(d, dict):
        return
    value = c.rng.choice([-5, 0, "abc", 1e30, [1, 2], None, True, 64.5, 10 ** 30, {"x": float("nan")}, "nan",
                          float("inf"), -1, {}])
    where = c.rng.choice(["image.width", "image.height", "dock_pose", "dock_pose.x", "camera_T_base", "frames",
                          "counts", "repairs", "extra", "format", "closed", "image", "<root>"])
    if where == "<root>":
        d = [d]
    elif "." in where:
        a, b = where.split(".")
        if isinstance(d.get(a), dict):
            d[a][b] = value
    else:
        d[where] = value
    _write(c.meta, yaml.safe_dump(d).encode("utf-8"))


def _alias_bomb() -> bytes:
    lines = ["format: usv_docking.dataset/1", "a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    for i in range(1, 9):
        lines.append("a%d: &a%d [%s]" % (i, i, ", ".join(["*a%d" % (i - 1)] * 10)))
    lines.append("extra: *a8")
    lines.append("repairs: *a8")
    return ("\n".join(lines) + "\n").encode("utf-8")


def _orphan(c: _Case, damaged: bool) -> None:
    if not os.path.isdir(c.images):
        return
    name = "%06d.png" % (900 + c.rng.randrange(50))
    png = store.encode_png(np.full((_H, _W), 77, np.uint8))
    _write(os.path.join(c.images, name), _garbage(c.rng, c.rng.randint(0, 300)) if damaged else png)


def _image_as_folder(path: str) -> None:
    _remove(path)
    os.makedirs(path)


def _images_as_file(c: _Case) -> None:
    _remove(c.images)
    _write(c.images, b"not a folder\n")


#: name -> corruption of one case.
CORRUPTIONS: Dict[str, Callable[[_Case], None]] = {
    "image_empty": lambda c: _write(c.image(), b""),
    "image_cut": lambda c: _if_exists(c.image(), lambda d: d[:c.rng.randrange(1, max(2, len(d)))]),
    "image_flipped": lambda c: _if_exists(c.image(), lambda d: _flip(d, c.rng, c.rng.randint(1, 8))),
    "image_garbage": lambda c: _write(c.image(), _garbage(c.rng, c.rng.randint(1, 2000))),
    "image_other_size": lambda c: _write(c.image(), store.encode_png(np.zeros((_H + 1, _W), np.uint8))),
    "image_colour": lambda c: _if_exists(c.image(), _colour_png),
    "image_deleted": lambda c: _remove(c.image()),
    "image_is_a_folder": lambda c: _image_as_folder(c.image()),
    "labels_torn": lambda c: _if_exists(c.labels, lambda d: d[:c.rng.randrange(0, max(1, len(d)))]),
    "labels_empty": lambda c: _write(c.labels, b""),
    "labels_deleted": lambda c: _remove(c.labels),
    "labels_flipped": lambda c: _if_exists(c.labels, lambda d: _flip(d, c.rng, c.rng.randint(1, 4))),
    "labels_garbage_line": lambda c: _edit_lines(
        c, lambda ls: ls.insert(c.rng.randrange(len(ls) + 1), _garbage(c.rng, c.rng.randint(0, 200)))),
    "labels_non_utf8": lambda c: _if_exists(c.labels, lambda d: _insert(d, b"\xff\xfe", c.rng)),
    "labels_duplicate_row": lambda c: _edit_lines(c, lambda ls: _duplicate_row(ls, c.rng)),
    "labels_bad_value": _bad_value,
    "labels_header": lambda c: _edit_lines(
        c, lambda ls: ls.__setitem__(0, c.rng.choice([b"", b"index,image", ls[0].replace(b"label_x", b"x"),
                                                      ls[0] + b",index", _garbage(c.rng, 40)]))),
    "labels_nul": lambda c: _if_exists(c.labels, lambda d: _insert(d, b"\x00", c.rng)),
    "labels_crlf": lambda c: _if_exists(c.labels, lambda d: d.replace(b"\n", b"\r\n")),
    "meta_non_utf8": lambda c: _if_exists(c.meta, lambda d: _insert(d, b"\xc3\x28\xff", c.rng)),
    "meta_garbage": lambda c: _write(c.meta, _garbage(c.rng, c.rng.randint(1, 500))),
    "meta_empty": lambda c: _write(c.meta, b""),
    "meta_deleted": lambda c: _remove(c.meta),
    "meta_cut": lambda c: _if_exists(c.meta, lambda d: d[:c.rng.randrange(0, max(1, len(d)))]),
    "meta_flipped": lambda c: _if_exists(c.meta, lambda d: _flip(d, c.rng, c.rng.randint(1, 4))),
    "meta_wrong_types": _meta_types,
    "meta_deep": lambda c: _write(c.meta, b"extra: " + b"[" * 10000 + b"]" * 10000 + b"\n"),
    "meta_alias_bomb": lambda c: _write(c.meta, _alias_bomb()),
    "stray_temp_file": lambda c: _write(os.path.join(c.images, ".000003.png.tmp"), b"half")
    if os.path.isdir(c.images) else None,
    "orphan_image": lambda c: _orphan(c, damaged=False),
    "orphan_damaged_image": lambda c: _orphan(c, damaged=True),
    "images_is_a_file": _images_as_file,
}


def _make_scene(path: str, rng: np.random.RandomState) -> None:
    dock = Pose2D.make(3.0, 1.0, 0.5)
    meta = SceneMeta(dock, _W, _H, camera_T_base=Pose2D(0.0, 0.0, 0.0), dock_source="fuzz")
    with SceneWriter(path, meta, fsync_images=False) as w:
        for i in range(_ROWS):
            cam = Pose2D.make(rng.uniform(-3, 0), rng.uniform(-2, 2), rng.uniform(-1, 1))
            pair = label_pair(cam, Pose2D(0.0, 0.0, 0.0), dock, 10 ** 18 + i * 10 ** 8, 10 ** 18 + i * 10 ** 8,
                              (0.2, 0.0, 0.01))
            img = np.clip(rng.normal(128, 40, (_H, _W)), 0, 255).astype(np.uint8)
            w.append(img, pair, now=float(i))


def _cli(args: List[str]) -> int:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        return store.main(args)


def _meta_readable(scene: str) -> bool:
    try:
        read_meta(scene)
    except DatasetError:
        return False
    return True


def fuzz_dataset(report: Report, size: str, seed: int) -> None:
    """The ``dataset`` target (module docstring)."""
    rng = random.Random(seed)
    base = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None
    work = tempfile.mkdtemp(prefix="usv_docking_fuzz_", dir=base)
    try:
        pristine_dir = os.path.join(work, "pristine")
        _make_scene(pristine_dir, np.random.RandomState(seed % (2 ** 32)))
        images = os.path.join(pristine_dir, IMAGES_DIR)
        pristine = {n: _read(os.path.join(images, n)) for n in os.listdir(images)}
        names = sorted(CORRUPTIONS)
        for k in range(_CASES[size]):
            root = os.path.join(work, "case")
            _remove(root)
            scene = os.path.join(root, "scene_000")
            shutil.copytree(pristine_dir, scene)
            case = _Case(scene, pristine, rng)
            for name in rng.sample(names, rng.randint(1, 3)):
                try:
                    CORRUPTIONS[name](case)
                except OSError:  # e.g. an image corruption after images/ became a file
                    report.count("corruption_not_applicable")
                    continue
                case.applied.append(name)
                report.count("corruption_" + name)
            report.cases += 1
            _run_case(report, case, repair=k % 2 == 0)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    report.zero("tracebacks", "damaged_image_passed", "check_passed_damaged_images",
                "damaged_image_kept_after_repair", "row_issues_after_repair", "not_clean_after_repair")


def _run_case(report: Report, c: _Case, repair: bool) -> None:
    what = "+".join(c.applied)

    def guarded(stage: str, fn: Callable[[], object], cli: bool = False) -> Optional[object]:
        try:
            return fn()
        except DatasetError as e:
            if cli:  # dataset_check must report, never raise
                report.count("tracebacks")
                report.example("%s (%s): DatasetError escaped: %s" % (stage, what, e))
            else:
                report.count("%s_dataset_error" % stage)
            return None
        except Exception as e:  # noqa: BLE001 - the bar: only DatasetError may leave the library
            report.count("tracebacks")
            report.example("%s (%s): %s: %s" % (stage, what, type(e).__name__, str(e)[:200]))
            return None

    root = os.path.dirname(c.scene)
    damaged = c.damaged_images()
    if damaged:
        report.count("cases_with_damaged_images")
    guarded("reader", lambda: store.load_dataset(root))
    _count_passing(report, c, guarded, "damaged_image_passed", what)
    status = guarded("check", lambda: _cli([root]), cli=True)
    if status is not None:
        report.count("check_exit_%d" % status)
        if status == 0 and damaged:
            report.count("check_passed_damaged_images")
            report.example("dataset_check exit 0 (%s) with damaged %s" % (what, sorted(damaged)))
    if repair:
        status = guarded("repair", lambda: _cli([root, "--repair"]), cli=True)
        if status is None or status == 2:  # a traceback (counted), or a scene it cannot read (reported)
            return
        report.count("repair_exit_%d" % status)
        scene = _count_passing(report, c, guarded, "damaged_image_kept_after_repair", what)
    else:
        # The logger's resume checks headers only (a decode per image would delay recording): what
        # it keeps is judged the same way; images that fail only a decode are counted, not barred.
        if guarded("resume", lambda: SceneWriter(c.scene).close() or True) is None:
            return  # refused with a DatasetError (counted) or a traceback (counted)
        status = None
        scene = guarded("reader", lambda: store.load_scene(c.scene, check_images=True))
        if isinstance(scene, store.Scene):
            decoded = guarded("reader", lambda: store.load_scene(c.scene, check_images=True, verify_images=True))
            if isinstance(decoded, store.Scene) and len(decoded.records) < len(scene.records):
                report.count("resume_kept_images_failing_a_decode")
    if not isinstance(scene, store.Scene):
        return
    left = [i for i in scene.issues if i.path == c.labels and i.line > 0]
    if left:
        report.count("row_issues_after_repair")
        report.example("after %s (%s): %s" % ("repair" if repair else "resume", what, left[0]))
    if status == 1 and _meta_readable(c.scene):
        report.count("not_clean_after_repair")
        out = io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            store.main([root])
        report.example("dataset_check after --repair (%s) still says: %s" % (what, out.getvalue()[-300:]))


def _count_passing(report: Report, c: _Case, guarded: Callable[..., Optional[object]], bar: str,
                   what: str) -> Optional[store.Scene]:
    """load_scene as dataset_check reads it (decoding); count records whose image is not the one written."""
    scene = guarded("reader", lambda: store.load_scene(c.scene, check_images=True, verify_images=True))
    if scene is None:
        return None
    assert isinstance(scene, store.Scene)
    if scene.meta is not None:
        for r in scene.records:
            name = os.path.basename(r.image)
            p = scene.image_path(r)
            if _read(p) != c.pristine.get(name):
                report.count(bar)
                report.example("%s (%s): record line %d accepted with image %s changed" % (bar, what, r.line, name))
    return scene
