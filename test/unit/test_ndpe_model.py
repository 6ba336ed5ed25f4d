"""NDPE networks: shapes, torchvision-compatible VGG-19 keys, starting from ImageNet weights, MC dropout."""

from __future__ import annotations

import pytest
import torch

from usv_docking.ndpe.model import LIGHT_BACKBONE, MODELS, VGG19_CFG, build_model, load_pretrained
from usv_docking.ndpe.preprocess import NdpeError

# torchvision.models.vgg19's state_dict layout, written out: conv layers sit at
# these indices of `features` (ReLU and MaxPool have no parameters).
TV_CONV_INDICES = [0, 2, 5, 7, 10, 12, 14, 16, 19, 21, 23, 25, 28, 30, 32, 34]


def torchvision_vgg19_shapes(num_classes: int = 1000):
    """{key: shape} of torchvision's vgg19 (3-channel input, ImageNet head)."""
    shapes = {}
    cin = 3
    convs = [v for v in VGG19_CFG if v != "M"]
    for idx, cout in zip(TV_CONV_INDICES, convs):
        shapes["features.%d.weight" % idx] = (cout, cin, 3, 3)
        shapes["features.%d.bias" % idx] = (cout,)
        cin = cout
    for idx, (o, i) in zip((0, 3, 6), ((4096, 512 * 7 * 7), (4096, 4096), (num_classes, 4096))):
        shapes["classifier.%d.weight" % idx] = (o, i)
        shapes["classifier.%d.bias" % idx] = (o,)
    return shapes


@pytest.fixture(scope="module")
def vgg():
    torch.manual_seed(0)
    return build_model("vgg19").eval()


def test_vgg19_keys_match_torchvision_apart_from_in_and_out(vgg):
    ours = {k: tuple(v.shape) for k, v in vgg.state_dict().items()}
    tv = torchvision_vgg19_shapes()
    assert set(ours) == set(tv)
    for k, shape in tv.items():
        if k == "features.0.weight":
            assert ours[k] == (64, 1, 3, 3)
        elif k.startswith("classifier.6."):
            assert ours[k] == (3,) + shape[1:]
        else:
            assert ours[k] == shape, k


def test_vgg19_maps_one_224_image_to_three_numbers(vgg):
    with torch.inference_mode():
        out = vgg(torch.randn(1, 1, 224, 224))
    assert out.shape == (1, 3) and torch.isfinite(out).all()


@pytest.mark.parametrize("name", sorted(n for n in MODELS if n != "vgg19"))
def test_light_backbones_map_a_batch(name):
    m = build_model(name).eval()
    with torch.inference_mode():
        assert m(torch.randn(2, 1, 224, 224)).shape == (2, 3)
        assert m(torch.randn(1, 1, 64, 64)).shape == (1, 3)  # the adaptive pool takes any size
    assert LIGHT_BACKBONE in MODELS


def test_starts_from_a_torchvision_imagenet_file(vgg, tmp_path):
    torch.manual_seed(1)
    fake = {k: torch.randn(*s) * 0.01 for k, s in torchvision_vgg19_shapes().items()}
    path = str(tmp_path / "vgg19-dcbb9e9d.pth")
    torch.save(fake, path)  # torchvision's file is exactly such a plain state_dict
    model = build_model("vgg19")
    before_last = model.classifier[6].weight.detach().clone()
    report = load_pretrained(model, "vgg19", path)
    sd = model.state_dict()
    assert report["adapted"] == ["features.0.weight"]
    assert torch.allclose(sd["features.0.weight"], fake["features.0.weight"].sum(dim=1, keepdim=True))
    for k in ("features.34.weight", "features.34.bias", "classifier.0.weight", "classifier.3.bias"):
        assert torch.equal(sd[k], fake[k]), k
    assert sd["classifier.6.weight"].shape == (3, 4096) and torch.equal(sd["classifier.6.weight"], before_last)
    assert set(report["skipped"]) == {"classifier.6.weight", "classifier.6.bias"}
    # Summing the RGB kernels is the RGB net's answer to a grey image copied on three channels.
    grey = torch.rand(1, 1, 16, 16)
    a = torch.nn.functional.conv2d(
        grey.expand(1, 3, 16, 16), fake["features.0.weight"], fake["features.0.bias"], padding=1
    )
    b = torch.nn.functional.conv2d(grey, sd["features.0.weight"], sd["features.0.bias"], padding=1)
    assert torch.allclose(a, b, atol=1e-5)


def test_pretrained_refuses_what_does_not_fit(tmp_path):
    model = build_model("vgg19_narrow")
    with pytest.raises(NdpeError, match="no such file"):
        load_pretrained(model, "vgg19_narrow", str(tmp_path / "nope.pth"))
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(NdpeError, match="cannot read"):
        load_pretrained(model, "vgg19_narrow", str(bad))
    other = tmp_path / "other.pth"
    torch.save({"foo.weight": torch.zeros(3)}, str(other))
    with pytest.raises(NdpeError, match="no parameter fits"):
        load_pretrained(model, "vgg19_narrow", str(other))


def test_build_model_names_its_errors():
    with pytest.raises(NdpeError, match="unknown NDPE architecture"):
        build_model("resnet50")
    with pytest.raises(NdpeError, match="does not take"):
        build_model("resnet_lite", colour=True)


def test_mc_forward_is_the_estimate_plus_stochastic_samples():
    torch.manual_seed(0)
    m = build_model("resnet_lite", widths=[8, 8, 16, 16, 32], hidden=32, pool=2).eval()
    x = torch.randn(3, 1, 64, 64)
    with torch.inference_mode():
        det, samples = m.forward_mc(x, 8)
        ref = m(x)
    assert det.shape == (3, 3) and samples.shape == (8, 3, 3)
    assert torch.allclose(det, ref, atol=1e-5)  # the first rows are the dropout-off estimate
    assert samples.std(dim=0).min() > 0  # the others differ from pass to pass
    none = build_model("resnet_lite", widths=[8, 8, 16, 16, 32], hidden=32, pool=2, dropout=0.0).eval()
    with torch.inference_mode():
        d0, s0 = none.forward_mc(x, 4)
    assert torch.allclose(s0, d0.expand(4, 3, 3))
