"""The one NDPE image preprocessing, shared by training, evaluation and the ndpe node.

Pipeline (the paper: "cropped and resized to a 224 x 224 monochrome image using OpenCV")::

    image (H, W) uint8 mono8          the T265 fisheye: 848 x 800
      -> grey                         3-channel input only: cv2 BGR/RGB -> grey
      -> centre crop to a square      side min(H, W): the central 800 x 800 of 848 x 800,
                                      i.e. columns 24 .. 823 (24 px lost on each side)
      -> resize to size x size        cv2.resize(..., interpolation=cv2.INTER_AREA): 800 -> 224
      -> float32 / 255                [0, 1]
      -> (v - mean) / std             fixed constants stored in the checkpoint

The paper's centre square spends most of its pixels on sky and near water: the
dock floats at the water line, a thin strip across the middle of the image. The
second crop, ``horizon_band``, keeps that strip at a higher resolution for the
same pixel count::

      -> horizon band                 the full width W and the central W * height / size
                                      rows (848 x 247 for 384 x 112), i.e. the same aspect
                                      as the output, so nothing is stretched
      -> resize to size x height      cv2.resize(..., INTER_AREA): 848 -> 384 (2.2 source
                                      px per input px, against 3.6 for the 224 square)

The first three steps (:func:`crop_resize`) stay in uint8, so training caches
their output once per dataset (224 x 224 bytes per image) and an epoch never
decodes a PNG; :func:`normalize` is the cheap last step, applied per batch.
:func:`preprocess` is both together, for one image at inference time. All three
are the same function objects in :mod:`~usv_docking.ndpe.train`,
:mod:`~usv_docking.ndpe.evaluate` and :mod:`~usv_docking.ndpe.infer` (a test
asserts it), so the node can never drift from what the model was trained on.

This module imports numpy and OpenCV only (no torch, no rospy).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Dict, Mapping, Optional, Tuple

import cv2
import numpy as np

__all__ = [
    "NdpeError",
    "PreprocessError",
    "PreprocessParams",
    "ENCODINGS",
    "CROPS",
    "to_grey",
    "crop_resize",
    "normalize",
    "preprocess",
]


class NdpeError(Exception):
    """Anything the NDPE cannot use: a bad image, a missing / corrupt / mismatched checkpoint, a bad config."""


class PreprocessError(NdpeError):
    """An image of the wrong dtype, shape or encoding for the NDPE preprocessing."""


#: Encodings (sensor_msgs/Image names) accepted by :func:`to_grey`, with their channel count.
ENCODINGS = {"mono8": 1, "8UC1": 1, "bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4}

#: ImageNet's RGB mean / std averaged over the channels: the grey input the
#: summed-RGB first conv of torchvision's pretrained VGG-19 expects.
IMAGENET_GREY_MEAN = 0.449
IMAGENET_GREY_STD = 0.226


@dataclasses.dataclass(frozen=True)
class PreprocessParams:
    """Preprocessing constants, serialised into every checkpoint.

    :param size: width of the network input [px], and its height for the square crop (the paper: 224).
    :param crop: ``"center_square"``: the central ``min(H, W)`` square (the paper), or
        ``"horizon_band"``: full width, the central rows in the output's aspect.
    :param height: network input height [px] for ``horizon_band`` (0, the default, means square:
        ``size``); must be 0 or ``size`` for ``center_square``.
    :param band_center: the band's centre row as a fraction of the image height (``horizon_band``
        only; 0.5: the middle). Below the middle keeps the near water line: from inside the dock
        the back wall's top edge and foot lie well below the horizon.
    :param mean: subtracted after scaling to [0, 1] (unitless).
    :param std: divided by after subtracting the mean (unitless, > 0).
    :param interpolation: OpenCV resize method name; ``"area"`` (cv2.INTER_AREA).
    """

    size: int = 224
    crop: str = "center_square"
    mean: float = IMAGENET_GREY_MEAN
    std: float = IMAGENET_GREY_STD
    interpolation: str = "area"
    height: int = 0
    band_center: float = 0.5

    @property
    def shape(self) -> Tuple[int, int]:
        """(rows, columns) of :func:`crop_resize`'s output."""
        return (self.height or self.size, self.size)

    def __post_init__(self) -> None:
        if not isinstance(self.size, int) or isinstance(self.size, bool) or not 8 <= self.size <= 4096:
            raise PreprocessError("preprocess size must be an integer in [8, 4096], got %r" % (self.size,))
        if self.crop not in CROPS:
            raise PreprocessError("unknown crop %r (known: %s)" % (self.crop, ", ".join(repr(c) for c in CROPS)))
        if not isinstance(self.height, int) or isinstance(self.height, bool) or not (
            self.height == 0 or 8 <= self.height <= 4096
        ):
            raise PreprocessError("preprocess height must be 0 (square) or an integer in [8, 4096], got %r" % (self.height,))
        if not (isinstance(self.band_center, (int, float)) and 0.0 < self.band_center < 1.0):
            raise PreprocessError("preprocess band_center must be a fraction in (0, 1), got %r" % (self.band_center,))
        if self.crop == "center_square" and self.band_center != 0.5:
            raise PreprocessError("band_center applies to crop 'horizon_band' only")
        if self.crop == "center_square" and self.height not in (0, self.size):
            raise PreprocessError("crop 'center_square' is square: height must be 0 or %d, got %d" % (self.size, self.height))
        if self.interpolation not in _INTERPOLATIONS:
            raise PreprocessError(
                "unknown interpolation %r (known: %s)" % (self.interpolation, ", ".join(sorted(_INTERPOLATIONS)))
            )
        # Bounded, not only finite: pixels are scaled to [0, 1], and a std of 1e-300 or a mean of
        # 1e308 turns every input into inf (found by the checkpoint fuzz target, issue 21).
        if not (isinstance(self.mean, (int, float)) and math.isfinite(self.mean) and abs(self.mean) <= 10.0):
            raise PreprocessError("preprocess mean must be a finite number in [-10, 10], got %r" % (self.mean,))
        if not (isinstance(self.std, (int, float)) and math.isfinite(self.std) and 1e-3 <= self.std <= 1e3):
            raise PreprocessError("preprocess std must be a finite number in [0.001, 1000] (> 0), got %r"
                                  % (self.std,))

    def to_dict(self) -> Dict[str, Any]:
        """Plain mapping (for the checkpoint and JSON).

        ``height`` is left out while it is 0 (square), so square checkpoints and cache keys
        stay what they were before the field existed, and older readers still load them.
        """
        d = dataclasses.asdict(self)
        if not d["height"]:
            del d["height"]
        if d["band_center"] == 0.5:
            del d["band_center"]
        return d

    @classmethod
    def from_dict(cls, d: Optional[Mapping[str, Any]]) -> "PreprocessParams":
        """Inverse of :meth:`to_dict`; unknown or bad keys raise :class:`PreprocessError`."""
        if not isinstance(d, Mapping):
            raise PreprocessError("preprocessing parameters must be a mapping, got %r" % (type(d).__name__,))
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise PreprocessError("unknown preprocessing parameter(s): %s" % ", ".join(unknown))
        try:
            return cls(**dict(d))
        except TypeError as e:
            raise PreprocessError("bad preprocessing parameters %r: %s" % (dict(d), e)) from e


#: The crops :class:`PreprocessParams` knows.
CROPS = ("center_square", "horizon_band")

_INTERPOLATIONS = {"area": cv2.INTER_AREA, "linear": cv2.INTER_LINEAR}


def to_grey(image: Any, encoding: Optional[str] = None) -> np.ndarray:
    """A 2-D uint8 grey view or copy of ``image``.

    :param image: (H, W) uint8, or (H, W, C) uint8 with C = 1, 3 or 4.
    :param encoding: the ROS encoding if known (``mono8``, ``bgr8``, ``rgb8``, ...);
        None assumes mono for 1 channel and OpenCV's BGR order for 3 / 4.
    :raises PreprocessError: wrong type, dtype, shape or an unsupported encoding.
    """
    if not isinstance(image, np.ndarray):
        raise PreprocessError("image must be a numpy array, got %s" % type(image).__name__)
    if image.dtype != np.uint8:
        raise PreprocessError("image must be uint8 (mono8), got dtype %s" % image.dtype)
    if encoding is not None:
        if encoding not in ENCODINGS:
            raise PreprocessError("unsupported image encoding %r (supported: %s)" % (encoding, ", ".join(ENCODINGS)))
        channels = 1 if image.ndim == 2 else (image.shape[2] if image.ndim == 3 else -1)
        if channels != ENCODINGS[encoding]:
            raise PreprocessError(
                "encoding %s needs %d channel(s), image has shape %s" % (encoding, ENCODINGS[encoding], image.shape)
            )
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        grey = image
    elif image.ndim == 3 and image.shape[2] in (3, 4):
        rgb = encoding is not None and encoding.startswith("rgb")
        if image.shape[2] == 3:
            grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY if rgb else cv2.COLOR_BGR2GRAY)
        else:
            grey = cv2.cvtColor(image, cv2.COLOR_RGBA2GRAY if rgb else cv2.COLOR_BGRA2GRAY)
    else:
        raise PreprocessError("image must be (H, W) or (H, W, 1|3|4), got shape %s" % (image.shape,))
    if grey.shape[0] < 8 or grey.shape[1] < 8:
        raise PreprocessError("image is too small: %dx%d" % (grey.shape[1], grey.shape[0]))
    return grey


def crop_resize(image: Any, params: PreprocessParams, encoding: Optional[str] = None) -> np.ndarray:
    """Grey, crop and resize: the cacheable uint8 part of the preprocessing.

    :returns: ``params.shape`` uint8, C-contiguous.
    :raises PreprocessError: see :func:`to_grey`.
    """
    grey = to_grey(image, encoding)
    h, w = grey.shape
    out_h, out_w = params.shape
    if params.crop == "horizon_band":
        rows = min(h, max(1, int(round(w * out_h / float(out_w)))))
        if params.band_center == 0.5:
            y0 = (h - rows) // 2
        else:
            y0 = min(max(0, int(round(params.band_center * h - rows / 2.0))), h - rows)
        region = grey[y0 : y0 + rows, :]
    else:
        s = min(h, w)
        y0, x0 = (h - s) // 2, (w - s) // 2
        region = grey[y0 : y0 + s, x0 : x0 + s]
    if region.shape == (out_h, out_w):
        return np.ascontiguousarray(region)
    return cv2.resize(region, (out_w, out_h), interpolation=_INTERPOLATIONS[params.interpolation])


def normalize(images_uint8: Any, params: PreprocessParams) -> Any:
    """uint8 crops to network input: ``(v / 255 - mean) / std`` as float32.

    Works on a numpy array or a torch tensor of any shape (one image, a batch),
    and returns the same kind, so training normalises batches on the device
    with exactly the arithmetic the node uses.
    """
    scale = 1.0 / (255.0 * params.std)
    offset = params.mean / params.std
    if isinstance(images_uint8, np.ndarray):
        return images_uint8.astype(np.float32) * np.float32(scale) - np.float32(offset)
    # torch tensor: duck-typed so this module does not import torch
    return images_uint8.float() * scale - offset


def preprocess(image: Any, params: PreprocessParams, encoding: Optional[str] = None) -> np.ndarray:
    """The whole preprocessing of one image: :func:`crop_resize` then :func:`normalize`.

    :returns: float32 (1, rows, columns) (``params.shape``), ready to become a batch of one.
    :raises PreprocessError: wrong dtype, shape or encoding.
    """
    return normalize(crop_resize(image, params, encoding), params)[None, :, :]
