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
with one clear message for a missing, corrupt or mismatched file. What it
checks, in order, before anything is built:

* the file: not empty; a zip archive (``torch.save``'s format) whose every
  member passes its CRC-32 (a flipped byte anywhere in the data is found here,
  the metadata's bytes included); then ``torch.load(weights_only=True)``;
* the metadata, each field with bounds: the architecture's kwargs
  (:func:`~usv_docking.ndpe.model.check_arch_kwargs`; one input channel, three
  outputs), label statistics (finite, ``|mean|`` and ``std`` within
  :data:`MAX_LABEL_VALUE`), preprocessing (a side at most
  :data:`MAX_INPUT_SIDE`, and at least what the backbone's pooling needs),
  ``uncertainty`` (``samples`` 0 or 2 .. :data:`MAX_MC_SAMPLES`, a finite
  ``cov_scale`` in (0, :data:`MAX_COV_SCALE`], three finite ``min_var`` >= 0),
  ``int8`` (format, head, a mapping of finite observer tensors);
* the weights: a mapping of names to dense tensors that fit the architecture
  as built on the ``meta`` device (no memory: names, shapes, dtypes, at most
  :data:`MAX_PARAMETERS`), all finite, and whose sha256 is the one
  ``model_id`` ends with (:func:`state_dict_sha256`).
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import math
import numbers
import os
import re
import tempfile
import zipfile
from typing import Any, Dict, List, Mapping, Optional, Tuple

import numpy as np
import torch

import usv_docking
from usv_docking.ndpe.model import MODELS, NDPENet, build_model, check_arch_kwargs, count_parameters
from usv_docking.ndpe.preprocess import NdpeError, PreprocessError, PreprocessParams
from usv_docking.ndpe.uncertainty import DEFAULT_MIN_VAR

__all__ = [
    "FORMAT",
    "HEADS",
    "INT8_FORMAT",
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
    "uncertainty_settings",
    "describe",
    "MAX_PARAMETERS",
    "MAX_INPUT_SIDE",
    "MAX_MC_SAMPLES",
    "MAX_COV_SCALE",
    "MAX_LABEL_VALUE",
]

FORMAT = "usv_docking.ndpe/1"
#: The int8 calibration ``ndpe_quantize`` stores under ``int8`` (:mod:`usv_docking.ndpe.quantize`):
#: its format, and what the head runs in under int8 (``head``; a calibration without it: fp32).
INT8_FORMAT = "usv_docking.ndpe.int8/1"
HEADS = ("int8", "fp32")
#: The regression targets, in order: the dock in base_link, x [m], y [m], yaw [rad].
LABEL_COLUMNS = ("label_x", "label_y", "label_yaw")
_REQUIRED = ("format", "model_id", "arch", "model_state", "labels", "preprocess")

#: Bounds on what a checkpoint may ask for (the paper's VGG-19 has 139 M parameters, a
#: 224 px input, 16 MC samples; the labels are metres and radians).
MAX_PARAMETERS = 500_000_000
#: The T265 frame is 848x800: a larger network input only upsamples it, and costs memory.
MAX_INPUT_SIDE = 1024
MAX_MC_SAMPLES = 256
MAX_COV_SCALE = 1e6
MAX_LABEL_VALUE = 1e4
#: Input side each backbone needs at least: VGG's five 2x2 max-pools leave nothing below 32 px.
_MIN_INPUT_SIDE = {"vgg19": 32, "vgg19_narrow": 32}
_MODEL_ID = re.compile(r"^ndpe-.*-([0-9a-f]{12})$")
_WEIGHT_DTYPES = (torch.float32, torch.float16, torch.bfloat16, torch.float64, torch.int64)
_ZIP_MAGIC = b"PK\x03\x04"
_LEGACY_MAGIC = b"\x80\x02"  # torch's pre-1.6 format: a protocol-2 pickle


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
            raise NdpeError("bad label statistics %.200r: %s" % (d, e)) from e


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

    The archive is checked first (module docstring), so a damaged file is refused with what is
    wrong with it, before torch reads it.

    :raises NdpeError: missing, not a regular file, empty, damaged, or not a readable (safe) torch file.
    """
    if not os.path.exists(path):
        raise NdpeError("NDPE checkpoint %s: no such file" % path)
    if not os.path.isfile(path):
        raise NdpeError("NDPE checkpoint %s: not a regular file" % path)
    why = _archive_damage(path)
    if why is not None:
        raise NdpeError("NDPE checkpoint %s: not a readable torch checkpoint: %s" % (path, why))
    try:
        obj = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch.load raises many types (RuntimeError, UnpicklingError, EOFError, ...) for a bad file
        raise NdpeError(
            "NDPE checkpoint %s: not a readable torch checkpoint (corrupt, truncated or unsafe?): %s"
            % (path, _reason(e))
        ) from e
    # Every checkpoint format here keeps its weights as a state_dict under model_state; code that
    # hashes or sorts it (both formats do) must not meet a key that is not text.
    state = obj.get("model_state") if isinstance(obj, dict) else None
    if isinstance(state, dict) and not all(isinstance(k, str) for k in state):
        raise NdpeError("NDPE checkpoint %s: model_state has non-text keys %.80r"
                        % (path, [k for k in state if not isinstance(k, str)][:3]))
    return obj


def _archive_damage(path: str) -> Optional[str]:
    """Why the file at ``path`` is not an intact torch archive, or None (a legacy-format file is left to torch)."""
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
    except OSError as e:
        return "cannot read: %s" % (e.strerror or e)
    if not magic:
        return "empty file (0 bytes)"
    if magic.startswith(_LEGACY_MAGIC):
        return None
    if magic != _ZIP_MAGIC:
        return ("it does not start as a zip archive does (torch.save's format): "
                "random bytes, a damaged start or another kind of file?")
    try:
        with zipfile.ZipFile(path) as zf:
            bad = zf.testzip()  # reads every member and checks its CRC-32
    except Exception as e:  # noqa: BLE001 - zipfile raises BadZipFile, EOFError, ValueError, NotImplementedError, ... on damage
        return "damaged or truncated zip archive (%s: %s)" % (type(e).__name__, _reason(e))
    if bad is not None:
        return "the archive member %s fails its CRC-32: the file is damaged (changed bytes)" % bad
    return None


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
    """The line of an exception's message that says what failed, without torch's advice around it.

    torch's weights-only refusal opens with paragraphs about ``weights_only`` and a request to file
    an issue, its archive reader's messages end with "(Could this error message be improved? ...
    PyTorch.)", and miniz's with "This is an internal miniz error...": none says what is wrong with
    the file, the part before or between does.
    """
    text = str(e)
    m = re.search(r"WeightsUnpickler error:\s*(.+)", text, re.S)
    if m:
        cause = next((ln.strip() for ln in m.group(1).splitlines() if ln.strip()), "")
        return "its pickled metadata is not plain data (%s)" % (cause or "unknown")
    for ln in (ln.strip() for ln in text.splitlines()):
        if ln and "please file an issue" not in ln.lower() and "weights_only" not in ln:
            ln = ln.split(" This is an internal miniz error")[0].split("(Could this error message be improved?")[0]
            return ln.strip() or type(e).__name__
    return type(e).__name__ if not text.strip() else "unreadable (%s)" % type(e).__name__


def validate_checkpoint(ckpt: Any, path: str = "<checkpoint>") -> Dict[str, Any]:
    """The checks of :func:`load_checkpoint` (module docstring) on an already loaded object; returns it."""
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
        raise NdpeError("NDPE checkpoint %s: bad architecture record %.200r" % (path, arch))
    if arch["name"] not in MODELS:
        raise NdpeError(
            "NDPE checkpoint %s: unknown architecture %.200r (this software knows %s)"
            % (path, arch["name"], ", ".join(sorted(MODELS)))
        )
    kwargs = _arch_kwargs(arch, path)
    try:
        labels = LabelStats.from_dict(ckpt["labels"])
    except NdpeError as e:
        raise NdpeError("NDPE checkpoint %s: %s" % (path, e)) from e
    if tuple(labels.columns) != LABEL_COLUMNS:
        raise NdpeError(
            "NDPE checkpoint %s: predicts %s, the estimator needs %s"
            % (path, list(labels.columns), list(LABEL_COLUMNS))
        )
    if max(abs(v) for v in labels.mean) > MAX_LABEL_VALUE or max(labels.std) > MAX_LABEL_VALUE:
        raise NdpeError("NDPE checkpoint %s: label statistics beyond %g (m, rad): mean %s std %s"
                        % (path, MAX_LABEL_VALUE, labels.mean, labels.std))
    try:
        params = PreprocessParams.from_dict(ckpt["preprocess"])
    except PreprocessError as e:
        raise NdpeError("NDPE checkpoint %s: %s" % (path, e)) from e
    side = _MIN_INPUT_SIDE.get(arch["name"], 8)
    if max(params.shape) > MAX_INPUT_SIDE or min(params.shape) < side:
        raise NdpeError("NDPE checkpoint %s: network input %dx%d px, %s needs sides in [%d, %d]"
                        % (path, params.shape[1], params.shape[0], arch["name"], side, MAX_INPUT_SIDE))
    uncertainty_settings(ckpt, path)
    _check_int8(ckpt.get("int8"), path)
    if not isinstance(ckpt["model_id"], str) or not _MODEL_ID.match(ckpt["model_id"]):
        raise NdpeError("NDPE checkpoint %s: model_id %.80r is not 'ndpe-<arch>-<12 hex digits>'"
                        % (path, ckpt["model_id"]))
    state = ckpt["model_state"]
    if not isinstance(state, dict) or not state:
        raise NdpeError("NDPE checkpoint %s: model_state is empty or not a state_dict" % path)
    _check_fit(arch["name"], kwargs, state, path)
    for k, t in state.items():
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            raise NdpeError("NDPE checkpoint %s: weights %s hold NaN or infinite values" % (path, k))
    want = _MODEL_ID.match(ckpt["model_id"]).group(1)  # type: ignore[union-attr]
    if state_dict_sha256(state)[:12] != want:
        raise NdpeError("NDPE checkpoint %s: the weights do not match the sha256 in model_id %s (damaged or "
                        "edited weights?)" % (path, ckpt["model_id"]))
    return ckpt


def _arch_kwargs(arch: Mapping[str, Any], path: str) -> Dict[str, Any]:
    """The recorded kwargs, bounded (:func:`~usv_docking.ndpe.model.check_arch_kwargs`), for one-channel
    images in and the three labels out."""
    try:
        kwargs = check_arch_kwargs(arch["name"], arch.get("kwargs", {}))
    except NdpeError as e:
        raise NdpeError("NDPE checkpoint %s: %s" % (path, e)) from e
    if kwargs.get("in_channels", 1) != 1 or kwargs.get("num_outputs", len(LABEL_COLUMNS)) != len(LABEL_COLUMNS):
        raise NdpeError("NDPE checkpoint %s: architecture %s takes %d channel(s) and gives %d outputs, the "
                        "estimator feeds 1 (mono8) and reads %d"
                        % (path, arch["name"], kwargs.get("in_channels", 1),
                           kwargs.get("num_outputs", len(LABEL_COLUMNS)), len(LABEL_COLUMNS)))
    return kwargs


def _check_fit(name: str, kwargs: Mapping[str, Any], state: Mapping[Any, Any], path: str) -> None:
    """The weights fit the architecture: built on the ``meta`` device (names, shapes, dtypes; no memory)."""
    bad_keys = [k for k in state if not isinstance(k, str)]
    if bad_keys:
        raise NdpeError("NDPE checkpoint %s: model_state has non-text keys %.80r" % (path, bad_keys[:3]))
    not_tensors = sorted(k for k, v in state.items() if not isinstance(v, torch.Tensor))
    if not_tensors:
        raise NdpeError("NDPE checkpoint %s: model_state entries that are not tensors: %s"
                        % (path, ", ".join(not_tensors[:5])))
    odd = sorted(k for k, v in state.items()
                 if v.layout != torch.strided or v.is_quantized or v.dtype not in _WEIGHT_DTYPES)
    if odd:
        raise NdpeError("NDPE checkpoint %s: weights %s are not dense float tensors (%s)" % (
            path, ", ".join(odd[:5]), state[odd[0]].dtype))
    try:
        with torch.device("meta"):
            skeleton = build_model(name, **kwargs)
    except (NdpeError, RuntimeError, ValueError) as e:
        raise NdpeError("NDPE checkpoint %s: architecture %s cannot be built from %r: %s"
                        % (path, name, dict(kwargs), e)) from e
    n = count_parameters(skeleton)
    if n > MAX_PARAMETERS:
        raise NdpeError("NDPE checkpoint %s: architecture %s with %r has %d parameters, more than %d"
                        % (path, name, dict(kwargs), n, MAX_PARAMETERS))
    own = skeleton.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    wrong: List[str] = [
        "%s %s (model %s)" % (k, tuple(state[k].shape), tuple(own[k].shape))
        for k in sorted(set(own) & set(state))
        if tuple(state[k].shape) != tuple(own[k].shape) or state[k].is_floating_point() != own[k].is_floating_point()
    ]
    if missing or unexpected or wrong:
        parts = []
        for what, keys in (("missing", missing), ("unexpected", unexpected), ("wrong shape", wrong)):
            if keys:
                parts.append(
                    "%s %s%s" % (what, ", ".join(keys[:5]), " (+%d more)" % (len(keys) - 5) if len(keys) > 5 else "")
                )
        raise NdpeError(
            "NDPE checkpoint %s: weights do not fit architecture %s: %s" % (path, name, "; ".join(parts))
        )


def _finite_number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(float(v))


def uncertainty_settings(ckpt: Mapping[str, Any], path: str = "<checkpoint>") -> Tuple[int, float, Tuple[float, ...]]:
    """``(samples, cov_scale, min_var)`` of a checkpoint's ``uncertainty`` record (defaults where absent).

    :raises NdpeError: not a mapping, another method, or a value of the wrong type or out of bounds
        (module docstring).
    """
    unc = ckpt.get("uncertainty")
    if unc is None:
        unc = {}
    if not isinstance(unc, Mapping):
        raise NdpeError("NDPE checkpoint %s: uncertainty must be a mapping, got %s" % (path, type(unc).__name__))
    if unc.get("method", "mc_dropout") != "mc_dropout":
        raise NdpeError("NDPE checkpoint %s: uncertainty method %.80r, this software knows 'mc_dropout'"
                        % (path, unc.get("method")))
    samples = unc.get("samples", 16)
    if not (isinstance(samples, numbers.Integral) and not isinstance(samples, bool)
            and (samples == 0 or 2 <= samples <= MAX_MC_SAMPLES)):
        raise NdpeError("NDPE checkpoint %s: uncertainty samples must be 0 or an integer in [2, %d], got %.80r"
                        % (path, MAX_MC_SAMPLES, samples))
    scale = unc.get("cov_scale", 1.0)
    if not (_finite_number(scale) and 0 < float(scale) <= MAX_COV_SCALE):
        raise NdpeError("NDPE checkpoint %s: uncertainty cov_scale must be a number in (0, %g], got %.80r"
                        % (path, MAX_COV_SCALE, scale))
    min_var = unc.get("min_var", DEFAULT_MIN_VAR)
    if not (isinstance(min_var, (list, tuple)) and len(min_var) == len(LABEL_COLUMNS)
            and all(_finite_number(v) and 0 <= float(v) <= MAX_LABEL_VALUE for v in min_var)):
        raise NdpeError("NDPE checkpoint %s: uncertainty min_var must be %d numbers in [0, %g], got %.80r"
                        % (path, len(LABEL_COLUMNS), MAX_LABEL_VALUE, min_var))
    return int(samples), float(scale), tuple(float(v) for v in min_var)


def _check_int8(cal: Any, path: str) -> None:
    """An int8 calibration record, if any: its format, head and observers (finite tensors)."""
    if cal is None:
        return
    if not isinstance(cal, dict) or cal.get("format") != INT8_FORMAT:
        raise NdpeError("NDPE checkpoint %s: int8 calibration: format %.80r, this software reads %r"
                        % (path, cal.get("format") if isinstance(cal, dict) else type(cal).__name__, INT8_FORMAT))
    if cal.get("head", "fp32") not in HEADS or not isinstance(cal.get("engine"), str):
        raise NdpeError("NDPE checkpoint %s: int8 calibration: head %.40r / engine %.40r (heads: %s)"
                        % (path, cal.get("head"), cal.get("engine"), ", ".join(HEADS)))
    obs = cal.get("observers")
    if not isinstance(obs, dict) or not all(
            isinstance(k, str) and isinstance(v, torch.Tensor) and v.layout == torch.strided and not v.is_quantized
            and (not v.is_floating_point() or bool(torch.isfinite(v).all())) for k, v in obs.items()):
        raise NdpeError("NDPE checkpoint %s: int8 calibration: observers must map names to finite tensors" % path)


def model_from_checkpoint(
    ckpt: Mapping[str, Any], path: str = "<checkpoint>"
) -> Tuple[NDPENet, LabelStats, PreprocessParams]:
    """Rebuild (model in eval mode on CPU, label statistics, preprocessing) from a validated checkpoint.

    :raises NdpeError: the architecture is out of bounds or the weights do not fit it (missing,
        unexpected or wrongly shaped parameters); checked before the model is allocated.
    """
    arch = ckpt["arch"]
    kwargs = _arch_kwargs(arch, path)
    state = ckpt["model_state"]
    _check_fit(arch["name"], kwargs, state, path)
    model = build_model(arch["name"], **kwargs)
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
