"""SceneCycler: scene after scene in one simulated collection run, until N pairs (no rospy).

``collect.launch sim:=true pairs:=N`` runs ``collect_cycler``, which feeds this
class the data logger's ``/diagnostics`` (the current scene folder and its
rows) and does what it answers:

* ``WAIT``: keep logging;
* ``NEXT_SCENE``: the current scene has ``pairs_per_scene`` rows (or the
  pairs still wanted, if fewer): stop the logger, ask the simulator for a new
  scene (``/sim/new_scene``), let the new odometry arrive, mark the dock
  (``/data_logger/mark_dock``: a new scene folder) and start again;
* ``FINISH``: ``pairs`` rows in all: stop the logger and end the launch.

Rows are counted per scene folder name, so a scene seen again (a resumed
folder) is not counted twice.
"""

from __future__ import annotations

from typing import Dict, Optional

from usv_docking.errors import ConfigurationError

WAIT = "wait"
NEXT_SCENE = "next_scene"
FINISH = "finish"


class CyclerError(ConfigurationError):
    """A pairs / pairs_per_scene value that cannot work."""


class SceneCycler:
    """Decides when to switch scenes and when to stop, from (scene folder, rows) reports."""

    def __init__(self, pairs: int, pairs_per_scene: int):
        if pairs < 1 or pairs_per_scene < 1:
            raise CyclerError("pairs and pairs_per_scene must be >= 1, got %r and %r" % (pairs, pairs_per_scene))
        self.pairs = int(pairs)
        self.pairs_per_scene = int(pairs_per_scene)
        self.rows: Dict[str, int] = {}  # scene folder -> rows last reported
        self.current: Optional[str] = None
        self.switching = False  # NEXT_SCENE answered; waiting for a new folder

    @property
    def total(self) -> int:
        """Rows in all scenes reported so far."""
        return sum(self.rows.values())

    @property
    def scenes(self) -> int:
        return len(self.rows)

    def update(self, scene: str, rows: int) -> str:
        """One report: the logger's current scene folder ('' if none) and its rows."""
        if not scene:
            return WAIT
        if scene != self.current:
            self.current = scene
            self.switching = False
        self.rows[scene] = max(int(rows), self.rows.get(scene, 0))
        if self.total >= self.pairs:
            return FINISH
        if self.switching:
            return WAIT
        wanted_here = min(self.pairs_per_scene, self.rows[scene] + self.pairs - self.total)
        if self.rows[scene] >= wanted_here:
            self.switching = True
            return NEXT_SCENE
        return WAIT

    def switch_failed(self) -> None:
        """The new scene could not be made: the next report may ask again."""
        self.switching = False
