"""The T265 fisheye lens as a model: Kannala-Brandt (equidistant) projection, image circle, camera_info.

Model (OpenCV ``cv2.fisheye`` / ROS ``distortion_model: equidistant``, what
realsense-ros publishes for the T265): a point (x, y, z) in the optical frame
makes the angle ``theta = atan2(hypot(x, y), z)`` with the optical axis and
lands at radius

    theta_d = theta * (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)
    u = cx + fx * theta_d * x / hypot(x, y),   v = cy + fy * theta_d * y / hypot(x, y)

so with zero coefficients ``r = f * theta`` (pure equidistant). ``atan2`` keeps
the model defined behind the lens plane too (theta > 90 deg), which polygon
clipping relies on.

The lens sees out to ``fov / 2`` from the axis (the T265: 163 deg, so an
image circle of about 384 px radius inside the 848 x 800 frame); outside it the
sensor is dark. A Kannala-Brandt polynomial fitted inside that angle bends back
beyond it, so past ``fov / 2`` the model continues along its tangent: the
projection stays monotonic everywhere, and nothing behind the circle folds back
into the image. :meth:`FisheyeCamera.in_view` says whether a pixel or a point is
inside the circle.

This module is what runs on the boat (the estimator reads the camera's own
``camera_info`` with :meth:`FisheyeCamera.from_camera_info`); the simulator
renders with the same class. Pure numpy: no cv2, no rospy.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, List, Optional, Sequence, Tuple

import numpy as np

from usv_docking.geometry import Transform3D, quaternion_from_rpy

__all__ = ["CameraInfo", "CameraMount", "FisheyeCamera", "MAX_IMAGE_SIDE", "R_POSE_OPTICAL", "T265_CALIBRATION"]

#: A factory T265 fisheye1 calibration as realsense-ros publishes it: fx, fy, cx, cy [px],
#: Kannala-Brandt k1..k4, and the lens's 163 deg field of view (Intel's datasheet).
T265_CALIBRATION = {
    "width": 848, "height": 800, "fx": 284.9, "fy": 283.0, "cx": 422.0, "cy": 398.0,
    "distortion": (-0.014, 0.060, -0.055, 0.011), "fov_deg": 163.0,
}


@dataclasses.dataclass(frozen=True)
class CameraInfo:
    """The values of a sensor_msgs/CameraInfo for the intrinsics actually used to render.

    ``K`` (3x3), ``R`` (3x3) and ``P`` (3x4) are row-major flat lists, ``D`` the
    four equidistant coefficients k1..k4, as realsense-ros publishes them.
    """

    width: int
    height: int
    distortion_model: str
    D: List[float]
    K: List[float]
    R: List[float]
    P: List[float]


#: Largest image side a camera may have [px] (the T265: 848 x 800). Beyond it an image, or the
#: per-pixel tables built from the intrinsics, would not fit memory: a checkpoint recording a
#: 2^31 px wide camera asked for 1.5 TiB (found by the checkpoint fuzz target, issue 21).
MAX_IMAGE_SIDE = 8192


class FisheyeCamera:
    """Equidistant fisheye intrinsics with projection, unprojection and per-pixel ray tables.

    Pixel coordinates follow ROS/OpenCV: the centre of the top-left pixel is
    (0, 0), u grows to the right, v downwards.

    :param fov: the lens's full field of view [rad] (the image circle's angle); at most 2 pi.
        The default is the largest angle up to 180 deg over which the polynomial is monotonic.
    :raises ValueError: non-positive size or focal length, a side beyond :data:`MAX_IMAGE_SIDE`,
        not 4 coefficients, or a polynomial that is not increasing up to ``fov / 2``.
    """

    def __init__(self, width: int, height: int, fx: float, fy: float, cx: float, cy: float,
                 distortion: Sequence[float] = (0.0, 0.0, 0.0, 0.0), fov: Optional[float] = None):
        vals = (width, height, fx, fy, cx, cy)
        if not all(math.isfinite(float(v)) for v in vals):
            raise ValueError("camera intrinsics must be finite, got %r" % (vals,))
        if width <= 0 or height <= 0 or fx <= 0.0 or fy <= 0.0:
            raise ValueError("camera needs positive size and focal lengths")
        if width > MAX_IMAGE_SIDE or height > MAX_IMAGE_SIDE:
            raise ValueError("camera of %gx%g px: at most %d px a side" % (width, height, MAX_IMAGE_SIDE))
        k = tuple(float(c) for c in distortion)
        if len(k) != 4 or not all(math.isfinite(c) for c in k):
            raise ValueError("equidistant model takes 4 finite coefficients, got %r" % (distortion,))
        self.width = int(width)
        self.height = int(height)
        self.fx = float(fx)
        self.fy = float(fy)
        self.cx = float(cx)
        self.cy = float(cy)
        self.distortion = k
        grid = np.linspace(0.0, math.pi, 721)
        slope = _slope(grid, k)
        if fov is None:
            bad = np.nonzero(slope <= 0.0)[0]
            self.theta_max = float(grid[bad[0] - 1]) if len(bad) else math.pi
        else:
            if not (math.isfinite(fov) and 0.0 < fov <= 2.0 * math.pi):
                raise ValueError("field of view must be in (0, 2 pi] rad, got %r" % (fov,))
            self.theta_max = min(float(fov) / 2.0, math.pi)
            if np.any(slope[grid <= self.theta_max] <= 0.0):
                raise ValueError("distortion %r is not monotonic up to %.1f deg from the axis"
                                 % (list(k), math.degrees(self.theta_max)))
        self._td_max = float(_poly(self.theta_max, k))
        self._slope_max = float(_slope(self.theta_max, k))

    @classmethod
    def from_fov(cls, width: int, height: int, diagonal_fov_deg: float, cx: float, cy: float,
                 distortion: Sequence[float] = (0.0, 0.0, 0.0, 0.0)) -> "FisheyeCamera":
        """Camera whose farthest image corner (pixel edge) is at half the diagonal FOV [deg]."""
        r_corner = math.hypot(max(cx + 0.5, width - 0.5 - cx), max(cy + 0.5, height - 0.5 - cy))
        theta = math.radians(diagonal_fov_deg) / 2.0
        f = r_corner / _poly(theta, tuple(float(c) for c in distortion))
        return cls(width, height, f, f, cx, cy, distortion, fov=math.radians(diagonal_fov_deg))

    @classmethod
    def from_params(cls, p: Any) -> "FisheyeCamera":
        """From the ``camera`` section of ``sim_boat.yaml`` (``sim.config.CameraParams``)."""
        return cls(p.width, p.height, p.fx, p.fy, p.cx, p.cy, p.distortion, fov=math.radians(p.fov_deg))

    @classmethod
    def from_camera_info(cls, msg: Any, fov: Optional[float] = None) -> "FisheyeCamera":
        """From a sensor_msgs/CameraInfo (or :class:`CameraInfo`), by duck typing.

        :param fov: the lens's field of view [rad]; camera_info does not carry it.
        :raises ValueError: not ``equidistant``/``kannala_brandt``, or unusable values.
        """
        model = str(getattr(msg, "distortion_model", ""))
        if model not in ("equidistant", "kannala_brandt", "fisheye"):
            raise ValueError("camera_info distortion_model %r: the estimator needs equidistant (Kannala-Brandt)"
                             % model)
        K = [float(v) for v in msg.K]
        D = [float(v) for v in msg.D]
        if len(K) != 9 or len(D) < 4:
            raise ValueError("camera_info needs 9 K values and 4 D coefficients, got %d and %d" % (len(K), len(D)))
        return cls(int(msg.width), int(msg.height), K[0], K[4], K[2], K[5], D[:4], fov=fov)

    @classmethod
    def t265(cls) -> "FisheyeCamera":
        """The factory T265 calibration of :data:`T265_CALIBRATION`."""
        c = T265_CALIBRATION
        return cls(c["width"], c["height"], c["fx"], c["fy"], c["cx"], c["cy"], c["distortion"],
                   fov=math.radians(c["fov_deg"]))

    # ------------------------------------------------------------------ model

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def distort(self, theta: np.ndarray) -> np.ndarray:
        """theta_d from theta [rad]; along the tangent beyond ``theta_max``."""
        th = np.asarray(theta, dtype=float)
        inside = _poly(np.minimum(th, self.theta_max), self.distortion)
        return np.where(th > self.theta_max, self._td_max + self._slope_max * (th - self.theta_max), inside)

    def undistort(self, theta_d: np.ndarray, iterations: int = 20) -> np.ndarray:
        """theta [rad] from theta_d, by Newton's method (exact for zero coefficients)."""
        theta_d = np.asarray(theta_d, dtype=float)
        beyond = self.theta_max + (theta_d - self._td_max) / self._slope_max
        if not any(self.distortion):
            return np.where(theta_d > self._td_max, beyond, theta_d)
        k1, k2, k3, k4 = self.distortion
        target = np.minimum(theta_d, self._td_max)
        th = target.copy()
        for _ in range(iterations):
            t2 = th * th
            g = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - target
            dg = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
            th = np.clip(th - g / dg, 0.0, self.theta_max)
        return np.where(theta_d > self._td_max, beyond, th)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) [px] of points (N, 3) [m] in the optical frame.

        Defined for every direction but the exact backward one (theta = pi);
        a point at the optical centre gives NaN. Points need not be in front of
        the lens: check :meth:`theta` or :meth:`in_view` as needed.
        """
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        rxy = np.hypot(x, y)
        theta = np.arctan2(rxy, z)
        td = self.distort(theta)
        with np.errstate(invalid="ignore", divide="ignore"):
            # On the axis theta_d / rxy -> 1 / z; use it to avoid 0/0.
            scale = np.where(rxy > 1e-12, td / np.maximum(rxy, 1e-300), 1.0 / z)
        scale = np.where((rxy <= 1e-12) & (z <= 0.0), np.nan, scale)
        return np.stack([self.cx + self.fx * x * scale, self.cy + self.fy * y * scale], axis=1)

    @staticmethod
    def theta(points: np.ndarray) -> np.ndarray:
        """Angle [rad] between each point (N, 3) and the optical axis."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        return np.arctan2(np.hypot(p[:, 0], p[:, 1]), p[:, 2])

    def unproject(self, pixels: np.ndarray) -> np.ndarray:
        """Unit rays (N, 3) in the optical frame through pixels (N, 2) [px]."""
        px = np.asarray(pixels, dtype=float).reshape(-1, 2)
        xd = (px[:, 0] - self.cx) / self.fx
        yd = (px[:, 1] - self.cy) / self.fy
        td = np.hypot(xd, yd)
        theta = self.undistort(td)
        s = np.sin(theta)
        with np.errstate(invalid="ignore", divide="ignore"):
            f = np.where(td > 1e-12, s / np.maximum(td, 1e-300), 1.0)
        return np.stack([xd * f, yd * f, np.cos(theta)], axis=1)

    def pixel_grid(self, step: int = 1, margin: int = 0) -> Tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (u, v) of a grid that ``cv2.resize`` maps onto the full image.

        Cell ``j`` of a grid downsampled by ``step`` covers full-resolution
        pixels ``j*step .. j*step+step-1``; its centre is at ``j*step + (step-1)/2``,
        which is where ``cv2.resize(INTER_LINEAR)`` puts it. ``margin`` extra
        cells on each side let the upsampled map be interpolated (not clamped)
        at the image border; crop ``margin*step`` pixels after resizing.
        """
        if step < 1 or self.width % step or self.height % step:
            raise ValueError("grid step %d must divide %dx%d" % (step, self.width, self.height))
        off = (step - 1) / 2.0
        u = (np.arange(-margin, self.width // step + margin) * step + off).astype(float)
        v = (np.arange(-margin, self.height // step + margin) * step + off).astype(float)
        return u, v

    def ray_lut(self, step: int = 1, margin: int = 0) -> np.ndarray:
        """Unit rays (rows, cols, 3) float32 in the optical frame for a pixel grid.

        ``step=1, margin=0`` is the full per-pixel table (H, W, 3); see
        :meth:`pixel_grid` for coarser grids.
        """
        u, v = self.pixel_grid(step, margin)
        uu, vv = np.meshgrid(u, v)
        rays = self.unproject(np.stack([uu.ravel(), vv.ravel()], axis=1))
        return rays.reshape(len(v), len(u), 3).astype(np.float32)

    def in_image(self, pixels: np.ndarray) -> np.ndarray:
        """Whether each pixel (N, 2) lies on the sensor (pixel edges included)."""
        px = np.asarray(pixels, dtype=float).reshape(-1, 2)
        with np.errstate(invalid="ignore"):
            return ((px[:, 0] >= -0.5) & (px[:, 0] <= self.width - 0.5)
                    & (px[:, 1] >= -0.5) & (px[:, 1] <= self.height - 0.5))

    def in_view(self, points: np.ndarray) -> np.ndarray:
        """Whether each point (N, 3) in the optical frame is seen: inside the image circle and on the sensor."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        with np.errstate(invalid="ignore"):
            return (self.theta(p) <= self.theta_max) & self.in_image(self.project(p))

    def diagonal_fov(self) -> float:
        """Diagonal field of view [rad]: twice the angle of the farthest corner (pixel edge), at most the lens's."""
        corners = np.array([[-0.5, -0.5], [self.width - 0.5, -0.5], [-0.5, self.height - 0.5],
                            [self.width - 0.5, self.height - 0.5]])
        return 2.0 * min(self.theta_max, float(np.max(self.theta(self.unproject(corners)))))

    def camera_info(self) -> CameraInfo:
        """Values for ``/camera/fisheye1/camera_info`` (distortion_model ``equidistant``)."""
        fx, fy, cx, cy = self.fx, self.fy, self.cx, self.cy
        return CameraInfo(
            width=self.width,
            height=self.height,
            distortion_model="equidistant",
            D=list(self.distortion),
            K=[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            P=[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        )

    def scaled(self, factor: float) -> "FisheyeCamera":
        """The same lens on an image resized by ``factor`` (``cv2.resize`` pixel-centre convention)."""
        f = float(factor)
        w, h = int(round(self.width * f)), int(round(self.height * f))
        return FisheyeCamera(w, h, self.fx * f, self.fy * f, (self.cx + 0.5) * f - 0.5, (self.cy + 0.5) * f - 0.5,
                             self.distortion, fov=2.0 * self.theta_max)

    def __repr__(self) -> str:
        return "FisheyeCamera(%dx%d, f=%.2f/%.2f px, c=(%.1f, %.1f), D=%s, fov=%.1f deg)" % (
            self.width, self.height, self.fx, self.fy, self.cx, self.cy, list(self.distortion),
            math.degrees(2.0 * self.theta_max))


def _poly(theta, k: Tuple[float, ...]):
    k1, k2, k3, k4 = k
    t2 = theta * theta
    return theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))


def _slope(theta, k: Tuple[float, ...]):
    k1, k2, k3, k4 = k
    t2 = np.asarray(theta, dtype=float) ** 2
    return 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))


#: Rotation of the optical frame O in the REP-103 camera frame P: the columns are
#: O's axes in P (x_O = -y_P right, y_O = -z_P down, z_O = x_P forward).
R_POSE_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


class CameraMount:
    """Where the camera sits on the hull: ``B_T_P`` (camera_pose_frame) and ``B_T_O`` (optical)."""

    def __init__(self, x: float, y: float, z: float, roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0):
        self.base_T_pose = Transform3D.from_quaternion((x, y, z), quaternion_from_rpy(roll, pitch, yaw))
        self.pose_T_optical = Transform3D(R_POSE_OPTICAL, (0.0, 0.0, 0.0))
        self.base_T_optical = self.base_T_pose.compose(self.pose_T_optical)

    @classmethod
    def from_params(cls, p: Any) -> "CameraMount":
        """From the ``camera`` section of ``sim_boat.yaml``."""
        return cls(p.mount_x, p.mount_y, p.mount_z, p.mount_roll, p.mount_pitch, p.mount_yaw)

    def world_T_optical(self, world_T_base: Transform3D) -> Transform3D:
        """Pose of the optical frame in the world for a given ``W_T_B``."""
        return world_T_base.compose(self.base_T_optical)

    def world_T_pose(self, world_T_base: Transform3D) -> Transform3D:
        """Pose of camera_pose_frame in the world for a given ``W_T_B``."""
        return world_T_base.compose(self.base_T_pose)

    def points_to_optical(self, world_T_base: Transform3D, points_world: np.ndarray,
                          world_T_optical: Optional[Transform3D] = None) -> np.ndarray:
        """World points (N, 3) [m] expressed in the optical frame."""
        T = world_T_optical if world_T_optical is not None else self.world_T_optical(world_T_base)
        p = np.asarray(points_world, dtype=float).reshape(-1, 3)
        return (p - T.t) @ T.R
