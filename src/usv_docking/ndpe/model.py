"""NDPE networks: the paper's VGG-19 regressor and lighter backbones for CPU rollout.

Every network here has the same three parts, named as in torchvision's VGG so
that state_dict keys line up::

    features    convolutional backbone            (B, 1, S, S) -> (B, C, h, w)
    avgpool     nn.AdaptiveAvgPool2d(pool)        -> (B, C, pool, pool), kept spatial:
                                                     the dock's image position is the signal
    classifier  Linear, ReLU, Dropout, Linear, ReLU, Dropout, Linear(hidden, 3)

and regresses the *normalised* label (x, y, yaw) (the paper; de-normalisation
is the checkpoint's label statistics, see :mod:`~usv_docking.ndpe.checkpoint`).

``vgg19`` is the paper's model: torchvision's ``vgg19`` (configuration "E",
no batch norm) with one input channel and three outputs; its keys are
``features.0.weight`` ... ``features.34.bias``, ``classifier.0.weight`` ...
``classifier.6.bias``, so :func:`load_torchvision_vgg19` can start it from
torchvision's ImageNet file (``vgg19-dcbb9e9d.pth``, a plain state_dict the
user supplies; nothing is downloaded and torchvision is never imported).

The lighter backbones (``resnet_lite``, ``mobilenet_lite``, ``vgg19_narrow``)
are written here by hand; ``bench/bench_ndpe_models.py`` measures them and
:data:`LIGHT_BACKBONE` names the one chosen for 30 Hz rollout on a 2-core CPU.

Uncertainty: the head's dropout doubles as Monte-Carlo dropout.
:meth:`NDPENet.forward_mc` runs the backbone and the layers before the first
Dropout once, then repeats the rows for ``n`` stochastic passes, all in one
batched forward, plus one deterministic row (the estimate itself).
"""

from __future__ import annotations

import math
import numbers
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import torch
import torch.nn as nn

from usv_docking.ndpe.preprocess import NdpeError

__all__ = [
    "VGG19_CFG",
    "NDPENet",
    "MODELS",
    "LIGHT_BACKBONE",
    "build_model",
    "check_arch_kwargs",
    "ARCH_KWARGS",
    "make_vgg_features",
    "load_torchvision_vgg19",
    "load_pretrained",
    "count_parameters",
]

#: torchvision's VGG configuration "E" (vgg19): output channels, "M" = 2x2 max-pool.
VGG19_CFG: List[Union[int, str]] = [
    64,
    64,
    "M",
    128,
    128,
    "M",
    256,
    256,
    256,
    256,
    "M",
    512,
    512,
    512,
    512,
    "M",
    512,
    512,
    512,
    512,
    "M",
]


def make_vgg_features(
    cfg: Sequence[Union[int, str]], in_channels: int = 1, width: float = 1.0, batch_norm: bool = False
) -> Tuple[nn.Sequential, int]:
    """torchvision's ``vgg.make_layers``: (features, output channels); ``width`` scales every conv.

    With ``width=1`` and ``batch_norm=False`` the module indices (hence the
    state_dict keys) are exactly torchvision's.
    """
    layers: List[nn.Module] = []
    c = in_channels
    for v in cfg:
        if v == "M":
            layers.append(nn.MaxPool2d(kernel_size=2, stride=2))
            continue
        out = max(1, int(round(int(v) * width)))
        layers.append(nn.Conv2d(c, out, kernel_size=3, padding=1))
        if batch_norm:
            layers.append(nn.BatchNorm2d(out))
        layers.append(nn.ReLU(inplace=True))
        c = out
    return nn.Sequential(*layers), c


def _conv_bn(cin: int, cout: int, k: int = 3, stride: int = 1, groups: int = 1, relu: bool = True) -> List[nn.Module]:
    mods: List[nn.Module] = [nn.Conv2d(cin, cout, k, stride, k // 2, groups=groups, bias=False), nn.BatchNorm2d(cout)]
    if relu:
        mods.append(nn.ReLU(inplace=True))
    return mods


class BasicBlock(nn.Module):
    """ResNet basic block (two 3x3 conv + BN, identity or 1x1 projection shortcut)."""

    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.body = nn.Sequential(*_conv_bn(cin, cout, 3, stride), *_conv_bn(cout, cout, 3, 1, relu=False))
        self.shortcut: nn.Module = (
            nn.Identity() if stride == 1 and cin == cout else nn.Sequential(*_conv_bn(cin, cout, 1, stride, relu=False))
        )
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.relu(self.body(x) + self.shortcut(x))


class InvertedResidual(nn.Module):
    """MobileNet-v2 block: 1x1 expand, 3x3 depthwise, 1x1 project (residual when shapes allow)."""

    def __init__(self, cin: int, cout: int, stride: int, expand: int):
        super().__init__()
        mid = cin * expand
        mods: List[nn.Module] = []
        if expand != 1:
            mods += _conv_bn(cin, mid, 1)
        mods += _conv_bn(mid, mid, 3, stride, groups=mid)
        mods += _conv_bn(mid, cout, 1, relu=False)
        self.body = nn.Sequential(*mods)
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.body(x)
        return x + y if self.residual else y


def make_resnet_features(
    in_channels: int = 1, widths: Sequence[int] = (24, 32, 64, 128, 192), blocks: int = 1
) -> Tuple[nn.Sequential, int]:
    """A small ResNet: stride-2 3x3 stem, then one stride-2 stage per width (224 -> 7 with 5 widths)."""
    mods: List[nn.Module] = list(_conv_bn(in_channels, widths[0], 3, 2))
    c = widths[0]
    for w in widths[1:]:
        mods.append(BasicBlock(c, w, 2))
        for _ in range(blocks - 1):
            mods.append(BasicBlock(w, w, 1))
        c = w
    return nn.Sequential(*mods), c


def make_mobilenet_features(
    in_channels: int = 1, widths: Sequence[int] = (16, 24, 32, 64, 96, 160), expand: int = 4
) -> Tuple[nn.Sequential, int]:
    """A small MobileNet-v2: stride-2 stem, then inverted-residual stages (stride 2 except the 5th)."""
    mods: List[nn.Module] = list(_conv_bn(in_channels, widths[0], 3, 2))
    c = widths[0]
    strides = [2, 2, 2, 1, 2]
    for w, s in zip(widths[1:], strides):
        mods.append(InvertedResidual(c, w, s, expand))
        mods.append(InvertedResidual(w, w, 1, expand))
        c = w
    return nn.Sequential(*mods), c


class NDPENet(nn.Module):
    """Image -> normalised (x, y, yaw): ``features`` -> ``avgpool`` -> flatten -> ``classifier``.

    :param features: the convolutional backbone; ``feat_channels`` its output channels.
    :param pool: side of the adaptive average pool (torchvision's VGG: 7).
    :param hidden: width of the two hidden fully connected layers (VGG: 4096).
    :param dropout: dropout probability of the head (VGG: 0.5); also the MC-dropout rate.
    :param num_outputs: 3 (x, y, yaw).
    """

    def __init__(
        self,
        features: nn.Module,
        feat_channels: int,
        pool: int = 7,
        hidden: int = 4096,
        dropout: float = 0.5,
        num_outputs: int = 3,
    ):
        super().__init__()
        if not 0.0 <= dropout < 1.0:
            raise NdpeError("dropout must be in [0, 1), got %r" % (dropout,))
        self.features = features
        self.avgpool = nn.AdaptiveAvgPool2d((pool, pool))
        self.classifier = nn.Sequential(
            nn.Linear(feat_channels * pool * pool, hidden),
            nn.ReLU(inplace=True),
            nn.Dropout(p=dropout),
            nn.Linear(hidden, hidden),
            nn.ReLU(inplace=True),
            nn.Dropout(p=dropout),
            nn.Linear(hidden, num_outputs),
        )
        self.dropout = float(dropout)
        self.num_outputs = int(num_outputs)

    def forward_features(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 1, S, S) normalised images -> (B, D) flattened pooled features."""
        return torch.flatten(self.avgpool(self.features(x)), 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 1, S, S) normalised images -> (B, 3) normalised (x, y, yaw)."""
        return self.classifier(self.forward_features(x))

    def forward_head_mc(self, f: torch.Tensor, samples: int,
                        head: Optional[nn.Module] = None) -> Tuple[torch.Tensor, torch.Tensor]:
        """Head on features ``f`` (B, D): (deterministic (B, k), MC samples (samples, B, k)).

        The layers before the first Dropout see the B rows once (they are the
        same for every sample); from the first Dropout on the rows are
        repeated ``samples`` times with fresh Bernoulli masks, the first B
        rows stay deterministic (dropout off), so one call gives the estimate
        and its spread. ``head``: a stand-in for ``self.classifier`` with the
        same layer sequence (the int8 copy of :func:`usv_docking.ndpe.quantize.quantized_head`).
        """
        b = f.shape[0]
        x = f
        expanded = False
        for m in self.classifier if head is None else head:
            if isinstance(m, nn.Dropout):
                if not expanded:
                    x = torch.cat([x, x.repeat(samples, 1)], 0)
                    expanded = True
                keep = 1.0 - m.p
                if m.p > 0:
                    mask = torch.empty_like(x[b:]).bernoulli_(keep).div_(keep)
                    x = torch.cat([x[:b], x[b:] * mask], 0)
            else:
                x = m(x)
        if not expanded:  # a head without Dropout: every "sample" equals the estimate
            x = torch.cat([x, x.repeat(samples, 1)], 0)
        return x[:b], x[b:].reshape(samples, b, -1)

    def forward_mc(self, x: torch.Tensor, samples: int) -> Tuple[torch.Tensor, torch.Tensor]:
        """:meth:`forward_head_mc` after one backbone pass."""
        return self.forward_head_mc(self.forward_features(x), samples)


def _init_weights(model: nn.Module, linear: str = "vgg") -> None:
    """Conv: Kaiming (fan-out); BN: identity. Linear: ``vgg`` = N(0, 0.01) as torchvision's VGG
    (right for its 25088- and 4096-wide layers), ``kaiming`` = Kaiming (fan-in) for narrow heads,
    where N(0, 0.01) would shrink the signal ~100x per layer and nothing would train."""
    if any(p.is_meta for p in model.parameters()):
        return  # built on the meta device for its shapes alone (checkpoint validation): nothing to fill
    for m in model.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            if m.bias is not None:
                nn.init.constant_(m.bias, 0)
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.constant_(m.weight, 1)
            nn.init.constant_(m.bias, 0)
        elif isinstance(m, nn.Linear):
            if linear == "vgg":
                nn.init.normal_(m.weight, 0, 0.01)
            else:
                nn.init.kaiming_normal_(m.weight, mode="fan_in", nonlinearity="relu")
            nn.init.constant_(m.bias, 0)
    if linear != "vgg" and isinstance(getattr(model, "classifier", None), nn.Sequential):
        # A small output layer starts every estimate near the label mean (0 after normalisation).
        nn.init.normal_(model.classifier[-1].weight, 0, 0.01)


def vgg19(in_channels: int = 1, num_outputs: int = 3, dropout: float = 0.5, hidden: int = 4096) -> NDPENet:
    """The paper's NDPE: torchvision vgg19 layout (cfg E, no BN, 7x7 pool, 4096-4096-3 head); ~139 M parameters."""
    features, c = make_vgg_features(VGG19_CFG, in_channels)
    net = NDPENet(features, c, pool=7, hidden=hidden, dropout=dropout, num_outputs=num_outputs)
    _init_weights(net)
    return net


def vgg19_narrow(
    in_channels: int = 1, num_outputs: int = 3, dropout: float = 0.5, width: float = 0.25, hidden: int = 512
) -> NDPENet:
    """VGG-19's layout with every conv ``width`` times as wide, with batch norm (trains from scratch)."""
    features, c = make_vgg_features(VGG19_CFG, in_channels, width=width, batch_norm=True)
    net = NDPENet(features, c, pool=7, hidden=hidden, dropout=dropout, num_outputs=num_outputs)
    _init_weights(net, linear="kaiming")
    return net


def resnet_lite(
    in_channels: int = 1,
    num_outputs: int = 3,
    dropout: float = 0.5,
    widths: Sequence[int] = (32, 32, 64, 128, 192),
    blocks: int = 2,
    hidden: int = 256,
    pool: int = 7,
) -> NDPENet:
    """ResNet-18's layout at 1/2 to 3/8 width: 3x3 stride-2 stem, four stride-2 stages of ``blocks``
    basic blocks (224 -> 7), batch norm; the same 3-FC head, 256 wide (~4.8 M parameters, ~19 MB)."""
    features, c = make_resnet_features(in_channels, tuple(widths), blocks)
    net = NDPENet(features, c, pool=pool, hidden=hidden, dropout=dropout, num_outputs=num_outputs)
    _init_weights(net, linear="kaiming")
    return net


def mobilenet_lite(
    in_channels: int = 1,
    num_outputs: int = 3,
    dropout: float = 0.5,
    widths: Sequence[int] = (16, 24, 32, 64, 96, 160),
    expand: int = 4,
    hidden: int = 256,
    pool: int = 7,
) -> NDPENet:
    """A MobileNet-v2-ish backbone (depthwise separable, 224 -> 7), same 3-FC head (narrower)."""
    features, c = make_mobilenet_features(in_channels, tuple(widths), expand)
    net = NDPENet(features, c, pool=pool, hidden=hidden, dropout=dropout, num_outputs=num_outputs)
    _init_weights(net, linear="kaiming")
    return net


#: Architecture registry: name -> builder(**kwargs) -> NDPENet. The name and
#: kwargs are what a checkpoint records, so a model rebuilds from them alone.
MODELS: Dict[str, Callable[..., NDPENet]] = {
    "vgg19": vgg19,
    "resnet_lite": resnet_lite,
    "mobilenet_lite": mobilenet_lite,
    "vgg19_narrow": vgg19_narrow,
}

#: The light backbone chosen by ``bench/bench_ndpe_models.py`` (see docs/ndpe.md for the numbers).
LIGHT_BACKBONE = "resnet_lite"


_HIDDEN = ("int", 1, 16384)  # VGG-19's head: 4096
_POOL = ("int", 1, 32)  # VGG-19: 7
_COMMON = {"in_channels": ("int", 1, 4), "num_outputs": ("int", 1, 64), "dropout": ("fraction", 0.0, 1.0),
           "hidden": _HIDDEN}
#: What each builder's keyword arguments may be: (kind, lo, hi), closed ranges except ``fraction`` ([lo, hi))
#: and ``scale`` ((lo, hi]); ``ints`` is a list of 1 to ``hi`` integers each in [1, 2048]. Checked by
#: :func:`build_model` before a layer exists, so recorded kwargs (a checkpoint's) cannot ask for a negative
#: or absurd layer; the ranges are an order of magnitude beyond every model trained here.
ARCH_KWARGS: Dict[str, Dict[str, Tuple[str, float, float]]] = {
    "vgg19": dict(_COMMON),
    "vgg19_narrow": dict(_COMMON, width=("scale", 0.0, 4.0)),
    "resnet_lite": dict(_COMMON, widths=("ints", 1, 8), blocks=("int", 1, 16), pool=_POOL),
    "mobilenet_lite": dict(_COMMON, widths=("ints", 1, 6), expand=("int", 1, 16), pool=_POOL),
}
_MAX_WIDTH = 2048


def _is_int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def check_arch_kwargs(name: str, kwargs: Mapping[str, Any]) -> Dict[str, Any]:
    """``kwargs`` for architecture ``name`` checked against :data:`ARCH_KWARGS` (ints as int, widths as a tuple).

    :raises NdpeError: an unknown architecture or argument, a value of the wrong type or out of its range.
    """
    if name not in MODELS:
        raise NdpeError("unknown NDPE architecture %r (known: %s)" % (name, ", ".join(sorted(MODELS))))
    if not isinstance(kwargs, Mapping):
        raise NdpeError("arguments of architecture %s must be a mapping, got %s" % (name, type(kwargs).__name__))
    schema = ARCH_KWARGS[name]
    unknown = sorted(str(k) for k in kwargs if k not in schema)
    if unknown:
        raise NdpeError("architecture %s does not take argument(s) %s (it takes %s)"
                        % (name, ", ".join(unknown), ", ".join(sorted(schema))))
    out: Dict[str, Any] = {}
    for k, v in kwargs.items():
        kind, lo, hi = schema[k]
        if kind == "int":
            ok = _is_int(v) and lo <= v <= hi
            want = "an integer in [%d, %d]" % (lo, hi)
            val: Any = int(v) if ok else None
        elif kind == "ints":
            ok = (isinstance(v, (list, tuple)) and lo <= len(v) <= hi
                  and all(_is_int(w) and 1 <= w <= _MAX_WIDTH for w in v))
            want = "a list of %d to %d integers in [1, %d]" % (lo, hi, _MAX_WIDTH)
            val = tuple(int(w) for w in v) if ok else None
        else:
            real = isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(float(v))
            if kind == "fraction":
                ok = real and lo <= float(v) < hi
                want = "a number in [%g, %g)" % (lo, hi)
            else:
                ok = real and lo < float(v) <= hi
                want = "a number in (%g, %g]" % (lo, hi)
            val = float(v) if ok else None
        if not ok:
            raise NdpeError("architecture %s: argument %s must be %s, got %r" % (name, k, want, v))
        out[str(k)] = val
    return out


def build_model(name: str, **kwargs: Any) -> NDPENet:
    """Build architecture ``name`` of :data:`MODELS` with ``kwargs`` (checked by :func:`check_arch_kwargs` first).

    :raises NdpeError: an unknown name, an unknown argument or a value out of its range.
    """
    checked = check_arch_kwargs(name, kwargs)
    return MODELS[name](**checked)


def count_parameters(model: nn.Module) -> int:
    """Number of parameters (weights and biases)."""
    return sum(p.numel() for p in model.parameters())


def _plain_state_dict(obj: Any, path: str) -> Dict[str, torch.Tensor]:
    if isinstance(obj, dict) and "state_dict" in obj and isinstance(obj["state_dict"], dict):
        obj = obj["state_dict"]
    if (
        not isinstance(obj, dict)
        or not obj
        or not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in obj.items())
    ):
        raise NdpeError("%s: not a state_dict (a mapping of parameter names to tensors)" % path)
    # A checkpoint saved from DataParallel / DDP has "module." in front of every key.
    if all(k.startswith("module.") for k in obj):
        obj = {k[len("module.") :]: v for k, v in obj.items()}
    return obj


def load_torchvision_vgg19(model: NDPENet, state_dict: Dict[str, torch.Tensor]) -> Dict[str, List[str]]:
    """Copy torchvision-vgg19-shaped weights into the NDPE ``vgg19`` ``model`` (in place).

    * ``features.*``: copied; the first conv's 3 input channels (RGB) become the
      model's input channels by summing the kernels over RGB, which is exactly
      the RGB net's response to a grey image replicated on R, G and B;
    * ``classifier.0`` and ``classifier.3``: copied when their shapes match;
    * ``classifier.6`` (ImageNet's 1000 classes): left as initialised, since
      regressing 3 numbers is a new task.

    :returns: ``{"loaded": [...], "adapted": [...], "skipped": [...]}`` key lists.
    :raises NdpeError: a feature key is missing or has the wrong shape (not a vgg19 file).
    """
    own = model.state_dict()
    report: Dict[str, List[str]] = {"loaded": [], "adapted": [], "skipped": []}
    new: Dict[str, torch.Tensor] = {}
    for key, target in own.items():
        if key.startswith("classifier.6."):
            report["skipped"].append(key)
            continue
        if key not in state_dict:
            if key.startswith("classifier."):
                report["skipped"].append(key)
                continue
            raise NdpeError("pretrained weights lack %s: not a torchvision vgg19 state_dict?" % key)
        src = state_dict[key].detach().to(dtype=target.dtype)
        if key == "features.0.weight" and src.dim() == 4 and src.shape[1] != target.shape[1]:
            if target.shape[1] != 1:
                raise NdpeError("can adapt the first conv to 1 input channel only, the model has %d" % target.shape[1])
            src = src.sum(dim=1, keepdim=True)
            report["adapted"].append(key)
        if tuple(src.shape) != tuple(target.shape):
            if key.startswith("classifier."):
                report["skipped"].append(key)
                continue
            raise NdpeError(
                "pretrained %s has shape %s, the model needs %s" % (key, tuple(src.shape), tuple(target.shape))
            )
        new[key] = src
        if key not in report["adapted"]:
            report["loaded"].append(key)
    model.load_state_dict(new, strict=False)
    return report


def load_pretrained(model: NDPENet, arch: str, path: str) -> Dict[str, List[str]]:
    """Start ``model`` (architecture ``arch``) from the weight file ``path``.

    For ``vgg19`` a torchvision ImageNet file (see :func:`load_torchvision_vgg19`);
    for any architecture, also an NDPE checkpoint or state_dict of the same
    architecture (matching keys and shapes are copied, ``classifier.6`` too).
    Never downloads anything.

    :raises NdpeError: missing or unreadable file, or weights that do not fit.
    """
    import os

    if not os.path.isfile(path):
        raise NdpeError("pretrained weights %s: no such file" % path)
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch.load raises many types for a bad file
        raise NdpeError("pretrained weights %s: cannot read as a torch file: %s" % (path, e)) from e
    if isinstance(obj, dict) and "model_state" in obj:  # an NDPE checkpoint
        obj = obj["model_state"]
    sd = _plain_state_dict(obj, path)
    if arch == "vgg19" and "features.0.weight" in sd and sd["features.0.weight"].shape[1] == 3:
        return load_torchvision_vgg19(model, sd)
    own = model.state_dict()
    fits = {k: v for k, v in sd.items() if k in own and tuple(v.shape) == tuple(own[k].shape)}
    if not fits:
        raise NdpeError("pretrained weights %s: no parameter fits architecture %s" % (path, arch))
    model.load_state_dict(fits, strict=False)
    return {"loaded": sorted(fits), "adapted": [], "skipped": sorted(set(own) - set(fits))}
