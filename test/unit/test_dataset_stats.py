"""Dataset statistics: the numbers on a synthetic table match numpy; the text report and the CLI."""

from __future__ import annotations

import os

import numpy as np
import pytest
import yaml
from test_dataset_fixtures import write_scene

from usv_docking.dataset import stats
from usv_docking.dataset.stats import compute_stats, describe, format_stats
from usv_docking.dataset.store import load_dataset

pytestmark = pytest.mark.py38


def test_describe_matches_numpy():
    rs = np.random.RandomState(0)
    x = rs.gamma(2.0, 1.6, size=501)
    d = describe(x)
    assert d.n == 501
    assert d.mean == pytest.approx(np.mean(x)) and d.std == pytest.approx(np.std(x))
    assert (d.q1, d.median, d.q3) == pytest.approx(tuple(np.percentile(x, [25, 50, 75])))
    assert (d.min, d.max) == (x.min(), x.max())
    empty = describe([])
    assert empty.n == 0 and np.isnan(empty.mean) and empty.format("m") == "no data"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("stats")
    write_scene(str(root / "scene_000"), 40, seed=0)
    write_scene(str(root / "scene_001"), 25, seed=1)
    write_scene(str(root / "scene_002"), 0, seed=2)
    return str(root)


def test_stats_of_a_synthetic_dataset(dataset):
    loaded = load_dataset(dataset)
    st = compute_stats(loaded)
    assert st.pairs == 65 and [s.pairs for s in st.scenes] == [40, 25, 0] and st.augmented_pairs == 0
    d = loaded.column("distance")
    v = loaded.column("speed")
    assert st.distance.mean == pytest.approx(d.mean()) and st.distance.std == pytest.approx(d.std())
    assert st.speed.mean == pytest.approx(v.mean()) and st.speed.median == pytest.approx(np.median(v))
    s0 = st.scenes[0]
    d0 = loaded.scenes[0].column("distance")
    assert s0.distance.mean == pytest.approx(d0.mean()) and s0.distance.q3 == pytest.approx(np.percentile(d0, 75))
    text = format_stats(st)
    assert "scene_001" in text and "65 pairs" in text
    assert ("%.3f +- %.3f m " % (d.mean(), d.std())) in text
    assert "paper:    ~2000 pairs, distance 3.29 +- 2.01 m, speed 0.24 +- 0.16 m/s" in text


def test_stats_cli_text_and_yaml(dataset, capsys):
    assert stats.main([dataset]) == 0
    out = capsys.readouterr().out
    assert "distance:" in out and "speed:" in out
    assert stats.main([dataset, "--yaml", "--no-images"]) == 0
    data = yaml.safe_load(capsys.readouterr().out)
    assert data["pairs"] == 65 and set(data["scenes"]) == {"scene_000", "scene_001", "scene_002"}
    assert stats.main([os.path.join(dataset, "scene_002")]) == 1  # no pairs
