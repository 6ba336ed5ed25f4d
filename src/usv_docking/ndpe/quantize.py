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
``ndpe_quantize`` stores it in the checkpoint under ``int8``; the weights stay
fp32 in the file and are quantised when the model is loaded
(:func:`quantized_backbone`), so one file serves fp32, bf16 and int8.
:class:`~usv_docking.ndpe.infer.Estimator` with ``precision="auto"`` runs a
checkpoint that carries a calibration in int8 on CPU.

The cost in accuracy is measured, not assumed: ``ndpe_quantize --eval DIR``
evaluates fp32 and int8 on the same held-out pairs (and ``ndpe_eval
--precision int8`` does the whole evaluation).
"""

from __future__ import annotations

import argparse
import copy
import gc
import os
import sys
import time
import warnings
from typing import Any, Dict, Iterable, List, Optional, Sequence

import numpy as np
import torch
import torch.nn as nn

from usv_docking.ndpe.preprocess import NdpeError, PreprocessParams, normalize

__all__ = ["ENGINES", "HEAD_ENGINES", "HEADS", "INT8_FORMAT", "available_engine", "calibrate",
           "calibrate_on_simulator", "head_of", "quantized_backbone", "quantized_head", "simulator_images", "main"]

#: Quantised engines in order of preference (oneDNN was the fastest on the AVX2 development CPU).
ENGINES = ("onednn", "x86", "fbgemm")
#: Engines for the int8 head, in order of preference: on the AVX2 development CPU x86 / fbgemm ran
#: VGG-19's head (MC 16) in 10 ms against 36-47 ms in fp32; oneDNN's dynamic linear gained nothing.
HEAD_ENGINES = ("x86", "fbgemm", "onednn")
#: What the head runs in under int8 (``head`` in the calibration; a calibration without it: fp32).
HEADS = ("int8", "fp32")
INT8_FORMAT = "usv_docking.ndpe.int8/1"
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


def simulator_images(n: int, seed: int = 20000, per_scene: int = 8) -> Iterable[np.ndarray]:
    """``n`` simulator frames (848x800 mono8) with the dock in view, ``per_scene`` per random scene.

    For calibrating without a dataset (the bench's random-init models, a first try on the
    simulator); a boat's own images calibrate its model better. The dock is placed 1-10 m
    ahead, up to 2 m aside and 45 deg turned, as the camera sees it while docking.
    """
    from usv_docking.geometry import Pose2D
    from usv_docking.sim.camera import CameraMount, FisheyeCamera
    from usv_docking.sim.config import load_boat_config, load_world_config
    from usv_docking.sim.gallery import boat_pose_for
    from usv_docking.sim.render import Renderer
    from usv_docking.sim.world import Scene

    boat, world = load_boat_config(None), load_world_config(None)
    rng = np.random.default_rng(seed)
    renderer = scene = None
    for k in range(int(n)):
        if k % max(1, int(per_scene)) == 0:
            scene = Scene.random(seed + k // max(1, int(per_scene)), world)
            renderer = Renderer(scene, FisheyeCamera.from_params(boat.camera), CameraMount.from_params(boat.camera),
                                world.render)
        rel = Pose2D(float(rng.uniform(1.0, 10.0)), float(rng.uniform(-2.0, 2.0)), float(rng.uniform(-0.8, 0.8)))
        yield renderer.render(boat_pose_for(scene.dock_pose, rel), 0.0, 0.0, 0.0, 0.0)


def calibrate_on_simulator(backbone: nn.Module, params: PreprocessParams, n: int, seed: int = 0,
                           engine: Optional[str] = None, progress: bool = False, head: str = "int8") -> Dict[str, Any]:
    """:func:`calibrate` on ``n`` :func:`simulator_images` (seed ``20000 + seed``), through the one preprocessing.

    What ``ndpe_quantize --sim`` and the bench's int8 models use; the result says ``data: simulator``.
    """
    from tqdm import tqdm

    from usv_docking.ndpe.preprocess import crop_resize

    frames = (crop_resize(img, params) for img in simulator_images(n, 20000 + seed))
    cal = calibrate(backbone, params, tqdm(frames, total=n, desc="calibrating", unit="img", disable=not progress),
                    engine=engine, head=head)
    cal.update(data="simulator", seed=seed)
    return cal


# ----------------------------------------------------------------------------
# ndpe_quantize


def _sample_records(dirs: Sequence[str], n: int, seed: int) -> List[Any]:
    from usv_docking.ndpe.train import records_from_dataset_dirs

    records, issues = records_from_dataset_dirs(list(dirs))
    if issues:
        print("ndpe_quantize: %d dataset row(s) skipped (see dataset_check)" % len(issues), file=sys.stderr)
    if not records:
        raise NdpeError("no usable pairs in %s" % ", ".join(dirs))
    rng = np.random.default_rng(seed)
    idx = rng.permutation(len(records))[: max(1, int(n))]
    return [records[i] for i in sorted(idx)]


def _images(records: Sequence[Any], params: PreprocessParams) -> Iterable[np.ndarray]:
    """The records' images through the one preprocessing (training's reader); an unreadable one is reported and skipped."""
    from usv_docking.ndpe.train import _read_one

    for r in records:
        try:
            yield _read_one(r.image, params)
        except NdpeError as e:
            print("ndpe_quantize: skipped %s: %s" % (r.key or r.image, e), file=sys.stderr)


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(
        prog="ndpe_quantize",
        description="Calibrate an NDPE checkpoint for int8 rollout on CPU: writes a copy with the "
                    "activations' ranges (ndpe_node and ndpe_eval then run it in int8 by default).")
    p.add_argument("checkpoint", help="the fp32 checkpoint (models/ndpe.pt, runs/.../best.pt)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", nargs="+", metavar="DIR",
                     help="dataset folders to calibrate on (images like the camera's; the training set will do)")
    src.add_argument("--sim", action="store_true",
                     help="calibrate on simulator frames with the dock in view instead (no dataset needed)")
    p.add_argument("--images", type=int, default=256, help="calibration images, drawn at random [%(default)s]")
    p.add_argument("--engine", choices=ENGINES, help="int8 engine [the first of %s this torch has]" % ", ".join(ENGINES))
    p.add_argument("--head", choices=HEADS, default="int8",
                   help="the head's linear layers in int8 (dynamic, no calibration needed) or fp32 [%(default)s]")
    p.add_argument("--out", "-o", required=True, help="the calibrated checkpoint to write")
    p.add_argument("--eval", nargs="+", metavar="DIR",
                   help="held-out folders: evaluate fp32 and int8 on them and print both (the cost of int8)")
    p.add_argument("--seed", type=int, default=0, help="draws the calibration images [%(default)s]")
    p.add_argument("--threads", type=int, default=0, help="torch threads, 0 = torch's default [%(default)s]")
    a = p.parse_args(argv)
    from tqdm import tqdm

    from usv_docking.ndpe.checkpoint import load_checkpoint, model_from_checkpoint, save_checkpoint
    from usv_docking.ndpe.infer import _Backbone

    if a.threads > 0:
        torch.set_num_threads(a.threads)
    try:
        ckpt = load_checkpoint(a.checkpoint)
        model, _, params = model_from_checkpoint(ckpt, a.checkpoint)
        t0 = time.monotonic()
        if a.sim:
            cal = calibrate_on_simulator(_Backbone(model), params, a.images, a.seed, a.engine, progress=True,
                                         head=a.head)
        else:
            records = _sample_records(a.data, a.images, a.seed)
            cal = calibrate(_Backbone(model), params, tqdm(_images(records, params), total=len(records),
                                                             desc="calibrating", unit="img"), engine=a.engine,
                            head=a.head)
            cal.update(data=[os.path.abspath(d) for d in a.data], seed=a.seed)
        cal["source"] = os.path.abspath(a.checkpoint)
        quantized_backbone(_Backbone(model), params, cal)  # it converts: fail here, not in the node
        out = dict(ckpt, int8=cal)
        save_checkpoint(out, a.out)
        print("ndpe_quantize: %s: %d images, engine %s, head %s, %.0f s -> %s"
              % (a.checkpoint, cal["images"], cal["engine"], cal["head"], time.monotonic() - t0, a.out))
        if a.eval:
            from usv_docking.ndpe.evaluate import evaluate
            from usv_docking.ndpe.infer import Estimator
            from usv_docking.ndpe.train import records_from_dataset_dirs

            held, _ = records_from_dataset_dirs(list(a.eval))
            for precision in ("fp32", "int8"):
                est = Estimator.load(a.out, precision=precision)
                s = evaluate(est, held, out_dir=None, data=list(a.eval), cache_dir=None, progress=True)
                o, b = s["overall"], s["bands"]
                print("ndpe_quantize: %s on %d held-out pairs: pos RMSE %.3f m (median %.3f), yaw RMSE %.2f deg "
                      "(median %.2f); 0-5 m %.3f m, 5-10 m %.3f m"
                      % (precision, s["n"], o["pos_rmse_m"], o["pos_median_m"], o["yaw_rmse_deg"],
                         o["yaw_median_deg"], (b.get("0-5m") or {}).get("pos_rmse_m", float("nan")),
                         (b.get("5-10m") or {}).get("pos_rmse_m", float("nan"))))
    except NdpeError as e:
        print("ndpe_quantize: %s" % e, file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
