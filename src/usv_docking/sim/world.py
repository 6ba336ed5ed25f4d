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
from typing import Optional, Tuple

import numpy as np

from usv_docking.dock_model import DockModel, load_dock_model
from usv_docking.geometry import Pose2D
from usv_docking.sim.config import SceneParams, WorldConfig, load_world_config

__all__ = ["DockLayout", "ShoreFeature", "Scene"]

#: The dock's geometry is :class:`usv_docking.dock_model.DockModel` (``config/dock.yaml``);
#: the simulator's name for it.
DockLayout = DockModel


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
               dock_pose: Optional[Pose2D] = None, dock: Optional[DockModel] = None) -> "Scene":
        """Draw a scene from ``config`` (default: the shipped sim_world.yaml) with ``seed``.

        The dock lands at a uniformly random bearing and a distance within
        ``dock.distance`` of the world origin, with a yaw within ``dock.yaw``;
        pass ``dock_pose`` to fix it instead (the look is still random). ``dock``: the
        dock model (default: the shipped ``config/dock.yaml``).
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
            dock=dock if dock is not None else load_dock_model(),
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
