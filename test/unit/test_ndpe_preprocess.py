"""The one NDPE preprocessing: crop, resize, normalise, refusals, and that every user shares it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from usv_docking.ndpe import preprocess as pp
from usv_docking.ndpe.preprocess import NdpeError, PreprocessError, PreprocessParams, crop_resize, normalize, preprocess


def test_t265_frame_keeps_the_central_800x800():
    img = np.zeros((800, 848), dtype=np.uint8)
    img[:, 24:824] = 200  # exactly the centre square bright; the 24 px margins dark
    out = crop_resize(img, PreprocessParams())
    assert out.shape == (224, 224) and out.dtype == np.uint8 and out.flags["C_CONTIGUOUS"]
    assert out.min() == 200 and out.max() == 200  # no dark margin pixel survived
    ref = cv2.resize(img[:, 24:824], (224, 224), interpolation=cv2.INTER_AREA)
    assert np.array_equal(out, ref)


def test_normalise_uses_the_fixed_constants():
    p = PreprocessParams(mean=0.5, std=0.25)
    v = np.array([[0, 255]], dtype=np.uint8)
    assert np.allclose(normalize(v, p), [[-2.0, 2.0]], atol=1e-6)
    x = preprocess(np.full((800, 848), 255, np.uint8), p)
    assert x.shape == (1, 224, 224) and x.dtype == np.float32 and np.allclose(x, 2.0)
    import torch

    t = normalize(torch.from_numpy(v), p)  # the same arithmetic on a tensor (training batches)
    assert isinstance(t, torch.Tensor) and np.allclose(t.numpy(), [[-2.0, 2.0]], atol=1e-6)


def test_colour_input_is_converted_to_grey():
    bgr = np.zeros((60, 70, 3), dtype=np.uint8)
    bgr[..., 0] = 255  # blue in OpenCV order
    grey_bgr = crop_resize(bgr, PreprocessParams(size=32))
    grey_rgb = crop_resize(bgr, PreprocessParams(size=32), encoding="rgb8")  # then it is red
    assert grey_bgr.mean() == pytest.approx(0.114 * 255, abs=1.5)
    assert grey_rgb.mean() == pytest.approx(0.299 * 255, abs=1.5)
    assert crop_resize(bgr[..., :1], PreprocessParams(size=32)).shape == (32, 32)


@pytest.mark.parametrize(
    "image, encoding, words",
    [
        (np.zeros((800, 848), np.float32), None, "uint8"),
        (np.zeros((800, 848), np.uint16), "mono16", "uint8"),
        (np.zeros((800, 848), np.uint8), "mono16", "unsupported image encoding"),
        (np.zeros((800, 848), np.uint8), "bgr8", "needs 3 channel"),
        (np.zeros((800, 848, 2), np.uint8), None, "shape"),
        (np.zeros((2, 800, 848, 1), np.uint8), None, "shape"),
        (np.zeros((4, 848), np.uint8), None, "too small"),
        ([[0, 1], [2, 3]], None, "numpy array"),
    ],
)
def test_bad_images_are_refused_by_name(image, encoding, words):
    with pytest.raises(PreprocessError, match=words):
        preprocess(image, PreprocessParams(), encoding)
    assert issubclass(PreprocessError, NdpeError)


def test_params_round_trip_and_validate():
    p = PreprocessParams(size=128, mean=0.4, std=0.2)
    assert PreprocessParams.from_dict(p.to_dict()) == p
    for bad in (
        {"size": 0},
        {"size": 224.0},
        {"crop": "left"},
        {"std": 0.0},
        {"std": 1e-300},  # every input inf (found by the checkpoint fuzz target)
        {"mean": 1e308},
        {"mean": float("nan")},
        {"interpolation": "cubic"},
    ):
        with pytest.raises(PreprocessError):
            PreprocessParams(**bad)
    with pytest.raises(PreprocessError, match="unknown preprocessing"):
        PreprocessParams.from_dict({"size": 224, "colour": True})


def test_training_evaluation_and_rollout_share_one_function():
    from usv_docking.ndpe import evaluate, infer, train

    for mod in (train, evaluate, infer):
        if hasattr(mod, "crop_resize"):
            assert mod.crop_resize is pp.crop_resize, mod.__name__
        assert mod.normalize is pp.normalize, mod.__name__
    # train and infer are where the pixels actually go through it
    assert train.crop_resize is pp.crop_resize and infer.crop_resize is pp.crop_resize
    assert evaluate.load_images is train.load_images  # evaluation reads images through training's loader


def test_horizon_band_keeps_the_water_line_strip_at_the_output_aspect():
    img = np.zeros((800, 848), dtype=np.uint8)
    img[277:523, :] = 200  # the central 247 rows of 848 columns (384 x 112 has that aspect) bright
    p = PreprocessParams(size=384, crop="horizon_band", height=112)
    assert p.shape == (112, 384)
    out = crop_resize(img, p)
    assert out.shape == (112, 384) and out.flags["C_CONTIGUOUS"]
    ref = cv2.resize(img[276:523, :], (384, 112), interpolation=cv2.INTER_AREA)
    assert np.array_equal(out, ref)
    assert out[2:-2].min() == 200  # the strip fills the input; sky and near water are gone
    assert preprocess(img, p).shape == (1, 112, 384)
    assert PreprocessParams.from_dict(p.to_dict()) == p
    # a band taller than the image keeps the whole height
    assert crop_resize(np.zeros((40, 60), np.uint8), PreprocessParams(size=30, crop="horizon_band", height=40)).shape == (
        40,
        30,
    )


def test_square_params_serialise_as_before_the_height_field():
    assert "height" not in PreprocessParams().to_dict()  # old readers and cache keys unchanged
    assert PreprocessParams.from_dict({"size": 224, "crop": "center_square", "mean": 0.449, "std": 0.226, "interpolation": "area"}).shape == (224, 224)
    for bad in ({"height": 7, "crop": "horizon_band"}, {"height": 100}, {"height": 1.5, "crop": "horizon_band"}):
        with pytest.raises(PreprocessError):
            PreprocessParams(**bad)
    assert PreprocessParams(size=64, height=64).shape == (64, 64)


def test_band_center_moves_the_strip_down_to_the_near_water():
    img = np.arange(800, dtype=np.float64)[:, None].repeat(848, 1)
    img = (img * 255 / 799).astype(np.uint8)  # brightness = row
    p = PreprocessParams(size=288, crop="horizon_band", height=144, band_center=0.61)
    out = crop_resize(img, p)
    ref = cv2.resize(img[276:700], (288, 144), interpolation=cv2.INTER_AREA)  # 424 rows centred on row 488
    assert out.shape == (144, 288) and np.array_equal(out, ref)
    assert PreprocessParams.from_dict(p.to_dict()) == p and p.to_dict()["band_center"] == 0.61
    assert "band_center" not in PreprocessParams(size=64, crop="horizon_band", height=16).to_dict()
    # clamped inside the image
    low = crop_resize(img, PreprocessParams(size=288, crop="horizon_band", height=144, band_center=0.95))
    assert np.array_equal(low, cv2.resize(img[376:800], (288, 144), interpolation=cv2.INTER_AREA))
    for bad in ({"band_center": 1.0, "crop": "horizon_band"}, {"band_center": 0.4}):
        with pytest.raises(PreprocessError):
            PreprocessParams(**bad)
