"""The Neural Dock Pose Estimator (NDPE): one fisheye image -> the dock's pose in base_link.

Modules (no rospy anywhere):

* :mod:`~usv_docking.ndpe.preprocess`: the one preprocessing (numpy + OpenCV only);
* :mod:`~usv_docking.ndpe.model`: the paper's VGG-19 regressor and lighter backbones (:func:`build_model`);
* :mod:`~usv_docking.ndpe.uncertainty`: Monte-Carlo-dropout moments in label units;
* :mod:`~usv_docking.ndpe.checkpoint`: self-describing checkpoints (atomic save, validating load);
* :mod:`~usv_docking.ndpe.infer`: :class:`~usv_docking.ndpe.infer.Estimator`, what the ndpe node uses;
* :mod:`~usv_docking.ndpe.train`, :mod:`~usv_docking.ndpe.evaluate`: the ``ndpe_train`` / ``ndpe_eval`` CLIs.

Only the torch-free preprocessing names are imported here, so ``import
usv_docking.ndpe`` stays cheap; import the heavier modules explicitly::

    from usv_docking.ndpe.infer import Estimator
    est = Estimator.load("models/ndpe_resnet_lite.pt")
    x, y, yaw, cov, info = est.predict(image_mono8)
"""

from __future__ import annotations

# Not the function ``preprocess``: that name would hide the submodule of the same name.
from usv_docking.ndpe.preprocess import NdpeError, PreprocessError, PreprocessParams, crop_resize, normalize

__all__ = ["NdpeError", "PreprocessError", "PreprocessParams", "crop_resize", "normalize"]
