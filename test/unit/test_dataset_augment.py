"""Augmentation: the six families, labels carried over, byte-identical under a seed, workers, preview grid."""

from __future__ import annotations

import io
import os

import numpy as np
import pytest
import yaml

# Not part of the boat's py38 suite: skip cleanly where these are not installed.
cv2 = pytest.importorskip("cv2")
pytest.importorskip("imgaug")
from test_dataset_fixtures import make_image, write_scene  # noqa: E402

from usv_docking.dataset import augment  # noqa: E402
from usv_docking.dataset.augment import (  # noqa: E402
    DEFAULT_CONFIG,
    FAMILIES,
    AugmentError,
    augment_dataset,
    augment_image,
    build_augmenter,
    image_seed,
    load_config,
    make_preview,
    write_preview,
)
from usv_docking.dataset.store import COLUMNS, load_dataset, load_scene  # noqa: E402

CONFIG_YAML = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "config", "augment.yaml")


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    root = tmp_path_factory.mktemp("src")
    write_scene(str(root / "scene_000"), 6, seed=0)
    write_scene(str(root / "scene_001"), 4, seed=1)
    return str(root)


def test_yaml_matches_the_builtin_defaults():
    with open(CONFIG_YAML) as f:
        raw = yaml.safe_load(f)
    assert raw == DEFAULT_CONFIG  # the commented file documents exactly what runs without --config
    cfg = load_config(CONFIG_YAML)
    assert tuple(cfg.families) == FAMILIES and cfg.copies == 1


def test_bad_configs_fail_loudly(tmp_path):
    def cfg(text):
        p = str(tmp_path / "c.yaml")
        with open(p, "w") as f:
            f.write(text)
        return p

    with pytest.raises(AugmentError, match="unknown augmentation famil"):
        load_config(cfg("families: {snow: {}}"))
    with pytest.raises(AugmentError, match="unknown parameter"):
        load_config(cfg("families: {fog: {density: [1, 2]}}"))
    with pytest.raises(AugmentError, match="lo <= hi"):
        load_config(cfg("families: {gaussian_noise: {scale: [30, 10]}}"))
    with pytest.raises(AugmentError, match="lo <= hi"):
        load_config(cfg("families: {pixel_dropout: {p: [0.1, 2.0]}}"))
    with pytest.raises(AugmentError, match="integers"):
        load_config(cfg("families: {motion_blur: {k: [3.5, 7]}}"))
    with pytest.raises(AugmentError, match="copies"):
        load_config(cfg("copies: 0"))
    off = "families: {%s}" % ", ".join("%s: {enabled: false}" % f for f in FAMILIES)
    with pytest.raises(AugmentError, match="no augmentation family"):
        load_config(cfg(off))
    only = load_config(cfg("families: {gaussian_noise: {enabled: false}, fog: {alpha: [0.2, 0.3]}}"))
    assert "gaussian_noise" not in only.families and only.families["fog"]["alpha"] == (0.2, 0.3)


@pytest.mark.parametrize("family", FAMILIES)
def test_each_family_changes_the_image_reproducibly(family):
    cfg = load_config()
    img = make_image(np.random.RandomState(3), 60, 64)
    aug = build_augmenter(family, cfg.families[family])
    a = augment_image(img, aug, 123)
    b = augment_image(img, build_augmenter(family, cfg.families[family]), 123)  # a fresh augmenter, same seed
    c = augment_image(img, aug, 124)
    assert a.shape == img.shape and a.dtype == np.uint8
    assert not np.array_equal(a, img)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_image_seed_is_stable():
    assert image_seed(0, "scene_000", 3, "fog") == image_seed(0, "scene_000", 3, "fog")
    assert len({image_seed(s, "scene_000", 3, "fog") for s in range(5)}) == 5
    assert image_seed(0, "scene_000", 3, "fog", 1) != image_seed(0, "scene_000", 3, "fog", 0)
    assert 0 <= image_seed(7, "x", 1, "rain") < 2**63


def _tree_bytes(root):
    out = {}
    for dirpath, _, files in os.walk(root):
        for name in files:
            if name.endswith(".png") or name == "labels.csv":
                p = os.path.join(dirpath, name)
                with open(p, "rb") as f:
                    out[os.path.relpath(p, root)] = f.read()
    return out


def test_augmented_dataset_keeps_labels_and_is_byte_identical_under_a_seed(source, tmp_path):
    out1, out2, out3 = str(tmp_path / "a"), str(tmp_path / "b"), str(tmp_path / "c")
    rep = augment_dataset([source], out1, seed=11, workers=1)
    assert rep.images == 10 * 6 and len(rep.scenes) == 12 and rep.issues == []
    assert all(v == 10 for v in rep.per_family.values())
    # Two worker processes, same seed: the same bytes (seeds are per image, not per process).
    augment_dataset([source], out2, seed=11, workers=2)
    t1, t2 = _tree_bytes(out1), _tree_bytes(out2)
    assert t1.keys() == t2.keys() and all(t1[k] == t2[k] for k in t1)
    # Another seed: other images, same labels.
    augment_dataset([source], out3, seed=12, workers=2)
    t3 = _tree_bytes(out3)
    pngs = [k for k in t1 if k.endswith(".png")]
    assert sum(t1[k] != t3[k] for k in pngs) == len(pngs)
    assert all(t1[k] == t3[k] for k in t1 if k.endswith("labels.csv"))

    src = {s.name: s for s in load_dataset(source).scenes}
    for scene in load_dataset(out1).scenes:
        assert scene.issues == []
        base, fam = scene.name.split("__")
        assert scene.header == list(COLUMNS) + ["augmentation", "source_scene", "source_index"]
        assert scene.meta.extra["augmentation"]["family"] == fam and scene.meta.extra["augmentation"]["seed"] == 11
        assert scene.meta.dock_pose == src[base].meta.dock_pose
        for rec, orig in zip(scene.records, src[base].records):
            assert rec.to_pair() == orig.to_pair()  # labels carried over unchanged
            assert rec.extras == {"augmentation": fam, "source_scene": base, "source_index": str(orig.index)}
            a = cv2.imread(scene.image_path(rec), cv2.IMREAD_UNCHANGED)
            b = cv2.imread(src[base].image_path(orig), cv2.IMREAD_UNCHANGED)
            assert a.shape == b.shape and not np.array_equal(a, b)


def test_refuses_to_overwrite_and_copies(source, tmp_path):
    out = str(tmp_path / "o")
    cfg = load_config(overrides={"copies": 2})._replace(families={"rain": load_config().families["rain"]})
    rep = augment_dataset([os.path.join(source, "scene_001")], out, cfg, seed=0)
    assert rep.images == 8 and os.path.basename(rep.scenes[0]) == "scene_001__rain"
    scene = load_scene(rep.scenes[0])
    assert [r.extras["source_index"] for r in scene.records] == ["0", "0", "1", "1", "2", "2", "3", "3"]
    a, b = (cv2.imread(scene.image_path(r), cv2.IMREAD_UNCHANGED) for r in scene.records[:2])
    assert not np.array_equal(a, b)  # two copies of one source differ
    with pytest.raises(AugmentError, match="already exists"):
        augment_dataset([os.path.join(source, "scene_001")], out, cfg, seed=0)
    # Augmenting an augmented scene chains the names and keeps the original source.
    rep2 = augment_dataset(
        [rep.scenes[0]], str(tmp_path / "o2"), cfg._replace(copies=1, families={"fog": load_config().families["fog"]})
    )
    rec = load_scene(rep2.scenes[0]).records[0]
    assert rec.extras == {"augmentation": "rain+fog", "source_scene": "scene_001", "source_index": "0"}


def test_preview_grid(tmp_path):
    img = make_image(np.random.RandomState(0), 800, 848)
    grid = make_preview(img, seed=0)
    # 7 tiles (original + 6 families) in 2 rows of 4, each 424 px wide and 400 + 28 px high.
    assert grid.shape == (2 * 428, 4 * 424) and grid.dtype == np.uint8
    path = write_preview(str(tmp_path / "preview.png"), img, seed=0)
    back = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    assert back is not None and np.array_equal(back, grid)
    assert np.array_equal(make_preview(img, seed=0), grid)


def test_cli(source, tmp_path, capsys):
    out = str(tmp_path / "cli")
    preview = str(tmp_path / "p.png")
    rc = augment.main(
        [
            source,
            out,
            "--config",
            CONFIG_YAML,
            "--seed",
            "3",
            "--workers",
            "2",
            "--families",
            "fog,rain",
            "--preview",
            preview,
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "wrote 20 images into 4 scenes" in text
    assert cv2.imread(preview) is not None
    assert sorted(os.listdir(out)) == ["scene_000__fog", "scene_000__rain", "scene_001__fog", "scene_001__rain"]
    assert augment.main([source, out, "--families", "snow"]) == 2
    assert augment.main([source, out, "--families", "fog"]) == 2  # exists
    assert "already exists" in capsys.readouterr().err


def test_cli_says_up_front_how_many_images_and_about_how_long(source, tmp_path, capsys):
    out = str(tmp_path / "plan")
    assert augment.main([source, out, "--config", CONFIG_YAML, "--families", "fog,rain", "--workers", "1"]) == 0
    cap = capsys.readouterr()
    first = cap.out.splitlines()[0]
    assert first.startswith("augment: 20 images to write into %s" % out), cap.out
    assert "about " in first and " s" in first
    # Under pytest stderr is no terminal: progress comes as plain lines (the last one at the end), no bar.
    lines = [ln for ln in cap.err.splitlines() if ln.startswith("augment: ")]
    assert lines and lines[-1].startswith("augment: 20 of 20 images (100 %)"), cap.err
    assert "\r" not in cap.err


def test_line_progress_prints_at_most_every_interval_and_the_end():
    now = [0.0]
    buf = io.StringIO()
    p = augment.LineProgress(buf, interval=30.0, clock=lambda: now[0])
    for i in range(1, 101):
        now[0] = i * 1.0  # one image a second
        p(i, 100)
    lines = buf.getvalue().splitlines()
    assert len(lines) == 4, lines  # at 30, 60, 90 s and the last image
    assert lines[0].startswith("augment: 30 of 100 images (30 %), 1.0 images/s, about 70 s left")
    assert lines[-1].startswith("augment: 100 of 100 images (100 %)")


def test_estimate_is_of_the_right_size(source, tmp_path):
    cfg = augment.load_config(CONFIG_YAML)
    scene = load_dataset([source]).scenes[0]
    image = scene.image_path(scene.records[0])
    n = len(cfg.families)
    one = augment.estimate_seconds(image, cfg, n, 1)  # one image per family
    hundred = augment.estimate_seconds(image, cfg, 100 * n, 1)
    assert one > 0
    # Each call times the families afresh, so the ratios are rough: generous bounds.
    assert 5 * one < hundred < 2000 * one, (one, hundred)
