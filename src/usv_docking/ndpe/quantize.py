"""int8 rollout: post-training static quantisation of the NDPE backbone (``ndpe_quantize``).

On a CPU without native bf16 (AVX2 only) the fp32 backbone is what bounds the
rate: VGG-19 is 19.6 GMAC a frame. Quantising the convolutions to int8 (weights
per channel, activations per tensor, PyTorch's FX graph mode on oneDNN or
fbgemm) runs the same architecture on integer kernels; the backbone's output
is dequantised. The head's fully connected layers can run in int8 too
(dynamic quantisation: weights int8 per output channel, each input's range
taken as it comes, so they need no calibration; ``head: "int8"`` in the
calibration, ``ndpe_quantize --head``): VGG-19's first one is 411 MB of fp32
weights read for every frame. The head stays eager either way, so MC dropout
keeps working.

The activations' ranges come from calibration on real images (the training or
held-out dataset): :func:`calibrate` runs them through an observed copy of the
backbone and returns the observers' state (histograms and ranges: tensors
only, so the checkpoint still loads with ``weights_only=True``).
``ndpe_quantize`` (:mod:`usv_docking.ndpe.quantize_cli`, which also draws
calibration frames from the simulator) stores it in the checkpoint under ``int8``; the weights stay
fp32 in the file and are quantised when the model is loaded
(:func:`quantized_backbone`), so one file serves fp32, bf16 and int8.
:class:`~usv_docking.ndpe.infer.Estimator` with ``precision="auto"`` runs a
checkpoint that carries a calibration in int8 on CPU.

The cost in accuracy is measured, not assumed: ``ndpe_quantize --eval DIR``
evaluates fp32 and int8 on the same held-out pairs (and ``ndpe_eval
--precision int8`` does the whole evaluation).
"""

from __future__ import annotations

import copy
import gc
import warnings
from typing import Any, Dict, Iterable, List, Optional, Sequence

import numpy as np
import torch
import torch.nn as nn

from usv_docking.ndpe.checkpoint import HEADS, INT8_FORMAT
from usv_docking.ndpe.preprocess import NdpeError, PreprocessParams, normalize

__all__ = ["ENGINES", "HEAD_ENGINES", "HEADS", "INT8_FORMAT", "available_engine", "calibrate",
           "head_of", "quantized_backbone", "quantized_head"]

#: Quantised engines in order of preference (oneDNN was the fastest on the AVX2 development CPU).
ENGINES = ("onednn", "x86", "fbgemm")
#: Engines for the int8 head, in order of preference: on the AVX2 development CPU x86 / fbgemm ran
#: VGG-19's head (MC 16) in 10 ms against 36-47 ms in fp32; oneDNN's dynamic linear gained nothing.
HEAD_ENGINES = ("x86", "fbgemm", "onednn")
_OBSERVER = "activation_post_process"


def available_engine(preferred: Optional[str] = None) -> str:
    """The quantised engine to use: ``preferred`` if this torch has it, else the first of :data:`ENGINES` it has."""
    have = list(torch.backends.quantized.supported_engines)
    if preferred:
        if preferred not in have:
            raise NdpeError("int8 engine %r is not in this torch (it has %s)" % (preferred, ", ".join(have)))
        return preferred
    for e in ENGINES:
        if e in have:
            return e
    raise NdpeError("this torch has no int8 CPU engine (it has %s)" % ", ".join(have))


def _fx():
    # torch.ao.quantization is deprecated in favour of torchao from torch 2.10 on; it still works here.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from torch.ao.quantization import get_default_qconfig_mapping
        from torch.ao.quantization.quantize_fx import convert_fx, prepare_fx
    return get_default_qconfig_mapping, prepare_fx, convert_fx


def _prepared(backbone: nn.Module, shape: Sequence[int], engine: str) -> nn.Module:
    get_mapping, prepare_fx, _ = _fx()
    torch.backends.quantized.engine = engine
    example = torch.zeros((1, 1) + tuple(shape))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return prepare_fx(copy.deepcopy(backbone).float().eval(), get_mapping(engine), (example,))


def calibrate(backbone: nn.Module, params: PreprocessParams, images: Iterable[np.ndarray],
              engine: Optional[str] = None, batch: int = 8, head: str = "int8") -> Dict[str, Any]:
    """Observe the backbone's activations on ``images``; the checkpoint's ``int8`` entry.

    :param backbone: features -> pool -> flatten (``usv_docking.ndpe.infer._Backbone``), fp32.
    :param images: preprocessed uint8 images of ``params.shape`` (:func:`crop_resize`'s output).
    :param head: ``int8`` (the head's linear layers quantised dynamically at load) or ``fp32``.
    :returns: ``{"format", "engine", "head", "observers" (tensors), "images"}``.
    :raises NdpeError: no images, one of the wrong shape, or an unknown ``head``.
    """
    if head not in HEADS:
        raise NdpeError("int8 head must be one of %s, got %r" % (", ".join(HEADS), head))
    engine = available_engine(engine)
    prepared = _prepared(backbone, params.shape, engine)
    n = 0
    chunk: List[np.ndarray] = []

    def run(chunk):
        x = normalize(torch.from_numpy(np.stack(chunk)), params).unsqueeze(1)
        with torch.no_grad():
            prepared(x)

    for img in images:
        a = np.asarray(img)
        if a.shape != tuple(params.shape) or a.dtype != np.uint8:
            raise NdpeError("calibration image %d: %s %s, want uint8 %s" % (n, a.dtype, a.shape, tuple(params.shape)))
        chunk.append(a)
        n += 1
        if len(chunk) == batch:
            run(chunk)
            chunk = []
    if chunk:
        run(chunk)
    if n == 0:
        raise NdpeError("int8 calibration needs at least one image")
    observers = {k: v.detach().clone() for k, v in prepared.state_dict().items() if _OBSERVER in k}
    return {"format": INT8_FORMAT, "engine": engine, "head": head, "observers": observers, "images": n}


def head_of(calibration: Dict[str, Any]) -> str:
    """What a calibration runs the head in: its ``head``, or fp32 for one written before heads were quantised.

    :raises NdpeError: an unknown value.
    """
    head = calibration.get("head", "fp32")
    if head not in HEADS:
        raise NdpeError("int8 calibration: head %r, this software knows %s" % (head, ", ".join(HEADS)))
    return str(head)


def quantized_head(classifier: nn.Module, inplace: bool = False) -> nn.Module:
    """A copy of ``classifier`` with its ``nn.Linear`` layers dynamically quantised to int8 (per output channel).

    Takes and returns fp32; the Dropout layers stay, so MC dropout works on it as on the
    original. Packed for the first of :data:`HEAD_ENGINES` this torch has; the packed
    weights keep their engine, so the backbone's engine can differ. ``inplace``: swap the
    layers of ``classifier`` itself (no second fp32 copy: VGG-19's head is 480 MB); the
    swapped-out fp32 layers sit in reference cycles, so they are collected here.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from torch.ao.quantization import per_channel_dynamic_qconfig, quantize_dynamic

        have = list(torch.backends.quantized.supported_engines)
        engine = next((e for e in HEAD_ENGINES if e in have), None)
        if engine is None:
            raise NdpeError("this torch has no int8 engine for the head (it has %s)" % ", ".join(have))
        before = torch.backends.quantized.engine
        torch.backends.quantized.engine = engine
        try:
            head = classifier if inplace else copy.deepcopy(classifier)
            head = quantize_dynamic(head.float().eval(), {nn.Linear: per_channel_dynamic_qconfig}, inplace=True)
        finally:
            torch.backends.quantized.engine = before
    if inplace:
        gc.collect()  # else VGG-19's 411 MB first layer stays resident until the next collection
    return head.eval()


def quantized_backbone(backbone: nn.Module, params: PreprocessParams, calibration: Any) -> nn.Module:
    """The int8 backbone from fp32 ``backbone`` and a :func:`calibrate` result (weights quantised here).

    Takes and returns fp32 tensors (quantise and dequantise are inside). Sets
    ``torch.backends.quantized.engine`` (process-wide) to the calibration's engine.

    :raises NdpeError: a calibration of another format, engine or architecture.
    """
    if not isinstance(calibration, dict) or calibration.get("format") != INT8_FORMAT:
        raise NdpeError("int8 calibration: format %r, this software reads %r"
                        % (calibration.get("format") if isinstance(calibration, dict) else None, INT8_FORMAT))
    engine = available_engine(str(calibration.get("engine")))
    prepared = _prepared(backbone, params.shape, engine)
    want = {k for k in prepared.state_dict() if _OBSERVER in k}
    have = dict(calibration.get("observers") or {})
    if set(have) != want:
        raise NdpeError("int8 calibration does not fit this backbone (%d observers recorded, %d expected): "
                        "run ndpe_quantize on this checkpoint again" % (len(have), len(want)))
    _, _, convert_fx = _fx()
    try:
        prepared.load_state_dict(have, strict=False)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return convert_fx(prepared).eval()
    except (RuntimeError, TypeError, ValueError) as e:  # observers of the wrong shape or dtype (a damaged record)
        raise NdpeError("int8 calibration does not fit this backbone: %s: run ndpe_quantize on this checkpoint "
                        "again" % (str(e).splitlines()[0] if str(e) else type(e).__name__)) from e
