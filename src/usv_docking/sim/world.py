"""The simulated world's content: the U dock of 16 floating cubes and a seeded, randomised scene.

Dock frame D (DESIGN.md): the pose ``base_link`` has when the boat sits docked.
x points INTO the dock, y left, z up, origin at the water line in the centre of
the 1.5 x 1.5 m docking area. The 2.5 x 2.5 m footprint is a 5 x 5 grid of
0.5 m cells; the docking area is the 3 x 3 cells at the open side, so:

* the opening is at negative x: the docking area spans x in [-0.75, 0.75],
  y in [-0.75, 0.75] and is open at x = -0.75;
* the back wall is two cubes deep: x in [0.75, 1.75], y in [-1.25, 1.25]
  (10 cubes);
* the two arms are one cube wide: x in [-0.75, 0.75], y in [0.75, 1.25] and
  [-1.25, -0.75] (3 cubes each).

10 + 3 + 3 = 16 cubes, 2.5 x 2.5 m footprint, exactly the paper's dock. A
docked 1.1 m hull centred at D has 0.2 m to spare at the bow and 0.36 m at
each side. The cubes float with ``freeboard`` metres above the water line.

:class:`Scene` is plain data (numpy only, no cv2): the dock pose in the world,
colours/brightness, sun, and the shoreline features; :class:`~usv_docking.sim.render.Renderer`
turns it into textures. ``Scene.random(seed)`` draws everything from the
ranges in ``sim_world.yaml`` so a model cannot learn the pose from one fixed
background.
"""

from __future__ import annotations

import dataclasses
import math
from typing import List, Optional, Tuple

import numpy as np

from usv_docking.geometry import Pose2D
from usv_docking.sim.config import DockParams, SceneParams, WorldConfig, load_world_config

__all__ = ["DockLayout", "ShoreFeature", "Scene", "DOCK_GRID"]

#: The paper's dock as a 5 x 5 occupancy grid: row i runs along +x of D (row 0
#: is the open side), column j from +y (j = 0) to -y; '#' = cube, '.' = docking area.
DOCK_GRID = (
    "#...#",
    "#...#",
    "#...#",
    "#####",
    "#####",
)


@dataclasses.dataclass(frozen=True)
class DockLayout:
    """Geometry of the dock in its own frame D (see the module docstring)."""

    block_size: float
    freeboard: float

    @classmethod
    def from_params(cls, p: DockParams) -> "DockLayout":
        """From the ``dock`` section of ``sim_world.yaml``."""
        return cls(p.block_size, p.freeboard)

    def _cells(self) -> List[Tuple[int, int]]:
        return [(i, j) for i, row in enumerate(DOCK_GRID) for j, c in enumerate(row) if c == "#"]

    def _cell_centre(self, i: int, j: int) -> Tuple[float, float]:
        s = self.block_size
        # The docking area (3 cells deep, 3 wide) is centred on D's origin.
        return (i - 1) * s, (2 - j) * s

    def occupancy(self) -> np.ndarray:
        """5 x 5 bool grid, [i, j] with i along +x (0 = opening) and j from +y to -y."""
        return np.array([[c == "#" for c in row] for row in DOCK_GRID])

    def block_centres(self) -> np.ndarray:
        """Centres (16, 2) [m] of the cubes in D (x, y), at the water line."""
        return np.array([self._cell_centre(i, j) for i, j in self._cells()])

    def footprint(self) -> Tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) [m] of the whole dock in D."""
        c = self.block_centres()
        h = self.block_size / 2.0
        return float(c[:, 0].min() - h), float(c[:, 0].max() + h), float(c[:, 1].min() - h), float(c[:, 1].max() + h)

    def docking_area(self) -> Tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) [m] of the free docking area in D."""
        s = self.block_size
        return -1.5 * s, 1.5 * s, -1.5 * s, 1.5 * s

    def contact_rectangles(self) -> List[Tuple[float, float, float, float]]:
        """The cubes merged into axis-aligned rectangles (x_min, x_max, y_min, y_max) in D.

        Same union as the 16 squares, but without internal edges between
        neighbouring cubes, on which a hull sliding along a wall would catch.
        Greedy: extend each free cell along +x, then across columns.
        """
        occ = self.occupancy()
        used = np.zeros_like(occ)
        rects = []
        s = self.block_size
        n_i, n_j = occ.shape
        for j in range(n_j):
            for i in range(n_i):
                if not occ[i, j] or used[i, j]:
                    continue
                i1 = i
                while i1 + 1 < n_i and occ[i1 + 1, j] and not used[i1 + 1, j]:
                    i1 += 1
                j1 = j
                while j1 + 1 < n_j and all(occ[k, j1 + 1] and not used[k, j1 + 1] for k in range(i, i1 + 1)):
                    j1 += 1
                used[i:i1 + 1, j:j1 + 1] = True
                x0, y0 = self._cell_centre(i, j)
                x1, y1 = self._cell_centre(i1, j1)
                rects.append((min(x0, x1) - s / 2, max(x0, x1) + s / 2, min(y0, y1) - s / 2, max(y0, y1) + s / 2))
        return rects

    def exposed_faces(self) -> List[Tuple[int, str]]:
        """(block index, side) of every cube face not shared with a neighbour.

        Sides: ``"+x"``, ``"-x"``, ``"+y"``, ``"-y"``, ``"top"``. Shared faces can
        never be seen, so the renderer skips them.
        """
        occ = self.occupancy()
        n_i, n_j = occ.shape
        faces = []
        for b, (i, j) in enumerate(self._cells()):
            # +x of D is +i, +y of D is -j.
            for side, (di, dj) in (("+x", (1, 0)), ("-x", (-1, 0)), ("+y", (0, -1)), ("-y", (0, 1))):
                ni, nj = i + di, j + dj
                if not (0 <= ni < n_i and 0 <= nj < n_j and occ[ni, nj]):
                    faces.append((b, side))
            faces.append((b, "top"))
        return faces


@dataclasses.dataclass(frozen=True)
class ShoreFeature:
    """One silhouette on the shoreline panorama (angles as seen from the scene centre).

    ``kind``: ``"hill"`` (Gaussian bump, ``width`` = sigma), ``"trees"`` (ragged
    canopy over ``width``), ``"building"`` (flat-topped block over ``width``).
    """

    kind: str
    azimuth: float  # [rad] world azimuth of the feature's centre, CCW from +x
    width: float  # [rad]
    height: float  # [rad] elevation of its top above the horizon
    gray: float  # [gray] albedo before brightness


@dataclasses.dataclass(frozen=True)
class Scene:
    """Everything that makes one simulated scene look the way it does (seeded).

    Poses in the world frame W; grey levels 0..255 before ``brightness``.
    """

    seed: int
    dock_pose: Pose2D  # W_T_D
    dock: DockLayout
    water_gray: float
    dock_gray: float
    sky_horizon_gray: float
    sky_zenith_gray: float
    shore_gray: float
    brightness: float
    sun_azimuth: float  # [rad]
    sun_elevation: float  # [rad]
    cloudiness: float
    shore_height: float  # [rad]
    shore_features: Tuple[ShoreFeature, ...]
    open_water: Tuple[Tuple[float, float], ...]  # (azimuth start, width) [rad] without shore

    @classmethod
    def random(cls, seed: int, config: Optional[WorldConfig] = None,
               dock_pose: Optional[Pose2D] = None) -> "Scene":
        """Draw a scene from ``config`` (default: the shipped sim_world.yaml) with ``seed``.

        The dock lands at a uniformly random bearing and a distance within
        ``dock.distance`` of the world origin, with a yaw within ``dock.yaw``;
        pass ``dock_pose`` to fix it instead (the look is still random).
        """
        cfg = config if config is not None else load_world_config()
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5CE7E]))
        d = cfg.dock
        if dock_pose is None:
            bearing = rng.uniform(-math.pi, math.pi)
            dist = rng.uniform(*d.distance)
            dock_pose = Pose2D.make(dist * math.cos(bearing), dist * math.sin(bearing), rng.uniform(*d.yaw))
        else:
            rng.uniform(size=3)  # keep the draws below independent of how the dock pose was chosen
        s = cfg.scene
        u = rng.uniform
        horizon = u(*s.sky_horizon_gray)
        zenith = min(u(*s.sky_zenith_gray), horizon)
        return cls(
            seed=int(seed),
            dock_pose=dock_pose,
            dock=DockLayout.from_params(d),
            water_gray=u(*s.water_gray),
            dock_gray=u(*s.dock_gray),
            sky_horizon_gray=horizon,
            sky_zenith_gray=zenith,
            shore_gray=u(*s.shore_gray),
            brightness=u(*s.brightness),
            sun_azimuth=u(-math.pi, math.pi),
            sun_elevation=u(*s.sun_elevation),
            cloudiness=u(*s.cloudiness),
            shore_height=u(*s.shore_height),
            shore_features=_features(rng, s),
            open_water=_open_water(rng, s),
        )

    @classmethod
    def default(cls, config: Optional[WorldConfig] = None) -> "Scene":
        """A fixed reference scene: seed 0 with the dock 5 m ahead of the origin, facing it.

        The boat at the world origin with yaw 0 then looks straight into the
        opening (``relative_pose`` = (5.0, 0, 0)).
        """
        return cls.random(0, config, dock_pose=Pose2D(5.0, 0.0, 0.0))

    def with_dock_pose(self, dock_pose: Pose2D) -> "Scene":
        """The same look with the dock moved."""
        return dataclasses.replace(self, dock_pose=dock_pose)

    def block_centres_world(self) -> np.ndarray:
        """Cube centres (16, 2) [m] in W at the water line."""
        c = self.dock.block_centres()
        p = self.dock_pose
        cs, sn = math.cos(p.yaw), math.sin(p.yaw)
        return np.stack([p.x + cs * c[:, 0] - sn * c[:, 1], p.y + sn * c[:, 0] + cs * c[:, 1]], axis=1)

    def sun_direction(self) -> np.ndarray:
        """Unit vector (3,) from the scene towards the sun, in W."""
        ce = math.cos(self.sun_elevation)
        return np.array([ce * math.cos(self.sun_azimuth), ce * math.sin(self.sun_azimuth), math.sin(self.sun_elevation)])


def _count(rng: np.random.Generator, r: Tuple[float, float]) -> int:
    return int(math.floor(rng.uniform(r[0], r[1] + 1.0 - 1e-9)))


def _features(rng: np.random.Generator, s: SceneParams) -> Tuple[ShoreFeature, ...]:
    feats = []
    u = rng.uniform
    for _ in range(_count(rng, s.hill_count)):
        feats.append(ShoreFeature("hill", u(-math.pi, math.pi), u(*s.hill_width), u(*s.hill_height),
                                  u(*s.shore_gray)))
    for _ in range(_count(rng, s.tree_count)):
        feats.append(ShoreFeature("trees", u(-math.pi, math.pi), u(*s.tree_width), u(*s.tree_height),
                                  0.8 * u(*s.shore_gray)))
    for _ in range(_count(rng, s.building_count)):
        feats.append(ShoreFeature("building", u(-math.pi, math.pi), u(*s.building_width), u(*s.building_height),
                                  u(*s.building_gray)))
    return tuple(feats)


def _open_water(rng: np.random.Generator, s: SceneParams) -> Tuple[Tuple[float, float], ...]:
    total = rng.uniform(*s.open_water_fraction) * 2.0 * math.pi
    if total <= 0.0:
        return ()
    n = int(rng.integers(1, 4))
    widths = rng.dirichlet(np.ones(n)) * total
    return tuple((float(rng.uniform(-math.pi, math.pi)), float(w)) for w in widths)
