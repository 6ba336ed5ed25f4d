"""A trial's conditions on top of the world file: its mean wind and its current.

sim_node (``~wind_speed``) and the closed-loop library (:mod:`usv_docking.loop`)
both set a trial's weather through here, so the same start sees the same water.
"""

from __future__ import annotations

import dataclasses
import math

from usv_docking.sim.config import WorldConfig

__all__ = ["with_current", "with_wind"]


def with_wind(world: WorldConfig, mean_speed: float) -> WorldConfig:
    """``world`` with this mean wind [m/s]; the gusts scale with it (30 % of it when the file's mean is 0)."""
    if not (math.isfinite(mean_speed) and mean_speed >= 0.0):
        raise ValueError("wind speed must be finite and >= 0, got %r" % (mean_speed,))
    w = world.wind
    gust = w.gust_std * (mean_speed / w.mean_speed) if w.mean_speed > 0 else 0.3 * mean_speed
    return dataclasses.replace(world, wind=dataclasses.replace(w, mean_speed=mean_speed, gust_std=gust))


def with_current(world: WorldConfig, speed: float, to_direction: float) -> WorldConfig:
    """``world`` with a steady current of ``speed`` [m/s] flowing toward ``to_direction`` [rad] in W."""
    if not (math.isfinite(speed) and speed >= 0.0 and math.isfinite(to_direction)):
        raise ValueError("current must be finite, speed >= 0, got %r toward %r" % (speed, to_direction))
    d = math.atan2(math.sin(to_direction), math.cos(to_direction))
    return dataclasses.replace(world, current=dataclasses.replace(world.current, speed=speed, to_direction=d))
