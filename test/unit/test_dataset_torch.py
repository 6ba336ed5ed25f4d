"""The torch Dataset over scene folders: shapes, normalisation from the training split, seeded split."""

from __future__ import annotations

import os

import numpy as np
import pytest

# Not part of the boat's py38 suite: skip cleanly where these are not installed.
cv2 = pytest.importorskip("cv2")
pd = pytest.importorskip("pandas")
torch = pytest.importorskip("torch")
from test_dataset_fixtures import write_scene  # noqa: E402

from usv_docking.dataset.store import DatasetError, SceneWriter, load_dataset, load_scene, read_png  # noqa: E402
from usv_docking.dataset.torch_dataset import (  # noqa: E402
    DockingDataset,
    LabelNormalizer,
    default_preprocess,
    make_train_val,
    split_by_seed,
)


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    write_scene(str(root / "scene_000"), 30, seed=0)
    write_scene(str(root / "scene_001"), 20, seed=1)
    # Two genuine 848x800 frames, to check the default preprocessing on the real size.
    write_scene(str(root / "scene_002"), 2, seed=2, width=848, height=800)
    return str(root)


def test_pandas_three_line_load(dataset_dir):
    # The docs/dataset.md recipe.
    df = pd.read_csv(os.path.join(dataset_dir, "scene_000", "labels.csv"))
    df["path"] = os.path.join(dataset_dir, "scene_000") + "/" + df["image"]
    assert len(df) == 30 and df["stamp_ns"].dtype == np.int64
    img = cv2.imread(df["path"][0], cv2.IMREAD_UNCHANGED)
    assert img.shape == (60, 64) and img.dtype == np.uint8


def test_store_png_reads_identically_with_opencv(dataset_dir):
    path = os.path.join(dataset_dir, "scene_002", "images", "000001.png")
    assert np.array_equal(cv2.imread(path, cv2.IMREAD_UNCHANGED), read_png(path))


def test_items_have_the_right_shapes(dataset_dir):
    ds = DockingDataset(dataset_dir)
    assert len(ds) == 52 and ds.issues == []
    image, label = ds[0]
    assert image.shape == (1, 224, 224) and image.dtype == torch.float32
    assert 0.0 <= float(image.min()) and float(image.max()) <= 1.0
    assert label.shape == (3,) and label.dtype == torch.float32
    big, _ = ds[51]  # an 848x800 frame: centre-cropped to 800x800, then resized
    assert big.shape == (1, 224, 224)
    loader = torch.utils.data.DataLoader(ds, batch_size=8, shuffle=False, num_workers=0)
    xb, yb = next(iter(loader))
    assert xb.shape == (8, 1, 224, 224) and yb.shape == (8, 3)


def test_default_preprocess_centre_crop():
    img = np.zeros((800, 848), np.uint8)
    img[:, :24] = 255  # the cropped-off left margin
    out = default_preprocess(img)
    assert out.shape == (1, 224, 224) and out.max() == 0.0
    assert default_preprocess(np.zeros((60, 64, 3), np.uint8)).shape == (1, 224, 224)


def test_preprocessing_is_pluggable(dataset_dir):
    def tiny(img):
        return torch.from_numpy(cv2.resize(img, (32, 32))[None].astype(np.float32))

    ds = DockingDataset(dataset_dir, preprocess=tiny)
    assert ds[3][0].shape == (1, 32, 32)


def test_split_is_reproducible_and_80_20():
    a = split_by_seed(100, 0.2, seed=42)
    b = split_by_seed(100, 0.2, seed=42)
    c = split_by_seed(100, 0.2, seed=43)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[1], c[1])
    train, val = a
    assert len(train) == 80 and len(val) == 20
    assert sorted(np.concatenate([train, val]).tolist()) == list(range(100))
    # Frozen: numpy's legacy RandomState gives this on every machine and version.
    assert split_by_seed(10, 0.2, seed=0)[1].tolist() == [2, 8]
    with pytest.raises(ValueError):
        split_by_seed(10, 1.5)


def test_group_split_keeps_groups_together():
    groups = ["s/%d" % (i // 3) for i in range(30)]  # 10 sources, 3 copies each
    train, val = split_by_seed(30, 0.2, seed=1, groups=groups)
    assert len(val) == 6
    assert {groups[i] for i in train}.isdisjoint({groups[i] for i in val})
    # Order of rows does not matter, only the group keys.
    train2, val2 = split_by_seed(30, 0.2, seed=1, groups=list(groups))
    assert np.array_equal(val, val2)


def test_normaliser_is_fitted_on_the_training_split(dataset_dir, tmp_path):
    split = make_train_val(dataset_dir, val_fraction=0.2, seed=5)
    full = DockingDataset(load_dataset(dataset_dir))
    assert len(split.train) + len(split.val) == len(full)
    train_labels = full.labels[split.train_indices]
    assert np.allclose(split.normalizer.mean, train_labels.mean(axis=0))
    assert np.allclose(split.normalizer.std, train_labels.std(axis=0))
    # Training labels come out standardised.
    ys = np.stack([split.train[i][1].numpy() for i in range(len(split.train))])
    assert np.allclose(ys.mean(axis=0), 0.0, atol=1e-5) and np.allclose(ys.std(axis=0), 1.0, atol=1e-4)
    # Stored and read back; de-normalising gives the raw labels.
    path = str(tmp_path / "label_stats.yaml")
    split.normalizer.save(path)
    back = LabelNormalizer.load(path)
    assert np.allclose(back.mean, split.normalizer.mean) and back.columns == ["label_x", "label_y", "label_yaw"]
    raw = split.val.raw_label(0)
    assert np.allclose(back.denormalize(split.val[0][1].numpy()), raw, atol=1e-5)
    # Same seed, same split.
    again = make_train_val(dataset_dir, val_fraction=0.2, seed=5)
    assert np.array_equal(again.val_indices, split.val_indices)


def test_augmented_copies_stay_with_their_source(tmp_path):
    root = str(tmp_path)
    write_scene(os.path.join(root, "scene_000"), 10)
    # A hand-made "augmented" scene: rows 0..9 are copies of scene_000's rows.
    src = load_scene(os.path.join(root, "scene_000"))
    with SceneWriter(
        os.path.join(root, "scene_000__fog"), src.meta, extra_columns=("augmentation", "source_scene", "source_index")
    ) as w:
        for rec in src.records:
            w.append(
                cv2.imread(src.image_path(rec), cv2.IMREAD_UNCHANGED),
                rec.to_pair(),
                extras=("fog", "scene_000", str(rec.index)),
            )
    split = make_train_val(root, val_fraction=0.3, seed=0)
    train_groups = set(split.train.groups)
    assert train_groups.isdisjoint(set(split.val.groups))
    assert len(split.val) == 6  # 3 of 10 sources, with their copies


def test_bad_images_are_skipped_and_counted_never_raised_mid_epoch(tmp_path):
    root = str(tmp_path / "data")
    write_scene(os.path.join(root, "scene_000"), 6)
    images = os.path.join(root, "scene_000", "images")
    open(os.path.join(images, "000001.png"), "wb").close()  # found by the reader: not an item
    ds = DockingDataset(root)
    assert len(ds) == 5 and [i.kind for i in ds.issues] == ["bad_image"]
    # One that goes bad after loading (a disk error mid-epoch): the next readable item stands in.
    with open(os.path.join(images, "000003.png"), "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n not an image any more")
    bad = ds.image_paths.index(os.path.join(root, "scene_000", "images", "000003.png"))
    with pytest.warns(UserWarning, match="000003.png"):
        items = [ds[i] for i in range(len(ds))]
    assert ds.skipped_images == 1
    assert all(image.shape == (1, 224, 224) for image, _label in items)
    assert torch.equal(items[bad][1], items[bad + 1][1])
    # Known bad from now on: a whole epoch through a DataLoader, no warning, no raise, still one.
    batches = list(torch.utils.data.DataLoader(ds, batch_size=2))
    assert sum(len(labels) for _images, labels in batches) == 5 and ds.skipped_images == 1


def test_no_readable_image_at_all_is_a_dataset_error(tmp_path):
    root = str(tmp_path / "data")
    write_scene(os.path.join(root, "scene_000"), 2)
    ds = DockingDataset(root)
    for p in ds.image_paths:
        with open(p, "wb") as f:
            f.write(b"junk")
    with pytest.warns(UserWarning), pytest.raises(DatasetError):
        ds[0]
    with pytest.raises(IndexError):
        ds[2]


def test_a_meta_yaml_that_is_not_utf8_does_not_crash_the_dataset(tmp_path):
    root = str(tmp_path / "data")
    write_scene(os.path.join(root, "scene_000"), 3)
    meta = os.path.join(root, "scene_000", "meta.yaml")
    with open(meta, "ab") as f:
        f.write(b"\nnote: caf\xe9\n")
    ds = DockingDataset(root)
    assert [(i.path, i.kind) for i in ds.issues] == [(meta, "meta")]
