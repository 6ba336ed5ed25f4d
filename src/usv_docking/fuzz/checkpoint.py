"""Fuzz target ``checkpoint``: damaged and crafted NDPE checkpoints through ``load_estimator``.

Two base checkpoints are made in memory: a tiny direct regressor
(``resnet_lite`` 8-32 wide, 32 px input, 16 MC samples) and a keypoint
estimator (:class:`~usv_docking.ndpe.keypoint_model.KeypointNet` (16, 8) with
the dock of ``config/dock.yaml``). Each case takes one and either damages its
file (:data:`FILE_DAMAGE`: 1-3 flipped bits, overwritten bytes, a cut, random
bytes, an empty file, appended bytes, the start of one file on the end of the
other) or crafts it (:data:`CRAFTS`: any metadata field replaced by a value
from :data:`_VALUES` (negative, huge, NaN, wrong types, tensors, lists ...),
deleted or joined by an unknown one; a weight perturbed, made NaN, reshaped,
recast or replaced by a non-tensor; keys renamed or added) and saves it again,
then loads it with :func:`usv_docking.ndpe.estimators.load_estimator` (fp32,
eager, one thread).

Bars: nothing but :class:`~usv_docking.ndpe.preprocess.NdpeError` escapes;
no message repeats torch's advice to file an issue; no estimator loads with
weights other than the ones written (compared by their sha256); no damaged
file loads with metadata other than what was written; every estimator that
loads gives a finite estimate (or, the keypoint one, none) on a test frame.
Crafted metadata that is still valid may load (counted).
"""

from __future__ import annotations

import copy
import io
import os
import random
import shutil
import tempfile
from typing import Any, Callable, Dict, List, Tuple

import numpy as np
import torch

from usv_docking.dock_model import load_dock_model
from usv_docking.fuzz.core import Report
from usv_docking.ndpe.checkpoint import LabelStats, make_checkpoint, state_dict_sha256
from usv_docking.ndpe.estimators import load_estimator
from usv_docking.ndpe.keypoint_estimator import build_checkpoint
from usv_docking.ndpe.keypoint_model import KeypointNet
from usv_docking.ndpe.model import build_model
from usv_docking.ndpe.preprocess import NdpeError, PreprocessError, PreprocessParams

__all__ = ["fuzz_checkpoint", "FILE_DAMAGE", "CRAFTS"]

_CASES = {"full": 900, "smoke": 60}
_KW = {"widths": [8, 8, 16, 16, 32], "hidden": 32, "pool": 2}


def _values() -> List[Any]:
    return [-1, 0, 1, 2, 3, 7, 255, 2 ** 31, 2 ** 63 - 1, 10 ** 30, -10 ** 12, 0.5, -0.0, 1e-300, 1e308,
            float("nan"), float("inf"), -float("inf"), True, False, None, "", "x", "resnet_lite", "vgg19",
            "keypoint_net", "center_square", "horizon_band", "mc_dropout", "usv_docking.ndpe/1", "9" * 1000,
            [], [1, 2, 3], [[1]], [0.0] * 3, [1e308] * 3, [float("nan")] * 3, list(range(64)), {}, {"a": 1},
            torch.zeros(3), torch.tensor(float("nan")), torch.zeros(2, 2, dtype=torch.int64), b"bytes"]


def _paths(obj: Any, prefix: Tuple[Any, ...] = ()) -> List[Tuple[Any, ...]]:
    """Every path to a metadata value (into dicts and lists, not into the weights)."""
    out: List[Tuple[Any, ...]] = []
    if isinstance(obj, dict):
        items: Any = obj.items()
    elif isinstance(obj, list):
        items = enumerate(obj)
    else:
        return out
    for k, v in items:
        p = prefix + (k,)
        out.append(p)
        if p not in (("model_state",), ("int8", "observers")):
            out.extend(_paths(v, p))
    return out


def _parent(ck: Dict[str, Any], path: Tuple[Any, ...]) -> Any:
    node: Any = ck
    for k in path[:-1]:
        node = node[k]
    return node


def _weights(ck: Dict[str, Any], rng: random.Random, floating: bool = True) -> str:
    names = sorted(k for k, v in ck["model_state"].items() if v.is_floating_point() or not floating)
    return rng.choice(names)


def _set_value(ck: Dict[str, Any], rng: random.Random, values: List[Any]) -> str:
    path = rng.choice(_paths(ck))
    _parent(ck, path)[path[-1]] = copy.deepcopy(rng.choice(values))
    return "set %s" % "/".join(map(str, path))


def _delete(ck: Dict[str, Any], rng: random.Random, values: List[Any]) -> str:
    path = rng.choice([p for p in _paths(ck) if isinstance(_parent(ck, p), dict)])
    del _parent(ck, path)[path[-1]]
    return "delete %s" % "/".join(map(str, path))


def _add(ck: Dict[str, Any], rng: random.Random, values: List[Any]) -> str:
    dicts = [()] + [p for p in _paths(ck) if isinstance(_parent(ck, p)[p[-1]], dict) and p != ("model_state",)]
    path = rng.choice(dicts)
    node = ck if not path else _parent(ck, path)[path[-1]]
    node[rng.choice(["flip", "size", "x", "samples", "extra"])] = copy.deepcopy(rng.choice(values))
    return "add to %s" % "/".join(map(str, path))


def _perturb(ck: Dict[str, Any], rng: random.Random, values: List[Any]) -> str:
    k = _weights(ck, rng)
    t = ck["model_state"][k]
    flat = t.view(-1)
    i = rng.randrange(flat.numel())
    flat[i] = flat[i] + rng.choice([1e-6, -0.01, 1.0, 1e3]) * (1.0 + abs(float(flat[i])))
    return "perturb %s[%d]" % (k, i)


def _nan(ck: Dict[str, Any], rng: random.Random, values: List[Any]) -> str:
    k = _weights(ck, rng)
    flat = ck["model_state"][k].view(-1)
    flat[rng.randrange(flat.numel())] = rng.choice([float("nan"), float("inf"), -float("inf")])
    return "non-finite %s" % k


def _reshape(ck: Dict[str, Any], rng: random.Random, values: List[Any]) -> str:
    k = _weights(ck, rng, floating=False)
    shape = list(ck["model_state"][k].shape) or [1]
    shape[rng.randrange(len(shape))] += rng.choice([-1, 1, 7])
    ck["model_state"][k] = torch.zeros([max(0, s) for s in shape])
    return "reshape %s" % k


def _recast(ck: Dict[str, Any], rng: random.Random, values: List[Any]) -> str:
    k = _weights(ck, rng, floating=False)
    dtype = rng.choice([torch.float16, torch.float64, torch.int32, torch.bool, torch.complex64, torch.uint8])
    ck["model_state"][k] = ck["model_state"][k].to(dtype)
    return "recast %s to %s" % (k, dtype)


def _not_a_tensor(ck: Dict[str, Any], rng: random.Random, values: List[Any]) -> str:
    k = _weights(ck, rng, floating=False)
    ck["model_state"][k] = copy.deepcopy(rng.choice([v for v in values if not hasattr(v, "shape")]))
    return "replace %s" % k


def _keys(ck: Dict[str, Any], rng: random.Random, values: List[Any]) -> str:
    state = ck["model_state"]
    k = _weights(ck, rng, floating=False)
    how = rng.choice(["rename", "extra", "int_key", "drop"])
    if how == "rename":
        state[k + ".x"] = state.pop(k)
    elif how == "extra":
        state["extra.weight"] = torch.zeros(3)
    elif how == "int_key":
        state[7] = torch.zeros(1)
    else:
        del state[k]
    return "%s %s" % (how, k)


#: name -> f(checkpoint dict, rng, values) -> what it did (changes the dict in place).
CRAFTS: Dict[str, Callable[[Dict[str, Any], random.Random, List[Any]], str]] = {
    "metadata_value": _set_value, "metadata_deleted": _delete, "metadata_added": _add,
    "weight_perturbed": _perturb, "weight_non_finite": _nan, "weight_reshaped": _reshape,
    "weight_recast": _recast, "weight_not_a_tensor": _not_a_tensor, "weight_keys": _keys,
}
_CRAFT_WEIGHTS = {"metadata_value": 8, "metadata_deleted": 2, "metadata_added": 1}


def _flip(data: bytes, rng: random.Random, other: bytes) -> bytes:
    out = bytearray(data)
    for _ in range(rng.randint(1, 3)):
        out[rng.randrange(len(out))] ^= 1 << rng.randrange(8)
    return bytes(out)


def _overwrite(data: bytes, rng: random.Random, other: bytes) -> bytes:
    n = rng.randint(1, 64)
    i = rng.randrange(len(data))
    return data[:i] + bytes(rng.getrandbits(8) for _ in range(n)) + data[i + n:]


#: name -> f(file bytes, rng, the other base's bytes) -> damaged bytes.
FILE_DAMAGE: Dict[str, Callable[[bytes, random.Random, bytes], bytes]] = {
    "bits_flipped": _flip,
    "bytes_overwritten": _overwrite,
    "cut": lambda d, rng, o: d[:rng.randrange(len(d))],
    "random_bytes": lambda d, rng, o: bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 4096))),
    "empty": lambda d, rng, o: b"",
    "appended": lambda d, rng, o: d + bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 256))),
    "spliced": lambda d, rng, o: d[:rng.randrange(len(d))] + o[rng.randrange(len(o)):],
}


def _bases() -> Dict[str, Dict[str, Any]]:
    torch.manual_seed(0)
    model = build_model("resnet_lite", **_KW).eval()
    reg = make_checkpoint(model, "resnet_lite", _KW, LabelStats((3.0, 0.5, 0.1), (2.0, 1.0, 0.3)),
                          PreprocessParams(size=32), {"epochs": 1}, {"fingerprint": "fuzz"}, {"val_loss": 0.5},
                          {"cov_scale": 2.0})
    kp = build_checkpoint(KeypointNet(16, 8).eval(), load_dock_model())
    return {"regression": reg, "keypoint": kp}


def _saved(ck: Dict[str, Any]) -> bytes:
    buf = io.BytesIO()
    torch.save(ck, buf)
    return buf.getvalue()


def _loaded_weights_sha(est: Any) -> str:
    net = getattr(est, "net", None) or est.model
    return state_dict_sha256(net.state_dict())


def _metadata(kind: str, ck: Dict[str, Any]) -> Any:
    keys = (("labels", "preprocess", "uncertainty", "arch") if kind == "regression"
            else ("arch", "dock", "camera", "mount", "input", "pnp"))
    return repr([ck.get(k) for k in keys])


def fuzz_checkpoint(report: Report, size: str, seed: int) -> None:
    """The ``checkpoint`` target (module docstring)."""
    rng = random.Random(seed)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    work = tempfile.mkdtemp(prefix="usv_docking_fuzz_ckpt_")
    try:
        bases = _bases()
        files = {k: _saved(v) for k, v in bases.items()}
        want_sha = {k: state_dict_sha256(v["model_state"]) for k, v in bases.items()}
        want_meta = {k: _metadata(k, v) for k, v in bases.items()}
        values = _values()
        frame = np.clip(np.random.RandomState(seed % (2 ** 32)).normal(110, 45, (800, 848)), 0, 255).astype(np.uint8)
        crafts = sorted(CRAFTS)
        craft_w = [_CRAFT_WEIGHTS.get(c, 1) for c in crafts]
        path = os.path.join(work, "model.pt")
        for _ in range(_CASES[size]):
            kind = rng.choice(sorted(bases))
            report.cases += 1
            if rng.random() < 0.5:
                how = rng.choice(sorted(FILE_DAMAGE))
                other = files["keypoint" if kind == "regression" else "regression"]
                data = FILE_DAMAGE[how](files[kind], rng, other)
                detail = how
                damaged_file = True
            else:
                how = rng.choices(crafts, craft_w)[0]
                ck = copy.deepcopy(bases[kind])
                try:
                    detail = CRAFTS[how](ck, rng, values)
                except (IndexError, KeyError, ValueError, RuntimeError):  # nothing there to craft
                    report.count("craft_not_applicable")
                    continue
                data = _saved(ck)
                damaged_file = False
            report.count("%s_%s" % (kind, how))
            with open(path, "wb") as f:
                f.write(data)
            try:
                est = load_estimator(path, precision="fp32", jit=False)
            except NdpeError as e:
                report.count("refused")
                if "file an issue" in str(e).lower():
                    report.count("torch_advice_in_message")
                    report.example("%s %s (%s): %s" % (kind, how, detail, e))
                continue
            except Exception as e:  # noqa: BLE001 - the bar: only NdpeError may leave the loader
                report.count("non_ndpe_errors")
                report.example("%s %s (%s): %s: %s" % (kind, how, detail, type(e).__name__, str(e)[:200]))
                continue
            report.count("loaded")
            if _loaded_weights_sha(est) != want_sha[kind]:
                report.count("corrupted_weights_loaded")
                report.example("%s %s (%s): loaded with other weights" % (kind, how, detail))
            if damaged_file and _metadata(kind, est.checkpoint) != want_meta[kind]:
                report.count("damaged_file_loaded_other_metadata")
                report.example("%s %s (%s): loaded with other metadata" % (kind, how, detail))
            if not damaged_file:
                report.count("crafted_but_valid_loaded")
            _judge_estimate(report, est, frame, "%s %s (%s)" % (kind, how, detail), PreprocessError)
    finally:
        torch.set_num_threads(threads)
        shutil.rmtree(work, ignore_errors=True)
    report.zero("non_ndpe_errors", "torch_advice_in_message", "corrupted_weights_loaded",
                "damaged_file_loaded_other_metadata", "bad_estimates")


def _judge_estimate(report: Report, est: Any, frame: np.ndarray, what: str, preprocess_error: type) -> None:
    try:
        e = est.predict(frame, encoding="mono8")
    except preprocess_error:
        report.count("estimate_refused_frame")
        return
    except Exception as err:  # noqa: BLE001 - the bar: a loaded estimator gives an estimate, none, or refuses the frame
        report.count("bad_estimates")
        report.example("%s: predict raised %s: %s" % (what, type(err).__name__, str(err)[:200]))
        return
    if e is None:
        report.count("estimate_none")
        return
    if not (np.all(np.isfinite([e.x, e.y, e.yaw])) and np.all(np.isfinite(e.cov))):
        report.count("bad_estimates")
        report.example("%s: non-finite estimate %s" % (what, (e.x, e.y, e.yaw)))
    else:
        report.count("estimate_finite")
