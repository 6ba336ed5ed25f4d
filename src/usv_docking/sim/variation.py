"""Plant variation: the simulated boat changed, per trial, within the ranges a real hull spans.

The controller and the supervisor are tuned on the shipped ``config/sim_boat.yaml``.
A trial on a *varied* plant asks whether they still dock a boat they were not tuned
on. :class:`PlantVariation` is one such change, :func:`draw_variation` draws one
at random, and :meth:`PlantVariation.apply` turns a :class:`BoatConfig` into the
varied one (a new, validated config; the original is untouched)::

    rng = numpy.random.RandomState(seed)
    boat = load_boat_config()
    variation = draw_variation(rng)
    sim = BoatSimulator(variation.apply(boat), world, dock_pose)
    record["plant"] = variation.as_dict()       # PlantVariation(**record["plant"]) rebuilds it

What varies, and the ranges :func:`draw_variation` draws from (:data:`VARIATION_RANGES`):

``mass_scale`` (0.7-1.3, uniform)
    mass +-30 %: payload, battery, water aboard. Scales the mass, the yaw
    inertia and the added masses and added yaw inertia together (a heavier
    hull of the same shape sits deeper; its added mass grows with it).
``thrust_expo`` (0-1, uniform)
    the thrust curve, from linear in PWM (0, what the paper's mixer assumes) to
    quadratic (1: a fixed-pitch propeller on an ESC whose RPM is linear in
    PWM); ArduPilot's ``MOT_THST_EXPO`` convention
    (:func:`usv_docking.sim.dynamics.pwm_to_thrust`).
``reverse_ratio`` (0.5-0.8, uniform)
    astern thrust over ahead thrust at the same PWM offset; propellers pitched
    for forward thrust give less astern.
``yaw_damping_scale`` (0.5-2, log-uniform: halving and doubling equally likely)
    scales both yaw damping terms (linear and quadratic): hull form, keel and
    fouling make the boat turn faster or slower for the same differential
    thrust.
``thruster_time_constant`` (0.05-0.3 s, uniform)
    the thrusters' first-order lag (ESC and motor spin-up).

:func:`nominal` is the identity variation for a given boat (scales 1, the boat's
own curve, ratio and lag); :data:`NOMINAL` is the identity for any boat (its
``None`` fields keep the boat's values). No rospy.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Dict, Optional, Tuple

from usv_docking.sim.config import (
    BoatConfig,
    SimConfigError,
    ThrusterParams,
    boat_config_from_dict,
    check_parameter,
    config_to_dict,
)

__all__ = [
    "VARIATION_RANGES",
    "PlantVariation",
    "NOMINAL",
    "nominal",
    "draw_variation",
]

#: Field of :class:`PlantVariation` -> (low, high, distribution) that :func:`draw_variation` draws from.
VARIATION_RANGES: Dict[str, Tuple[float, float, str]] = {
    "mass_scale": (0.7, 1.3, "uniform"),
    "thrust_expo": (0.0, 1.0, "uniform"),
    "reverse_ratio": (0.5, 0.8, "uniform"),
    "yaw_damping_scale": (0.5, 2.0, "log-uniform"),
    "thruster_time_constant": (0.05, 0.3, "uniform"),
}

_WHERE = "plant variation"
#: Variation field -> the ThrusterParams field it replaces.
_THRUSTER_FIELDS = {"thrust_expo": "thrust_expo", "reverse_ratio": "reverse_ratio",
                    "thruster_time_constant": "time_constant"}


@dataclasses.dataclass(frozen=True)
class PlantVariation:
    """One change of the simulated boat (module docstring); the defaults are the identity.

    Attributes:
        mass_scale: factor on mass, yaw inertia, added masses and added yaw inertia [-], > 0.
        thrust_expo: the thrust curve's expo [-] in [0, 1]; None: the boat's own.
        reverse_ratio: astern over ahead thrust [-] in (0, 1]; None: the boat's own.
        yaw_damping_scale: factor on both yaw damping terms [-], > 0.
        thruster_time_constant: thruster lag [s] in [0, 10]; None: the boat's own.

    Values are checked on construction (:class:`SimConfigError` naming the field),
    against the same ranges as ``config/sim_boat.yaml``.
    """

    mass_scale: float = 1.0
    thrust_expo: Optional[float] = None
    reverse_ratio: Optional[float] = None
    yaw_damping_scale: float = 1.0
    thruster_time_constant: Optional[float] = None

    def __post_init__(self) -> None:
        for name in ("mass_scale", "yaw_damping_scale"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0.0):
                raise SimConfigError("%s.%s: must be a finite number > 0, got %r" % (_WHERE, name, v))
            object.__setattr__(self, name, float(v))
        for name, field in _THRUSTER_FIELDS.items():
            v = getattr(self, name)
            if v is not None:
                v = check_parameter(ThrusterParams, field, v, "%s.%s" % (_WHERE, name))
                object.__setattr__(self, name, v)

    def apply(self, boat: BoatConfig) -> BoatConfig:
        """``boat`` with this variation: a new config, validated as ``sim_boat.yaml`` is.

        A varied value outside the loader's range (a mass scale that makes the
        mass exceed it, say) raises :class:`SimConfigError` naming the key.
        """
        h, t = boat.hull, boat.thrusters
        k, g = self.mass_scale, self.yaw_damping_scale
        hull = dataclasses.replace(
            h, mass=h.mass * k, yaw_inertia=h.yaw_inertia * k, added_mass_surge=h.added_mass_surge * k,
            added_mass_sway=h.added_mass_sway * k, added_inertia_yaw=h.added_inertia_yaw * k,
            damping_yaw_linear=h.damping_yaw_linear * g, damping_yaw_quadratic=h.damping_yaw_quadratic * g)
        changes = {field: getattr(self, name) for name, field in _THRUSTER_FIELDS.items()
                   if getattr(self, name) is not None}
        thrusters = dataclasses.replace(t, **changes)
        varied = dataclasses.replace(boat, hull=hull, thrusters=thrusters)
        return boat_config_from_dict(config_to_dict(varied), _WHERE)

    def as_dict(self) -> Dict[str, Any]:
        """``{field: value}`` for JSON records (None: the boat's own value); ``PlantVariation(**d)`` inverts it."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


#: The identity for any boat: scales 1, the boat's own thrust curve, reverse ratio and lag.
NOMINAL = PlantVariation()


def nominal(boat: BoatConfig) -> PlantVariation:
    """The identity variation for ``boat`` with its values spelled out (for records beside drawn ones)."""
    t = boat.thrusters
    return PlantVariation(mass_scale=1.0, thrust_expo=t.thrust_expo, reverse_ratio=t.reverse_ratio,
                          yaw_damping_scale=1.0, thruster_time_constant=t.time_constant)


def draw_variation(rng: Any) -> PlantVariation:
    """A variation drawn from :data:`VARIATION_RANGES` with ``rng`` (a ``numpy.random.RandomState``).

    Five draws, always in the order of :data:`VARIATION_RANGES`, one ``rng.uniform``
    each, so a seed gives the same plant in every version that keeps these
    ranges. A ``numpy.random.Generator`` works too (it has ``uniform``).
    """
    values = {}
    for name, (lo, hi, dist) in VARIATION_RANGES.items():
        if dist == "log-uniform":
            v = math.exp(float(rng.uniform(math.log(lo), math.log(hi))))
        else:
            v = float(rng.uniform(lo, hi))
        values[name] = min(max(v, lo), hi)  # exp() may round a hair past the bound
    return PlantVariation(**values)
