"""ndpe_node in the simulator through rostest (test/rostest/ndpe.test), on a real checkpoint file.

ndpe.test needs ``model:=PATH``. Here it always runs on a tiny untrained
resnet_lite written to tmp_path (96 px input: the wiring does not depend on
the weights, and it keeps the loaded CPU free), and also on the shipped
``models/ndpe.pt`` once that exists.
"""

from __future__ import annotations

import os
import re
import subprocess

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHIPPED = os.path.join(ROOT, "models", "ndpe.pt")


def tiny_checkpoint(path: str) -> str:
    """An untrained, small resnet_lite checkpoint at 96x96 input, as ndpe_train would write it."""
    import torch

    from usv_docking.ndpe.checkpoint import LabelStats, make_checkpoint, save_checkpoint
    from usv_docking.ndpe.model import build_model
    from usv_docking.ndpe.preprocess import PreprocessParams

    kw = {"widths": [8, 8, 16, 16, 32], "hidden": 32, "pool": 3}
    torch.manual_seed(0)
    model = build_model("resnet_lite", **kw).eval()
    ck = make_checkpoint(model, "resnet_lite", kw, LabelStats((3.3, 0.0, 0.0), (2.0, 1.0, 0.5)),
                         PreprocessParams(size=96), {"note": "untrained, test/test_ndpe_node.py"},
                         uncertainty={"samples": 4})
    return save_checkpoint(ck, path)


def int8_checkpoint(path: str) -> str:
    """The tiny checkpoint calibrated for int8 on a few simulator frames (what ``ndpe_quantize --sim`` does)."""
    from usv_docking.ndpe.quantize_cli import main

    plain = tiny_checkpoint(path + ".fp32.pt")
    assert main([plain, "--sim", "--images", "4", "--out", path]) == 0
    return path


def run_rostest(model: str, *args: str) -> None:
    r = subprocess.run(["rostest", "usv_docking", "ndpe.test", "model:=" + model] + list(args), cwd=ROOT,
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600)
    out = re.sub(r"\x1b\[[0-9;]*m", "", r.stdout)
    tail = out[-8000:]
    assert r.returncode == 0, tail
    assert "* RESULT: SUCCESS" in out, tail


def test_ndpe_node_rostest_tiny_checkpoint(tmp_path):
    run_rostest(tiny_checkpoint(str(tmp_path / "tiny_resnet_lite.pt")))


def test_ndpe_node_rostest_int8_checkpoint(tmp_path):
    # A calibrated checkpoint runs in int8 by default (~precision auto) and is wired the same.
    run_rostest(int8_checkpoint(str(tmp_path / "tiny_int8.pt")), "precision:=int8")


@pytest.mark.skipif(not os.path.exists(SHIPPED), reason="models/ndpe.pt is not shipped yet")
def test_ndpe_node_rostest_shipped_model():
    run_rostest(SHIPPED)
