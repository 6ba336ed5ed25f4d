"""dataset_keypoints: a recorded dataset's ΔT labels become keypoint labels, as a frame set the trainer reads."""

from __future__ import annotations

import numpy as np
import pytest

from usv_docking.dataset.keypoint_frames import CONDITIONS, fingerprint, frames_from_dataset, load_frames, main
from usv_docking.dataset.store import DatasetError
from usv_docking.dock_model import load_dock_model
from usv_docking.fisheye import FisheyeCamera
from usv_docking.sim.explorer import generate


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    d = tmp_path_factory.mktemp("ds")
    generate(str(d), pairs=8, seed=11, pairs_per_scene=8, progress=False)
    return str(d)


def test_labels_follow_from_the_pose_and_land_in_the_image(dataset, tmp_path):
    f = frames_from_dataset([dataset], FisheyeCamera.t265(), load_dock_model(), progress=False)
    n = len(f["image"])
    assert n == 8 and f["image"].shape[1:] == (400, 424)
    assert f["keypoints"].shape == (n, 16, 2) and set(f["condition"].tolist()) == {CONDITIONS.index("recorded")}
    assert f["visible"].any(axis=1).all()  # the explorer keeps the dock in view
    kp = f["keypoints"][f["visible"]]
    assert np.all((kp >= 0) & (kp < [424, 400]))
    # The frame set round-trips through the CLI and the trainer's reader.
    out = str(tmp_path / "rec.npz")
    assert main([dataset, "--out", out]) == 0
    g = load_frames([out])
    assert fingerprint(g) == fingerprint(f)


def test_not_a_frame_set_is_one_clear_error(tmp_path):
    p = tmp_path / "x.npz"
    np.savez(str(p), foo=np.zeros(3))
    with pytest.raises(DatasetError, match="not a keypoint frame set"):
        load_frames([str(p)])


def test_no_dataset_is_a_clean_exit(tmp_path, capsys):
    assert main([str(tmp_path), "--out", str(tmp_path / "o.npz")]) == 1
    assert "dataset_keypoints:" in capsys.readouterr().out
