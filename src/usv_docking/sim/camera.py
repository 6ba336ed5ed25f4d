"""The simulator's side of the bow fisheye camera: the wave-tossed base transform.

The lens model (:class:`~usv_docking.fisheye.FisheyeCamera`, Kannala-Brandt with
its image circle, camera_info) and the mount (:class:`~usv_docking.fisheye.CameraMount`)
live in :mod:`usv_docking.fisheye`, which the boat's estimator uses too; they are
re-exported here for the simulator's modules.

Frames (REP-103 / REP-105 names):

* ``base_link`` B: the hull's geometric centre at the water line, x forward, y left, z up.
* ``camera_pose_frame`` P: the T265's pose frame, REP-103 axes, at the camera;
  ``B_T_P`` is the mount (``mount_x, mount_y, mount_z`` and roll/pitch/yaw).
* ``camera_fisheye1_optical_frame`` O: z forward, x right, y down, at the same
  origin as P (the 3 cm lens offset inside the T265 is ignored).

Pure numpy: no cv2, no rospy.
"""

from __future__ import annotations

from usv_docking.fisheye import R_POSE_OPTICAL, CameraInfo, CameraMount, FisheyeCamera
from usv_docking.geometry import Pose2D, Transform3D, quaternion_from_rpy

__all__ = [
    "R_POSE_OPTICAL",
    "CameraInfo",
    "FisheyeCamera",
    "CameraMount",
    "base_transform",
]

def base_transform(pose: Pose2D, roll: float = 0.0, pitch: float = 0.0, heave: float = 0.0) -> Transform3D:
    """``W_T_B`` in 3-D: the planar pose plus wave roll/pitch [rad] and heave [m] of base_link."""
    return Transform3D.from_quaternion((pose.x, pose.y, heave), quaternion_from_rpy(roll, pitch, pose.yaw))
