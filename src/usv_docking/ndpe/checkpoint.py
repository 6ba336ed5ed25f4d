"""Self-describing NDPE checkpoints: everything needed to use a model travels with its weights.

A checkpoint is a ``torch.save``'d dict of plain types and tensors (so it
loads with ``torch.load(..., weights_only=True)``, which never runs pickled
code from a file someone handed you)::

    format            "usv_docking.ndpe/1"
    model_id          "ndpe-<arch>-<sha256 of the weights, 12 hex>"
    created           UTC ISO time
    software_version  usv_docking.__version__;  torch_version
    arch              {"name": "vgg19", "kwargs": {...}}          -> model.build_model(name, **kwargs)
    model_state       state_dict (CPU tensors)
    labels            {"columns": [label_x, label_y, label_yaw], "mean": [3], "std": [3]}  (m, m, rad)
    preprocess        PreprocessParams.to_dict()                 (size, crop, mean, std, interpolation)
    uncertainty       {"method": "mc_dropout", "samples": 16, "cov_scale": s, "min_var": [3]}
    train_config      the training configuration (CLI arguments, world size, device, ...)
    dataset           {"fingerprint": sha256, "sources": [...], "n_records", "n_train", "n_val"}
    metrics           {"best_epoch", "val_loss", "val_pos_rmse_m", "val_yaw_rmse_deg", ...}
    resume            (last.pt only) {"epoch", "optimizer_state", "best_val_loss", "best_epoch",
                      "history", "rng"}

:func:`save_checkpoint` writes atomically (temp file in the same folder,
fsync, ``os.replace``), so a reader never sees half a file. :func:`load_checkpoint`
validates everything and raises :class:`~usv_docking.ndpe.preprocess.NdpeError`
with one clear message for a missing, corrupt or mismatched file.
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import math
import os
import tempfile
from typing import Any, Dict, List, Mapping, Optional, Tuple

import numpy as np
import torch

import usv_docking
from usv_docking.ndpe.model import MODELS, NDPENet, build_model
from usv_docking.ndpe.preprocess import NdpeError, PreprocessError, PreprocessParams
from usv_docking.ndpe.uncertainty import DEFAULT_MIN_VAR

__all__ = [
    "FORMAT",
    "LABEL_COLUMNS",
    "LabelStats",
    "make_checkpoint",
    "save_checkpoint",
    "load_checkpoint",
    "read_checkpoint_file",
    "model_from_checkpoint",
    "state_dict_sha256",
    "plain",
    "validate_checkpoint",
    "describe",
]

FORMAT = "usv_docking.ndpe/1"
#: The regression targets, in order: the dock in base_link, x [m], y [m], yaw [rad].
LABEL_COLUMNS = ("label_x", "label_y", "label_yaw")
_REQUIRED = ("format", "model_id", "arch", "model_state", "labels", "preprocess")


@dataclasses.dataclass(frozen=True)
class LabelStats:
    """Per-column label normalisation ``(v - mean) / std``, fitted on the training split.

    :param mean: per column, label units (m, m, rad).
    :param std: per column, label units, > 0.
    """

    mean: Tuple[float, ...]
    std: Tuple[float, ...]
    columns: Tuple[str, ...] = LABEL_COLUMNS

    def __post_init__(self) -> None:
        if not (len(self.mean) == len(self.std) == len(self.columns)):
            raise NdpeError("label statistics need one mean and std per column %s" % (self.columns,))
        if not all(math.isfinite(v) for v in self.mean) or not all(math.isfinite(v) and v > 0 for v in self.std):
            raise NdpeError("label statistics must be finite with std > 0: mean %s std %s" % (self.mean, self.std))

    @classmethod
    def fit(cls, labels: np.ndarray, min_std: float = 1e-6) -> "LabelStats":
        """Mean and population std of (N, 3) labels; a constant column gets ``min_std``."""
        a = np.asarray(labels, dtype=np.float64)
        if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] != len(LABEL_COLUMNS):
            raise NdpeError("cannot fit label statistics on an array of shape %s" % (a.shape,))
        return cls(tuple(float(v) for v in a.mean(0)), tuple(float(max(v, min_std)) for v in a.std(0)))

    def normalize(self, labels: np.ndarray) -> np.ndarray:
        """Label units -> normalised (float32)."""
        return ((np.asarray(labels, dtype=np.float64) - np.asarray(self.mean)) / np.asarray(self.std)).astype(
            np.float32
        )

    def denormalize(self, values: np.ndarray) -> np.ndarray:
        """Normalised -> label units (float64; yaw not wrapped)."""
        return np.asarray(values, dtype=np.float64) * np.asarray(self.std) + np.asarray(self.mean)

    def to_dict(self) -> Dict[str, Any]:
        """Plain mapping for the checkpoint / JSON."""
        return {"columns": list(self.columns), "mean": list(self.mean), "std": list(self.std)}

    @classmethod
    def from_dict(cls, d: Any) -> "LabelStats":
        """Inverse of :meth:`to_dict`; raises :class:`NdpeError` on anything else."""
        try:
            return cls(
                tuple(float(v) for v in d["mean"]),
                tuple(float(v) for v in d["std"]),
                tuple(str(c) for c in d["columns"]),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise NdpeError("bad label statistics %r: %s" % (d, e)) from e


def plain(obj: Any) -> Any:
    """``obj`` with tuples -> lists and numpy scalars / arrays -> Python numbers / lists (for JSON and weights_only)."""
    if isinstance(obj, Mapping):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def state_dict_sha256(state: Mapping[str, torch.Tensor]) -> str:
    """sha256 over the names, dtypes, shapes and bytes of a state_dict (the model's identity)."""
    h = hashlib.sha256()
    for k in sorted(state):
        t = state[k].detach().cpu().contiguous()
        h.update(k.encode("utf-8"))
        h.update(("%s%s" % (t.dtype, tuple(t.shape))).encode("ascii"))
        # view as bytes: numpy has no bfloat16, and this avoids a float copy
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def make_checkpoint(
    model: NDPENet,
    arch: str,
    arch_kwargs: Mapping[str, Any],
    labels: LabelStats,
    preprocess: PreprocessParams,
    train_config: Optional[Mapping[str, Any]] = None,
    dataset: Optional[Mapping[str, Any]] = None,
    metrics: Optional[Mapping[str, Any]] = None,
    uncertainty: Optional[Mapping[str, Any]] = None,
    resume: Optional[Mapping[str, Any]] = None,
) -> Dict[str, Any]:
    """Assemble a checkpoint dict (weights copied to CPU) for :func:`save_checkpoint`.

    ``model`` may be wrapped in DistributedDataParallel (its ``module`` is used).
    """
    net = getattr(model, "module", model)
    state = {k: v.detach().to("cpu", copy=True) for k, v in net.state_dict().items()}
    unc = {"method": "mc_dropout", "samples": 16, "cov_scale": 1.0, "min_var": list(DEFAULT_MIN_VAR)}
    unc.update(dict(uncertainty or {}))
    ckpt: Dict[str, Any] = {
        "format": FORMAT,
        "model_id": "ndpe-%s-%s" % (arch, state_dict_sha256(state)[:12]),
        "created": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "software_version": usv_docking.__version__,
        "torch_version": str(torch.__version__),  # TorchVersion is not weights_only-loadable
        "arch": {"name": str(arch), "kwargs": plain(dict(arch_kwargs))},
        "model_state": state,
        "labels": labels.to_dict(),
        "preprocess": preprocess.to_dict(),
        "uncertainty": plain(unc),
        "train_config": plain(dict(train_config or {})),
        "dataset": plain(dict(dataset or {})),
        "metrics": plain(dict(metrics or {})),
    }
    if resume is not None:
        ckpt["resume"] = dict(resume)
    return ckpt


def save_checkpoint(ckpt: Mapping[str, Any], path: str) -> str:
    """Write ``ckpt`` to ``path`` atomically (temp file beside it, fsync, ``os.replace``); returns ``path``."""
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=d)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(dict(ckpt), f)
            f.flush()
            os.fsync(f.fileno())
        # mkstemp makes the file 0600; a model file is for everyone who may read the folder.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read_checkpoint_file(path: str, map_location: str = "cpu") -> Any:
    """The object in a torch file, loaded with ``weights_only=True`` (no pickled code runs).

    :raises NdpeError: missing, not a regular file, or not a readable (safe) torch file.
    """
    if not os.path.exists(path):
        raise NdpeError("NDPE checkpoint %s: no such file" % path)
    if not os.path.isfile(path):
        raise NdpeError("NDPE checkpoint %s: not a regular file" % path)
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch.load raises many types (RuntimeError, UnpicklingError, EOFError, ...) for a bad file
        raise NdpeError(
            "NDPE checkpoint %s: not a readable torch checkpoint (corrupt, truncated or unsafe?): %s"
            % (path, _reason(e))
        ) from e


def load_checkpoint(path: str, map_location: str = "cpu") -> Dict[str, Any]:
    """Read and validate a checkpoint written by :func:`save_checkpoint`.

    Checks: the file exists and is a torch file; the format; the required
    fields; a known architecture; label statistics for exactly
    :data:`LABEL_COLUMNS`; valid preprocessing parameters. The weights are
    checked against the architecture by :func:`model_from_checkpoint`.

    :raises NdpeError: with the path and what is wrong.
    """
    return validate_checkpoint(read_checkpoint_file(path, map_location), path)


def _reason(e: BaseException) -> str:
    # torch's messages run to many lines; keep the one that says what failed.
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    for ln in lines:
        if "error:" in ln.lower():
            return ln
    return lines[0] if lines else type(e).__name__


def validate_checkpoint(ckpt: Any, path: str = "<checkpoint>") -> Dict[str, Any]:
    """The checks of :func:`load_checkpoint` on an already loaded object; returns it."""
    if not isinstance(ckpt, dict):
        raise NdpeError(
            "NDPE checkpoint %s: holds a %s, not a checkpoint dict (a bare state_dict? use --pretrained)"
            % (path, type(ckpt).__name__)
        )
    if ckpt.get("format") != FORMAT:
        raise NdpeError("NDPE checkpoint %s: format %r, this software reads %r" % (path, ckpt.get("format"), FORMAT))
    missing = [k for k in _REQUIRED if k not in ckpt]
    if missing:
        raise NdpeError("NDPE checkpoint %s: lacks %s" % (path, ", ".join(missing)))
    arch = ckpt["arch"]
    if (
        not isinstance(arch, dict)
        or not isinstance(arch.get("name"), str)
        or not isinstance(arch.get("kwargs", {}), dict)
    ):
        raise NdpeError("NDPE checkpoint %s: bad architecture record %r" % (path, arch))
    if arch["name"] not in MODELS:
        raise NdpeError(
            "NDPE checkpoint %s: unknown architecture %r (this software knows %s)"
            % (path, arch["name"], ", ".join(sorted(MODELS)))
        )
    try:
        labels = LabelStats.from_dict(ckpt["labels"])
    except NdpeError as e:
        raise NdpeError("NDPE checkpoint %s: %s" % (path, e)) from e
    if tuple(labels.columns) != LABEL_COLUMNS:
        raise NdpeError(
            "NDPE checkpoint %s: predicts %s, the estimator needs %s"
            % (path, list(labels.columns), list(LABEL_COLUMNS))
        )
    try:
        PreprocessParams.from_dict(ckpt["preprocess"])
    except PreprocessError as e:
        raise NdpeError("NDPE checkpoint %s: %s" % (path, e)) from e
    if not isinstance(ckpt["model_state"], dict) or not ckpt["model_state"]:
        raise NdpeError("NDPE checkpoint %s: model_state is empty or not a state_dict" % path)
    return ckpt


def model_from_checkpoint(
    ckpt: Mapping[str, Any], path: str = "<checkpoint>"
) -> Tuple[NDPENet, LabelStats, PreprocessParams]:
    """Rebuild (model in eval mode on CPU, label statistics, preprocessing) from a validated checkpoint.

    :raises NdpeError: the weights do not fit the recorded architecture (missing,
        unexpected or wrongly shaped parameters).
    """
    arch = ckpt["arch"]
    model = build_model(arch["name"], **dict(arch.get("kwargs", {})))
    state = ckpt["model_state"]
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    wrong: List[str] = [
        "%s %s (model %s)" % (k, tuple(state[k].shape), tuple(own[k].shape))
        for k in sorted(set(own) & set(state))
        if not isinstance(state[k], torch.Tensor) or tuple(state[k].shape) != tuple(own[k].shape)
    ]
    if missing or unexpected or wrong:
        parts = []
        for what, keys in (("missing", missing), ("unexpected", unexpected), ("wrong shape", wrong)):
            if keys:
                parts.append(
                    "%s %s%s" % (what, ", ".join(keys[:5]), " (+%d more)" % (len(keys) - 5) if len(keys) > 5 else "")
                )
        raise NdpeError(
            "NDPE checkpoint %s: weights do not fit architecture %s: %s" % (path, arch["name"], "; ".join(parts))
        )
    model.load_state_dict(state)
    model.eval()
    return model, LabelStats.from_dict(ckpt["labels"]), PreprocessParams.from_dict(ckpt["preprocess"])


def describe(ckpt: Mapping[str, Any]) -> Dict[str, Any]:
    """A short JSON-able summary of a checkpoint (no weights): for model cards and logs."""
    return {
        "model_id": ckpt.get("model_id"),
        "arch": ckpt.get("arch"),
        "created": ckpt.get("created"),
        "software_version": ckpt.get("software_version"),
        "labels": ckpt.get("labels"),
        "preprocess": ckpt.get("preprocess"),
        "uncertainty": ckpt.get("uncertainty"),
        "dataset": ckpt.get("dataset"),
        "metrics": ckpt.get("metrics"),
    }
