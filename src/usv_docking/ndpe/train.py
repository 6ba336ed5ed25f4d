"""NDPE training (``ndpe_train``): the paper's recipe, cached inputs, resume, DDP.

Paper defaults (all overridable on the command line): SGD, lr 0.001,
momentum 0.9, batch 32, 100 epochs, MSE on normalised labels, a seeded random
80/20 train/validation split, the weights with the lowest validation loss kept.

Data: dataset folders written by the data logger / augmenter
(:mod:`usv_docking.dataset`: scene folders with ``labels.csv`` and
``images/NNNNNN.png``), read through :func:`records_from_dataset_dirs` into
:class:`Record` s. Anything else can train too: :func:`fit` takes a uint8
image array and a label array. The split is by *source image*: an augmented
row (``source_scene`` / ``source_index`` columns) lands on the same side as
its original, so augmentation cannot leak validation images into training.

Cache: every image goes through :func:`~usv_docking.ndpe.preprocess.crop_resize`
once; the (N, 224, 224) uint8 result is an ``.npy`` file (memory-mapped)
named by the dataset fingerprint and the preprocessing parameters, so an
epoch reads 50 KB per image from page cache instead of decoding a 680 KB PNG.

Distributed: started by ``torchrun`` (``WORLD_SIZE`` > 1 in the environment)
the run uses DistributedDataParallel, gloo on CPU and nccl on GPU, a
DistributedSampler, and ``--batch-size`` stays the *global* batch (each of N
processes takes batch/N). Only rank 0 writes files (checkpoints, CSV, PNG);
the exception is the image cache, built by each node's local rank 0 (the
others wait) and written atomically, so nodes sharing a file system are safe.

Outputs in ``--out``: ``best.pt`` (the best-validation model, with its
uncertainty calibration), ``last.pt`` (for ``--resume``: optimiser, epoch,
best metric, RNG state), ``losses.csv``, ``loss.png``, ``train_summary.json``.
"""

from __future__ import annotations

import argparse
import copy
import csv
import dataclasses
import hashlib
import io
import json
import logging
import math
import os
import random
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Dict, List, NamedTuple, Optional, Sequence, Tuple, Union

import cv2
import numpy as np
import torch
import torch.distributed as torch_dist
import torch.nn as nn
from torch.utils.data.distributed import DistributedSampler

from usv_docking.ndpe.checkpoint import (
    LABEL_COLUMNS,
    LabelStats,
    load_checkpoint,
    make_checkpoint,
    model_from_checkpoint,
    plain,
    save_checkpoint,
)
from usv_docking.ndpe.infer import Estimator, resolve_device
from usv_docking.ndpe.model import MODELS, NDPENet, build_model, load_pretrained
from usv_docking.ndpe.preprocess import CROPS, NdpeError, PreprocessParams, crop_resize, normalize
from usv_docking.ndpe.uncertainty import calibrate_cov_scale, wrap_angles

__all__ = [
    "Record",
    "TrainConfig",
    "TrainResult",
    "DistInfo",
    "records_from_dataset_dirs",
    "records_from_csv",
    "dataset_fingerprint",
    "load_images",
    "split_indices",
    "init_distributed",
    "fit",
    "train",
    "plot_losses",
    "main",
]

_log = logging.getLogger(__name__)

#: Bump when the cache layout or crop_resize's output changes meaning.
CACHE_VERSION = "ndpe-cache/1"


# ----------------------------------------------------------------------------
# Records: the minimal interface training and evaluation need.


class Record(NamedTuple):
    """One training / evaluation pair.

    :param image: path of a mono8 image file, or the image itself (H, W) uint8.
    :param label: (x [m], y [m], yaw [rad]) of the dock in base_link.
    :param key: unique, location-independent id (``<dataset>/<scene>/<image>``).
    :param group: source-image id; augmented copies share their original's.
    :param speed: boat speed [m/s] (NaN if unknown); ``distance`` [m] to the dock.
    :param augmented: True for rows written by the augmenter.
    """

    image: Union[str, np.ndarray]
    label: Tuple[float, float, float]
    key: str = ""
    group: str = ""
    speed: float = float("nan")
    distance: float = float("nan")
    augmented: bool = False


def _source_group(scene_name: str, index: str, extras: Dict[str, str]) -> Tuple[str, bool]:
    # The dataset package's rule (torch_dataset._source_key): augmented rows name their original.
    src_scene = extras.get("source_scene") or ""
    src_index = extras.get("source_index") or ""
    augmented = bool(src_scene) or bool(extras.get("augmentation"))
    return "%s/%s" % (os.path.basename(os.path.normpath(src_scene or scene_name)), src_index or index), augmented


def records_from_dataset_dirs(dirs: Union[str, Sequence[str]]) -> Tuple[List[Record], List[str]]:
    """Records of every valid row under dataset or scene folders, and the issues found (as text).

    Uses :func:`usv_docking.dataset.store.load_dataset` (validating reader:
    bad rows are skipped and reported with their line numbers); falls back to
    :func:`records_from_csv` if that package cannot be imported.
    """
    if isinstance(dirs, (str, os.PathLike)):
        dirs = [os.fspath(dirs)]
    try:
        from usv_docking.dataset.store import DatasetError, load_dataset
    except ImportError as e:  # pragma: no cover - only without the dataset package
        _log.warning("usv_docking.dataset unavailable (%s): reading labels.csv with the csv module", e)
        return records_from_csv(dirs)
    out: List[Record] = []
    issues: List[str] = []
    for root in dirs:
        root_name = os.path.basename(os.path.normpath(root))
        try:
            loaded = load_dataset(root)
        except DatasetError as e:
            raise NdpeError("dataset %s: %s" % (root, e)) from e
        issues.extend(str(i) for i in loaded.issues)
        for scene, rec in loaded.records():
            group, augmented = _source_group(scene.name, str(rec.index), rec.extras)
            out.append(
                Record(
                    image=scene.image_path(rec),
                    label=(float(rec.label_x), float(rec.label_y), float(rec.label_yaw)),
                    key="%s/%s/%s" % (root_name, scene.name, rec.image),
                    group=group,
                    speed=float(rec.speed),
                    distance=float(rec.distance),
                    augmented=augmented,
                )
            )
    return out, issues


def records_from_csv(dirs: Sequence[str]) -> Tuple[List[Record], List[str]]:
    """Minimal reader of scene folders' ``labels.csv`` (columns ``index``, ``image``, ``label_x``,
    ``label_y``, ``label_yaw``; optional ``speed``, ``distance``, ``source_scene``, ``source_index``)
    with the csv module. Rows with missing or non-finite values are skipped and reported."""
    out: List[Record] = []
    issues: List[str] = []
    for root in dirs:
        root_name = os.path.basename(os.path.normpath(root))
        scenes = (
            [root]
            if os.path.isfile(os.path.join(root, "labels.csv"))
            else sorted(
                os.path.join(root, n)
                for n in (os.listdir(root) if os.path.isdir(root) else [])
                if os.path.isfile(os.path.join(root, n, "labels.csv"))
            )
        )
        if not scenes:
            raise NdpeError("dataset %s: no scene folder with labels.csv" % root)
        for scene in scenes:
            name = os.path.basename(os.path.normpath(scene))
            table = os.path.join(scene, "labels.csv")
            with open(table, encoding="utf-8", newline="") as f:
                for line, row in enumerate(csv.DictReader(f), start=2):
                    try:
                        label = tuple(float(row[c]) for c in LABEL_COLUMNS)
                        image = row["image"].strip()
                        index = row.get("index", str(line - 2)).strip()
                    except (KeyError, TypeError, ValueError, AttributeError) as e:
                        issues.append("%s:%d: %s" % (table, line, e))
                        continue
                    if not all(math.isfinite(v) for v in label) or not image:
                        issues.append("%s:%d: non-finite label or no image" % (table, line))
                        continue
                    group, augmented = _source_group(
                        name, index, {k: (v or "") for k, v in row.items() if k is not None}
                    )
                    speed = _float_or_nan(row.get("speed"))
                    dist = _float_or_nan(row.get("distance"))
                    out.append(
                        Record(
                            os.path.join(scene, image),
                            (label[0], label[1], label[2]),
                            "%s/%s/%s" % (root_name, name, image),
                            group,
                            speed,
                            math.hypot(label[0], label[1]) if math.isnan(dist) else dist,
                            augmented,
                        )
                    )
    return out, issues


def _float_or_nan(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def dataset_fingerprint(records: Sequence[Record]) -> str:
    """sha256 over the label table: each record's key and label (and pixels for in-memory images).

    Independent of where the dataset lies on disk; changes when a row, its
    order or a label changes.
    """
    h = hashlib.sha256(b"ndpe-records/1\n")
    for r in records:
        h.update(("%s|%r|%r|%r\n" % (r.key, float(r.label[0]), float(r.label[1]), float(r.label[2]))).encode("utf-8"))
        if isinstance(r.image, np.ndarray):
            h.update(np.ascontiguousarray(r.image).tobytes())
    return h.hexdigest()


# ----------------------------------------------------------------------------
# The preprocessed-image cache.


def _read_one(image: Union[str, np.ndarray], params: PreprocessParams) -> np.ndarray:
    if isinstance(image, np.ndarray):
        return crop_resize(image, params)
    img = cv2.imread(image, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise NdpeError("cannot read image %s" % image)
    return crop_resize(img, params)


def default_cache_dir() -> str:
    """``$USV_DOCKING_CACHE`` or ``~/.cache/usv_docking/ndpe``."""
    return os.environ.get("USV_DOCKING_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "usv_docking", "ndpe")


def cache_path(cache_dir: str, fingerprint: str, params: PreprocessParams) -> str:
    """The cache file for a dataset fingerprint and preprocessing."""
    key = hashlib.sha256(
        ("%s|%s|%s" % (CACHE_VERSION, fingerprint, json.dumps(params.to_dict(), sort_keys=True))).encode("utf-8")
    ).hexdigest()
    return os.path.join(cache_dir, "ndpe_%s_%d.npy" % (key[:20], params.size))


def load_images(
    records: Sequence[Record],
    params: PreprocessParams,
    cache_dir: Optional[str] = None,
    fingerprint: Optional[str] = None,
    progress: bool = True,
    workers: int = 2,
    build: bool = True,
) -> np.ndarray:
    """(N, rows, columns) uint8 (``params.shape``): every record's image through :func:`crop_resize`, cached when ``cache_dir``.

    A cache hit returns a read-only memory map. ``build=False`` only waits
    for / opens an existing cache (the non-building ranks of a DDP run).
    :raises NdpeError: an unreadable image (names the file).
    """
    n, shape = len(records), params.shape
    path = None
    if cache_dir is not None:
        path = cache_path(cache_dir, fingerprint or dataset_fingerprint(records), params)
        if os.path.isfile(path):
            try:
                arr = np.load(path, mmap_mode="r")
                if arr.shape == (n,) + shape and arr.dtype == np.uint8:
                    return arr
                _log.warning("NDPE cache %s has shape %s, rebuilding", path, arr.shape)
            except (OSError, ValueError) as e:
                _log.warning("NDPE cache %s unreadable (%s), rebuilding", path, e)
        if not build:
            raise NdpeError("NDPE cache %s missing after the building rank finished" % path)
    from tqdm import tqdm

    out = np.empty((n,) + shape, dtype=np.uint8)
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:  # cv2 releases the GIL while decoding
        it = pool.map(lambda r: _read_one(r.image, params), records)
        for i, img in enumerate(tqdm(it, total=n, desc="preprocess", unit="img", disable=not progress, leave=False)):
            out[i] = img
    if path is not None:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        tmp = "%s.%d.tmp" % (path, os.getpid())
        with open(tmp, "wb") as f:
            np.save(f, out)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    return out


def split_groups(records: Sequence[Record], config: "TrainConfig") -> Optional[List[str]]:
    """What the train/validation split keeps together: whole scenes (``val_by_scene``: the
    validation loss then measures generalisation to scenes never trained on, and picks the
    best epoch on it), source images (the default: an augmented copy stays with its
    original), or nothing (rows)."""
    if config.val_by_scene:
        return [r.group.rsplit("/", 1)[0] for r in records]
    if config.group_by_source:
        return [r.group for r in records]
    return None


def split_indices(
    n: int, val_fraction: float, seed: int, groups: Optional[Sequence[str]] = None
) -> Tuple[np.ndarray, np.ndarray]:
    """Seeded train/validation split: :func:`usv_docking.dataset.torch_dataset.split_by_seed` (whole groups per side)."""
    try:
        from usv_docking.dataset.torch_dataset import split_by_seed
    except ImportError:  # pragma: no cover - the same algorithm, for use without the dataset package
        split_by_seed = _split_by_seed
    return split_by_seed(n, val_fraction, seed, groups=groups)


def _split_by_seed(
    n: int, val_fraction: float = 0.2, seed: int = 0, groups: Optional[Sequence[Any]] = None
) -> Tuple[np.ndarray, np.ndarray]:
    rng = np.random.RandomState(seed)
    if groups is None:
        perm = rng.permutation(n)
        k = int(round(n * val_fraction))
        return np.sort(perm[k:]).astype(np.int64), np.sort(perm[:k]).astype(np.int64)
    keys = sorted({str(g) for g in groups})
    perm = rng.permutation(len(keys))
    val_keys = {keys[i] for i in perm[: int(round(len(keys) * val_fraction))]}
    is_val = np.array([str(g) in val_keys for g in groups], dtype=bool)
    idx = np.arange(n, dtype=np.int64)
    return idx[~is_val], idx[is_val]


# ----------------------------------------------------------------------------
# Distributed set-up.


class DistInfo(NamedTuple):
    """Where this process stands in a (possibly single-process) run."""

    rank: int
    world_size: int
    local_rank: int
    device: torch.device
    initialized_here: bool  #: this process created the process group (and destroys it)

    @property
    def is_main(self) -> bool:
        """Rank 0: the only process that writes files."""
        return self.rank == 0


def init_distributed(device: str = "auto") -> DistInfo:
    """Join the process group torchrun describes (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_*``).

    One process without those variables is a world of one (no process group).
    Backend: nccl on GPU, gloo on CPU.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    dev = resolve_device(device)
    if dev.type == "cuda":
        dev = torch.device("cuda", local_rank if world > 1 else (dev.index or 0))
        torch.cuda.set_device(dev)
    here = False
    if world > 1 and not torch_dist.is_initialized():
        torch_dist.init_process_group(
            backend="nccl" if dev.type == "cuda" else "gloo", init_method="env://", rank=rank, world_size=world
        )
        here = True
    if world > 1:
        rank, world = torch_dist.get_rank(), torch_dist.get_world_size()
    return DistInfo(rank, world, local_rank, dev, here)


def _all_reduce_sum(values: Sequence[float], dist: DistInfo) -> List[float]:
    if dist.world_size == 1:
        return [float(v) for v in values]
    t = torch.tensor([float(v) for v in values], dtype=torch.float64, device=dist.device)
    torch_dist.all_reduce(t, op=torch_dist.ReduceOp.SUM)
    return [float(v) for v in t.cpu()]


def _sync_buffers(model: nn.Module, dist: DistInfo) -> None:
    """Rank 0's batch-norm statistics to every rank.

    DDP broadcasts buffers at the start of each forward, so after an epoch's
    last step each rank holds the statistics of its own last batch; validating
    and saving with rank 0's keeps all ranks' models identical.
    """
    if dist.world_size == 1:
        return
    for b in model.buffers():
        torch_dist.broadcast(b.data, src=0)


def _barrier(dist: DistInfo) -> None:
    if dist.world_size > 1:
        torch_dist.barrier()


# ----------------------------------------------------------------------------
# Training.


#: ``--optimizer`` choices: the paper's SGD with momentum, or AdamW (momentum is its beta1).
OPTIMIZERS = ("sgd", "adamw")
#: ``--lr-schedule`` choices (per epoch, after ``warmup_epochs`` of linear warm-up).
LR_SCHEDULES = ("constant", "cosine")


def make_optimizer(config: "TrainConfig", params: Any) -> torch.optim.Optimizer:
    """The optimiser ``config.optimizer`` names, with its lr, momentum and weight decay."""
    if config.optimizer == "adamw":
        return torch.optim.AdamW(
            params, lr=config.lr, betas=(config.momentum, 0.999), weight_decay=config.weight_decay
        )
    return torch.optim.SGD(params, lr=config.lr, momentum=config.momentum, weight_decay=config.weight_decay)


def lr_factor(config: "TrainConfig", epoch: int) -> float:
    """Multiplier of ``config.lr`` during 0-based ``epoch``: linear warm-up, then constant or cosine to 0."""
    w = int(config.warmup_epochs)
    if epoch < w:
        return (epoch + 1.0) / (w + 1.0)
    if config.lr_schedule == "cosine":
        span = max(config.epochs - w, 1)
        return 0.5 * (1.0 + math.cos(math.pi * (epoch - w) / span))
    return 1.0


@dataclasses.dataclass
class TrainConfig:
    """Everything a training run is; stored in the checkpoint's ``train_config``.

    Units: ``lr`` per step; ``batch_size`` images (global over all processes);
    ``val_fraction`` of source images; ``image_size`` px.
    """

    data: List[str] = dataclasses.field(default_factory=list)
    out: str = "runs/ndpe"
    backbone: str = "vgg19"
    arch_kwargs: Dict[str, Any] = dataclasses.field(default_factory=dict)
    epochs: int = 100
    lr: float = 1e-3
    momentum: float = 0.9
    weight_decay: float = 0.0
    optimizer: str = "sgd"
    lr_schedule: str = "constant"
    warmup_epochs: int = 0
    batch_size: int = 32
    seed: int = 0
    val_fraction: float = 0.2
    group_by_source: bool = True
    val_by_scene: bool = False
    hflip: bool = False
    pretrained: Optional[str] = None
    resume: Optional[str] = None
    device: str = "auto"
    cache_dir: Optional[str] = None
    image_size: int = 224
    crop: str = "center_square"
    image_height: int = 0
    band_center: float = 0.5
    mc_samples: int = 16
    save_every: int = 1
    progress: bool = True
    write_files: bool = True

    def validate(self) -> None:
        """Raise :class:`NdpeError` on a value that cannot work."""
        if self.backbone not in MODELS:
            raise NdpeError("unknown backbone %r (known: %s)" % (self.backbone, ", ".join(sorted(MODELS))))
        if self.epochs < 1 or self.batch_size < 1:
            raise NdpeError("epochs and batch size must be >= 1")
        if not (self.lr > 0 and math.isfinite(self.lr)) or not 0 <= self.momentum < 1:
            raise NdpeError("lr must be > 0 and momentum in [0, 1)")
        if self.optimizer not in OPTIMIZERS:
            raise NdpeError("unknown optimizer %r (known: %s)" % (self.optimizer, ", ".join(OPTIMIZERS)))
        if self.lr_schedule not in LR_SCHEDULES:
            raise NdpeError("unknown lr schedule %r (known: %s)" % (self.lr_schedule, ", ".join(LR_SCHEDULES)))
        if not 0 <= self.warmup_epochs < max(self.epochs, 1):
            raise NdpeError("warmup_epochs must be in [0, epochs), got %r" % (self.warmup_epochs,))
        if not 0.0 <= self.val_fraction < 1.0:
            raise NdpeError("val_fraction must be in [0, 1), got %r" % (self.val_fraction,))
        if self.mc_samples < 0 or self.mc_samples == 1:
            raise NdpeError("mc_samples must be 0 or >= 2")
        self.preprocess_params()

    def preprocess_params(self) -> PreprocessParams:
        """The preprocessing this run trains with (``image_size``, ``crop``, ``image_height``)."""
        return PreprocessParams(size=self.image_size, crop=self.crop, height=self.image_height,
                                band_center=self.band_center)


class TrainResult(NamedTuple):
    """What :func:`fit` / :func:`train` return (on every rank)."""

    model: NDPENet  #: best-validation weights, eval mode, unwrapped from DDP
    history: List[Dict[str, float]]  #: one row per epoch (as in losses.csv)
    best_epoch: int
    best_val_loss: float
    labels: LabelStats
    checkpoint: Dict[str, Any]  #: the final best checkpoint without weights
    paths: Dict[str, str]  #: files written (rank 0), empty elsewhere


def _rng_state() -> Dict[str, Any]:
    np_state = np.random.get_state()
    return {
        "python": random.getstate(),
        "numpy": [
            np_state[0],
            torch.from_numpy(np.asarray(np_state[1], dtype=np.int64)),
            int(np_state[2]),
            int(np_state[3]),
            float(np_state[4]),
        ],
        "torch": torch.get_rng_state(),
    }


def _set_rng_state(state: Dict[str, Any]) -> None:
    random.setstate(_tuplify(state["python"]))
    n = state["numpy"]
    np.random.set_state((n[0], n[1].numpy().astype(np.uint32), int(n[2]), int(n[3]), float(n[4])))
    torch.set_rng_state(state["torch"])


def _tuplify(x: Any) -> Any:
    return tuple(_tuplify(v) for v in x) if isinstance(x, (list, tuple)) else x


def _batch_tensor(images: np.ndarray, idx: np.ndarray, params: PreprocessParams, device: torch.device) -> torch.Tensor:
    # Sorted indices read a memmap front to back; the order within a batch does not matter to SGD.
    batch = torch.from_numpy(np.ascontiguousarray(images[np.sort(idx)]))
    x = normalize(batch.to(device, non_blocking=True), params).unsqueeze(1)
    return x.contiguous(memory_format=torch.channels_last)


def mirror_batch(
    x: torch.Tensor, y_norm: np.ndarray, y_norm_mirrored: np.ndarray, flip: np.ndarray
) -> Tuple[torch.Tensor, np.ndarray]:
    """``--hflip``: images ``x`` (B, 1, H, W) mirrored left-right where ``flip`` (B bools), and
    their normalised labels swapped for the mirrored ones (those of (x, -y, -yaw))."""
    flip = np.asarray(flip, dtype=bool)
    if not flip.any():
        return x, y_norm
    fi = torch.from_numpy(np.flatnonzero(flip)).to(x.device)
    x = x.clone()
    x[fi] = x[fi].flip(-1)
    return x, np.where(flip[:, None], y_norm_mirrored, y_norm)


def _evaluate_split(
    model: nn.Module,
    images: np.ndarray,
    labels_norm: np.ndarray,
    stats: LabelStats,
    idx: np.ndarray,
    params: PreprocessParams,
    dist: DistInfo,
    batch: int,
) -> Dict[str, float]:
    """Validation metrics over ``idx`` sharded over ranks: paper MSE (normalised), position / yaw RMSE."""
    model.eval()
    shard = idx[dist.rank :: dist.world_size]
    sq_norm = sq_pos = sq_yaw = 0.0
    with torch.no_grad():
        for i in range(0, len(shard), batch):
            b = np.sort(shard[i : i + batch])
            out = model(_batch_tensor(images, b, params, dist.device)).float().cpu().numpy()
            y = labels_norm[b]
            sq_norm += float(((out - y) ** 2).mean(axis=1).sum())
            p, t = stats.denormalize(out), stats.denormalize(y)
            sq_pos += float(((p[:, :2] - t[:, :2]) ** 2).sum())
            sq_yaw += float((wrap_angles(p[:, 2] - t[:, 2]) ** 2).sum())
    tot = _all_reduce_sum([sq_norm, sq_pos, sq_yaw, len(shard)], dist)
    n = max(tot[3], 1.0)
    return {
        "val_loss": tot[0] / n,
        "val_pos_rmse_m": math.sqrt(tot[1] / n),
        "val_yaw_rmse_deg": math.degrees(math.sqrt(tot[2] / n)),
    }


def _write_csv(history: List[Dict[str, float]], path: str) -> None:
    if not history:
        return
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(history[0].keys()), lineterminator="\n")
    w.writeheader()
    for row in history:
        w.writerow(row)
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(buf.getvalue())
    os.replace(tmp, path)


def plot_losses(history: Sequence[Dict[str, float]], path: str, title: str = "NDPE training loss") -> str:
    """The paper's loss figure: training and validation MSE (normalised labels) per epoch, log scale; PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.0), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ep = [r["epoch"] for r in history]
    ax.plot(ep, [r["train_loss"] for r in history], label="training")
    if any(math.isfinite(r.get("val_loss", float("nan"))) for r in history):
        ax.plot(ep, [r["val_loss"] for r in history], label="validation")
    vals = [(r["val_loss"], r["epoch"]) for r in history if math.isfinite(r.get("val_loss", float("nan")))]
    if vals:
        best = min(vals)
        ax.axvline(best[1], color="0.6", linestyle=":", label="best validation (epoch %d)" % best[1])
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (normalised labels)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    return path


def _calibrate(
    model: NDPENet,
    images: np.ndarray,
    labels: np.ndarray,
    idx: np.ndarray,
    stats: LabelStats,
    params: PreprocessParams,
    samples: int,
    device: torch.device,
) -> Dict[str, float]:
    """MC-dropout covariance scale on the validation images (see :func:`~usv_docking.ndpe.uncertainty.calibrate_cov_scale`)."""
    if samples < 2 or len(idx) == 0:
        return {"cov_scale": 1.0, "calibration_n": 0}
    est = Estimator(
        copy.deepcopy(model).cpu(),
        stats,
        params,
        device=str(device),
        precision="fp32",
        jit=False,
        mc_samples=samples,
        cov_scale=1.0,
    )
    preds, covs = [], []
    for i in range(0, len(idx), 64):
        b = idx[i : i + 64]
        p, c = est.predict_prepared(np.ascontiguousarray(images[b]))
        preds.append(p)
        covs.append(c)
    pred, cov = np.concatenate(preds), np.concatenate(covs)
    err = pred - labels[idx]
    err[:, 2] = wrap_angles(err[:, 2])
    return {"cov_scale": calibrate_cov_scale(err, cov), "calibration_n": int(len(idx))}


def recalibrate(path: str, cache_dir: Optional[str] = None, progress: bool = True) -> Dict[str, Any]:
    """Recompute a checkpoint's covariance scale on its own validation split and rewrite it.

    The split is rebuilt from the checkpoint's ``train_config`` (data, seed, fraction,
    grouping), so the images are the ones the run validated on, never its training images.
    :raises NdpeError: a missing / corrupt checkpoint, or its data no longer matching it.
    """
    ck = load_checkpoint(path)
    tc = dict(ck.get("train_config") or {})
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    config = TrainConfig(**{k: v for k, v in tc.items() if k in known})
    config.cache_dir = cache_dir or config.cache_dir
    config.progress = progress
    model, stats, params = model_from_checkpoint(ck, path)
    dist = DistInfo(0, 1, 0, resolve_device("cpu"), False)
    records, images, info = prepare_data(config, dist, params)  # the checkpoint's own preprocessing
    fp_then = (ck.get("dataset") or {}).get("fingerprint")
    if fp_then and info["fingerprint"] != fp_then:
        raise NdpeError("%s: trained on dataset %s..., its data folders now hold %s...: cannot rebuild the split"
                        % (path, fp_then[:12], info["fingerprint"][:12]))
    labels = np.array([r.label for r in records], dtype=np.float64)
    _, val_idx = split_indices(len(records), config.val_fraction, config.seed, split_groups(records, config))
    unc = dict(ck.get("uncertainty") or {})
    samples = int(unc.get("samples", config.mc_samples) or 0)
    cal = _calibrate(model, images, labels, val_idx, stats, params, samples, dist.device)
    old = float(unc.get("cov_scale", 1.0))
    unc.update(cov_scale=cal["cov_scale"], calibration="median")
    ck["uncertainty"] = unc
    ck.setdefault("metrics", {}).update(cal)
    save_checkpoint(ck, path)
    return dict(cal, old_cov_scale=old, model_id=ck["model_id"])


def fit(
    images: np.ndarray,
    labels: np.ndarray,
    train_idx: np.ndarray,
    val_idx: np.ndarray,
    config: TrainConfig,
    dist: Optional[DistInfo] = None,
    dataset_info: Optional[Dict[str, Any]] = None,
) -> TrainResult:
    """Train on ``images[train_idx]`` (uint8 (N, S, S), already :func:`crop_resize` d), validate on ``val_idx``.

    :param labels: (N, 3) in label units [m, m, rad]; normalised here with
        statistics fitted on the training rows only.
    :param dist: from :func:`init_distributed` (default: a world of one on ``config.device``).
    :returns: :class:`TrainResult`; rank 0 has also written the files of ``config.out``.
    """
    config.validate()
    if dist is None:
        dist = DistInfo(0, 1, 0, resolve_device(config.device), False)
    train_idx = np.asarray(train_idx, dtype=np.int64)
    val_idx = np.asarray(val_idx, dtype=np.int64)
    if len(train_idx) < 2:
        raise NdpeError("need at least 2 training images, got %d" % len(train_idx))
    params = config.preprocess_params()
    if tuple(images.shape[1:]) != params.shape:
        if config.crop == "center_square" and images.ndim == 3 and images.shape[1] == images.shape[2]:
            params = PreprocessParams(size=int(images.shape[1]))  # square images given directly: their size
        else:
            raise NdpeError("images are %s, the preprocessing makes %s" % (tuple(images.shape[1:]), params.shape))
    writes = dist.is_main and config.write_files
    resume: Optional[Dict[str, Any]] = None
    if config.resume:
        ck = load_checkpoint(config.resume)
        if "resume" not in ck:
            raise NdpeError("%s: has no resume state (use last.pt, not best.pt)" % config.resume)
        fp_now = (dataset_info or {}).get("fingerprint")
        fp_then = (ck.get("dataset") or {}).get("fingerprint")
        if fp_now and fp_then and fp_now != fp_then:
            raise NdpeError(
                "%s: trained on dataset %s..., this run has %s...: refusing to resume"
                % (config.resume, fp_then[:12], fp_now[:12])
            )
        if ck["arch"]["name"] != config.backbone:
            raise NdpeError(
                "%s: architecture %s, --backbone says %s" % (config.resume, ck["arch"]["name"], config.backbone)
            )
        resume = ck

    # Same seed on every rank: identical initial weights (DDP also broadcasts rank 0's).
    torch.manual_seed(config.seed)
    np.random.seed(config.seed)
    random.seed(config.seed)
    if resume is not None:
        model, stats, _ = model_from_checkpoint(resume, config.resume or "")
        arch_kwargs = dict(resume["arch"].get("kwargs", {}))
    else:
        arch_kwargs = dict(config.arch_kwargs)
        model = build_model(config.backbone, **arch_kwargs)
        stats = LabelStats.fit(labels[train_idx])
        if config.pretrained:
            report = load_pretrained(model, config.backbone, config.pretrained)
            if dist.is_main:
                _log.info(
                    "pretrained %s: %d loaded, %d adapted, %d left initialised",
                    config.pretrained,
                    len(report["loaded"]),
                    len(report["adapted"]),
                    len(report["skipped"]),
                )
    labels_norm = stats.normalize(labels)
    # The mirror image of a view is the view of the mirrored world: the camera sits on the
    # centreline with its principal point on the centre column (config/sim_boat.yaml), both
    # crops are symmetric about that column and the U dock is symmetric about its axis, so
    # a left-right flip maps the label (x, y, yaw) to (x, -y, -yaw) exactly.
    labels_norm_flip = stats.normalize(labels * np.array([1.0, -1.0, -1.0]))
    model.to(dist.device).to(memory_format=torch.channels_last)
    net: nn.Module = model
    if dist.world_size > 1:
        net = nn.parallel.DistributedDataParallel(
            model, device_ids=[dist.device.index] if dist.device.type == "cuda" else None
        )
    opt = make_optimizer(config, net.parameters())
    loss_fn = nn.MSELoss()
    per_rank = config.batch_size // dist.world_size
    if per_rank < 1:
        raise NdpeError("batch size %d is smaller than the %d processes" % (config.batch_size, dist.world_size))
    if dist.device.type == "cuda":
        torch.backends.cudnn.benchmark = True

    start_epoch, best_val, best_epoch = 0, math.inf, -1
    history: List[Dict[str, float]] = []
    if resume is not None:
        r = resume["resume"]
        opt.load_state_dict(r["optimizer_state"])
        start_epoch, best_val, best_epoch = int(r["epoch"]), float(r["best_val_loss"]), int(r["best_epoch"])
        history = [dict(h) for h in r.get("history", [])]
        _set_rng_state(r["rng"])
    torch.manual_seed(config.seed + 1000 * dist.rank + start_epoch)  # dropout masks differ between ranks
    best_state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}

    out = config.out
    paths: Dict[str, str] = {}
    if writes:
        os.makedirs(out, exist_ok=True)
        paths = {
            k: os.path.join(out, v)
            for k, v in (
                ("best", "best.pt"),
                ("last", "last.pt"),
                ("csv", "losses.csv"),
                ("png", "loss.png"),
                ("summary", "train_summary.json"),
            )
        }
    best_file = os.path.join(out, "best.pt")
    if resume is not None and os.path.isfile(best_file):
        # every rank that can see it (one node, or a shared disk): the returned model is the run's best
        best_state = model_from_checkpoint(load_checkpoint(best_file), best_file)[0].state_dict()
    train_cfg = dict(
        dataclasses.asdict(config),
        arch_kwargs=arch_kwargs,
        world_size=dist.world_size,
        device=str(dist.device),
        per_process_batch=per_rank,
    )
    ds_info = dict(dataset_info or {}, n_train=int(len(train_idx)), n_val=int(len(val_idx)))

    def checkpoint(
        metrics: Dict[str, Any],
        state_model: nn.Module,
        resume_state: Optional[Dict[str, Any]] = None,
        unc: Optional[Dict[str, Any]] = None,
    ) -> Dict[str, Any]:
        return make_checkpoint(
            state_model,
            config.backbone,
            arch_kwargs,
            stats,
            params,
            train_cfg,
            ds_info,
            metrics,
            dict(unc or {}, samples=config.mc_samples),
            resume_state,
        )

    sampler = DistributedSampler(
        train_idx, num_replicas=dist.world_size, rank=dist.rank, shuffle=True, seed=config.seed, drop_last=False
    )
    from tqdm import tqdm

    epochs = tqdm(
        range(start_epoch, config.epochs),
        desc="ndpe %s" % config.backbone,
        unit="epoch",
        disable=not (config.progress and dist.is_main),
        initial=start_epoch,
        total=config.epochs,
    )
    for epoch in epochs:
        t0 = time.monotonic()
        for group in opt.param_groups:
            group["lr"] = config.lr * lr_factor(config, epoch)
        net.train()
        sampler.set_epoch(epoch)
        order = train_idx[np.fromiter(iter(sampler), dtype=np.int64)]
        loss_sum, n_seen = 0.0, 0
        for i in range(0, len(order), per_rank):
            b = order[i : i + per_rank]
            b = np.sort(b)
            if len(b) < 2:  # batch norm cannot train on one image; DistributedSampler pads so all ranks agree
                continue
            x = _batch_tensor(images, b, params, dist.device)
            yb = labels_norm[b]
            if config.hflip:
                x, yb = mirror_batch(x, yb, labels_norm_flip[b], np.random.rand(len(b)) < 0.5)
            y = torch.from_numpy(np.ascontiguousarray(yb)).to(dist.device)
            opt.zero_grad(set_to_none=True)
            loss = loss_fn(net(x).float(), y)
            if not torch.isfinite(loss):
                raise NdpeError("training diverged at epoch %d (loss %s): lower --lr" % (epoch + 1, float(loss)))
            loss.backward()
            opt.step()
            loss_sum += float(loss.detach()) * len(b)
            n_seen += len(b)
        _sync_buffers(model, dist)
        tot = _all_reduce_sum([loss_sum, n_seen], dist)
        row: Dict[str, float] = {"epoch": epoch + 1, "train_loss": tot[0] / max(tot[1], 1.0)}
        if len(val_idx):
            # the unwrapped model: DDP's forward would broadcast buffers, a collective the uneven val shards would deadlock
            row.update(_evaluate_split(model, images, labels_norm, stats, val_idx, params, dist, max(per_rank, 32)))
        else:
            row.update({"val_loss": float("nan"), "val_pos_rmse_m": float("nan"), "val_yaw_rmse_deg": float("nan")})
        row["lr"] = float(opt.param_groups[0]["lr"])
        row["time_s"] = time.monotonic() - t0
        history.append(row)
        score = row["val_loss"] if len(val_idx) else row["train_loss"]
        improved = score < best_val
        if improved:
            best_val, best_epoch = score, epoch + 1
            best_state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
        epochs.set_postfix(train="%.4g" % row["train_loss"], val="%.4g" % row["val_loss"], best=best_epoch)
        if writes:
            metrics = dict(row, best_epoch=best_epoch, best_val_loss=best_val)
            if improved:
                save_checkpoint(checkpoint(metrics, model), paths["best"])
            if (epoch + 1) % max(1, config.save_every) == 0 or epoch + 1 == config.epochs:
                rs = {
                    "epoch": epoch + 1,
                    "optimizer_state": opt.state_dict(),
                    "best_val_loss": best_val,
                    "best_epoch": best_epoch,
                    "history": history,
                    "rng": _rng_state(),
                }
                save_checkpoint(checkpoint(metrics, model, rs), paths["last"])
            _write_csv(history, paths["csv"])
            if (epoch + 1) % 10 == 0:
                plot_losses(history, paths["png"])

    model.load_state_dict(best_state)
    model.eval()
    final_metrics: Dict[str, Any] = {"best_epoch": best_epoch, "best_val_loss": best_val, "epochs_run": len(history)}
    if history:
        best_row = next((h for h in history if h["epoch"] == best_epoch), history[-1])
        final_metrics.update({k: best_row[k] for k in best_row if k.startswith("val_") or k == "train_loss"})
    unc: Dict[str, Any] = {"cov_scale": 1.0}
    if dist.is_main:
        cal = _calibrate(model, images, labels, val_idx, stats, params, config.mc_samples, dist.device)
        unc["cov_scale"] = cal["cov_scale"]
        unc["calibration"] = "median"
        final_metrics.update(cal)
    final = checkpoint(final_metrics, model, None, unc)
    if writes:
        save_checkpoint(final, paths["best"])
        _write_csv(history, paths["csv"])
        if history:
            plot_losses(history, paths["png"])
        summary = {
            "model_id": final["model_id"],
            "metrics": final_metrics,
            "paths": paths,
            "train_config": final["train_config"],
            "dataset": final["dataset"],
        }
        with open(paths["summary"], "w", encoding="utf-8") as f:
            json.dump(plain(summary), f, indent=2, allow_nan=True)
    _barrier(dist)
    meta = {k: v for k, v in final.items() if k != "model_state"}
    return TrainResult(model, history, best_epoch, best_val, stats, meta, paths)


def prepare_data(
    config: TrainConfig, dist: DistInfo, params: Optional[PreprocessParams] = None
) -> Tuple[List[Record], np.ndarray, Dict[str, Any]]:
    """Records, cached images and dataset info for ``config.data`` (the cache built once per node);
    ``params``: the preprocessing, by default ``config.preprocess_params()``."""
    records, issues = records_from_dataset_dirs(config.data)
    if dist.is_main and issues:
        _log.warning("%d dataset issue(s) (rows skipped); first: %s", len(issues), issues[0])
    if not records:
        raise NdpeError("no usable rows in %s" % ", ".join(config.data))
    fp = dataset_fingerprint(records)
    params = params or config.preprocess_params()
    cache_dir = config.cache_dir or default_cache_dir()
    builder = dist.local_rank == 0
    images = None
    if builder:
        images = load_images(records, params, cache_dir, fp, progress=config.progress and dist.is_main)
    _barrier(dist)
    if images is None:
        images = load_images(records, params, cache_dir, fp, progress=False, build=False)
    info = {
        "fingerprint": fp,
        "sources": [os.path.abspath(d) for d in config.data],
        "n_records": len(records),
        "n_issues": len(issues),
    }
    info["n_augmented"] = int(sum(r.augmented for r in records))
    return records, images, info


def train(config: TrainConfig) -> TrainResult:
    """Load ``config.data``, split by seed (by source image), and :func:`fit`; handles the process group."""
    config.validate()
    dist = init_distributed(config.device)
    try:
        if config.resume:
            ck = load_checkpoint(config.resume)
            tc = ck.get("train_config") or {}
            # A resumed run is the recorded run: same split, architecture and input size.
            for k in ("seed", "val_fraction", "group_by_source", "val_by_scene", "backbone", "image_size", "crop", "image_height",
                      "band_center"):
                if k in tc and tc[k] != getattr(config, k):
                    if dist.is_main:
                        _log.warning("--resume: using the run's %s=%r, not %r", k, tc[k], getattr(config, k))
                    setattr(config, k, tc[k])
        records, images, info = prepare_data(config, dist)
        labels = np.array([r.label for r in records], dtype=np.float64)
        groups = split_groups(records, config)
        train_idx, val_idx = split_indices(len(records), config.val_fraction, config.seed, groups)
        return fit(images, labels, train_idx, val_idx, config, dist, info)
    finally:
        if dist.initialized_here:
            torch_dist.destroy_process_group()


def _parse_kwargs(items: Sequence[str]) -> Dict[str, Any]:
    out: Dict[str, Any] = {}
    for it in items:
        if "=" not in it:
            raise NdpeError("--arch-arg wants NAME=VALUE, got %r" % it)
        k, v = it.split("=", 1)
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out


def add_recipe_arguments(p: Any) -> None:
    """The training recipe's options (backbone, optimiser, schedule, batch, split, input size,
    pretrained weights): ``ndpe_train``'s, and ``ndpe_eval --data-efficiency``'s, which trains too."""
    p.add_argument(
        "--backbone", default="vgg19", choices=sorted(MODELS), help="architecture (default: %(default)s, the paper's)"
    )
    p.add_argument(
        "--arch-arg",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="architecture keyword argument (JSON value), repeatable",
    )
    p.add_argument("--epochs", type=int, default=100, help="default: %(default)s")
    p.add_argument("--lr", type=float, default=1e-3, help="learning rate (default: %(default)s)")
    p.add_argument(
        "--momentum", type=float, default=0.9, help="SGD momentum, or AdamW's beta1 (default: %(default)s)"
    )
    p.add_argument("--optimizer", default="sgd", choices=OPTIMIZERS, help="default: %(default)s (the paper's)")
    p.add_argument(
        "--lr-schedule", default="constant", choices=LR_SCHEDULES, help="per-epoch lr schedule (default: %(default)s)"
    )
    p.add_argument(
        "--warmup-epochs", type=int, default=0, help="linear lr warm-up epochs before the schedule (default: 0)"
    )
    p.add_argument("--weight-decay", type=float, default=0.0, help="default: %(default)s")
    p.add_argument("--batch-size", type=int, default=32, help="global batch over all processes (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="split / init / shuffle seed (default: %(default)s)")
    p.add_argument(
        "--val-fraction",
        type=float,
        default=0.2,
        help="fraction of source images for validation (default: %(default)s)",
    )
    p.add_argument(
        "--image-size", type=int, default=224, help="network input side (width) [px] (default: %(default)s)"
    )
    p.add_argument(
        "--hflip",
        action="store_true",
        help="mirror half of each training batch left-right with the label (x, -y, -yaw): exact for a "
        "camera on the centreline and the symmetric U dock (off by default, as in the paper)",
    )
    p.add_argument(
        "--crop",
        choices=CROPS,
        default="center_square",
        help="center_square: the paper's central square; horizon_band: the full-width strip around the "
        "water line where the dock floats, at a higher resolution (default: %(default)s)",
    )
    p.add_argument(
        "--band-center",
        type=float,
        default=0.5,
        help="--crop horizon_band: the band's centre row as a fraction of the image height "
        "(below 0.5 keeps more near water: the dock's foot seen from inside it) (default: %(default)s)",
    )
    p.add_argument(
        "--image-height",
        type=int,
        default=0,
        help="network input height [px] for --crop horizon_band (0: square) (default: %(default)s)",
    )
    p.add_argument(
        "--pretrained",
        metavar="PATH",
        help="start from weights: torchvision's vgg19-dcbb9e9d.pth or an NDPE checkpoint (never downloaded)",
    )


def recipe_from_args(args: argparse.Namespace) -> Dict[str, Any]:
    """The :class:`TrainConfig` fields :func:`add_recipe_arguments` sets, from parsed arguments."""
    return dict(
        backbone=args.backbone,
        arch_kwargs=_parse_kwargs(args.arch_arg),
        epochs=args.epochs,
        lr=args.lr,
        momentum=args.momentum,
        weight_decay=args.weight_decay,
        optimizer=args.optimizer,
        lr_schedule=args.lr_schedule,
        warmup_epochs=args.warmup_epochs,
        batch_size=args.batch_size,
        seed=args.seed,
        val_fraction=args.val_fraction,
        image_size=args.image_size,
        crop=args.crop,
        image_height=args.image_height,
        band_center=args.band_center,
        hflip=args.hflip,
        pretrained=args.pretrained,
    )


def build_parser() -> argparse.ArgumentParser:
    """The ``ndpe_train`` command line."""
    p = argparse.ArgumentParser(
        prog="ndpe_train",
        description="Train the Neural Dock Pose Estimator on dataset folders (paper defaults). "
        "Multi-GPU / multi-node: torchrun --nproc_per_node N $(which ndpe_train) ...",
    )
    p.add_argument(
        "data", nargs="*", help="dataset folders (of scene folders) or scene folders; add the augmented ones too"
    )
    p.add_argument("--out", default="runs/ndpe", help="output folder (default: %(default)s)")
    add_recipe_arguments(p)
    p.add_argument(
        "--no-group-split", action="store_true", help="split rows, not source images (lets augmented copies leak)"
    )
    p.add_argument(
        "--val-by-scene",
        action="store_true",
        help="validate on whole scenes never trained on (generalisation; picks the best epoch on it)",
    )
    p.add_argument("--resume", metavar="LAST_PT", help="continue the run saved in this last.pt")
    p.add_argument(
        "--recalibrate",
        metavar="CKPT",
        help="only recompute CKPT's MC-dropout covariance scale (median rule) on its own validation split, "
        "rebuilt from its train_config, and rewrite it in place (no DATA needed)",
    )
    p.add_argument("--device", default="auto", help="auto | cpu | cuda | cuda:N (default: %(default)s)")
    p.add_argument(
        "--cache-dir", help="preprocessed-image cache (default: $USV_DOCKING_CACHE or ~/.cache/usv_docking/ndpe)"
    )
    p.add_argument(
        "--mc-samples",
        type=int,
        default=16,
        help="MC-dropout passes recorded for rollout (default: %(default)s; 0 = off)",
    )
    p.add_argument("--save-every", type=int, default=1, help="write last.pt every N epochs (default: %(default)s)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """TrainConfig from parsed ``ndpe_train`` arguments."""
    return TrainConfig(
        data=list(args.data),
        out=args.out,
        group_by_source=not args.no_group_split,
        val_by_scene=args.val_by_scene,
        resume=args.resume,
        device=args.device,
        cache_dir=args.cache_dir,
        mc_samples=args.mc_samples,
        save_every=args.save_every,
        progress=not args.quiet,
        **recipe_from_args(args),
    )


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``ndpe_train``: exit 0 on success, 2 on a configuration / data / checkpoint error."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.recalibrate:
        try:
            cal = recalibrate(args.recalibrate, cache_dir=args.cache_dir, progress=not args.quiet)
        except NdpeError as e:
            print("ndpe_train: error: %s" % e, file=sys.stderr)
            return 2
        print("ndpe_train: %s cov_scale %.4g -> %.4g on %d validation images -> %s" % (
            cal["model_id"], cal["old_cov_scale"], cal["cov_scale"], cal["calibration_n"], args.recalibrate))
        return 0
    if not args.data:
        parser.error("the following arguments are required: data")
    try:
        result = train(config_from_args(args))
    except NdpeError as e:
        print("ndpe_train: error: %s" % e, file=sys.stderr)
        return 2
    if result.paths:
        m = result.checkpoint["metrics"]
        print(
            "ndpe_train: %s best epoch %d val_loss %.5g pos_rmse %.3f m yaw_rmse %.2f deg -> %s"
            % (
                result.checkpoint["model_id"],
                result.best_epoch,
                result.best_val_loss,
                m.get("val_pos_rmse_m", float("nan")),
                m.get("val_yaw_rmse_deg", float("nan")),
                result.paths["best"],
            )
        )
    return 0
