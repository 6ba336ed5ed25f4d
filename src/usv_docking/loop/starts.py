"""Named start sets for the docking benchmarks: ``dev`` to tune on, ``heldout`` to judge on.

A start is a dict (JSON as it is): ``seed`` (the simulator's: scene, gusts, VIO
noise), ``start`` (the dock seen from base_link at the start, [x m, y m, yaw
rad], what ``sim.launch start:=`` takes), ``wind`` (mean [m/s]; gusts scale with
it), ``current`` ([m/s], direction it flows toward [rad] in the simulator's
world), ``variation`` (:class:`~usv_docking.sim.variation.PlantVariation` as a
dict, or None for the shipped boat), and the draw's ``distance``,
``bearing_deg``, ``heading_error_deg`` for the record.

* ``dev``: 20 starts (seed 2026): 3–10 m out, bearing within ±60° of the dock's
  axis, heading error up to ±90° from the line of sight, wind 0–4 m/s, the
  world file's current, the shipped boat. Gains, rules and thresholds are tuned
  on these only.
* ``heldout``: 40 starts from another seed (7177): 3–12 m, ±75°, ±120°, wind
  0–7 m/s, current 0–0.3 m/s in any direction, and the boat varied per start
  within what real hulls span (mass ±30 %, thrust linear to quadratic in PWM,
  reverse/forward 0.5–0.8, yaw damping ×0.5–2, thruster lag 0.05–0.3 s).

:func:`start_set` draws any number of either kind (``heldout`` with ``n=200``:
the library loop's figure), each set from its own random stream so the first
``n`` starts of a set never change when more are drawn.
"""

from __future__ import annotations

import math
from typing import Dict, List, NamedTuple, Optional

import numpy as np

from usv_docking.geometry import Pose2D
from usv_docking.sim.variation import draw_variation

__all__ = ["SETS", "StartSpec", "start_set"]


class StartSpec(NamedTuple):
    """How one named set is drawn."""

    n: int  #: default size
    seed: int  #: the draw's random stream
    first_sim_seed: int  #: start k runs simulator seed first_sim_seed + k
    distance: tuple  #: [m]
    bearing_deg: float  #: +- off the dock's axis
    heading_deg: float  #: +- off the line of sight
    wind: tuple  #: mean [m/s]
    current: Optional[tuple]  #: [m/s] drawn, any direction; None: the world file's
    vary_plant: bool


SETS: Dict[str, StartSpec] = {
    "dev": StartSpec(20, 2026, 100, (3.0, 10.0), 60.0, 90.0, (0.0, 4.0), None, False),
    "heldout": StartSpec(40, 7177, 5000, (3.0, 12.0), 75.0, 120.0, (0.0, 7.0), (0.0, 0.3), True),
}


def start_set(name: str, n: Optional[int] = None) -> List[Dict]:
    """The first ``n`` starts of set ``name`` (its default size when None)."""
    if name not in SETS:
        raise ValueError("unknown start set %r (known: %s)" % (name, ", ".join(sorted(SETS))))
    spec = SETS[name]
    n = spec.n if n is None else int(n)
    if n < 1:
        raise ValueError("a start set needs n >= 1, got %d" % n)
    rng = np.random.RandomState(spec.seed)
    out = []
    for k in range(n):
        r = rng.uniform(*spec.distance)
        b = rng.uniform(-math.radians(spec.bearing_deg), math.radians(spec.bearing_deg))
        boat_in_dock = (-r * math.cos(b), r * math.sin(b))
        facing = math.atan2(-boat_in_dock[1], -boat_in_dock[0])  # towards the dock origin
        yaw = facing + rng.uniform(-math.radians(spec.heading_deg), math.radians(spec.heading_deg))
        start = Pose2D.make(boat_in_dock[0], boat_in_dock[1], yaw).inverse()  # the dock seen from the boat
        wind = float(rng.uniform(*spec.wind))
        row = {"seed": spec.first_sim_seed + k, "start": [start.x, start.y, start.yaw], "wind": wind,
               "distance": r, "bearing_deg": math.degrees(b),
               "heading_error_deg": math.degrees(math.atan2(math.sin(yaw - facing), math.cos(yaw - facing))),
               "current": None, "variation": None}
        # Drawn from their own streams (per start), so the geometry above is the same with or without them.
        extra = np.random.RandomState([spec.seed, k, 1])
        if spec.current is not None:
            row["current"] = [float(extra.uniform(*spec.current)), float(extra.uniform(-math.pi, math.pi))]
        if spec.vary_plant:

            row["variation"] = draw_variation(np.random.RandomState([spec.seed, k, 2])).as_dict()
        out.append(row)
    return out
