"""A ``torch.utils.data.Dataset`` over scene folders, label normalisation, and a seeded 80/20 split.

Typical use (the paper: 80/20 split, MSE on normalised labels)::

    from usv_docking.dataset.torch_dataset import make_train_val

    split = make_train_val(["data/", "data_aug/"], val_fraction=0.2, seed=0)
    split.normalizer.save("runs/exp1/label_stats.yaml")   # the NDPE node needs it to de-normalise
    loader = torch.utils.data.DataLoader(split.train, batch_size=32, shuffle=True, num_workers=4)
    for image, label in loader:   # image (B, 1, 224, 224) float32 in [0, 1]; label (B, 3) normalised
        ...

Image preprocessing is a callable argument because the NDPE defines its own
single preprocessing function (shared by training and the onboard node);
:func:`default_preprocess` (centre crop to a square, resize to 224x224 with
OpenCV, scale to [0, 1]) stands in until then and will be replaced by it.

Leakage: an augmented copy of a validation image in the training split would
inflate validation scores, so :func:`make_train_val` splits by *source
image* (augmented rows carry ``source_scene`` / ``source_index``), which on a
dataset without augmentation is exactly a per-row split.
"""

from __future__ import annotations

import os
import warnings
from typing import Any, Callable, Dict, List, NamedTuple, Optional, Sequence, Tuple, Union

import cv2
import numpy as np
import torch
import torch.utils.data
import yaml

from usv_docking.dataset.store import DatasetError, LoadedDataset, Scene, load_dataset

__all__ = [
    "LABEL_COLUMNS",
    "INPUT_SIZE",
    "default_preprocess",
    "read_image",
    "split_by_seed",
    "LabelNormalizer",
    "DockingDataset",
    "TrainValSplit",
    "make_train_val",
]

#: The regression targets: the dock in base_link (x [m], y [m], yaw [rad]).
LABEL_COLUMNS = ("label_x", "label_y", "label_yaw")
#: NDPE input size [px] (VGG-19, monochrome).
INPUT_SIZE = 224

Preprocess = Callable[[np.ndarray], Any]


def default_preprocess(image: np.ndarray, size: int = INPUT_SIZE) -> np.ndarray:
    """Stand-in NDPE preprocessing: mono, centre crop to a square, resize to ``size``, scale to [0, 1].

    Returns float32 (1, size, size). The 848x800 fisheye loses 24 px on each
    side. To be replaced by the NDPE's single preprocessing function.
    """
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.shape[2] == 3 else img[:, :, 0]
    if img.ndim != 2:
        raise DatasetError("expected a mono image, got shape %s" % (img.shape,))
    h, w = img.shape
    s = min(h, w)
    y0, x0 = (h - s) // 2, (w - s) // 2
    img = img[y0 : y0 + s, x0 : x0 + s]
    img = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
    return (img.astype(np.float32) / 255.0)[None, :, :]


def read_image(path: str) -> np.ndarray:
    """Read an image file as stored (mono8 -> 2-D uint8) with OpenCV; raises :class:`DatasetError`."""
    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError("%s: cannot read image" % path)
    return img


def split_by_seed(
    n: int, val_fraction: float = 0.2, seed: int = 0, groups: Optional[Sequence[Any]] = None
) -> Tuple[np.ndarray, np.ndarray]:
    """Reproducible train/validation split of ``n`` items: (train indices, val indices), each sorted.

    The same (n, val_fraction, seed, groups) gives the same split on every
    machine (numpy's legacy ``RandomState`` permutation is frozen). With
    ``groups`` (one key per item), whole groups go to one side, and the
    fraction applies to groups.
    """
    if not 0.0 <= val_fraction <= 1.0:
        raise ValueError("val_fraction must be in [0, 1], got %r" % (val_fraction,))
    n = int(n)
    rng = np.random.RandomState(seed)
    if groups is None:
        perm = rng.permutation(n)
        n_val = int(round(n * val_fraction))
        val = np.sort(perm[:n_val])
        train = np.sort(perm[n_val:])
        return train.astype(np.int64), val.astype(np.int64)
    if len(groups) != n:
        raise ValueError("groups has %d keys for %d items" % (len(groups), n))
    keys = sorted({str(g) for g in groups})  # sorted: the split must not depend on row order
    perm = rng.permutation(len(keys))
    n_val = int(round(len(keys) * val_fraction))
    val_keys = {keys[i] for i in perm[:n_val]}
    is_val = np.array([str(g) in val_keys for g in groups], dtype=bool)
    idx = np.arange(n, dtype=np.int64)
    return idx[~is_val], idx[is_val]


class LabelNormalizer:
    """Per-column standardisation of labels, ``(y - mean) / std``; fitted on the training split and saved with the model."""

    def __init__(self, mean: Sequence[float], std: Sequence[float], columns: Sequence[str] = LABEL_COLUMNS):
        self.mean = np.asarray(mean, dtype=np.float64).reshape(-1)
        self.std = np.asarray(std, dtype=np.float64).reshape(-1)
        self.columns = list(columns)
        if not (len(self.mean) == len(self.std) == len(self.columns)):
            raise DatasetError("normaliser needs one mean and std per column")
        if not (np.all(np.isfinite(self.mean)) and np.all(np.isfinite(self.std)) and np.all(self.std > 0)):
            raise DatasetError("normaliser mean/std must be finite and std > 0")

    @classmethod
    def fit(
        cls, labels: np.ndarray, columns: Sequence[str] = LABEL_COLUMNS, min_std: float = 1e-6
    ) -> "LabelNormalizer":
        """Mean and (population) std of ``labels`` (N, k); a constant column gets std ``min_std``."""
        labels = np.asarray(labels, dtype=np.float64)
        if labels.ndim != 2 or labels.shape[0] == 0:
            raise DatasetError("cannot fit a normaliser on %s labels" % (labels.shape,))
        return cls(labels.mean(axis=0), np.maximum(labels.std(axis=0), min_std), columns)

    def normalize(self, labels: np.ndarray) -> np.ndarray:
        """Raw labels [m, m, rad] to normalised (float32)."""
        return ((np.asarray(labels, dtype=np.float64) - self.mean) / self.std).astype(np.float32)

    def denormalize(self, values: np.ndarray) -> np.ndarray:
        """Normalised network output back to [m, m, rad] (float64)."""
        return np.asarray(values, dtype=np.float64) * self.std + self.mean

    def to_dict(self) -> Dict[str, Any]:
        """Plain mapping for YAML."""
        return {
            "columns": list(self.columns),
            "mean": [float(v) for v in self.mean],
            "std": [float(v) for v in self.std],
        }

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "LabelNormalizer":
        """Inverse of :meth:`to_dict`."""
        try:
            return cls(d["mean"], d["std"], d.get("columns", LABEL_COLUMNS))
        except (KeyError, TypeError) as e:
            raise DatasetError("bad label statistics: %r" % (d,)) from e

    def save(self, path: str) -> None:
        """Write to a YAML file."""
        with open(path, "w", encoding="utf-8") as f:
            yaml.safe_dump(self.to_dict(), f, sort_keys=False)

    @classmethod
    def load(cls, path: str) -> "LabelNormalizer":
        """Read a file written by :meth:`save`."""
        with open(path, encoding="utf-8") as f:
            return cls.from_dict(yaml.safe_load(f))


class DockingDataset(torch.utils.data.Dataset):
    """Image / label pairs of one or many scenes: item ``i`` is (image tensor, normalised label tensor).

    :param source: a :class:`~usv_docking.dataset.store.LoadedDataset`, or a
        path / list of paths to dataset or scene folders (bad rows are skipped;
        see ``issues``).
    :param indices: keep only these rows (of all valid rows in load order).
    :param normalizer: label normalisation; None returns raw labels [m, m, rad].
    :param preprocess: image array -> array or tensor (default :func:`default_preprocess`).
    :param image_reader: path -> image array (default :func:`read_image`).

    Bad images never stop an epoch. Those the reader already finds (empty,
    truncated, wrong size: ``bad_image`` in ``issues``) are not items at all.
    One that fails later, when read or preprocessed, is skipped: item ``i``
    is then the next readable one, the path is remembered as bad (not read
    again) and counted in :attr:`skipped_images` (per process: with
    DataLoader workers each worker counts its own). Only when no image at
    all can be read is :class:`DatasetError` raised.
    """

    def __init__(
        self,
        source: Union[LoadedDataset, str, Sequence[str]],
        indices: Optional[Sequence[int]] = None,
        normalizer: Optional[LabelNormalizer] = None,
        preprocess: Preprocess = default_preprocess,
        image_reader: Callable[[str], np.ndarray] = read_image,
        label_columns: Sequence[str] = LABEL_COLUMNS,
    ):
        loaded = source if isinstance(source, LoadedDataset) else load_dataset(source)
        self.issues = list(loaded.issues)
        self.label_columns = list(label_columns)
        paths: List[str] = []
        labels: List[List[float]] = []
        groups: List[str] = []
        for scene, rec in loaded.records():
            paths.append(scene.image_path(rec))
            labels.append([float(getattr(rec, c)) for c in self.label_columns])
            groups.append(_source_key(scene, rec))
        all_labels = np.asarray(labels, dtype=np.float64).reshape(-1, len(self.label_columns))
        sel = np.arange(len(paths)) if indices is None else np.asarray(indices, dtype=np.int64)
        self.image_paths = [paths[i] for i in sel]
        self.labels = all_labels[sel]
        self.groups = [groups[i] for i in sel]
        self.normalizer = normalizer
        self.preprocess = preprocess
        self.image_reader = image_reader
        #: Images found bad while reading items (path -> why), skipped ever since.
        self.bad_image_paths: Dict[str, str] = {}

    @property
    def skipped_images(self) -> int:
        """How many images were found bad while reading items (and skipped), in this process."""
        return len(self.bad_image_paths)

    def __len__(self) -> int:
        return len(self.image_paths)

    def raw_label(self, i: int) -> np.ndarray:
        """Label of item ``i`` in [m, m, rad]."""
        return self.labels[i].copy()

    def __getitem__(self, i: int) -> Tuple[torch.Tensor, torch.Tensor]:
        n = len(self.image_paths)
        if not -n <= i < n:
            raise IndexError("item %d of %d" % (i, n))
        i %= n
        for k in range(n):
            j = (i + k) % n
            image = self._image(self.image_paths[j])
            if image is not None:
                return image, self._label(j)
        first = self.image_paths[0]
        raise DatasetError("none of the %d images can be read (%s: %s)" % (n, first, self.bad_image_paths.get(first)))

    def _image(self, path: str) -> Optional[torch.Tensor]:
        """The preprocessed image at ``path``, or None (remembered, warned once) if it cannot be used."""
        if path in self.bad_image_paths:
            return None
        try:
            image = self.preprocess(self.image_reader(path))
            if not isinstance(image, torch.Tensor):
                image = torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32))
        except (DatasetError, OSError, ValueError, cv2.error) as e:
            self.bad_image_paths[path] = "%s: %s" % (type(e).__name__, e)
            warnings.warn("skipping bad image %s (%d so far): %s" % (path, len(self.bad_image_paths), e), stacklevel=3)
            return None
        return image

    def _label(self, i: int) -> torch.Tensor:
        label = self.labels[i]
        label = self.normalizer.normalize(label) if self.normalizer is not None else label.astype(np.float32)
        return torch.from_numpy(np.asarray(label, dtype=np.float32))


def _source_key(scene: Scene, rec: Any) -> str:
    # Augmented rows name their original; originals are their own source.
    src_scene = rec.extras.get("source_scene") or scene.name
    src_index = rec.extras.get("source_index") or str(rec.index)
    return "%s/%s" % (os.path.basename(os.path.normpath(src_scene)), src_index)


class TrainValSplit(NamedTuple):
    """What :func:`make_train_val` returns."""

    train: DockingDataset
    val: DockingDataset
    normalizer: LabelNormalizer
    train_indices: np.ndarray
    val_indices: np.ndarray


def make_train_val(
    source: Union[LoadedDataset, str, Sequence[str]],
    val_fraction: float = 0.2,
    seed: int = 0,
    preprocess: Preprocess = default_preprocess,
    group_by_source: bool = True,
    label_columns: Sequence[str] = LABEL_COLUMNS,
) -> TrainValSplit:
    """Load, split by seed, fit the normaliser on the training split only, and build both datasets."""
    loaded = source if isinstance(source, LoadedDataset) else load_dataset(source)
    full = DockingDataset(loaded, preprocess=preprocess, label_columns=label_columns)
    if len(full) == 0:
        raise DatasetError("no valid rows to split")
    train_idx, val_idx = split_by_seed(len(full), val_fraction, seed, groups=full.groups if group_by_source else None)
    if len(train_idx) == 0:
        raise DatasetError("the training split is empty")
    normalizer = LabelNormalizer.fit(full.labels[train_idx], label_columns)
    kw = {"normalizer": normalizer, "preprocess": preprocess, "label_columns": label_columns}
    return TrainValSplit(
        DockingDataset(loaded, indices=train_idx, **kw),
        DockingDataset(loaded, indices=val_idx, **kw),
        normalizer,
        train_idx,
        val_idx,
    )
