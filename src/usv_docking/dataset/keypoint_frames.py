"""Keypoint labels for a recorded dataset, derived from its ΔT labels: ``dataset_keypoints``.

A dataset the data logger, the bag labeller or ``sim_dataset`` wrote has, per
pair, the image and ΔT = B_T_D. The keypoint estimator's labels follow from
that with no human and no re-collection: the dock model's keypoints
(``config/dock.yaml``) placed at ΔT (the dock level at the water line),
seen through the camera's mount and its calibration (``camera_info``),
projected with the Kannala-Brandt model, and kept where the camera sees them
(:meth:`usv_docking.dock_model.DockModel.keypoint_visibility`).

:func:`frames_from_dataset` writes them as a frame set (``.npz``, the layout of
:mod:`usv_docking.sim.keypoint_data`), images resized to the network's
input (half size), so ``ndpe_train_keypoints`` trains on a boat's own data and
``bench/bench_ndpe.py --heldout`` scores on it. The planar label has no wave
roll or pitch, so those become label noise (about 1 px per 0.2 deg at 1-3 m).

The camera: ``--camera-info FILE`` (the YAML that ``rostopic echo -n1
/camera/fisheye1/camera_info`` prints), else the factory T265 calibration. The
mount: the scene's ``camera_T_base`` (meta.yaml) and ``--mount-z``, the lens's
height above the water line.
"""

from __future__ import annotations

import argparse
import hashlib
import math
from typing import Dict, List, Optional, Sequence

import cv2
import numpy as np
import yaml

from usv_docking.dataset.store import DatasetError, load_dataset
from usv_docking.dock_model import DockModel, load_dock_model
from usv_docking.fisheye import CameraMount, FisheyeCamera
from usv_docking.geometry import Transform3D, quaternion_from_yaw

__all__ = ["CONDITIONS", "FRAME_KEYS", "RECORDED", "camera_from_yaml", "fingerprint", "frames_from_dataset",
           "load_frames", "main"]

#: What a frame was taken under (a frame set's ``condition`` indexes this): the simulator's
#: conditions (:mod:`usv_docking.sim.keypoint_data`) and ``recorded`` for a real dataset's pair.
CONDITIONS = ("clear", "low_sun", "fog", "rain", "dark", "bright", "occlusion", "dark_dock", "no_dock", "away",
              "recorded")
RECORDED = "recorded"
#: The arrays of a frame set (``.npz``): image (N, h, w) uint8 at the network's input size; keypoints
#: (N, K, 2) float32 pixels in it; visible (N, K) bool; pose (N, 3) ΔT = B_T_D; condition (N,) int8;
#: lens (N, 9) fx, fy, cx, cy, k1..k4, fov of the full-resolution camera; scene (N,) int64.
FRAME_KEYS = ("image", "keypoints", "visible", "pose", "condition", "lens", "scene")


def fingerprint(data: Dict[str, np.ndarray]) -> str:
    """sha256 (16 hex) over every array of a frame set: names a held-out set in the results."""
    h = hashlib.sha256()
    for k in FRAME_KEYS:
        a = np.ascontiguousarray(data[k])
        h.update(k.encode())
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def load_frames(paths: Sequence[str]) -> Dict[str, np.ndarray]:
    """Concatenate frame sets; DatasetError naming the file for one that is not a frame set."""
    parts = []
    for p in paths:
        try:
            with np.load(p) as z:
                parts.append({k: z[k] for k in FRAME_KEYS})
        except (OSError, ValueError, KeyError) as e:
            raise DatasetError("%s: not a keypoint frame set: %s" % (p, e)) from e
    return {k: np.concatenate([q[k] for q in parts]) for k in FRAME_KEYS}


def camera_from_yaml(path: str, fov_deg: float = 163.0) -> FisheyeCamera:
    """A camera from a camera_info YAML (``rostopic echo -n1 .../camera_info``); ValueError if unusable."""
    with open(path, "rb") as f:
        d = yaml.safe_load(f.read().decode("utf-8"))
    if not isinstance(d, dict):
        raise ValueError("%s: not a camera_info mapping" % path)

    class _Msg:
        pass

    m = _Msg()
    for k in ("width", "height", "distortion_model", "D", "K"):
        if k not in d:
            raise ValueError("%s: camera_info has no %r" % (path, k))
        setattr(m, k, d[k])
    return FisheyeCamera.from_camera_info(m, fov=math.radians(fov_deg))


def _scene_id(name: str) -> int:
    return int(hashlib.sha256(name.encode()).hexdigest()[:12], 16)


def frames_from_dataset(paths: Sequence[str], camera: FisheyeCamera, dock: DockModel, mount_z: float = 0.25,
                        scale: float = 0.5, progress: bool = True) -> Dict[str, np.ndarray]:
    """Every readable pair of the datasets under ``paths`` as a keypoint frame set."""
    from tqdm import tqdm  # heavy optional import, only for the progress bar

    ds = load_dataset(list(paths), check_images=True)
    small = camera.scaled(scale)
    kp_d = dock.keypoints()
    out: Dict[str, List] = {k: [] for k in ("image", "keypoints", "visible", "pose", "scene")}
    skipped = 0
    for scene, rec in tqdm(list(ds.records()), disable=not progress, mininterval=5.0, desc="pairs"):
        img = cv2.imread(scene.image_path(rec), cv2.IMREAD_UNCHANGED)
        if img is None or img.ndim != 2 or img.shape != (camera.height, camera.width):
            skipped += 1
            continue
        p_t_b = scene.meta.camera_T_base if scene.meta is not None else None
        b_t_p = p_t_b.inverse() if p_t_b is not None else None
        mount = CameraMount(b_t_p.x if b_t_p else 0.45, b_t_p.y if b_t_p else 0.0, mount_z, 0.0, 0.0,
                            b_t_p.yaw if b_t_p else 0.0)
        base_T_dock = Transform3D.from_quaternion((rec.label_x, rec.label_y, 0.0), quaternion_from_yaw(rec.label_yaw))
        opt_T_dock = mount.base_T_optical.inverse().compose(base_T_dock)
        p_opt = kp_d @ opt_T_dock.R.T + opt_T_dock.t
        vis = dock.keypoint_visibility(camera, opt_T_dock, p_opt)
        px = small.project(p_opt)
        out["image"].append(cv2.resize(img, (small.width, small.height), interpolation=cv2.INTER_AREA))
        out["keypoints"].append(np.where(np.isfinite(px), px, -1.0).astype(np.float32))
        out["visible"].append(vis)
        out["pose"].append(np.array([rec.label_x, rec.label_y, rec.label_yaw]))
        out["scene"].append(_scene_id(scene.name))
    if not out["image"]:
        raise DatasetError("no usable pair (%d skipped: unreadable or not %dx%d)" % (skipped, camera.width,
                                                                                      camera.height))
    n = len(out["image"])
    res = {k: np.stack(v) for k, v in out.items()}
    res["scene"] = np.asarray(out["scene"], np.int64)
    res["condition"] = np.full(n, CONDITIONS.index(RECORDED), np.int8)
    lens = [camera.fx, camera.fy, camera.cx, camera.cy, *camera.distortion, 2 * camera.theta_max]
    res["lens"] = np.tile(np.array(lens), (n, 1))
    res["skipped"] = np.array(skipped)
    return res


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="dataset_keypoints", description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="+", help="dataset (or scene) folders")
    ap.add_argument("--out", required=True, help="output frame set (.npz)")
    ap.add_argument("--camera-info", help="camera_info YAML of the camera that recorded it (default: factory T265)")
    ap.add_argument("--fov", type=float, default=163.0, help="the lens's field of view [deg] (default 163, T265)")
    ap.add_argument("--mount-z", type=float, default=0.25, help="the lens's height above the water line [m]")
    ap.add_argument("--dock", help="dock model (default config/dock.yaml)")
    a = ap.parse_args(argv)
    try:
        cam = camera_from_yaml(a.camera_info, a.fov) if a.camera_info else FisheyeCamera.t265()
        frames = frames_from_dataset(a.data, cam, load_dock_model(a.dock), mount_z=a.mount_z)
    except (OSError, ValueError, DatasetError, yaml.YAMLError) as e:
        print("dataset_keypoints: %s" % e)
        return 1
    np.savez(a.out, **frames)
    print("dataset_keypoints: %d pairs (%d skipped), %d with the dock in view -> %s"
          % (len(frames["image"]), int(frames["skipped"]), int(frames["visible"].any(axis=1).sum()), a.out))
    return 0
