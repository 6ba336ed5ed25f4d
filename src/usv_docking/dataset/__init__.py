"""Auto-labeled docking datasets: label maths and filters, the on-disk format, and offline tools.

Light modules only are imported here (numpy, PyYAML and OpenCV's PNG codec;
no rospy or torch), so the data_logger node can ``from usv_docking.dataset import ...``:

* :mod:`~usv_docking.dataset.labels`: ``dT = (W_T_B)^-1 * W_T_D`` and the pair filters (:class:`PairLabeler`);
* :mod:`~usv_docking.dataset.store`: scene folders on disk (:class:`SceneWriter`, :func:`load_dataset`),
  gathered from :mod:`~usv_docking.dataset.schema`, :mod:`~usv_docking.dataset.png`,
  :mod:`~usv_docking.dataset.durable`, :mod:`~usv_docking.dataset.reader` and
  :mod:`~usv_docking.dataset.writer`; ``dataset_check`` is :mod:`~usv_docking.dataset.check`;
* :mod:`~usv_docking.dataset.stats`: counts and distance / speed distributions.

Heavier modules are imported explicitly: :mod:`~usv_docking.dataset.torch_dataset`
(torch, cv2) and :mod:`~usv_docking.dataset.augment` (imgaug, cv2).
"""

from __future__ import annotations

from usv_docking.dataset.labels import (
    REASONS,
    FilterCounters,
    LabelerConfig,
    LabelError,
    LabelResult,
    MotionGate,
    OdometrySample,
    PairLabel,
    PairLabeler,
    dock_pose_from_odometry,
    label_pair,
    stamp_to_ns,
)
from usv_docking.dataset.store import (
    COLUMNS,
    DatasetError,
    DatasetIssue,
    LabelRecord,
    LoadedDataset,
    RepairReport,
    Scene,
    SceneMeta,
    SceneWriter,
    find_scenes,
    load_dataset,
    load_scene,
    next_scene_dir,
    repair_scene,
)

__all__ = [
    "REASONS",
    "FilterCounters",
    "LabelerConfig",
    "LabelError",
    "LabelResult",
    "MotionGate",
    "OdometrySample",
    "PairLabel",
    "PairLabeler",
    "dock_pose_from_odometry",
    "label_pair",
    "stamp_to_ns",
    "COLUMNS",
    "DatasetError",
    "DatasetIssue",
    "LabelRecord",
    "LoadedDataset",
    "RepairReport",
    "Scene",
    "SceneMeta",
    "SceneWriter",
    "find_scenes",
    "load_dataset",
    "load_scene",
    "next_scene_dir",
    "repair_scene",
]
