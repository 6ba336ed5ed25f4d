"""The scene format on disk: PNG codec, durable writer, crash + repair, validating reader, dataset_check."""

from __future__ import annotations

import math
import multiprocessing
import os
import shutil
import signal
import struct
import subprocess
import sys
import textwrap
import time
import zlib

import cv2
import numpy as np
import pytest
from test_dataset_fixtures import DOCK, SMALL_H, SMALL_W, make_image, make_meta, make_pair, write_scene

from usv_docking.dataset import store
from usv_docking.dataset.labels import LabelerConfig, OdometrySample, PairLabeler
from usv_docking.dataset.store import (
    COLUMNS,
    DatasetError,
    SceneWriter,
    decode_png,
    encode_png,
    find_scenes,
    load_dataset,
    load_scene,
    next_scene_dir,
    repair_scene,
)
from usv_docking.geometry import Pose2D

pytestmark = pytest.mark.py38

SRC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "src")


# --------------------------------------------------------------------- PNG


@pytest.mark.parametrize("shape", [(1, 1), (3, 7), (60, 64), (800, 848)])
def test_png_round_trip_is_lossless_and_deterministic(shape):
    rs = np.random.RandomState(1)
    for img in (rs.randint(0, 256, shape).astype(np.uint8), make_image(rs, *shape)):
        for level in (0, 1, 6, 9):
            data = encode_png(img, level)
            assert data.startswith(b"\x89PNG\r\n\x1a\n")
            assert np.array_equal(decode_png(data), img)
            assert encode_png(img.copy(), level) == data


def _chunk(tag, body):
    return struct.pack(">I", len(body)) + tag + body + struct.pack(">I", zlib.crc32(tag + body) & 0xFFFFFFFF)


def _paeth(a, b, c):
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    return a if pa <= pb and pa <= pc else (b if pb <= pc else c)


def png_by_hand(img, filters, idat_size=None):
    """An 8-bit grey PNG of ``img`` built from the specification: row r gets filter ``filters[r % len(filters)]``.

    Filters 0-2 in one IDAT chunk are what this package's writer made before it used OpenCV;
    3 (Average), 4 (Paeth) and several IDAT chunks are what other tools write.
    """
    h, w = img.shape
    rows = []
    for r in range(h):
        ftype = filters[r % len(filters)]
        out = [ftype]
        for x in range(w):
            a = int(img[r, x - 1]) if x else 0
            b = int(img[r - 1, x]) if r else 0
            c = int(img[r - 1, x - 1]) if r and x else 0
            pred = (0, a, b, (a + b) // 2, _paeth(a, b, c))[ftype]
            out.append((int(img[r, x]) - pred) & 255)
        rows.append(bytes(out))
    data = zlib.compress(b"".join(rows), 6)
    size = idat_size or len(data)
    idat = b"".join(_chunk(b"IDAT", data[i : i + size]) for i in range(0, len(data), size))
    ihdr = _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
    return b"\x89PNG\r\n\x1a\n" + ihdr + idat + _chunk(b"IEND", b"")


@pytest.mark.parametrize("filters, idat_size", [((0, 1, 2), None), ((3, 4), None), ((0, 1, 2, 3, 4), 97)])
def test_png_decoder_reads_every_row_filter_and_split_data(filters, idat_size):
    img = make_image(np.random.RandomState(2), 13, 17)
    img[0, :3] = (0, 255, 5)  # wrap-around in the residuals
    assert np.array_equal(decode_png(png_by_hand(img, filters, idat_size)), img)


def test_scenes_written_before_the_opencv_codec_still_read_and_verify(tmp_path, capsys):
    # The former writer's files: rows filtered None, Sub or Up, the pixel data in one IDAT chunk.
    root = str(tmp_path / "data")
    path = os.path.join(root, "scene_000")
    _pairs, images = write_scene(path, 4, seed=4)
    for i, img in enumerate(images):
        with open(os.path.join(path, "images", "%06d.png" % i), "wb") as f:
            f.write(png_by_hand(img, (0, 1, 2)))
    scene = load_scene(path, verify_images=True)
    assert scene.issues == [] and len(scene) == 4
    for rec, img in zip(scene.records, images):
        assert np.array_equal(store.read_png(scene.image_path(rec)), img)
    assert store.main([root]) == 0
    assert "total: 4 rows, 0 issues" in capsys.readouterr().out


def test_png_decoder_rejects_damage():
    data = encode_png(make_image(np.random.RandomState(0)))
    with pytest.raises(DatasetError, match="truncated"):
        decode_png(data[: len(data) // 2])
    flipped = bytearray(data)
    flipped[60] ^= 0xFF
    with pytest.raises(DatasetError, match="CRC"):
        decode_png(bytes(flipped))
    with pytest.raises(DatasetError):
        decode_png(b"GIF89a")
    with pytest.raises(DatasetError):
        decode_png(b"")
    with pytest.raises(DatasetError):
        encode_png(np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(DatasetError):
        encode_png(np.zeros((4, 4), np.uint8), level=10)


def _png_with_idat(width, height, idat):
    ihdr = _chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
    return b"\x89PNG\r\n\x1a\n" + ihdr + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")


def test_png_decoder_rejects_whole_files_that_do_not_decode():
    # Every chunk's CRC is right, but what they hold is not an image of the size they say.
    for png in (
        _png_with_idat(4, 4, b"not deflate data"),
        _png_with_idat(4, 4, zlib.compress(b"\0" * 10)),  # fewer rows than the header says
        _png_with_idat(60000, 60000, zlib.compress(b"\0" * 1000)),  # 3.6 GB claimed: refused before allocating
    ):
        with pytest.raises(DatasetError):
            decode_png(png)
    # Other flavours of PNG than 8-bit grey.
    for other in (np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.uint16)):
        ok, buf = cv2.imencode(".png", other)
        assert ok
        with pytest.raises(DatasetError, match="unsupported"):
            decode_png(buf.tobytes())


# --------------------------------------------------------------------- writer and reader


def test_write_and_load_round_trip(tmp_path):
    path = str(tmp_path / "scene_000")
    pairs, images = write_scene(path, 12, seed=3)
    scene = load_scene(path, verify_images=True)
    assert scene.issues == []
    assert scene.header == list(COLUMNS)
    assert [r.index for r in scene.records] == list(range(12))
    for rec, pair, img in zip(scene.records, pairs, images):
        assert rec.image == "images/%06d.png" % rec.index
        # Floats are written with repr: they read back bit-identical.
        assert rec.to_pair() == pair
        assert np.array_equal(store.read_png(scene.image_path(rec)), img)
    meta = scene.meta
    assert meta.closed and meta.counts["rows"] == 12
    assert meta.dock_pose == DOCK and (meta.image_width, meta.image_height) == (SMALL_W, SMALL_H)
    assert meta.topics["image"] == "/camera/fisheye1/image_raw" and meta.frames["base"] == "base_link"
    assert meta.software_version and meta.created.endswith("Z")
    assert np.allclose(scene.column("distance"), np.hypot(scene.column("label_x"), scene.column("label_y")))
    # No temp files left behind.
    assert not [n for n in os.listdir(os.path.join(path, "images")) if n.startswith(".")]


def test_flush_policy_fsyncs_at_most_every_interval(tmp_path):
    rs = np.random.RandomState(0)
    w = SceneWriter(str(tmp_path / "s"), make_meta(), flush_interval=1.0)
    for t in (0.0, 0.2, 0.5, 0.9):
        w.append(make_image(rs), make_pair(0, rs), now=t)
    assert w.fsync_count == 1  # the first row, then nothing within the second
    w.append(make_image(rs), make_pair(0, rs), now=1.05)
    assert w.fsync_count == 2
    w.append(make_image(rs), make_pair(0, rs), now=1.5)
    assert not w.poll(now=1.9) and w.poll(now=2.1)  # no pairs arriving: poll() keeps the promise
    assert w.fsync_count == 3 and not w.poll(now=5.0)  # nothing pending
    w.close()
    with pytest.raises(DatasetError, match="closed"):
        w.append(make_image(rs), make_pair(0, rs), now=6.0)


def test_writer_rejects_wrong_image_and_nonfinite_label(tmp_path):
    rs = np.random.RandomState(0)
    with SceneWriter(str(tmp_path / "s"), make_meta()) as w:
        with pytest.raises(DatasetError, match="does not match"):
            w.append(np.zeros((SMALL_H + 1, SMALL_W), np.uint8), make_pair(0, rs))
        bad = make_pair(0, rs)._replace(speed=float("nan"))
        with pytest.raises(DatasetError, match="non-finite"):
            w.append(make_image(rs), bad)
        assert w.rows == 0
    assert len(load_scene(str(tmp_path / "s"))) == 0


def test_images_without_a_table_are_never_overwritten(tmp_path):
    path = str(tmp_path / "s")
    write_scene(path, 3)
    os.remove(os.path.join(path, "labels.csv"))
    rs = np.random.RandomState(0)
    with SceneWriter(path, make_meta()) as w:
        assert w.repair_report.orphan_images == 3 and w.next_index == 3
        w.append(make_image(rs), make_pair(0, rs))
    assert sorted(os.listdir(os.path.join(path, "quarantine"))) == ["000000.png", "000001.png", "000002.png"]
    assert [r.index for r in load_scene(path).records] == [3]


def test_second_writer_is_refused_and_meta_must_match(tmp_path):
    path = str(tmp_path / "s")
    w = SceneWriter(path, make_meta())
    with pytest.raises(DatasetError, match="another process"):
        SceneWriter(path, make_meta())
    w.close()
    with pytest.raises(DatasetError, match="dock pose"):
        SceneWriter(path, make_meta(dock=Pose2D(0.0, 0.0, 0.0)))
    with pytest.raises(DatasetError, match="image format"):
        SceneWriter(path, make_meta(width=80))
    with pytest.raises(DatasetError, match="extra columns"):
        SceneWriter(path, None, extra_columns=("augmentation",))
    with pytest.raises(DatasetError, match="needs a SceneMeta"):
        SceneWriter(str(tmp_path / "new"), None)
    SceneWriter(path, None).close()  # re-open with the scene's own meta


def _abandon_child(path, n):
    # Write n pairs and die without close() (no flush of meta, no unlock): a crash.
    rs = np.random.RandomState(7)
    w = SceneWriter(path, make_meta())
    for i in range(n):
        w.append(make_image(rs), make_pair(i, rs), now=float(i))
    os._exit(0)


def test_abandoned_writer_then_reopen_continues_numbering(tmp_path):
    path = str(tmp_path / "scene_000")
    p = multiprocessing.get_context("fork").Process(target=_abandon_child, args=(path, 6))
    p.start()
    p.join(30)
    assert p.exitcode == 0
    assert not load_scene(path).meta.closed
    rs = np.random.RandomState(8)
    with SceneWriter(path, make_meta()) as w:
        assert w.repair_report is not None and not w.repair_report.changed
        assert w.next_index == 6
        assert w.append(make_image(rs), make_pair(6, rs), now=0.0) == 6
    scene = load_scene(path)
    assert [r.index for r in scene.records] == list(range(7)) and scene.issues == []
    assert scene.meta.closed and scene.meta.counts["rows"] == 7


def test_reopen_repairs_orphans_missing_images_and_truncated_line(tmp_path):
    path = str(tmp_path / "scene_000")
    write_scene(path, 8)
    images = os.path.join(path, "images")
    table = os.path.join(path, "labels.csv")
    # Crash damage: an image without a row (the process died between image and row),
    # a stray temp file, a row whose image vanished, and a cut-off last line.
    with open(os.path.join(images, "000008.png"), "wb") as f:
        f.write(encode_png(make_image(np.random.RandomState(1))))
    with open(os.path.join(images, ".000009.png.tmp"), "wb") as f:
        f.write(b"\x89PNG half")
    os.remove(os.path.join(images, "000003.png"))
    with open(table, "ab") as f:
        f.write(b"9,images/000009.png,17000000,1.0,2.")
    w = SceneWriter(path, make_meta())
    rep = w.repair_report
    assert (rep.rows_kept, rep.rows_dropped, rep.truncated_lines, rep.missing_images) == (7, 2, 1, 1)
    assert (rep.orphan_images, rep.temp_files_removed) == (1, 1)
    assert rep.changed and "dropped 2" in str(rep)
    # Numbering continues after the highest index seen anywhere (the truncated row's 9 included).
    assert w.next_index == 10
    rs = np.random.RandomState(2)
    assert w.append(make_image(rs), make_pair(10, rs), now=0.0) == 10
    w.close()
    scene = load_scene(path)
    assert scene.issues == []
    assert [r.index for r in scene.records] == [0, 1, 2, 4, 5, 6, 7, 10]
    quarantine = os.path.join(path, "quarantine")
    assert os.path.isfile(os.path.join(quarantine, "000008.png"))
    dropped = open(os.path.join(quarantine, "dropped_rows.txt")).read()
    assert "line 5:" in dropped and "line 10:" in dropped  # row of index 3 is line 5; the cut line is 10
    assert scene.meta.repairs and scene.meta.repairs[-1]["orphan_images"] == 1
    # A second repair finds nothing to do and keeps numbers in quarantine reserved.
    rep2 = repair_scene(path)
    assert not rep2.changed and rep2.next_index == 11


_KILL_CHILD = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from usv_docking.dataset.labels import label_pair
    from usv_docking.dataset.store import SceneMeta, SceneWriter
    from usv_docking.geometry import Pose2D

    meta = SceneMeta(Pose2D(3.0, 1.0, 0.5), 64, 60)
    w = SceneWriter(sys.argv[1], meta, flush_interval=1.0)
    print("start %d" % w.next_index, flush=True)
    rs = np.random.RandomState(w.next_index)
    i = w.next_index
    while True:
        img = rs.randint(0, 256, (60, 64)).astype(np.uint8)
        pair = label_pair(Pose2D(0.01 * i, 0.0, 0.0), Pose2D(0.0, 0.0, 0.0), meta.dock_pose, i, i, (0.1, 0.0, 0.0))
        idx = w.append(img, pair, now=time.monotonic())
        print("%d %.6f" % (idx, time.monotonic()), flush=True)
        i += 1
    """
)


def test_sigkill_mid_logging_loses_at_most_the_last_second(tmp_path):
    path = str(tmp_path / "scene_000")
    env = dict(os.environ, PYTHONPATH=os.path.abspath(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    rs = np.random.RandomState(0)
    reported = {}
    starts = []
    for _cycle in range(3):
        child = subprocess.Popen([sys.executable, "-c", _KILL_CHILD, path], stdout=subprocess.PIPE, env=env, text=True)
        try:
            first = child.stdout.readline().split()
            assert first and first[0] == "start", first
            starts.append(int(first[1]))
            rows = 0
            while rows < 25:
                line = child.stdout.readline()
                assert line, "child died"
                idx, t = line.split()
                reported[int(idx)] = float(t)
                rows += 1
            time.sleep(rs.uniform(0.0, 0.02))  # land the kill anywhere in a write
            child.send_signal(signal.SIGKILL)
            kill_time = time.monotonic()
            for line in child.stdout:  # lines already in the pipe
                idx, t = line.split()
                reported[int(idx)] = float(t)
        finally:
            child.kill()
            child.wait(10)
            child.stdout.close()
        assert child.returncode == -signal.SIGKILL
        scene = load_scene(path)
        present = {r.index for r in scene.records}
        # The promise: everything that returned a second before the kill is there ...
        assert {i for i, t in reported.items() if t <= kill_time - 1.0} <= present
        # ... and in fact every row whose append() returned (it is in the OS, a kill cannot lose it).
        assert set(reported) <= present
    # Each restart continued after the highest index, and the final repair leaves a clean scene.
    assert starts[0] == 0 and starts[1] > max(i for i in reported if i < starts[1]) and starts[2] > starts[1]
    rep = repair_scene(path)
    scene = load_scene(path, verify_images=True)
    assert scene.issues == [] and len(scene) == rep.rows_kept
    idx = [r.index for r in scene.records]
    assert idx == sorted(idx) and len(set(idx)) == len(idx)
    assert set(reported) <= set(idx)


# --------------------------------------------------------------------- bad tables


def test_corrupt_rows_are_reported_with_line_numbers_and_skipped(tmp_path):
    path = str(tmp_path / "scene_000")
    write_scene(path, 6)
    table = os.path.join(path, "labels.csv")
    lines = open(table).read().splitlines()
    header, rows = lines[0], lines[1:]

    def with_field(row, col, value):
        f = row.split(",")
        f[COLUMNS.index(col)] = value
        return ",".join(f)

    rows[0] = with_field(rows[0], "label_x", "abc")  # line 2: non-numeric
    rows[1] = with_field(rows[1], "speed", "nan")  # line 3: NaN
    rows[2] = with_field(rows[2], "image", "images/999999.png")  # line 4: missing image
    rows[3] = rows[3] + ",extra"  # line 5: wrong column count
    rows.append(rows[4])  # line 8: duplicate index
    rows.append(with_field(rows[5].replace("5,images/000005.png", "7,images/000007.png"), "label_yaw", "4.0"))  # line 9
    # line 10: well-formed, but the label does not follow from its odometry pose (mislabeled)
    rows.append(with_field(rows[5].replace("5,images/000005.png", "8,images/000008.png"), "odom_x", "-42.0"))
    with open(table, "w") as f:
        f.write("\n".join([header] + rows) + "\n")
    scene = load_scene(path)
    got = {(i.line, i.kind) for i in scene.issues}
    assert got == {
        (2, "bad_value"),
        (3, "bad_value"),
        (4, "missing_image"),
        (5, "column_count"),
        (8, "duplicate"),
        (9, "bad_value"),
        (10, "label_mismatch"),
    }
    assert [r.index for r in scene.records] == [4, 5]
    msgs = {i.line: str(i) for i in scene.issues}
    assert msgs[2].endswith("labels.csv:2: label_x: 'abc' is not a number")
    assert "not finite" in msgs[3] and "does not exist" in msgs[4] and "expected 14 fields, got 15" in msgs[5]
    assert "outside [-pi, pi]" in msgs[9] and "does not follow from the odometry" in msgs[10]
    # dataset_check reports them and exits 1; --repair fixes the table and exits 0.
    assert store.main([path, "--quiet"]) == 1
    assert store.main([path, "--repair"]) == 0
    assert load_scene(path).issues == [] and len(load_scene(path)) == 2


def test_dataset_check_output(tmp_path, capsys):
    write_scene(str(tmp_path / "scene_000"), 3)
    write_scene(str(tmp_path / "scene_001"), 2, seed=1)
    assert store.main([str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "total: 5 rows, 0 issues" in out
    with open(str(tmp_path / "scene_001" / "labels.csv"), "a") as f:
        f.write("2,images/000002.png,1,2,3\n")
    assert store.main([str(tmp_path), "--decode"]) == 1
    out = capsys.readouterr().out
    assert "scene_001/labels.csv:4: expected 14 fields, got 5" in out
    assert store.main([str(tmp_path / "nothing")]) == 2


def test_decode_check_finds_bad_images(tmp_path):
    path = str(tmp_path / "s")
    write_scene(path, 3)
    # A flipped byte in the pixel data: header and length look whole, only decoding sees it.
    corrupt_middle(os.path.join(path, "images", "000001.png"))
    assert load_scene(path).issues == []  # the header check alone passes it
    issues = load_scene(path, verify_images=True).issues
    assert [(i.line, i.kind) for i in issues] == [(3, "bad_image")]


def corrupt_middle(png_path):
    with open(png_path, "r+b") as f:
        data = bytearray(f.read())
        data[len(data) // 2] ^= 0xFF
        f.seek(0)
        f.write(bytes(data))


def damage_images(path):
    """Rows 1-3 (lines 3-5) get an empty, a truncated and a wrong-size image; row 4 (line 6) a corrupt middle."""
    images = os.path.join(path, "images")
    open(os.path.join(images, "000001.png"), "wb").close()
    with open(os.path.join(images, "000002.png"), "r+b") as f:
        f.truncate(300)
    with open(os.path.join(images, "000003.png"), "wb") as f:
        f.write(encode_png(np.zeros((SMALL_H, SMALL_W + 1), dtype=np.uint8)))
    corrupt_middle(os.path.join(images, "000004.png"))


def test_the_reader_sees_empty_truncated_and_wrong_size_images(tmp_path):
    path = str(tmp_path / "s")
    write_scene(path, 6)
    damage_images(path)
    scene = load_scene(path)
    assert [(i.line, i.kind) for i in scene.issues] == [(3, "bad_image"), (4, "bad_image"), (5, "bad_image")]
    assert all(i.path.endswith("labels.csv") for i in scene.issues)
    assert [r.index for r in scene.records] == [0, 4, 5]


def test_dataset_check_decodes_every_image_unless_fast(tmp_path, capsys):
    write_scene(str(tmp_path / "scene_000"), 6)
    damage_images(str(tmp_path / "scene_000"))
    assert store.main([str(tmp_path), "--fast"]) == 1
    out = capsys.readouterr().out
    assert "labels.csv:5:" in out and "labels.csv:6:" not in out  # --fast: headers only
    assert store.main([str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert all("labels.csv:%d:" % n in out for n in (3, 4, 5, 6))
    assert "scene_000: 2 rows, 4 issues" in out


def test_repair_quarantines_rows_with_bad_images(tmp_path, capsys):
    path = str(tmp_path / "scene_000")
    write_scene(path, 6)
    damage_images(path)
    assert store.main([str(tmp_path), "--repair"]) == 0  # nothing left to report after the repair
    capsys.readouterr()
    assert sorted(os.listdir(os.path.join(path, "images"))) == ["000000.png", "000005.png"]
    quarantined = sorted(os.listdir(os.path.join(path, "quarantine")))
    assert quarantined == ["000001.png", "000002.png", "000003.png", "000004.png", "dropped_rows.txt"]
    with open(os.path.join(path, "quarantine", "dropped_rows.txt")) as f:
        assert len(f.read().splitlines()) == 4
    scene = load_scene(path, verify_images=True)
    assert scene.issues == [] and [r.index for r in scene.records] == [0, 5]
    assert scene.meta.repairs[-1]["bad_images"] == 4 and scene.meta.counts["rows"] == 2
    assert store.main([str(tmp_path)]) == 0


def test_resuming_a_scene_quarantines_a_bad_image_and_numbers_past_it(tmp_path):
    path = str(tmp_path / "s")
    write_scene(path, 3)
    open(os.path.join(path, "images", "000002.png"), "wb").close()  # the last one: its number stays taken
    rs = np.random.RandomState(5)
    with SceneWriter(path) as w:
        assert w.repair_report.bad_images == 1 and w.repair_report.orphan_images == 0
        assert w.append(make_image(rs), make_pair(9, rs), now=0.0) == 3
    assert os.path.isfile(os.path.join(path, "quarantine", "000002.png"))
    assert [r.index for r in load_scene(path, verify_images=True).records] == [0, 1, 3]


def write_non_utf8_meta(path):
    with open(os.path.join(path, "meta.yaml"), "ab") as f:
        f.write(b"\nnote: caf\xe9 \xff\xfe\n")


def test_a_meta_yaml_that_is_not_utf8_is_one_clear_error(tmp_path, capsys):
    path = str(tmp_path / "data" / "scene_000")
    write_scene(path, 2)
    write_non_utf8_meta(path)
    meta_path = os.path.join(path, "meta.yaml")
    # The reader reports it (and keeps the rows), naming the file.
    scene = load_scene(path)
    assert [(i.path, i.kind) for i in scene.issues] == [(meta_path, "meta")]
    assert meta_path in scene.issues[0].message and len(scene) == 2
    assert [i.kind for i in load_dataset(str(tmp_path / "data")).issues] == ["meta"]
    # The writer refuses to resume it, with a DatasetError naming the file.
    with pytest.raises(DatasetError) as err:
        SceneWriter(path)
    assert meta_path in str(err.value)
    # dataset_check, with and without --repair: exit 1 (an issue remains), no traceback.
    assert store.main([str(tmp_path / "data")]) == 1
    assert store.main([str(tmp_path / "data"), "--repair"]) == 1
    assert meta_path in capsys.readouterr().out


@pytest.mark.parametrize("text, words", [
    # Found by the dataset fuzz target (issue 21): a RecursionError (and seconds of PyYAML's
    # quadratic scanner) escaped the reader, dataset_check, the repair and the writer.
    ("format: usv_docking.dataset/1\nextra: " + "[" * 10000 + "]" * 10000 + "\n", "deeper than 32"),
    ("format: usv_docking.dataset/1\nextra:\n" + "".join("  " * (i + 1) + "k%d:\n" % i for i in range(400)),
     "deeper than 32"),
    # ... and an OverflowError: int(.inf).
    ("format: usv_docking.dataset/1\nimage: {width: .inf, height: 60}\ndock_pose: {x: 0, y: 0, yaw: 0}\n",
     "bad value"),
])
def test_a_hostile_meta_yaml_is_one_clear_error(tmp_path, text, words):
    path = str(tmp_path / "data" / "scene_000")
    write_scene(path, 2)
    with open(os.path.join(path, "meta.yaml"), "w") as f:
        f.write(text)
    t0 = time.monotonic()
    scene = load_scene(path)
    assert [i.kind for i in scene.issues] == ["meta"] and words in scene.issues[0].message
    with pytest.raises(DatasetError, match=words):
        SceneWriter(path)
    assert store.main([str(tmp_path / "data"), "--repair"]) == 1
    assert time.monotonic() - t0 < 5.0


def test_an_oversized_meta_yaml_is_refused(tmp_path):
    path = str(tmp_path / "scene_000")
    write_scene(path, 1)
    with open(os.path.join(path, "meta.yaml"), "a") as f:
        f.write("# " + "x" * store.MAX_META_BYTES + "\n")
    with pytest.raises(DatasetError, match="more than"):
        SceneWriter(path)


def test_a_nul_in_the_header_is_a_dataset_error(tmp_path):
    # Python 3.8's csv raises "line contains NUL" (3.11 reads it): a csv.Error escaped the reader and
    # the writer's resume on the boat.
    path = str(tmp_path / "scene_000")
    write_scene(path, 1)
    table = os.path.join(path, "labels.csv")
    with open(table, "rb") as f:
        data = f.read()
    with open(table, "wb") as f:
        f.write(b"ind\x00ex" + data[len(b"index"):])
    with pytest.raises(DatasetError, match="header"):
        load_scene(path)
    with pytest.raises(DatasetError, match="header"):
        SceneWriter(path)


def test_a_scene_whose_images_folder_is_a_file_is_not_resumed(tmp_path):
    path = str(tmp_path / "scene_000")
    write_scene(path, 2)
    shutil.rmtree(os.path.join(path, "images"))
    with open(os.path.join(path, "images"), "w") as f:
        f.write("not a folder\n")
    with pytest.raises(DatasetError, match="not a folder"):
        SceneWriter(path)


def test_a_folder_named_like_an_image_is_no_orphan_after_a_repair(tmp_path):
    root = str(tmp_path / "data")
    path = os.path.join(root, "scene_000")
    write_scene(path, 3)
    img = os.path.join(path, "images", "000001.png")
    os.remove(img)
    os.makedirs(img)
    assert store.main([root]) == 1  # its row: missing image
    assert store.main([root, "--repair"]) == 0  # the row dropped; the folder is not an image


def test_unusable_tables(tmp_path):
    path = str(tmp_path / "data" / "scene_000")
    write_scene(path, 2)
    write_scene(str(tmp_path / "data" / "scene_001"), 2)
    with open(os.path.join(path, "labels.csv"), "w") as f:
        f.write("index,image,label_x\n0,images/000000.png,1.0\n")
    with pytest.raises(DatasetError, match="lacks column"):
        load_scene(path)
    loaded = load_dataset(str(tmp_path / "data"))
    assert len(loaded.scenes) == 1 and len(loaded) == 2
    assert any("lacks column" in i.message for i in loaded.issues)
    with pytest.raises(DatasetError):
        load_dataset(str(tmp_path / "data"), strict=True)
    with open(os.path.join(path, "meta.yaml"), "w") as f:
        f.write("format: [unclosed\n")
    with pytest.raises(DatasetError, match="YAML"):
        SceneWriter(path, make_meta())


def test_scene_discovery_and_next_scene(tmp_path):
    root = str(tmp_path)
    assert next_scene_dir(root).endswith("scene_000")
    write_scene(os.path.join(root, "scene_000"), 1)
    write_scene(os.path.join(root, "scene_004"), 1)
    os.makedirs(os.path.join(root, "notes"))
    assert [os.path.basename(p) for p in find_scenes(root)] == ["scene_000", "scene_004"]
    assert find_scenes(os.path.join(root, "scene_004")) == [os.path.join(root, "scene_004")]
    assert next_scene_dir(root).endswith("scene_005")
    loaded = load_dataset([os.path.join(root, "scene_000"), os.path.join(root, "scene_004")])
    assert len(loaded) == 2 and len(list(loaded.records())) == 2
    assert loaded.column("index").tolist() == [0, 0]


def test_extra_columns_round_trip(tmp_path):
    path = str(tmp_path / "s")
    write_scene(path, 2, extra_columns=("augmentation", "note"), extras=("fog", "a, quoted value"))
    scene = load_scene(path)
    assert scene.extra_columns == ["augmentation", "note"] and scene.issues == []
    assert scene.records[0].extras == {"augmentation": "fog", "note": "a, quoted value"}
    assert list(scene.column("note")) == ["a, quoted value"] * 2
    with pytest.raises(DatasetError, match="line break"):
        write_scene(str(tmp_path / "t"), 1, extra_columns=("note",), extras=("two\nlines",))


def test_update_counts(tmp_path):
    path = str(tmp_path / "s")
    rs = np.random.RandomState(0)
    with SceneWriter(path, make_meta()) as w:
        w.append(make_image(rs), make_pair(0, rs))
        w.update_counts({"received": 10, "too_far": 2})
        assert load_scene(path).meta.counts == {"rows": 1, "received": 10, "too_far": 2}
        w.close(counts={"received": 11})
    assert load_scene(path).meta.counts["received"] == 11 and math.isfinite(load_scene(path).records[0].speed)


def test_labeler_to_writer_end_to_end_with_a_mount(tmp_path):
    # The data_logger's path: PairLabeler result -> SceneWriter.append; the reader re-derives every label.
    mount = Pose2D(-0.45, 0.02, 0.0)
    cfg = LabelerConfig(image_width=SMALL_W, image_height=SMALL_H, min_translation=0.05, min_yaw=0.05)
    lab = PairLabeler(cfg, camera_T_base=mount)
    first = OdometrySample(0, Pose2D(10.0, -2.0, 0.3), (0.0, 0.0, 0.0), None)
    lab.set_dock(lab.dock_from_sample(first))
    path = str(tmp_path / "scene_000")
    rs = np.random.RandomState(0)
    with SceneWriter(path, make_meta(dock=lab.world_T_dock, mount=mount), extra_columns=()) as w:
        for i in range(40):
            t = i * 33333333
            odom = OdometrySample(
                t - 1000000, Pose2D(10.0 - 0.02 * i, -2.0 + 0.01 * i, 0.3 + 0.01 * i), (0.2, 0.0, 0.1), None
            )
            res = lab.process(make_image(rs), "mono8", t, odom)
            if res.ok:
                w.append(res.image, res.pair, now=i / 30.0)
        w.close(counts=lab.counters.as_dict())
    scene = load_scene(path)
    assert scene.issues == [] and len(scene) == lab.counters["kept"] >= 10
    assert scene.meta.counts["too_little_motion"] == lab.counters["too_little_motion"] > 0
    assert scene.records[0].label_x == pytest.approx(0.0, abs=1e-12)  # the boat starts docked
    # The same rows against a meta.yaml with another mount: every label is flagged.
    meta = os.path.join(path, "meta.yaml")
    text = open(meta).read().replace("x: -0.45", "x: -0.40")
    with open(meta, "w") as f:
        f.write(text)
    kinds = {i.kind for i in load_scene(path).issues}
    assert kinds == {"label_mismatch"}
