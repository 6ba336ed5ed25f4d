"""Rollout: :class:`Estimator`, one image in, the dock pose in base_link and its covariance out.

What the ndpe node needs::

    from usv_docking.ndpe import NdpeError
    from usv_docking.ndpe.infer import Estimator

    try:
        est = Estimator.load(path, device="cpu")     # validates the checkpoint, optimises, warms up
    except NdpeError as e:                            # missing / corrupt / mismatched file
        rospy.logfatal(str(e)); sys.exit(1)
    ...
    try:
        x, y, yaw, cov, info = est.predict(image, encoding=msg.encoding)
    except PreprocessError as e:                      # a bad image: warn (throttled), skip
        ...

Inference work, each measured in ``bench/bench_ndpe_models.py`` and kept
because it helped on the 2-core development CPU (numbers in ``docs/ndpe.md``):

* ``torch.inference_mode()`` for every forward;
* channels-last memory format for the convolutions (oneDNN's preferred layout);
* ``precision="auto"``: bfloat16 weights and activations where the CPU has
  native bf16 (AVX512-BF16 / AMX, ``torch.ops.mkldnn._is_mkldnn_bf16_supported()``),
  else float32. Casting the weights once (not ``torch.autocast``, which
  re-casts VGG-19's 400 MB head on every call) is what makes it pay;
* the backbone traced and ``torch.jit.freeze``'d (folds batch norm into the
  convolutions); the head stays eager because MC dropout needs it stochastic;
* ``precision="int8"``: the backbone quantised to int8 from the activation
  ranges that ``ndpe_quantize`` stored in the checkpoint
  (:mod:`usv_docking.ndpe.quantize`), and the head's linear layers too where the
  calibration says ``head: int8`` (dynamic quantisation); ``auto`` picks it on
  CPU for a checkpoint that has them. For a CPU without native bf16, where fp32
  bounds the rate.

Not thread-safe: call :meth:`Estimator.predict` from one worker thread.
"""

from __future__ import annotations

import logging
import time
import warnings
from typing import Any, Dict, NamedTuple, Optional, Tuple

import numpy as np
import torch
import torch.nn as nn

from usv_docking.ndpe.checkpoint import (
    MAX_MC_SAMPLES,
    LabelStats,
    load_checkpoint,
    model_from_checkpoint,
    uncertainty_settings,
)
from usv_docking.ndpe.model import NDPENet
from usv_docking.ndpe.preprocess import NdpeError, PreprocessParams, crop_resize, normalize
from usv_docking.ndpe.quantize import head_of, quantized_backbone, quantized_head
from usv_docking.ndpe.uncertainty import DEFAULT_MIN_VAR, mc_moments, wrap_angles

__all__ = ["Estimate", "Estimator", "cpu_has_native_bf16", "resolve_device", "PRECISIONS"]

_log = logging.getLogger(__name__)

PRECISIONS = ("auto", "fp32", "bf16", "int8")


class Estimate(NamedTuple):
    """One estimate: unpacks as ``x, y, yaw, cov, info``.

    ``x``, ``y`` [m], ``yaw`` [rad] in (-pi, pi]: the dock in base_link (``B_T_D``).
    ``cov``: (3, 3) float64 over (x, y, yaw) [m^2, m*rad, rad^2]; all zeros when
    the uncertainty is off (``mc_samples=0``), meaning unknown.
    ``info``: ``model_id``, ``mc_samples``, ``std`` (sqrt of the diagonal),
    ``preprocess_s`` and ``model_s`` [s] wall time.
    """

    x: float
    y: float
    yaw: float
    cov: np.ndarray
    info: Dict[str, Any]


def cpu_has_native_bf16() -> bool:
    """True when oneDNN runs bfloat16 natively on this CPU (AVX512-BF16 or AMX)."""
    try:
        return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # an older torch without the probe
        return False


def resolve_device(device: str) -> torch.device:
    """``auto`` -> cuda if available else cpu; validates ``cpu``, ``cuda``, ``cuda:N``."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise NdpeError("bad device %r: %s" % (device, e)) from e
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise NdpeError("device %s requested but CUDA is not available" % device)
    if dev.type not in ("cpu", "cuda"):
        raise NdpeError("device %s: only cpu and cuda are supported" % device)
    return dev


class _Backbone(nn.Module):
    """features -> avgpool -> flatten, as one module to trace."""

    def __init__(self, net: NDPENet):
        super().__init__()
        self.features = net.features
        self.avgpool = net.avgpool

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.flatten(self.avgpool(self.features(x)), 1)


class Estimator:
    """A loaded NDPE ready for rollout. Build with :meth:`load`.

    :param model: the network (eval mode); the Estimator owns it from then on (it is moved,
        cast and, in int8, has its head quantised in place).
    :param labels: label statistics for de-normalisation.
    :param params: preprocessing parameters (from the checkpoint).
    :param model_id: identifier for ``DockPoseEstimate.model_id``.
    :param device: torch device.
    :param precision: ``auto`` | ``fp32`` | ``bf16`` | ``int8`` (see the module docstring).
    :param jit: trace and freeze the backbone.
    :param mc_samples: Monte-Carlo dropout passes per estimate; 0 = no covariance.
    :param cov_scale: calibration factor for the MC covariance (from the checkpoint).
    :param checkpoint: the checkpoint's metadata (weights dropped).
    """

    def __init__(
        self,
        model: NDPENet,
        labels: LabelStats,
        params: PreprocessParams,
        model_id: str = "ndpe",
        device: str = "cpu",
        precision: str = "auto",
        jit: bool = True,
        mc_samples: int = 16,
        cov_scale: float = 1.0,
        min_var: Tuple[float, ...] = DEFAULT_MIN_VAR,
        checkpoint: Optional[Dict[str, Any]] = None,
        int8: Optional[Dict[str, Any]] = None,
    ):
        """``int8``: the checkpoint's int8 calibration (:func:`usv_docking.ndpe.quantize.calibrate`), if any."""
        if precision not in PRECISIONS:
            raise NdpeError("precision must be one of %s, got %r" % (", ".join(PRECISIONS), precision))
        if int(mc_samples) < 0 or int(mc_samples) == 1 or int(mc_samples) > MAX_MC_SAMPLES:
            raise NdpeError("mc_samples must be 0 (off) or in [2, %d], got %r" % (MAX_MC_SAMPLES, mc_samples))
        self.device = resolve_device(device)
        if precision == "auto":
            if self.device.type == "cpu" and int8:
                precision = "int8"
            else:
                precision = "bf16" if self.device.type == "cpu" and cpu_has_native_bf16() else "fp32"
        if precision == "int8":
            if self.device.type != "cpu":
                raise NdpeError("precision int8 runs on CPU only, not on %s" % self.device)
            if not int8:
                raise NdpeError("precision int8 needs a checkpoint calibrated for it: "
                                "ndpe_quantize CHECKPOINT --data DATASET_DIR --out CALIBRATED.pt")
        self.precision = precision
        self.dtype = torch.bfloat16 if precision == "bf16" else torch.float32
        self.labels = labels
        self.params = params
        self.model_id = model_id
        self.mc_samples = int(mc_samples)
        self.cov_scale = float(cov_scale)
        self.min_var = tuple(float(v) for v in min_var)
        self.checkpoint = dict(checkpoint or {})
        self.model = model.eval().to(device=self.device, dtype=self.dtype, memory_format=torch.channels_last)
        self._backbone: nn.Module = _Backbone(self.model)
        self._head: nn.Module = self.model.classifier
        self.int8_engine: Optional[str] = None
        #: What the head runs in: ``int8`` or the precision's float type.
        self.head_precision = "bf16" if precision == "bf16" else "fp32"
        if precision == "int8":
            self._backbone = quantized_backbone(_Backbone(self.model), params, int8)  # validates it
            self.int8_engine = str(int8.get("engine"))
            if head_of(int8) == "int8":  # the fp32 head's weights go (the model is the Estimator's)
                self._head = self.model.classifier = quantized_head(self.model.classifier, inplace=True)
                self.head_precision = "int8"
        self.jit = False
        if jit:
            example = torch.zeros((1, 1) + params.shape, device=self.device, dtype=self.dtype)
            example = example.contiguous(memory_format=torch.channels_last)
            try:
                # torch 2.13 marks TorchScript deprecated; it still works and still pays (docs/ndpe.md).
                with torch.no_grad(), warnings.catch_warnings():
                    warnings.simplefilter("ignore", DeprecationWarning)
                    # int8: the quantisation scales become constants of the trace, as they should
                    warnings.simplefilter("ignore", torch.jit.TracerWarning)
                    self._backbone = torch.jit.freeze(torch.jit.trace(self._backbone.eval(), example))
                self.jit = True
            except (RuntimeError, torch.jit.Error) as e:  # keep working, just slower
                _log.warning("NDPE: TorchScript trace/freeze failed, running eager: %s", e)

    # -- construction ----------------------------------------------------------

    @classmethod
    def load(
        cls,
        path: str,
        device: str = "cpu",
        precision: str = "auto",
        jit: bool = True,
        mc_samples: Optional[int] = None,
        num_threads: Optional[int] = None,
        warmup: int = 2,
    ) -> "Estimator":
        """Load a checkpoint (:func:`~usv_docking.ndpe.checkpoint.load_checkpoint`) and prepare it for rollout.

        :param device: ``cpu``, ``cuda``, ``cuda:N`` or ``auto``.
        :param mc_samples: None = the checkpoint's setting (16 by default); 0 = off.
        :param num_threads: ``torch.set_num_threads`` (process-wide) if given.
        :param warmup: forwards run once here so the first real frame is not slow.
        :raises NdpeError: missing, corrupt or mismatched checkpoint (every check of
            :func:`~usv_docking.ndpe.checkpoint.load_checkpoint`: bounds, weights hash, finite
            weights); bad device / precision; a model that fails on its own input.
        """
        if num_threads is not None:
            torch.set_num_threads(int(num_threads))
        ckpt = load_checkpoint(path)
        samples, cov_scale, min_var = uncertainty_settings(ckpt, path)
        model, labels, params = model_from_checkpoint(ckpt, path)
        for k in ("model_state", "resume"):  # copied into the model / not needed: free them before the conversions
            ckpt.pop(k, None)
        meta = {k: v for k, v in ckpt.items() if k != "int8"}
        if isinstance(ckpt.get("int8"), dict):  # (anything else is refused by the Estimator)
            meta["int8"] = {k: v for k, v in ckpt["int8"].items() if k != "observers"}
        meta["path"] = path
        est = cls(
            model,
            labels,
            params,
            model_id=str(ckpt["model_id"]),
            device=device,
            precision=precision,
            jit=jit,
            mc_samples=samples if mc_samples is None else int(mc_samples),
            cov_scale=cov_scale,
            min_var=min_var,
            checkpoint=meta,
            int8=ckpt.get("int8"),
        )
        try:
            est.warmup(warmup)
        except RuntimeError as e:  # the bounds make this unlikely; a model that cannot run must not start a node
            raise NdpeError("NDPE checkpoint %s: the model fails on a %dx%d input: %s"
                            % (path, params.shape[1], params.shape[0], str(e).splitlines()[0] if str(e) else e)) from e
        return est

    @property
    def arch(self) -> str:
        """Architecture name (``vgg19``, ``resnet_lite``, ...)."""
        return str(self.checkpoint.get("arch", {}).get("name", "?"))

    @property
    def metrics(self) -> Dict[str, Any]:
        """The checkpoint's training metrics."""
        return dict(self.checkpoint.get("metrics") or {})

    def warmup(self, n: int = 2) -> None:
        """Run ``n`` forwards on a grey image (oneDNN picks its kernels on the first calls)."""
        img = np.full(self.params.shape, 128, dtype=np.uint8)
        for _ in range(max(0, int(n))):
            self.predict_prepared(img)

    # -- inference -------------------------------------------------------------

    def _forward(self, batch_u8: np.ndarray) -> Tuple[np.ndarray, Optional[np.ndarray]]:
        a = np.ascontiguousarray(batch_u8)
        if not a.flags.writeable:  # a read-only memory map (the evaluation cache): torch wants to own a copy
            a = a.copy()
        x = torch.from_numpy(a).to(self.device)
        x = normalize(x, self.params).to(self.dtype).unsqueeze(1).contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            f = self._backbone(x)
            if self.mc_samples:
                det, samples = self.model.forward_head_mc(f, self.mc_samples, self._head)
                return det.float().cpu().numpy(), samples.float().cpu().numpy()
            return self._head(f).float().cpu().numpy(), None

    def predict_prepared(self, batch_u8: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Estimates for images already through :func:`~usv_docking.ndpe.preprocess.crop_resize`.

        :param batch_u8: (H, W) or (B, H, W) uint8 with (H, W) = ``params.shape``.
        :returns: ``(pred (B, 3) [m, m, rad], cov (B, 3, 3))``; cov is zeros when mc_samples is 0.
        """
        a = np.asarray(batch_u8)
        if a.ndim == 2:
            a = a[None]
        h, w = self.params.shape
        if a.ndim != 3 or a.shape[1:] != (h, w) or a.dtype != np.uint8:
            raise NdpeError("predict_prepared needs (B, %d, %d) uint8, got %s %s" % (h, w, a.dtype, a.shape))
        det, samples = self._forward(a)
        if samples is None:
            pred = self.labels.denormalize(det)
            pred[:, 2] = wrap_angles(pred[:, 2])
            return pred, np.zeros((a.shape[0], 3, 3))
        return mc_moments(det, samples, self.labels.mean, self.labels.std, self.cov_scale, self.min_var)

    def predict(self, image: np.ndarray, encoding: Optional[str] = None) -> Estimate:
        """The dock pose in base_link from one camera image.

        :param image: (H, W) uint8 mono8 (the T265 fisheye: 848x800), or 3/4-channel uint8.
        :param encoding: the sensor_msgs/Image encoding if known (``mono8``, ``bgr8``, ...).
        :returns: :class:`Estimate` ``(x [m], y [m], yaw [rad], cov (3, 3), info)``.
        :raises PreprocessError: wrong dtype, shape or encoding (skip the frame).
        """
        t0 = time.perf_counter()
        crop = crop_resize(image, self.params, encoding)
        t1 = time.perf_counter()
        pred, cov = self.predict_prepared(crop)
        t2 = time.perf_counter()
        c = cov[0]
        info = {
            "model_id": self.model_id,
            "mc_samples": self.mc_samples,
            "std": tuple(float(v) for v in np.sqrt(np.maximum(np.diag(c), 0.0))),
            "preprocess_s": t1 - t0,
            "model_s": t2 - t1,
        }
        return Estimate(float(pred[0, 0]), float(pred[0, 1]), float(pred[0, 2]), c, info)
