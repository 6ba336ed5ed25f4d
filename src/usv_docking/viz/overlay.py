"""The camera overlay: the fisheye frame with the dock model drawn where the stack believes it is.

:func:`draw_overlay` projects the dock model's blocks (their box edges, sampled
so that the fisheye's curvature shows) through the camera's own Kannala-Brandt
model (:class:`usv_docking.fisheye.FisheyeCamera`, from ``camera_info``) at up
to two poses of the dock seen from base_link (B_T_D): this frame's estimate
(cyan) and the filtered belief (orange), and marks the keypoints the estimator
detected (green: above its score threshold, grey: below). A person sees at a
glance whether perception is right: the cyan drawing sits on the blocks in the
image, or it does not.

The output is BGR, ``scale`` times the frame's size (0.5: 424 x 400 for the
T265), which is what an rviz image panel shows anyway, and keeps the cost and
the bandwidth small. ndpe_node calls it only while ``~overlay`` has a
subscriber. cv2 and numpy; no rospy.
"""

from __future__ import annotations

import functools
from typing import List, Optional, Sequence, Tuple

import cv2
import numpy as np

from usv_docking.dock_model import DockModel
from usv_docking.fisheye import FisheyeCamera
from usv_docking.geometry import Pose2D, Transform3D

__all__ = ["BGR", "dock_edges", "project_edges", "draw_overlay"]

#: Colours (B, G, R) of the overlay's drawings.
BGR = {
    "estimate": (255, 255, 0),
    "belief": (0, 140, 255),
    "keypoint": (60, 255, 60),
    "weak_keypoint": (150, 150, 150),
    "text": (255, 255, 255),
}

_SAMPLES_PER_EDGE = 8


@functools.lru_cache(maxsize=4)
def dock_edges(dock: DockModel, samples: int = _SAMPLES_PER_EDGE) -> np.ndarray:
    """Every box edge of the dock's blocks as (E, samples + 1, 3) points [m] in D."""
    edges = []
    for lo, hi in dock.boxes():
        c = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        for a in range(8):
            for b in range(a + 1, 8):
                if np.count_nonzero(c[a] != c[b]) == 1:  # the 12 edges: corners differing in one axis
                    s = np.linspace(0.0, 1.0, samples + 1)[:, None]
                    edges.append(c[a] + s * (c[b] - c[a]))
    return np.array(edges)


def project_edges(camera: FisheyeCamera, base_T_optical: Transform3D, base_T_dock: Pose2D,
                  edges: np.ndarray) -> List[np.ndarray]:
    """The edges' visible runs as pixel polylines (each (n >= 2, 2)) in the full-size frame.

    A run stops where a point leaves the lens's view (behind it, outside the image circle
    or off the sensor), so nothing behind the camera folds back into the picture.
    """
    optical_T_dock = base_T_optical.inverse().compose(Transform3D.from_pose2d(base_T_dock))
    n_e, n_s, _ = edges.shape
    p = edges.reshape(-1, 3) @ optical_T_dock.R.T + optical_T_dock.t
    px = camera.project(p).reshape(n_e, n_s, 2)
    seen = camera.in_view(p).reshape(n_e, n_s)
    runs = []
    for e in range(n_e):
        start = None
        for i in range(n_s + 1):
            ok = i < n_s and seen[e, i]
            if ok and start is None:
                start = i
            elif not ok and start is not None:
                if i - start >= 2:
                    runs.append(px[e, start:i])
                start = None
    return runs


def _polylines(img: np.ndarray, runs: Sequence[np.ndarray], scale: float, colour: Tuple[int, int, int],
               thickness: int) -> None:
    if runs:
        # One rounding for all runs, and no anti-aliasing: thick AA polylines were most of the overlay's cost.
        flat = np.round((np.concatenate(runs) + 0.5) * scale - 0.5).astype(np.int32)
        pts = np.split(flat, np.cumsum([len(r) for r in runs])[:-1])
        cv2.polylines(img, pts, False, colour, thickness, cv2.LINE_8)


def draw_overlay(image: np.ndarray, camera: FisheyeCamera, base_T_optical: Transform3D, dock: DockModel,
                 estimate: Optional[Pose2D] = None, belief: Optional[Pose2D] = None,
                 keypoints: Optional[np.ndarray] = None, scores: Optional[np.ndarray] = None,
                 threshold: float = 0.5, scale: float = 0.5, lines: Sequence[str] = ()) -> np.ndarray:
    """The overlay image (BGR uint8, ``scale`` x the frame's size); see the module docstring.

    :param image: the mono8 frame (H, W) the camera took (its size: ``camera``'s).
    :param estimate, belief: the dock seen from base_link, B_T_D, or None (not drawn).
    :param keypoints: (K, 2) detections [px, full frame] with their ``scores`` (K,).
    :param lines: text drawn in the top-left corner (one string per line).
    """
    a = np.asarray(image)
    if a.ndim != 2 or a.dtype != np.uint8:
        raise ValueError("overlay needs an (H, W) uint8 mono8 frame, got %s %s" % (a.dtype, a.shape))
    if not 0.05 <= scale <= 1.0:
        raise ValueError("overlay scale must be in [0.05, 1], got %r" % (scale,))
    h, w = max(1, int(round(a.shape[0] * scale))), max(1, int(round(a.shape[1] * scale)))
    small = a if scale == 1.0 else cv2.resize(a, (w, h), interpolation=cv2.INTER_AREA)
    out = cv2.cvtColor(small, cv2.COLOR_GRAY2BGR)
    edges = dock_edges(dock)
    thick = max(1, int(round(4 * scale)))
    if belief is not None:
        _polylines(out, project_edges(camera, base_T_optical, belief, edges), scale, BGR["belief"], thick)
    if estimate is not None:
        _polylines(out, project_edges(camera, base_T_optical, estimate, edges), scale, BGR["estimate"], thick)
    if keypoints is not None and scores is not None:
        k = np.asarray(keypoints, dtype=float).reshape(-1, 2)
        s = np.asarray(scores, dtype=float).reshape(-1)
        r = max(2, int(round(8 * scale)))
        for (u, v), sc in zip(k, s):
            if np.isfinite(u) and np.isfinite(v):
                c = (int(round((u + 0.5) * scale - 0.5)), int(round((v + 0.5) * scale - 0.5)))
                strong = sc >= threshold
                cv2.circle(out, c, r if strong else r // 2 + 1, BGR["keypoint" if strong else "weak_keypoint"],
                           max(1, thick // 2 + (1 if strong else 0)), cv2.LINE_AA)
    font = 0.4 if scale <= 0.5 else 0.6
    for i, text in enumerate(lines):
        y = int(16 * font / 0.4) * (i + 1)
        cv2.putText(out, text, (6, y), cv2.FONT_HERSHEY_SIMPLEX, font, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, text, (6, y), cv2.FONT_HERSHEY_SIMPLEX, font, BGR["text"], 1, cv2.LINE_AA)
    return out
