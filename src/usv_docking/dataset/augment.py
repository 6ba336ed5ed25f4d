"""Photometric dataset augmentation with imgaug: the paper's six families, seeded, labels carried over.

Families (strengths in ``config/augment.yaml``; see there for units):

=========================  =====================================================
``gaussian_noise``         ``iaa.AdditiveGaussianNoise`` (sensor noise)
``pixel_dropout``          ``iaa.Dropout`` (dead pixels)
``motion_blur``            ``iaa.MotionBlur`` (a fast-moving boat)
``saturation_brightness``  ``iaa.Multiply`` then ``iaa.GammaContrast``
``fog``                    ``iaa.Fog`` blended with ``iaa.BlendAlpha``
``rain``                   ``iaa.Rain``
=========================  =====================================================

Choices:

* The T265 fisheye is mono8 and has no colour saturation. On a grey image a
  saturation change of water and dock appears as a change of contrast between
  them, so "saturation" is a gamma-contrast change here, paired with a
  brightness gain.
* No geometric augmentation (flip, crop, rotation, shift, scale): the label
  ``dT`` is carried over unchanged, and moving pixels would move the dock in
  the image without moving the label.
* Every output image has its own seed, derived from (``--seed``, source scene,
  source index, family, copy) with BLAKE2b, so the output bytes do not depend
  on the number of worker processes or on their scheduling.

Output: for every source scene and enabled family a new scene folder
``<out>/<scene>__<family>/`` in the same format (see :mod:`.store`), with three
extra columns: ``augmentation`` (the family), ``source_scene`` and
``source_index`` (the original row, used to keep augmented copies of a
validation image out of the training split).
"""

from __future__ import annotations

import argparse
import collections
import copy
import hashlib
import multiprocessing
import os
import sys
import time
import warnings
from typing import Any, Callable, Deque, Dict, Iterator, List, NamedTuple, Optional, Sequence, Tuple

import numpy as np
import yaml

# cv2 and imgaug are imported where used, so that --help and config checks work without them.
from usv_docking.dataset.store import (
    DatasetError,
    DatasetIssue,
    SceneMeta,
    SceneWriter,
    encode_png,
    load_dataset,
    write_file_atomic,
)

__all__ = [
    "AugmentError",
    "FAMILIES",
    "DEFAULT_CONFIG",
    "EXTRA_COLUMNS",
    "AugmentConfig",
    "load_config",
    "build_augmenter",
    "image_seed",
    "augment_image",
    "AugmentReport",
    "augment_dataset",
    "make_preview",
    "write_preview",
    "main",
]


class AugmentError(Exception):
    """A bad augmentation configuration or an output that cannot be written."""


#: The paper's six families, in the order of its figure.
FAMILIES = ("gaussian_noise", "pixel_dropout", "motion_blur", "saturation_brightness", "fog", "rain")

#: Extra label-table columns of an augmented scene.
EXTRA_COLUMNS = ("augmentation", "source_scene", "source_index")

#: The built-in defaults; ``config/augment.yaml`` carries the same values, commented.
DEFAULT_CONFIG: Dict[str, Any] = {
    "copies": 1,
    "png_level": 6,
    "families": {
        "gaussian_noise": {"enabled": True, "scale": [5.0, 20.0]},
        "pixel_dropout": {"enabled": True, "p": [0.01, 0.05]},
        "motion_blur": {"enabled": True, "k": [3, 11], "angle": [0, 360]},
        "saturation_brightness": {"enabled": True, "brightness": [0.6, 1.4], "gamma": [0.6, 1.6]},
        "fog": {"enabled": True, "alpha": [0.5, 1.0]},
        "rain": {"enabled": True, "nb_iterations": [1, 3], "drop_size": [0.01, 0.02], "speed": [0.04, 0.20]},
    },
}

# Allowed [lo, hi] bounds of every parameter: a typo (scale 200) fails loudly instead of whiting out the data.
_BOUNDS: Dict[str, Dict[str, Tuple[float, float, bool]]] = {
    "gaussian_noise": {"scale": (0.0, 255.0, False)},
    "pixel_dropout": {"p": (0.0, 1.0, False)},
    "motion_blur": {"k": (3, 101, True), "angle": (-360.0, 720.0, False)},
    "saturation_brightness": {"brightness": (0.0, 10.0, False), "gamma": (0.01, 10.0, False)},
    "fog": {"alpha": (0.0, 1.0, False)},
    "rain": {"nb_iterations": (1, 20, True), "drop_size": (0.0, 1.0, False), "speed": (0.0, 1.0, False)},
}


class AugmentConfig(NamedTuple):
    """A validated augmentation configuration."""

    copies: int
    png_level: int
    #: family -> parameter name -> (lo, hi); enabled families only, in :data:`FAMILIES` order.
    families: Dict[str, Dict[str, Tuple[float, float]]]

    def to_dict(self) -> Dict[str, Any]:
        """Plain mapping (for meta.yaml)."""
        return {
            "copies": self.copies,
            "png_level": self.png_level,
            "families": {f: {k: [v[0], v[1]] for k, v in p.items()} for f, p in self.families.items()},
        }


def _validate(raw: Dict[str, Any]) -> AugmentConfig:
    unknown = sorted(set(raw) - {"copies", "png_level", "families"})
    if unknown:
        raise AugmentError("unknown augmentation key(s): %s" % ", ".join(unknown))
    copies = raw.get("copies", 1)
    if not isinstance(copies, int) or isinstance(copies, bool) or copies < 1:
        raise AugmentError("copies must be an integer >= 1, got %r" % (copies,))
    level = raw.get("png_level", 6)
    if not isinstance(level, int) or isinstance(level, bool) or not 0 <= level <= 9:
        raise AugmentError("png_level must be an integer 0-9, got %r" % (level,))
    fams = raw.get("families") or {}
    if not isinstance(fams, dict):
        raise AugmentError("families must be a mapping")
    bad = sorted(set(fams) - set(FAMILIES))
    if bad:
        raise AugmentError("unknown augmentation famil(y/ies): %s (known: %s)" % (", ".join(bad), ", ".join(FAMILIES)))
    out: Dict[str, Dict[str, Tuple[float, float]]] = {}
    for fam in FAMILIES:
        params = dict(DEFAULT_CONFIG["families"][fam])
        params.update(fams.get(fam) or {})
        enabled = params.pop("enabled", True)
        if not isinstance(enabled, bool):
            raise AugmentError("%s.enabled must be true or false" % fam)
        extra = sorted(set(params) - set(_BOUNDS[fam]))
        if extra:
            raise AugmentError(
                "%s: unknown parameter(s) %s (known: %s)" % (fam, ", ".join(extra), ", ".join(_BOUNDS[fam]))
            )
        ranges: Dict[str, Tuple[float, float]] = {}
        for name, (lo_ok, hi_ok, integer) in _BOUNDS[fam].items():
            v = params[name]
            if not isinstance(v, (list, tuple)) or len(v) != 2:
                raise AugmentError("%s.%s must be a [lo, hi] pair, got %r" % (fam, name, v))
            try:
                lo, hi = float(v[0]), float(v[1])
            except (TypeError, ValueError) as e:
                raise AugmentError("%s.%s must hold numbers, got %r" % (fam, name, v)) from e
            if not (lo_ok <= lo <= hi <= hi_ok):
                raise AugmentError("%s.%s = %r: need %g <= lo <= hi <= %g" % (fam, name, v, lo_ok, hi_ok))
            if integer:
                if lo != int(lo) or hi != int(hi):
                    raise AugmentError("%s.%s must be integers, got %r" % (fam, name, v))
                ranges[name] = (int(lo), int(hi))
            else:
                ranges[name] = (lo, hi)
        if enabled:
            out[fam] = ranges
    if not out:
        raise AugmentError("no augmentation family is enabled")
    return AugmentConfig(copies, level, out)


def load_config(path: Optional[str] = None, overrides: Optional[Dict[str, Any]] = None) -> AugmentConfig:
    """Read and validate an augmentation YAML (None: the built-in defaults), then apply ``overrides``."""
    raw: Dict[str, Any] = copy.deepcopy(DEFAULT_CONFIG)
    if path is not None:
        try:
            with open(path, encoding="utf-8") as f:
                loaded = yaml.safe_load(f) or {}
        except (OSError, yaml.YAMLError) as e:
            raise AugmentError("%s: cannot read augmentation config: %s" % (path, e)) from e
        if not isinstance(loaded, dict):
            raise AugmentError("%s: must hold a mapping" % path)
        fams = loaded.pop("families", None) or {}
        raw.update(loaded)
        if not isinstance(fams, dict):
            raise AugmentError("%s: families must be a mapping" % path)
        raw["families"] = _merge_families(raw["families"], fams)
    if overrides:
        raw.update(overrides)
    return _validate(raw)


def _merge_families(base: Dict[str, Any], new: Dict[str, Any]) -> Dict[str, Any]:
    out = {f: dict(p) for f, p in base.items()}
    for f, p in new.items():
        out.setdefault(f, {}).update(p or {})
    return out


def build_augmenter(family: str, params: Dict[str, Tuple[float, float]]) -> Any:
    """The imgaug augmenter of one family (unseeded; see :func:`augment_image`)."""
    import imgaug.augmenters as iaa

    p = {k: tuple(v) for k, v in params.items()}
    if family == "gaussian_noise":
        return iaa.AdditiveGaussianNoise(loc=0, scale=p["scale"])
    if family == "pixel_dropout":
        return iaa.Dropout(p=p["p"])
    if family == "motion_blur":
        return iaa.MotionBlur(k=(int(p["k"][0]), int(p["k"][1])), angle=p["angle"])
    if family == "saturation_brightness":
        return iaa.Sequential([iaa.Multiply(mul=p["brightness"]), iaa.GammaContrast(gamma=p["gamma"])])
    if family == "fog":
        return iaa.BlendAlpha(factor=p["alpha"], foreground=iaa.Fog())
    if family == "rain":
        nb = (int(p["nb_iterations"][0]), int(p["nb_iterations"][1]))
        return iaa.Rain(nb_iterations=nb, drop_size=p["drop_size"], speed=p["speed"])
    raise AugmentError("unknown augmentation family %r" % family)


def image_seed(seed: int, scene: str, index: int, family: str, copy_no: int = 0) -> int:
    """The seed of one output image: a 63-bit BLAKE2b digest of everything that names it."""
    key = ("%d|%s|%d|%s|%d" % (int(seed), scene, int(index), family, int(copy_no))).encode("utf-8")
    return int.from_bytes(hashlib.blake2b(key, digest_size=8).digest(), "big") >> 1


def augment_image(image: np.ndarray, augmenter: Any, seed: int) -> np.ndarray:
    """Apply ``augmenter`` to a 2-D uint8 image with its RNGs re-seeded to ``seed``: same seed, same bytes."""
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise AugmentError("expected a 2-D uint8 image, got %s %s" % (img.dtype, img.shape))
    with warnings.catch_warnings():
        # imgaug 0.4 uses np.bool / np.complex, deprecated (not removed) in the numpy < 1.24 we pin.
        warnings.simplefilter("ignore", DeprecationWarning)
        augmenter.seed_(seed)
        out = augmenter(image=img)
    if out.ndim == 3:  # some augmenters return (H, W, 1)
        out = out[:, :, 0]
    return np.ascontiguousarray(out, dtype=np.uint8)


# ----------------------------------------------------------------------------
# Worker processes.

_WORKER: Dict[str, Any] = {}


def _init_worker(families: Dict[str, Dict[str, Tuple[float, float]]], png_level: int) -> None:
    # Built once per process: imgaug augmenters are cheap to run, not to build.
    _WORKER["augmenters"] = {f: build_augmenter(f, p) for f, p in families.items()}
    _WORKER["png_level"] = png_level


class _Task(NamedTuple):
    path: str
    family: str
    seed: int


def _run_task(task: _Task) -> bytes:
    import cv2

    img = cv2.imread(task.path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise AugmentError("%s: cannot read image" % task.path)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    out = augment_image(img, _WORKER["augmenters"][task.family], task.seed)
    return encode_png(out, _WORKER["png_level"])


def estimate_seconds(sample_image: str, config: AugmentConfig, total: int, workers: int) -> float:
    """About how long ``total`` images take: each family timed once on ``sample_image``, spread over the workers."""
    _init_worker(config.families, config.png_level)
    t0 = time.monotonic()
    fams = list(config.families)
    for i, fam in enumerate(fams):
        _run_task(_Task(sample_image, fam, i))
    per_image = (time.monotonic() - t0) / max(1, len(fams))
    usable = max(1, min(int(workers), os.cpu_count() or 1))
    return per_image * total / usable


class LineProgress:
    """Progress as a plain line every ``interval`` seconds (for logs: no carriage returns)."""

    def __init__(self, out: Any, interval: float = 30.0, clock: Callable[[], float] = time.monotonic):
        self.out, self.interval, self.clock = out, float(interval), clock
        self.t0 = self.last = clock()

    def __call__(self, done: int, total: int) -> None:
        now = self.clock()
        if now - self.last < self.interval and done < total:
            return
        self.last = now
        rate = done / max(1e-9, now - self.t0)
        left = (total - done) / rate if rate > 0 else float("inf")
        print("augment: %d of %d images (%.0f %%), %.1f images/s, about %s left"
              % (done, total, 100.0 * done / max(1, total), rate, format_duration(left)), file=self.out, flush=True)


def format_duration(seconds: float) -> str:
    """``45 s``, ``7 min``, ``2.5 h``."""
    if not seconds < float("inf"):
        return "unknown"
    if seconds < 90:
        return "%.0f s" % seconds
    if seconds < 5400:
        return "%.0f min" % (seconds / 60.0)
    return "%.1f h" % (seconds / 3600.0)


def _bounded_imap(pool: Any, tasks: Iterator[_Task], window: int) -> Iterator[bytes]:
    # Pool.imap would queue every task at once and buffer results without bound
    # (a 2 K-image dataset is GBs of PNGs); keep at most `window` in flight, in order.
    pending: Deque[Any] = collections.deque()
    for task in tasks:
        pending.append(pool.apply_async(_run_task, (task,)))
        if len(pending) >= window:
            yield pending.popleft().get()
    while pending:
        yield pending.popleft().get()


class AugmentReport(NamedTuple):
    """What :func:`augment_dataset` wrote."""

    scenes: List[str]  #: output scene folders
    images: int  #: augmented images written
    per_family: Dict[str, int]
    seconds: float
    issues: List[DatasetIssue]  #: bad source rows that were skipped

    @property
    def images_per_second(self) -> float:
        """Throughput [images/s]."""
        return self.images / self.seconds if self.seconds > 0 else 0.0


def augment_dataset(
    inputs: Sequence[str],
    out_root: str,
    config: Optional[AugmentConfig] = None,
    seed: int = 0,
    workers: int = 1,
    progress: bool = False,
    on_plan: Optional[Callable[[int, float], None]] = None,
    on_progress: Optional[Callable[[int, int], None]] = None,
) -> AugmentReport:
    """Write an augmented copy of every valid row of the scenes under ``inputs`` into ``out_root``.

    ``progress``: a tqdm bar (for a terminal). ``on_plan(total, seconds)``: called once before
    anything is written, with the number of images it will write and an estimate of how long
    that takes (:func:`estimate_seconds`). ``on_progress(done, total)``: after every image.
    Raises :class:`AugmentError` if an output scene folder already exists
    (never appends to or overwrites a dataset).
    """
    config = config if config is not None else load_config()
    loaded = load_dataset(list(inputs), check_images=True)
    # Plan everything first: output names, then check none exists before writing anything.
    plan: List[Tuple[Any, str, str]] = []
    for scene in loaded.scenes:
        if scene.meta is None:
            loaded.issues.append(DatasetIssue(scene.path, 0, "meta", "skipped: meta.yaml unreadable"))
            continue
        if not scene.records:
            continue
        for fam in config.families:
            plan.append((scene, fam, os.path.join(out_root, "%s__%s" % (scene.name, fam))))
    names = [p[2] for p in plan]
    if len(set(names)) != len(names):
        raise AugmentError("two input scenes share a name; augment them into different output folders")
    for p in names:
        if os.path.exists(p):
            raise AugmentError("%s already exists; choose an empty output folder" % p)
    os.makedirs(out_root, exist_ok=True)

    def tasks() -> Iterator[_Task]:
        for scene, fam, _ in plan:
            for rec in scene.records:
                for c in range(config.copies):
                    yield _Task(scene.image_path(rec), fam, image_seed(seed, scene.name, rec.index, fam, c))

    total = sum(len(s.records) for s, _, _ in plan) * config.copies
    if on_plan is not None:
        first = next((s.image_path(s.records[0]) for s, _, _ in plan), None)
        on_plan(total, estimate_seconds(first, config, total, workers) if first else 0.0)
    t0 = time.monotonic()
    per_family = {f: 0 for f in config.families}
    written: List[str] = []
    pool = None
    if workers > 1:
        pool = multiprocessing.Pool(workers, initializer=_init_worker, initargs=(config.families, config.png_level))
        results: Iterator[bytes] = _bounded_imap(pool, tasks(), window=4 * workers)
    else:
        _init_worker(config.families, config.png_level)
        results = (_run_task(t) for t in tasks())
    bar = None
    if progress:
        try:
            from tqdm import tqdm
        except ImportError:  # progress bars are optional
            pass
        else:
            bar = tqdm(total=total, unit="img", desc="augment")
    try:
        for scene, fam, out_dir in plan:
            src_meta = scene.meta
            assert src_meta is not None
            meta = SceneMeta.from_dict(src_meta.to_dict())
            meta.scene, meta.created, meta.counts, meta.closed, meta.repairs = "", "", {}, False, []
            meta.extra = dict(meta.extra)
            meta.extra["augmentation"] = {
                "family": fam,
                "params": config.to_dict()["families"][fam],
                "copies": config.copies,
                "seed": int(seed),
                "source_scene": os.path.abspath(scene.path),
            }
            # Offline and re-runnable: skip the per-image fsync (the table is still fsync'd on close).
            with SceneWriter(out_dir, meta, extra_columns=EXTRA_COLUMNS, fsync_images=False, flush_interval=5.0) as w:
                for rec in scene.records:
                    prior = rec.extras.get("augmentation", "")
                    name = "%s+%s" % (prior, fam) if prior else fam
                    src_scene = rec.extras.get("source_scene") or scene.name
                    src_index = rec.extras.get("source_index") or str(rec.index)
                    for _ in range(config.copies):
                        png = next(results)
                        w.append_encoded(png, rec.to_pair(), extras=(name, src_scene, src_index))
                        per_family[fam] += 1
                        if bar is not None:
                            bar.update(1)
                        if on_progress is not None:
                            on_progress(sum(per_family.values()), total)
            written.append(out_dir)
    finally:
        if bar is not None:
            bar.close()
        if pool is not None:
            pool.terminate()
            pool.join()
    return AugmentReport(written, sum(per_family.values()), per_family, time.monotonic() - t0, list(loaded.issues))


# ----------------------------------------------------------------------------
# Preview grid (the paper's augmentation figure).


def _tile(image: np.ndarray, title: str, width: int) -> np.ndarray:
    import cv2

    h, w = image.shape[:2]
    height = max(1, int(round(h * width / float(w))))
    img = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
    bar_h = 28
    bar = np.zeros((bar_h, width), dtype=np.uint8)
    cv2.putText(bar, title, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, 255, 1, cv2.LINE_AA)
    return np.vstack([bar, img])


def make_preview(
    image: np.ndarray, config: Optional[AugmentConfig] = None, seed: int = 0, tile_width: int = 424, columns: int = 4
) -> np.ndarray:
    """A labelled grid: the original and one sample of every enabled family (2-D uint8)."""
    config = config if config is not None else load_config()
    img = np.asarray(image)
    tiles = [_tile(img, "original", tile_width)]
    for fam in config.families:
        aug = augment_image(img, build_augmenter(fam, config.families[fam]), image_seed(seed, "preview", 0, fam))
        tiles.append(_tile(aug, fam.replace("_", " "), tile_width))
    rows = []
    blank = np.zeros_like(tiles[0])
    for r in range(0, len(tiles), columns):
        row = tiles[r : r + columns]
        row += [blank] * (columns - len(row))
        rows.append(np.hstack(row))
    return np.vstack(rows)


def write_preview(path: str, image: np.ndarray, config: Optional[AugmentConfig] = None, seed: int = 0) -> str:
    """Write :func:`make_preview` as a PNG; returns ``path``."""
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    write_file_atomic(path, encode_png(make_preview(image, config, seed), level=6), fsync=False)
    return path


# ----------------------------------------------------------------------------
# CLI


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``dataset_augment``: write an augmented copy of a dataset (see the module docstring)."""
    parser = argparse.ArgumentParser(
        prog="dataset_augment",
        description="Augment docking datasets with the paper's six imgaug families; labels are carried over unchanged.",
    )
    parser.add_argument("inputs", nargs="+", help="input dataset or scene folder(s)")
    parser.add_argument("output", help="output dataset folder (one new scene folder per input scene and family)")
    parser.add_argument(
        "--config", help="augmentation YAML (default: built-in values, the same as config/augment.yaml)"
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="random seed; the same seed gives identical images (default 0)"
    )
    parser.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 1) - 1), help="worker processes")
    parser.add_argument("--families", help="comma-separated subset of families: " + ",".join(FAMILIES))
    parser.add_argument("--copies", type=int, help="augmented copies per family and image (overrides the config)")
    parser.add_argument("--preview", metavar="PNG", help="also write a preview grid of the first input image")
    parser.add_argument("--preview-only", action="store_true", help="write only the preview, no dataset")
    parser.add_argument("--progress", choices=("auto", "bar", "lines", "none"), default="auto",
                        help="a bar (terminal), a line every 30 s (logs), or none; auto: bar on a terminal [auto]")
    args = parser.parse_args(argv)

    try:
        overrides: Dict[str, Any] = {}
        if args.copies is not None:
            overrides["copies"] = args.copies
        config = load_config(args.config, overrides)
        if args.families:
            wanted = [f.strip() for f in args.families.split(",") if f.strip()]
            bad = [f for f in wanted if f not in FAMILIES]
            if bad:
                raise AugmentError("unknown famil(y/ies): %s" % ", ".join(bad))
            config = config._replace(families={f: p for f, p in config.families.items() if f in wanted})
            if not config.families:
                raise AugmentError("none of --families is enabled in the config")
        if args.workers < 1:
            raise AugmentError("--workers must be >= 1")
        if args.preview:
            loaded = load_dataset(args.inputs)
            first = next(loaded.records(), None)
            if first is None:
                raise AugmentError("no valid row to preview")
            scene, rec = first
            import cv2

            img = cv2.imread(scene.image_path(rec), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise AugmentError("cannot read %s" % scene.image_path(rec))
            write_preview(args.preview, img, config, args.seed)
            print("preview: %s" % args.preview)
        if args.preview_only:
            return 0
        mode = args.progress
        if mode == "auto":
            mode = "bar" if sys.stderr.isatty() else "lines"

        def plan(total, seconds):
            print("augment: %d images to write into %s (%d families x %d copies), about %s with %d worker(s)"
                  % (total, args.output, len(config.families), config.copies, format_duration(seconds), args.workers),
                  flush=True)

        report = augment_dataset(args.inputs, args.output, config, seed=args.seed, workers=args.workers,
                                 progress=mode == "bar", on_plan=plan,
                                 on_progress=LineProgress(sys.stderr) if mode == "lines" else None)
    except (AugmentError, DatasetError) as e:
        print("error: %s" % e, file=sys.stderr)
        return 2
    for issue in report.issues:
        print("skipped: %s" % issue, file=sys.stderr)
    print(
        "wrote %d images into %d scenes under %s in %.1f s (%.1f images/s); per family: %s"
        % (
            report.images,
            len(report.scenes),
            args.output,
            report.seconds,
            report.images_per_second,
            ", ".join("%s %d" % kv for kv in report.per_family.items()),
        )
    )
    return 0
