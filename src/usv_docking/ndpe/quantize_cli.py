"""``ndpe_quantize``: calibrate a checkpoint for int8 rollout, on a dataset's images or the simulator's.

The int8 mechanics live in :mod:`usv_docking.ndpe.quantize`, which the boat's inference path
imports; this module is the command around them, with what only the command needs: training's
dataset reader, the evaluation of ``--eval`` and the simulator's frames for ``--sim`` (the bench's
random-init models, a first try without a dataset). Nothing on the boat imports it.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any, Dict, Iterable, List, Optional, Sequence

import numpy as np
import torch
import torch.nn as nn

from usv_docking.geometry import Pose2D
from usv_docking.ndpe.checkpoint import HEADS, load_checkpoint, model_from_checkpoint, save_checkpoint
from usv_docking.ndpe.evaluate import evaluate
from usv_docking.ndpe.infer import Estimator, _Backbone
from usv_docking.ndpe.preprocess import NdpeError, PreprocessParams, crop_resize
from usv_docking.ndpe.quantize import ENGINES, calibrate, quantized_backbone
from usv_docking.ndpe.train import _read_one, records_from_dataset_dirs
from usv_docking.sim.camera import CameraMount, FisheyeCamera
from usv_docking.sim.config import load_boat_config, load_world_config
from usv_docking.sim.gallery import boat_pose_for
from usv_docking.sim.render import Renderer
from usv_docking.sim.world import Scene

__all__ = ["calibrate_on_simulator", "main", "simulator_images"]


def simulator_images(n: int, seed: int = 20000, per_scene: int = 8) -> Iterable[np.ndarray]:
    """``n`` simulator frames (848x800 mono8) with the dock in view, ``per_scene`` per random scene.

    For calibrating without a dataset (the bench's random-init models, a first try on the
    simulator); a boat's own images calibrate its model better. The dock is placed 1-10 m
    ahead, up to 2 m aside and 45 deg turned, as the camera sees it while docking.
    """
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
    from tqdm import tqdm  # heavy optional import, only for the progress bar

    frames = (crop_resize(img, params) for img in simulator_images(n, 20000 + seed))
    cal = calibrate(backbone, params, tqdm(frames, total=n, desc="calibrating", unit="img", disable=not progress),
                    engine=engine, head=head)
    cal.update(data="simulator", seed=seed)
    return cal


def _sample_records(dirs: Sequence[str], n: int, seed: int) -> List[Any]:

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
    from tqdm import tqdm  # heavy optional import, only for the progress bar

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
