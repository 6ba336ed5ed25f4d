"""SceneCycler: when collect_cycler switches scenes and when it stops."""

from __future__ import annotations

import pytest

from usv_docking.dataset.cycler import FINISH, NEXT_SCENE, WAIT, CyclerError, SceneCycler

pytestmark = pytest.mark.py38


def test_switches_after_pairs_per_scene_and_finishes_at_the_total():
    c = SceneCycler(pairs=250, pairs_per_scene=100)
    assert c.update("", 0) == WAIT  # no scene folder yet
    assert c.update("scene_000", 40) == WAIT
    assert c.update("scene_000", 100) == NEXT_SCENE
    # reports of the old scene while the switch is under way: no second request
    assert c.update("scene_000", 101) == WAIT
    assert c.update("scene_001", 0) == WAIT
    assert c.update("scene_001", 100) == NEXT_SCENE
    assert c.total == 201 and c.scenes == 2
    # the last scene only needs what is left (49), and 250 in all finishes
    assert c.update("scene_002", 48) == WAIT
    assert c.update("scene_002", 49) == FINISH
    assert c.total == 250


def test_rows_are_not_counted_twice_and_never_go_backwards():
    c = SceneCycler(pairs=1000, pairs_per_scene=400)
    c.update("scene_000", 300)
    c.update("scene_000", 200)  # a stale report
    assert c.total == 300
    c.update("scene_000", 300)
    assert c.total == 300


def test_a_failed_switch_may_be_asked_again():
    c = SceneCycler(pairs=1000, pairs_per_scene=10)
    assert c.update("scene_000", 10) == NEXT_SCENE
    assert c.update("scene_000", 11) == WAIT
    c.switch_failed()
    assert c.update("scene_000", 12) == NEXT_SCENE


@pytest.mark.parametrize("pairs,per_scene", [(0, 10), (10, 0), (-1, 5)])
def test_bad_counts_raise(pairs, per_scene):
    with pytest.raises(CyclerError):
        SceneCycler(pairs, per_scene)
