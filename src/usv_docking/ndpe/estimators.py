"""One loader for every estimator a checkpoint can hold: the keypoint estimator or the direct regressor.

``load_estimator(path)`` reads the checkpoint's ``format`` and returns a
:class:`~usv_docking.ndpe.keypoint_estimator.KeypointEstimator`
(``usv_docking.ndpe_keypoints/1``) or a :class:`~usv_docking.ndpe.infer.Estimator`
(``usv_docking.ndpe/1``, the paper's direct regression). Both give
``predict(image, encoding) -> Estimate``; the keypoint estimator may return
None (the dock not seen) and takes the camera's calibration
(``set_camera_info``).
"""

from __future__ import annotations

from typing import Any, Optional

from usv_docking.ndpe.checkpoint import read_checkpoint_file
from usv_docking.ndpe.infer import Estimator
from usv_docking.ndpe.keypoint_estimator import FORMAT as KEYPOINT_FORMAT
from usv_docking.ndpe.keypoint_estimator import KeypointEstimator, validate

__all__ = ["load_estimator"]


def load_estimator(path: str, device: str = "cpu", precision: str = "auto", mc_samples: Optional[int] = None,
                   num_threads: Optional[int] = None, jit: bool = True) -> Any:
    """The estimator in checkpoint ``path``; NdpeError with one message for a bad file or setting."""
    raw = read_checkpoint_file(path)
    if isinstance(raw, dict) and raw.get("format") == KEYPOINT_FORMAT:
        if num_threads is not None:
            import torch  # already loaded by the checkpoint reader

            torch.set_num_threads(int(num_threads))
        est = KeypointEstimator(validate(raw, path), jit=jit, device=device)
        est.checkpoint["path"] = path
        est.warmup(2)
        return est
    del raw
    return Estimator.load(path, device=device, precision=precision, jit=jit, mc_samples=mc_samples,
                          num_threads=num_threads)
