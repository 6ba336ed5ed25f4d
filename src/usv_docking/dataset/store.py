"""The dataset on disk: one import for the scene format, its reader and its writer.

The code lives in modules with one job each; this module gathers their public
names so that ``from usv_docking.dataset.store import SceneWriter, load_dataset``
works:

* :mod:`~usv_docking.dataset.schema`: file names, the ``labels.csv`` columns
  and rows, ``meta.yaml``'s content (:class:`SceneMeta`, :class:`LabelRecord`,
  :class:`DatasetError`, :class:`DatasetIssue`); the layout is described there;
* :mod:`~usv_docking.dataset.png`: the images' lossless 8-bit grey PNG
  (OpenCV's codec) and the header check of a file;
* :mod:`~usv_docking.dataset.durable`: atomic writes, directory fsyncs, the
  scene lock;
* :mod:`~usv_docking.dataset.reader`: the validating reader
  (:func:`load_scene`, :func:`load_dataset`);
* :mod:`~usv_docking.dataset.writer`: the durable :class:`SceneWriter` and the
  repair it runs on re-opening a scene (:func:`repair_scene`);
* :mod:`~usv_docking.dataset.check`: the ``dataset_check`` command (:func:`main`).
"""

from __future__ import annotations

from usv_docking.dataset.check import main
from usv_docking.dataset.durable import write_file_atomic
from usv_docking.dataset.png import DEFAULT_PNG_LEVEL, check_png_file, decode_png, encode_png, read_png, verify_png_file
from usv_docking.dataset.reader import LABEL_TOLERANCE, LoadedDataset, Scene, find_scenes, load_dataset, load_scene
from usv_docking.dataset.schema import (
    COLUMNS,
    FORMAT,
    IMAGES_DIR,
    LABELS_FILE,
    LOCK_FILE,
    MAX_META_BYTES,
    MAX_META_DEPTH,
    META_FILE,
    QUARANTINE_DIR,
    DatasetError,
    DatasetIssue,
    LabelRecord,
    SceneMeta,
    image_name,
)
from usv_docking.dataset.writer import RepairReport, SceneWriter, next_scene_dir, repair_scene

__all__ = [
    "FORMAT",
    "COLUMNS",
    "LABELS_FILE",
    "META_FILE",
    "IMAGES_DIR",
    "QUARANTINE_DIR",
    "LOCK_FILE",
    "MAX_META_BYTES",
    "MAX_META_DEPTH",
    "LABEL_TOLERANCE",
    "DEFAULT_PNG_LEVEL",
    "DatasetError",
    "DatasetIssue",
    "encode_png",
    "decode_png",
    "read_png",
    "check_png_file",
    "verify_png_file",
    "write_file_atomic",
    "image_name",
    "SceneMeta",
    "LabelRecord",
    "Scene",
    "LoadedDataset",
    "RepairReport",
    "SceneWriter",
    "find_scenes",
    "load_scene",
    "load_dataset",
    "repair_scene",
    "next_scene_dir",
    "main",
]
