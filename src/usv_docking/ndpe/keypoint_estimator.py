"""Rollout of the keypoint estimator: fisheye frame -> dock keypoints -> fisheye PnP -> pose and covariance.

What runs on the boat (no rospy, nothing from the simulator)::

    from usv_docking.ndpe.keypoint_estimator import KeypointEstimator
    est = KeypointEstimator.load("models/ndpe.pt")      # NdpeError for a bad file
    est.set_camera_info(msg)                            # the T265's own calibration (NdpeError if it disagrees)
    e = est.predict(image_mono8, encoding="mono8")      # PreprocessError for a bad frame
    if e is None: ...                                   # the dock is not seen: no estimate
    x, y, yaw, cov, info = e

1. The 848 x 800 frame is resized to ``input.scale`` (0.5: 424 x 400, ``cv2.INTER_AREA``).
2. :class:`~usv_docking.ndpe.keypoint_model.KeypointNet` gives a heatmap and an
   offset per keypoint of the dock model; each keypoint's peak above
   ``pnp.score_threshold`` is a detection, weighted by its score.
3. :func:`~usv_docking.ndpe.dock_pnp.solve_dock_pose` fits ``B_T_D`` through the
   camera's own Kannala-Brandt model and the mount, with a covariance from
   the residuals times ``pnp.cov_scale`` (calibrated on development frames).
   A term that grows with the dock's distance (:func:`range_covariance`) is added.
4. No estimate (``None``) when fewer than ``pnp.min_keypoints`` keypoints are
   found, PnP fails, the fit's RMS residual exceeds ``pnp.max_rms_px``, the dock
   is further than ``pnp.max_range_m``, the fit's own yaw sigma exceeds
   ``pnp.max_yaw_sigma_deg``, or its inliers are fewer than ``pnp.min_explained`` of
   the keypoints its pose puts in view (:meth:`KeypointEstimator.explained`): a frame
   without the dock gives nothing rather than a guess.

Steps 1-2 are the *full look* (with a second, full-resolution look at a far dock,
:meth:`KeypointEstimator.zoomed`). A frame that follows an answer takes the *tracked
look* instead (:meth:`KeypointEstimator.tracked`): the network on a crop around the
previous answer's detections, at the scale the full look would see the dock at, a
quarter to a third of the pixels. The pose still comes from this frame alone; no
answer, a bad frame, :meth:`~KeypointEstimator.reset_track` or another camera end
the track, and the next frame takes the full look.

Checkpoint (``format: usv_docking.ndpe_keypoints/1``), plain types and tensors
(``torch.load(weights_only=True)``)::

    model_id        "ndpe-kp-<sha256 of the weights, 12 hex>"
    weights_sha256  the full hash; checked against the weights at load
    arch            {"name": "keypoint_net", "num_keypoints": K, "width": w}
    model_state     state_dict
    dock            the dock model (block_size, freeboard, grid, frame)
    camera          the calibration it was trained around (width, height, fx, fy, cx, cy, distortion, fov_deg)
    mount           base_T_optical: {"R": 3x3, "t": 3}
    input           {"scale": 0.5, "mean": 0.45, "std": 0.25}
    pnp             {"score_threshold", "min_keypoints", "max_rms_px", "min_inlier_fraction", "max_range_m",
                     "max_yaw_sigma_deg", "min_explained", "min_pixel_sigma", "cov_scale", "yaw_cov_scale", "range_sigma_10m",
                     "range_yaw_10m_deg"}: the gates and the covariance model, tuned on dev frames
    train, metrics  how it was trained; development-set figures
"""

from __future__ import annotations

import datetime
import hashlib
import math
import time
import warnings
from typing import Any, Dict, Mapping, Optional

import cv2
import numpy as np
import torch

from usv_docking.dock_model import DockModel, DockModelError
from usv_docking.fisheye import CameraMount, FisheyeCamera
from usv_docking.geometry import Transform3D
from usv_docking.ndpe.checkpoint import read_checkpoint_file
from usv_docking.ndpe.dock_pnp import MIN_KEYPOINTS, base_T_dock, solve_dock_pose
from usv_docking.ndpe.infer import Estimate
from usv_docking.ndpe.keypoint_model import INPUT_MEAN, INPUT_STD, KeypointNet, decode
from usv_docking.ndpe.preprocess import NdpeError, PreprocessError

__all__ = ["FORMAT", "KeypointEstimator", "build_checkpoint", "range_covariance", "weights_sha256", "DEFAULT_MOUNT"]

FORMAT = "usv_docking.ndpe_keypoints/1"
#: The bow mount of sim_boat.yaml / frames.yaml: 0.45 m ahead of base_link, 0.25 m up, level.
DEFAULT_MOUNT = CameraMount(0.45, 0.0, 0.25)
_PNP_DEFAULTS = {"score_threshold": 0.3, "min_keypoints": MIN_KEYPOINTS, "max_rms_px": 4.0,
                 "min_pixel_sigma": 0.7, "cov_scale": 1.0, "min_inlier_fraction": 0.0,
                 "max_range_m": 100.0, "range_sigma_10m": 0.0, "range_yaw_10m_deg": 0.0, "yaw_cov_scale": 1.0,
                 "max_yaw_sigma_deg": 180.0, "min_explained": 0.0}
#: Bounds of every pnp setting; the ones after ``cov_scale`` are optional (their default: no such gate / term).
_PNP_BOUNDS = {"score_threshold": (0.0, 1.0), "min_keypoints": (4, 256), "max_rms_px": (0.1, 100.0),
               "min_pixel_sigma": (0.01, 100.0), "cov_scale": (1e-4, 1e4), "min_inlier_fraction": (0.0, 1.0),
               "max_range_m": (0.5, 1000.0), "range_sigma_10m": (0.0, 100.0), "range_yaw_10m_deg": (0.0, 180.0),
               "max_yaw_sigma_deg": (0.01, 180.0), "min_explained": (0.0, 1.0),
               "yaw_cov_scale": (1e-4, 1e4)}
_PNP_OPTIONAL = ("min_inlier_fraction", "max_range_m", "range_sigma_10m", "range_yaw_10m_deg", "yaw_cov_scale",
                 "max_yaw_sigma_deg", "min_explained")
#: A first pass whose detections span less than this [px, full frame] takes a second look at a
#: full-resolution crop of ZOOM_CROP (rows, columns) around them (:meth:`KeypointEstimator.zoomed`).
ZOOM_MAX_SPAN = 130.0
ZOOM_CROP = (288, 320)
#: The tracked look (:meth:`KeypointEstimator.predict` right after an answer): the previous answer's
#: detections, grown by TRACK_MARGIN of their span and TRACK_PAD px on each side, give the region
#: the network looks at, at full resolution in TRACK_ZOOM_CROP when the dock spans at most
#: ZOOM_MAX_SPAN px, else at the input scale in TRACK_CROP (rows, columns of the network's input);
#: a dock too large for either takes the full frame. No answer ends the track.
TRACK_MARGIN = 0.4
TRACK_PAD = 24.0
TRACK_ZOOM_CROP = (224, 256)
TRACK_CROP = (224, 256)
#: How far camera_info may stray from the calibration the model was trained around.
_CAMERA_TOLERANCE = {"f": 0.15, "c": 40.0}


def weights_sha256(state: Mapping[str, torch.Tensor]) -> str:
    """sha256 over the state_dict's names, dtypes, shapes and bytes, in name order."""
    h = hashlib.sha256()
    for k in sorted(state):
        t = state[k].detach().cpu().contiguous()
        h.update(k.encode())
        h.update(str(t.dtype).encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.numpy().tobytes() if t.dtype != torch.bfloat16 else t.float().numpy().tobytes())
    return h.hexdigest()


def _camera_dict(cam: FisheyeCamera) -> Dict[str, Any]:
    return {"width": cam.width, "height": cam.height, "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
            "distortion": list(cam.distortion), "fov_deg": math.degrees(2 * cam.theta_max)}


def _camera_from_dict(d: Mapping[str, Any]) -> FisheyeCamera:
    return FisheyeCamera(int(d["width"]), int(d["height"]), float(d["fx"]), float(d["fy"]), float(d["cx"]),
                         float(d["cy"]), [float(v) for v in d["distortion"]], fov=math.radians(float(d["fov_deg"])))


def build_checkpoint(net: KeypointNet, dock: DockModel, camera: Optional[FisheyeCamera] = None,
                     mount: CameraMount = DEFAULT_MOUNT, scale: float = 0.5,
                     train_info: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
    """An estimator checkpoint for a trained network (PnP settings at their defaults until :func:`~usv_docking.ndpe.keypoint_tuning.calibrate`)."""
    state = {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
    sha = weights_sha256(state)
    cam = camera if camera is not None else FisheyeCamera.t265()
    R = mount.base_T_optical.R
    return {
        "format": FORMAT,
        "model_id": "ndpe-kp-%s" % sha[:12],
        "weights_sha256": sha,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "torch_version": str(torch.__version__),
        "arch": {"name": "keypoint_net", "num_keypoints": int(net.num_keypoints), "width": int(net.width)},
        "model_state": state,
        "dock": {"block_size": dock.block_size, "freeboard": dock.freeboard, "grid": list(dock.grid),
                 "frame": dock.frame},
        "camera": _camera_dict(cam),
        "mount": {"R": [list(map(float, r)) for r in R], "t": [float(v) for v in mount.base_T_optical.t]},
        "input": {"scale": float(scale), "mean": INPUT_MEAN, "std": INPUT_STD},
        "pnp": dict(_PNP_DEFAULTS),
        "train": dict(train_info or {}),
        "metrics": {},
    }


def _num(d: Mapping[str, Any], key: str, lo: float, hi: float, path: str, what: str) -> float:
    v = d.get(key) if isinstance(d, Mapping) else None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)) or not lo <= v <= hi:
        raise NdpeError("keypoint checkpoint %s: %s.%s must be a number in [%g, %g], got %r"
                        % (path, what, key, lo, hi, v))
    return float(v)


def validate(ckpt: Any, path: str) -> Dict[str, Any]:
    """Every field checked with bounds before anything is built; NdpeError naming the file otherwise."""
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise NdpeError("keypoint checkpoint %s: format %r, this software reads %r"
                        % (path, ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__, FORMAT))
    for k in ("model_id", "weights_sha256", "arch", "model_state", "dock", "camera", "mount", "input", "pnp"):
        if k not in ckpt:
            raise NdpeError("keypoint checkpoint %s: missing %r" % (path, k))
    arch = ckpt["arch"]
    if not isinstance(arch, Mapping) or arch.get("name") != "keypoint_net":
        raise NdpeError("keypoint checkpoint %s: unknown architecture %r" % (path, arch))
    _num(arch, "num_keypoints", 1, 256, path, "arch")
    _num(arch, "width", 4, 256, path, "arch")
    _num(ckpt["input"], "scale", 0.05, 1.0, path, "input")
    _num(ckpt["input"], "mean", 0.0, 1.0, path, "input")
    _num(ckpt["input"], "std", 1e-3, 1.0, path, "input")
    for sec in ("dock", "camera", "mount", "input", "pnp"):
        if not isinstance(ckpt[sec], Mapping):
            raise NdpeError("keypoint checkpoint %s: %s must be a mapping, got %s" % (path, sec, type(ckpt[sec]).__name__))
    unknown = set(ckpt["pnp"]) - set(_PNP_DEFAULTS)
    if unknown:
        raise NdpeError("keypoint checkpoint %s: unknown pnp setting(s) %s" % (path, ", ".join(sorted(map(str, unknown)))))
    for k, (lo, hi) in _PNP_BOUNDS.items():
        if k in _PNP_OPTIONAL and k not in ckpt["pnp"]:
            continue  # optional: its default (no such gate or term)
        _num(ckpt["pnp"], k, lo, hi, path, "pnp")
    if not isinstance(ckpt["model_state"], Mapping) or not all(
            isinstance(v, torch.Tensor) for v in ckpt["model_state"].values()):
        raise NdpeError("keypoint checkpoint %s: model_state is not a dict of tensors" % path)
    for v in ckpt["model_state"].values():
        if v.is_floating_point() and not bool(torch.isfinite(v).all()):
            raise NdpeError("keypoint checkpoint %s: the weights hold NaN or infinite values" % path)
    if weights_sha256(ckpt["model_state"]) != ckpt["weights_sha256"] or \
            not str(ckpt["model_id"]).endswith(str(ckpt["weights_sha256"])[:12]):
        raise NdpeError("keypoint checkpoint %s: the weights do not match their recorded hash (damaged file?)" % path)
    try:
        d = ckpt["dock"]
        DockModel(float(d["block_size"]), float(d["freeboard"]), tuple(d["grid"]), str(d.get("frame", "dock")))
        _camera_from_dict(ckpt["camera"])
        R = np.asarray(ckpt["mount"]["R"], dtype=float)
        t = np.asarray(ckpt["mount"]["t"], dtype=float)
        if R.shape != (3, 3) or t.shape != (3,) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) \
                or not np.all(np.abs(t) < 10.0):
            raise ValueError("mount must be a rotation and a translation within 10 m")
    except (KeyError, IndexError, AttributeError, TypeError, ValueError, DockModelError) as e:
        raise NdpeError("keypoint checkpoint %s: %s: %s" % (path, type(e).__name__, e)) from e
    return ckpt


class KeypointEstimator:
    """A loaded keypoint estimator ready for rollout; build with :meth:`load` or :meth:`from_checkpoint`.

    Interface shared with :class:`usv_docking.ndpe.infer.Estimator` where the node
    needs it (``model_id``, ``arch``, ``precision``, ``head_precision``, ``predict``).
    Not thread-safe: call :meth:`predict` from one worker thread.
    """

    method = "keypoints"

    def __init__(self, ckpt: Dict[str, Any], jit: bool = True, device: str = "cpu"):
        if device not in ("cpu", "auto"):
            raise NdpeError("the keypoint estimator runs on cpu, not %r" % device)
        a = ckpt["arch"]
        self.checkpoint = {k: v for k, v in ckpt.items() if k != "model_state"}
        d = ckpt["dock"]
        self.dock = DockModel(float(d["block_size"]), float(d["freeboard"]), tuple(d["grid"]), str(d.get("frame", "dock")))
        self.points = self.dock.keypoints()
        self.trained_camera = _camera_from_dict(ckpt["camera"])
        self.camera = self.trained_camera
        self.base_T_optical = Transform3D(np.asarray(ckpt["mount"]["R"], float), np.asarray(ckpt["mount"]["t"], float))
        self.scale = float(ckpt["input"]["scale"])
        self.mean, self.std = float(ckpt["input"]["mean"]), float(ckpt["input"]["std"])
        self.pnp = dict(_PNP_DEFAULTS, **{k: float(v) for k, v in ckpt["pnp"].items()})
        self.model_id = str(ckpt["model_id"])
        self.precision = "fp32"
        self.head_precision = "fp32"
        self.mc_samples = 0
        net = KeypointNet(int(a["num_keypoints"]), int(a["width"]))
        if len(self.points) != net.num_keypoints:
            raise NdpeError("keypoint checkpoint: %d heatmaps for a dock model with %d keypoints"
                            % (net.num_keypoints, len(self.points)))
        try:
            net.load_state_dict(ckpt["model_state"])
        except RuntimeError as e:
            raise NdpeError("keypoint checkpoint: weights do not fit the architecture: %s"
                            % str(e).splitlines()[0]) from e
        self.net = net.eval().to(memory_format=torch.channels_last)
        self._h = int(round(self.camera.height * self.scale))
        self._w = int(round(self.camera.width * self.scale))
        self.zoom = True
        #: The last :meth:`predict`'s detections, (pixels (K, 2) in the full frame, scores (K,)), also when
        #: it gave no estimate; None before the first frame. Read-only, for the overlay (ndpe_node).
        self.last_detections = None
        #: Look around the previous answer's detections when there is one (:meth:`predict`).
        self.track = True
        self._roi = None  # (lo, hi) full-frame pixels of the last answer's detections, or None
        self.jit = bool(jit)
        self._fwd = self._trace((self._h, self._w))
        # Traced now: the first far dock, or the first tracked frame, must not wait for a trace.
        self._fwd_zoom = self._trace(ZOOM_CROP)
        self._fwd_track_zoom = self._trace(TRACK_ZOOM_CROP)
        self._fwd_track = self._trace(TRACK_CROP)

    def _trace(self, hw):
        """The network traced and frozen for input size ``hw`` (the eager one if that fails or jit is off)."""
        if not self.jit:
            return self.net
        x = torch.zeros((1, 1) + tuple(hw)).contiguous(memory_format=torch.channels_last)
        try:
            with torch.no_grad(), warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                return torch.jit.freeze(torch.jit.trace(self.net, x))
        except (RuntimeError, torch.jit.Error):  # keep working, just slower
            return self.net

    @classmethod
    def load(cls, path: str, device: str = "cpu", jit: bool = True, num_threads: Optional[int] = None,
             warmup: int = 2) -> "KeypointEstimator":
        """Read, validate (bounds, weights hash, finite weights) and prepare a checkpoint."""
        if num_threads is not None:
            torch.set_num_threads(int(num_threads))
        ckpt = validate(read_checkpoint_file(path), path)
        est = cls(ckpt, jit=jit, device=device)
        est.checkpoint["path"] = path
        est.warmup(warmup)
        return est

    @property
    def arch(self) -> str:
        return "keypoint_net(w%d)" % int(self.checkpoint["arch"]["width"])

    @property
    def metrics(self) -> Dict[str, Any]:
        return dict(self.checkpoint.get("metrics") or {})

    def warmup(self, n: int = 2) -> None:
        img = np.full((self.camera.height, self.camera.width), 100, np.uint8)
        img[::7, ::5] = 200  # not flat, so the frame check passes
        for _ in range(max(0, int(n))):
            self.predict(img)
        self.reset_track()

    def reset_track(self) -> None:
        """Forget the previous answer: the next :meth:`predict` looks at the whole frame."""
        self._roi = None

    def set_camera(self, camera: FisheyeCamera) -> None:
        """Use this camera's calibration from now on (NdpeError if it is not the lens the model was trained for)."""
        t = self.trained_camera
        if (camera.width, camera.height) != (t.width, t.height):
            raise NdpeError("camera_info is %dx%d, the model was trained on %dx%d frames"
                            % (camera.width, camera.height, t.width, t.height))
        if abs(camera.fx / t.fx - 1) > _CAMERA_TOLERANCE["f"] or abs(camera.fy / t.fy - 1) > _CAMERA_TOLERANCE["f"] \
                or abs(camera.cx - t.cx) > _CAMERA_TOLERANCE["c"] or abs(camera.cy - t.cy) > _CAMERA_TOLERANCE["c"]:
            raise NdpeError("camera_info (fx %.1f fy %.1f cx %.1f cy %.1f) disagrees with the calibration the model "
                            "was trained around (fx %.1f fy %.1f cx %.1f cy %.1f): retrain for this lens"
                            % (camera.fx, camera.fy, camera.cx, camera.cy, t.fx, t.fy, t.cx, t.cy))
        self.camera = camera
        self.reset_track()

    def set_camera_info(self, msg: Any) -> None:
        """:meth:`set_camera` from a sensor_msgs/CameraInfo (the lens's FOV is the trained one's)."""
        try:
            cam = FisheyeCamera.from_camera_info(msg, fov=2 * self.trained_camera.theta_max)
        except ValueError as e:
            raise NdpeError("unusable camera_info: %s" % e) from e
        self.set_camera(cam)

    def _check(self, image: np.ndarray, encoding: Optional[str]) -> np.ndarray:
        a = np.asarray(image)
        if encoding not in (None, "mono8", "8UC1"):
            raise PreprocessError("unsupported image encoding %r (the estimator wants mono8)" % encoding)
        if a.dtype != np.uint8 or a.ndim != 2:
            raise PreprocessError("need an (H, W) uint8 mono8 image, got %s %s" % (a.dtype, a.shape))
        if a.shape != (self.camera.height, self.camera.width):
            raise PreprocessError("image is %dx%d, the camera is %dx%d" % (a.shape[1], a.shape[0],
                                                                          self.camera.width, self.camera.height))
        sub = a[::8, ::8]
        m, s = float(sub.mean()), float(sub.std())
        if m < 4.0 or m > 250.0 or s < 1.5:
            raise PreprocessError("black, saturated or flat frame (mean %.0f, std %.1f): no estimate" % (m, s))
        return a

    def _net(self, img: np.ndarray, fwd) -> tuple:
        """The network on one uint8 image: keypoint pixels (K, 2) in that image and scores (K,)."""
        x = torch.from_numpy(np.ascontiguousarray(img)).float().div_(255.0).sub_(self.mean).div_(self.std)
        x = x[None, None].contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            heat, off = fwd(x)
        px, score = decode(heat, off)
        return px[0], score[0]

    def keypoints(self, small: np.ndarray):
        """Keypoint pixels (K, 2) in the full frame and scores (K,) for a resized frame."""
        px, score = self._net(small, self._fwd)
        return (px + 0.5) / self.scale - 0.5, score

    def zoomed(self, image: np.ndarray, px: np.ndarray, score: np.ndarray):
        """A second look at a small (far) dock: the network on a full-resolution crop around it.

        The network sees a dock at distance d in the full-resolution crop as it would see one at
        d * scale in a resized frame, which it has learnt; the keypoints come back in full-frame
        pixels with twice the resolution. Used when the first pass's detections span less than
        ``ZOOM_MAX_SPAN`` px; returns (px, score) unchanged otherwise.
        """
        det = score >= self.pnp["score_threshold"]
        if det.sum() < 3:
            return px, score
        lo, hi = _detection_box(px, score, self.pnp["score_threshold"])
        if np.any(hi - lo > ZOOM_MAX_SPAN):
            return px, score
        ch, cw = ZOOM_CROP
        x0, y0 = _window(image.shape, (lo + hi) / 2.0, ch, cw)
        pz, sz = self._net(image[y0:y0 + ch, x0:x0 + cw], self._fwd_zoom)
        if (sz >= self.pnp["score_threshold"]).sum() < det.sum():
            return px, score
        return pz + [x0, y0], sz

    def tracked(self, image: np.ndarray, roi) -> Optional[tuple]:
        """The network on the region of ``roi`` = (lo, hi) full-frame pixels: (px, score, look), or None.

        None when the region (grown by TRACK_MARGIN and TRACK_PAD) does not fit TRACK_CROP at the
        input scale: the dock is large in the frame and the full look is as cheap. A dock that
        spans at most ZOOM_MAX_SPAN px is looked at in full resolution (TRACK_ZOOM_CROP), as
        :meth:`zoomed` does; the network sees each at the scale it does in the full look.
        """
        lo, hi = np.asarray(roi[0], float), np.asarray(roi[1], float)
        span = hi - lo
        need = span * (1.0 + 2.0 * TRACK_MARGIN) + 2.0 * TRACK_PAD
        (zh, zw), (th, tw) = TRACK_ZOOM_CROP, TRACK_CROP
        if span.max() <= ZOOM_MAX_SPAN and need[0] <= zw and need[1] <= zh:
            sc, (ch, cw), fwd, look = 1.0, TRACK_ZOOM_CROP, self._fwd_track_zoom, "tracked_zoom"
        elif need[0] * self.scale <= tw and need[1] * self.scale <= th:
            sc, (ch, cw), fwd, look = self.scale, TRACK_CROP, self._fwd_track, "tracked"
        else:
            return None
        fw, fh = int(round(cw / sc)), int(round(ch / sc))
        x0, y0 = _window(image.shape, (lo + hi) / 2.0, fh, fw)
        crop = image[y0:y0 + fh, x0:x0 + fw]
        if sc != 1.0:
            crop = cv2.resize(crop, (cw, ch), interpolation=cv2.INTER_AREA)
        px, score = self._net(crop, fwd)
        return (px + 0.5) / sc - 0.5 + [x0, y0], score, look

    def look(self, image: np.ndarray, roi=None) -> tuple:
        """Keypoints (K, 2) full-frame, scores (K,) and which look gave them, for a checked frame.

        With ``roi`` (the previous answer's detections) the tracked look; otherwise, or when the
        dock is too large for it, the full look: the resized frame, then :meth:`zoomed`.
        """
        if roi is not None:
            t = self.tracked(image, roi)
            if t is not None:
                return t
        px, score = self.keypoints(cv2.resize(image, (self._w, self._h), interpolation=cv2.INTER_AREA))
        if not self.zoom:
            return px, score, "full"
        pz, sz = self.zoomed(image, px, score)
        return pz, sz, ("full" if pz is px else "full+zoom")

    def predict(self, image: np.ndarray, encoding: Optional[str] = None) -> Optional[Estimate]:
        """The dock in base_link from one frame, or None when the dock is not seen well enough.

        After an answer (``track`` on) the next frame is looked at around that answer's
        detections (:meth:`tracked`); the pose still comes from this frame alone.

        :raises PreprocessError: wrong encoding, dtype or size; a black, saturated or flat frame.
        """
        t0 = time.perf_counter()
        try:
            self._check(image, encoding)
        except PreprocessError:
            self._roi = None
            raise
        image = np.asarray(image)
        t1 = time.perf_counter()
        px, score, look = self.look(image, roi=self._roi if self.track else None)
        self.last_detections = (px, score)
        t2 = time.perf_counter()
        res = self.solve(px, score)
        t3 = time.perf_counter()
        self._roi = None if res is None else _detection_box(px, score, self.pnp["score_threshold"])
        if res is None:
            return None
        info = {"model_id": self.model_id, "mc_samples": 0,
                "std": tuple(float(v) for v in np.sqrt(np.maximum(np.diag(res.cov), 0.0))),
                "preprocess_s": t1 - t0, "model_s": t2 - t1, "pnp_s": t3 - t2, "look": look,
                "keypoints": px, "scores": score, "inliers": res.inliers, "rms_px": res.rms_px}
        return Estimate(float(res.pose[0]), float(res.pose[1]), float(res.pose[2]), res.cov, info)


    def solve(self, px: np.ndarray, score: np.ndarray, pnp: Optional[Mapping[str, float]] = None):
        """The PnP fit of detections under the checkpoint's gates (or ``pnp``): a PnpResult, or None.

        Gates: at least ``min_keypoints`` detections above ``score_threshold``, a fit with at least
        ``min_keypoints`` inliers that are at least ``min_inlier_fraction`` of the detections, an
        RMS residual over the inliers of at most ``max_rms_px``, and a dock no further than
        ``max_range_m``, whose yaw the fit itself pins down to ``max_yaw_sigma_deg`` (its own
        residual-scatter sigma, before the calibrated scales: far away the dock's heading rests on
        a pixel or two of perspective, and a fit that says so is refused rather than answered).
        The covariance is the fit's (its yaw row and column scaled by ``yaw_cov_scale``) plus
        :func:`range_covariance`.
        """
        p = self.pnp if pnp is None else pnp
        w = np.where(score >= p["score_threshold"], score, 0.0)
        n_det = int((w > 0).sum())
        if n_det < int(p["min_keypoints"]):
            return None
        res = solve_dock_pose(self.camera, self.base_T_optical, self.points, px, w,
                              min_pixel_sigma=p["min_pixel_sigma"], cov_scale=p["cov_scale"])
        if res is None:
            return None
        n_in = int(res.inliers.sum())
        if res.rms_px > p["max_rms_px"] or n_in < int(p["min_keypoints"]) \
                or n_in < p.get("min_inlier_fraction", 0.0) * n_det:
            return None
        d = math.hypot(float(res.pose[0]), float(res.pose[1]))
        if d > p.get("max_range_m", _PNP_DEFAULTS["max_range_m"]):
            return None
        yaw_sigma = math.degrees(math.sqrt(max(float(res.cov[2, 2]), 0.0) / p["cov_scale"]))
        if yaw_sigma > p.get("max_yaw_sigma_deg", _PNP_DEFAULTS["max_yaw_sigma_deg"]):
            return None
        if p.get("min_explained", 0.0) > 0.0 and self.explained(res) < p["min_explained"]:
            return None
        k = np.array([1.0, 1.0, math.sqrt(p.get("yaw_cov_scale", 1.0))])
        extra = range_covariance(d, p.get("range_sigma_10m", 0.0), p.get("range_yaw_10m_deg", 0.0))
        return res._replace(cov=res.cov * np.outer(k, k) + extra)


    def explained(self, res) -> float:
        """The share of the keypoints the fitted pose says are in view (and behind no block) that the fit rests on.

        A right pose explains what it predicts: nearly every keypoint it puts in view is among
        its inliers. A pose made up from a few confused detections (glare taken for a block, two
        corners swapped) puts keypoints in view that the network did not find.
        """
        opt_T_dock = self.base_T_optical.inverse().compose(base_T_dock(res.full))
        seen = self.dock.keypoint_visibility(self.camera, opt_T_dock)
        return float((res.inliers & seen).sum()) / max(int(seen.sum()), 1)


def _detection_box(px: np.ndarray, score: np.ndarray, thr: float):
    """(lo, hi) full-frame pixels spanned by the detections at or above ``thr``."""
    det = px[score >= thr]
    return det.min(axis=0), det.max(axis=0)


def _window(shape, centre: np.ndarray, h: int, w: int):
    """Top-left corner (x0, y0) of the h x w window centred on ``centre`` (x, y), kept inside a frame of ``shape``."""
    H, W = shape
    return (int(np.clip(round(centre[0] - w / 2.0), 0, W - w)), int(np.clip(round(centre[1] - h / 2.0), 0, H - h)))


def range_covariance(distance: float, sigma_10m: float, yaw_10m_deg: float) -> np.ndarray:
    """The (3, 3) covariance that grows with the dock's distance d, added to the fit's own.

    The fit's covariance comes from its residuals: it sees the keypoints' scatter about the
    fitted pose, not an error they share. A far dock is a few tens of pixels wide, so a small
    error common to all its keypoints (blur, a keypoint hidden behind a slab and guessed) moves
    the range by a fraction that grows with d, on a distance that grows with d. This term
    models it as (sigma_10m (d / 10 m)^3)^2 on x and y and (yaw_10m_deg (d / 10 m)^3)^2 on yaw;
    both are tuned on development frames (:func:`~usv_docking.ndpe.keypoint_tuning.calibrate`).
    """
    f = (max(float(distance), 0.0) / 10.0) ** 3
    return np.diag([(sigma_10m * f) ** 2, (sigma_10m * f) ** 2, (math.radians(yaw_10m_deg) * f) ** 2])
