"""The lens model's bounds (the rest of it is exercised through the camera, PnP and keypoint tests)."""

from __future__ import annotations

import pytest

from usv_docking.fisheye import MAX_IMAGE_SIDE, T265_CALIBRATION, FisheyeCamera

pytestmark = pytest.mark.py38


def test_a_camera_larger_than_any_image_that_fits_memory_is_refused():
    c = T265_CALIBRATION
    args = (c["fx"], c["fy"], c["cx"], c["cy"], c["distortion"])
    FisheyeCamera(MAX_IMAGE_SIDE, 800, *args)
    # A keypoint checkpoint recording a 2^31 px wide camera asked for 1.5 TiB (the checkpoint fuzz target).
    for w, h in ((2 ** 31, 800), (848, MAX_IMAGE_SIDE + 1)):
        with pytest.raises(ValueError, match="at most %d px a side" % MAX_IMAGE_SIDE):
            FisheyeCamera(w, h, *args)
