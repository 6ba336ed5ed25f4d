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
4. No estimate (``None``) when fewer than ``pnp.min_keypoints`` keypoints are
   found, PnP fails, or the fit's RMS residual exceeds ``pnp.max_rms_px``: a
   frame without the dock gives nothing rather than a guess.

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
    pnp             {"score_threshold", "min_keypoints", "max_rms_px", "min_inlier_fraction",
                     "min_pixel_sigma", "cov_scale"}: the gates and the covariance scale, tuned on dev frames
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
from usv_docking.fisheye import T265_CALIBRATION, CameraMount, FisheyeCamera
from usv_docking.geometry import Transform3D
from usv_docking.ndpe.checkpoint import read_checkpoint_file
from usv_docking.ndpe.dock_pnp import MIN_KEYPOINTS, solve_dock_pose
from usv_docking.ndpe.infer import Estimate
from usv_docking.ndpe.keypoint_model import INPUT_MEAN, INPUT_STD, KeypointNet, decode
from usv_docking.ndpe.preprocess import NdpeError, PreprocessError

__all__ = ["FORMAT", "KeypointEstimator", "build_checkpoint", "calibrate", "weights_sha256", "DEFAULT_MOUNT"]

FORMAT = "usv_docking.ndpe_keypoints/1"
#: The bow mount of sim_boat.yaml / frames.yaml: 0.45 m ahead of base_link, 0.25 m up, level.
DEFAULT_MOUNT = CameraMount(0.45, 0.0, 0.25)
_PNP_DEFAULTS = {"score_threshold": 0.3, "min_keypoints": MIN_KEYPOINTS, "max_rms_px": 4.0,
                 "min_pixel_sigma": 0.7, "cov_scale": 1.0, "min_inlier_fraction": 0.0}
#: A first pass whose detections span less than this [px, full frame] takes a second look at a
#: full-resolution crop of ZOOM_CROP (rows, columns) around them (:meth:`KeypointEstimator.zoomed`).
ZOOM_MAX_SPAN = 130.0
ZOOM_CROP = (288, 320)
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
    """An estimator checkpoint for a trained network (PnP settings at their defaults until :func:`calibrate`)."""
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
    for k, (lo, hi) in {"score_threshold": (0.0, 1.0), "min_keypoints": (4, 256), "max_rms_px": (0.1, 100.0),
                        "min_pixel_sigma": (0.01, 100.0), "cov_scale": (1e-4, 1e4),
                        "min_inlier_fraction": (0.0, 1.0)}.items():
        if k == "min_inlier_fraction" and isinstance(ckpt["pnp"], Mapping) and k not in ckpt["pnp"]:
            continue  # optional: 0 (no such gate)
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
        self.pnp = {k: float(v) for k, v in ckpt["pnp"].items()}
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
        self._fwd_zoom = None
        #: The last :meth:`predict`'s detections, (pixels (K, 2) in the full frame, scores (K,)), also when
        #: it gave no estimate; None before the first frame. Read-only, for the overlay (ndpe_node).
        self.last_detections = None
        self.jit = bool(jit)
        self._fwd = self._trace((self._h, self._w))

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

    def set_camera_info(self, msg: Any) -> None:
        """:meth:`set_camera` from a sensor_msgs/CameraInfo (the lens's FOV is the trained one's)."""
        try:
            cam = FisheyeCamera.from_camera_info(msg, fov=2 * self.trained_camera.theta_max)
        except ValueError as e:
            raise NdpeError("unusable camera_info: %s" % e) from e
        self.set_camera(cam)

    def _prepare(self, image: np.ndarray, encoding: Optional[str]) -> np.ndarray:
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
        return cv2.resize(a, (self._w, self._h), interpolation=cv2.INTER_AREA)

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
        lo, hi = px[det].min(axis=0), px[det].max(axis=0)
        if np.any(hi - lo > ZOOM_MAX_SPAN):
            return px, score
        ch, cw = ZOOM_CROP
        H, W = image.shape
        c = (lo + hi) / 2.0
        x0 = int(np.clip(round(c[0] - cw / 2), 0, W - cw))
        y0 = int(np.clip(round(c[1] - ch / 2), 0, H - ch))
        if self._fwd_zoom is None:
            self._fwd_zoom = self._trace((ch, cw))
        pz, sz = self._net(image[y0:y0 + ch, x0:x0 + cw], self._fwd_zoom)
        if (sz >= self.pnp["score_threshold"]).sum() < det.sum():
            return px, score
        return pz + [x0, y0], sz

    def predict(self, image: np.ndarray, encoding: Optional[str] = None) -> Optional[Estimate]:
        """The dock in base_link from one frame, or None when the dock is not seen well enough.

        :raises PreprocessError: wrong encoding, dtype or size; a black, saturated or flat frame.
        """
        t0 = time.perf_counter()
        small = self._prepare(image, encoding)
        t1 = time.perf_counter()
        px, score = self.keypoints(small)
        if self.zoom:
            px, score = self.zoomed(np.asarray(image), px, score)
        self.last_detections = (px, score)
        t2 = time.perf_counter()
        res = self.solve(px, score)
        t3 = time.perf_counter()
        if res is None:
            return None
        info = {"model_id": self.model_id, "mc_samples": 0,
                "std": tuple(float(v) for v in np.sqrt(np.maximum(np.diag(res.cov), 0.0))),
                "preprocess_s": t1 - t0, "model_s": t2 - t1, "pnp_s": t3 - t2,
                "keypoints": px, "scores": score, "inliers": res.inliers, "rms_px": res.rms_px}
        return Estimate(float(res.pose[0]), float(res.pose[1]), float(res.pose[2]), res.cov, info)


    def solve(self, px: np.ndarray, score: np.ndarray, pnp: Optional[Mapping[str, float]] = None):
        """The PnP fit of detections under the checkpoint's gates (or ``pnp``): a PnpResult, or None.

        Gates: at least ``min_keypoints`` detections above ``score_threshold``, a fit with at least
        ``min_keypoints`` inliers that are at least ``min_inlier_fraction`` of the detections, and
        an RMS residual over the inliers of at most ``max_rms_px``.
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
        return res


def _frame_camera(lens_row: np.ndarray) -> FisheyeCamera:
    fx, fy, cx, cy, k1, k2, k3, k4, fov = (float(v) for v in lens_row)
    return FisheyeCamera(T265_CALIBRATION["width"], T265_CALIBRATION["height"], fx, fy, cx, cy, (k1, k2, k3, k4),
                         fov=fov)


def run_on_frames(est: KeypointEstimator, frames: Mapping[str, np.ndarray], limit: Optional[int] = None,
                  progress: bool = False):
    """Estimates for labelled frames (each with its own lens): list of Estimate-or-None, in order.

    Full-resolution frames go through :meth:`KeypointEstimator.predict`, exactly what the node
    runs; frames stored at the network's input size skip the resize and the zoomed second look.
    """
    from tqdm import tqdm  # heavy optional import, only for the progress bar

    n = len(frames["image"]) if limit is None else min(limit, len(frames["image"]))
    out = []
    for i in tqdm(range(n), disable=not progress, mininterval=5.0, desc="frames"):
        det = _detections(est, frames, i)
        res = None if det is None else est.solve(*det)
        out.append(None if res is None else Estimate(float(res.pose[0]), float(res.pose[1]), float(res.pose[2]),
                                                     res.cov, {"scores": det[1], "rms_px": res.rms_px}))
    est.camera = est.trained_camera
    return out


#: The gates ``calibrate`` chooses among on the development frames.
TUNE_GRID = {"score_threshold": (0.3, 0.4, 0.5), "max_rms_px": (1.0, 1.5, 2.0, 3.0, 4.0),
             "min_inlier_fraction": (0.0, 0.6, 0.8), "min_keypoints": (5, 6, 8)}


def _detections(est: KeypointEstimator, frames: Mapping[str, np.ndarray], i: int):
    """The network's keypoints for frame ``i`` through the node's path (zoom included where full size)."""
    est.camera = _frame_camera(frames["lens"][i])
    img = frames["image"][i]
    if img.shape == (est.camera.height, est.camera.width):
        try:
            small = est._prepare(img, None)
        except PreprocessError:
            return None
        px, score = est.keypoints(small)
        return est.zoomed(img, px, score) if est.zoom else (px, score)
    return est.keypoints(img)


def calibrate(ckpt: Dict[str, Any], dev: Mapping[str, np.ndarray], limit: int = 2000,
              progress: bool = False, table: Optional[list] = None) -> Dict[str, Any]:
    """Tune the gates and the covariance scale on development frames (never the held-out ones).

    For every combination in :data:`TUNE_GRID` the development frames are fitted; a combination
    is admissible when none of its estimates is confidently wrong (position sigma < 0.5 m with an
    error over 1 m, or any estimate on a frame without the dock) after its own covariance scale
    (the median of e_i^2 / C_ii over the axes set to chi2(1)'s, 0.455). Of those, the one that
    answers the most frames with the dock in view wins (ties: the lower position RMSE).
    ``table``: a list that receives every combination's (threshold, rms, fraction, min keypoints,
    answered, confidently wrong, position RMSE, scale).
    """
    from tqdm import tqdm  # heavy optional import, only for the progress bar

    est = KeypointEstimator(ckpt, jit=True)
    n = min(limit, len(dev["image"]))
    visible = np.asarray(dev["visible"][:n]).any(axis=1)
    dets = [_detections(est, dev, i) for i in tqdm(range(n), disable=not progress, mininterval=5.0, desc="dev")]
    best = None
    for thr in TUNE_GRID["score_threshold"]:
        fits = []
        for i in range(n):
            if dets[i] is None:
                fits.append(None)
                continue
            est.camera = _frame_camera(dev["lens"][i])
            px, score = dets[i]
            w = np.where(score >= thr, score, 0.0)
            n_det = int((w > 0).sum())
            r = None
            if n_det >= 5:
                r = solve_dock_pose(est.camera, est.base_T_optical, est.points, px, w,
                                    min_pixel_sigma=est.pnp["min_pixel_sigma"], cov_scale=1.0)
            fits.append(None if r is None else (r, n_det))
        for rms in TUNE_GRID["max_rms_px"]:
            for frac in TUNE_GRID["min_inlier_fraction"]:
                for kmin in TUNE_GRID["min_keypoints"]:
                    acc = [i for i, f in enumerate(fits) if f is not None and f[0].rms_px <= rms
                           and f[0].inliers.sum() >= kmin and f[0].inliers.sum() >= frac * f[1]]
                    ratios, err_pos, sig = [], [], []
                    for i in acc:
                        r = fits[i][0]
                        t = dev["pose"][i]
                        e = np.array([r.pose[0] - t[0], r.pose[1] - t[1],
                                      math.atan2(math.sin(r.pose[2] - t[2]), math.cos(r.pose[2] - t[2]))])
                        if visible[i]:
                            ratios.extend(e ** 2 / np.maximum(np.diag(r.cov), 1e-12))
                            err_pos.append(math.hypot(e[0], e[1]))
                        sig.append(math.sqrt(max(np.linalg.eigvalsh(r.cov[:2, :2])[-1], 0.0)))
                    if not ratios:
                        continue
                    scale = float(np.clip(np.median(ratios) / 0.4549, 1e-3, 1e3))
                    wrong = sum(1 for i, sg in zip(acc, sig) if sg * math.sqrt(scale) < 0.5
                                and (not visible[i] or math.hypot(fits[i][0].pose[0] - dev["pose"][i][0],
                                                                  fits[i][0].pose[1] - dev["pose"][i][1]) > 1.0))
                    answered = sum(1 for i in acc if visible[i])
                    rmse = math.sqrt(float(np.mean(np.square(err_pos))))
                    key = (wrong == 0, answered, -rmse)
                    if table is not None:
                        table.append((thr, rms, frac, kmin, answered, wrong, rmse, scale))
                    if best is None or key > best[0]:
                        best = (key, {"score_threshold": thr, "max_rms_px": rms, "min_inlier_fraction": frac,
                                      "min_keypoints": kmin, "cov_scale": scale},
                                {"dev_answered": answered, "dev_dock_frames": int(visible.sum()),
                                 "dev_confident_wrong": wrong, "dev_pos_rmse_m": rmse})
    est.camera = est.trained_camera
    ck = dict(ckpt)
    ck["pnp"] = dict(ckpt["pnp"])
    ck["metrics"] = dict(ckpt.get("metrics") or {}, dev_frames=int(n))
    if best is not None:
        ck["pnp"].update(best[1])
        ck["metrics"].update(best[2])
    return ck
