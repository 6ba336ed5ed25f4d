"""Simulator parameters: typed sections, their units and ranges, and a validating loader.

Every parameter of the simulator is declared once here, as a field of a frozen
dataclass with its unit and admissible range; the values themselves (and where
each comes from) live in ``config/sim_boat.yaml`` and ``config/sim_world.yaml``.
The YAML files are the single source of values: no field has a default, so a
key missing from a file is an error, as is an unknown key (a typo must not be
silently ignored), a wrong type or a value out of range. All of these raise
:class:`SimConfigError` naming the file and the dotted key.

No rospy import: a node reads the file path from its ``~`` parameters and
calls :func:`load_boat_config` / :func:`load_world_config`.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import os
from typing import Any, Dict, List, Optional, Tuple

import yaml

from usv_docking.errors import ConfigurationError

__all__ = [
    "SimConfigError",
    "HullParams",
    "ThrusterParams",
    "IntegrationParams",
    "ContactParams",
    "CameraParams",
    "VioParams",
    "WindParams",
    "CurrentParams",
    "WaveParams",
    "DockParams",
    "SceneParams",
    "RenderParams",
    "BoatConfig",
    "WorldConfig",
    "default_config_path",
    "read_yaml",
    "boat_config_from_dict",
    "world_config_from_dict",
    "load_boat_config",
    "load_world_config",
    "config_to_dict",
    "check_parameter",
    "parameter_table",
]


class SimConfigError(ConfigurationError):
    """A simulator configuration that cannot be used: missing/unknown key, bad type or range."""


def _param(unit: str, lo: Optional[float] = None, hi: Optional[float] = None, kind: str = "float",
           size: int = 0, lo_open: bool = False) -> Any:
    """Declare one parameter: its unit, closed range [lo, hi] (``lo_open``: lo excluded) and kind.

    Kinds: ``float``, ``int``, ``bool``, ``range`` (a ``[min, max]`` pair, both
    within [lo, hi], min <= max), ``floats`` (a list of ``size`` floats),
    ``schedule`` (the VIO fault schedule, a list of mappings).
    """
    return dataclasses.field(
        metadata={"unit": unit, "lo": lo, "hi": hi, "kind": kind, "size": size, "lo_open": lo_open}
    )


# --------------------------------------------------------------------------- boat


@dataclasses.dataclass(frozen=True)
class HullParams:
    """Rigid body, added mass, damping and windage of the hull (3-DOF: surge, sway, yaw)."""

    length: float = _param("m", 0.1, 20.0, lo_open=True)
    width: float = _param("m", 0.1, 20.0, lo_open=True)
    mass: float = _param("kg", 0.0, 1e4, lo_open=True)
    yaw_inertia: float = _param("kg m^2", 0.0, 1e5, lo_open=True)
    added_mass_surge: float = _param("kg", 0.0, 1e4)
    added_mass_sway: float = _param("kg", 0.0, 1e4)
    added_inertia_yaw: float = _param("kg m^2", 0.0, 1e5)
    damping_surge_linear: float = _param("N s/m", 0.0, 1e4)
    damping_surge_quadratic: float = _param("N s^2/m^2", 0.0, 1e4)
    damping_sway_linear: float = _param("N s/m", 0.0, 1e4)
    damping_sway_quadratic: float = _param("N s^2/m^2", 0.0, 1e4)
    damping_yaw_linear: float = _param("N m s/rad", 0.0, 1e4)
    damping_yaw_quadratic: float = _param("N m s^2/rad^2", 0.0, 1e4)
    windage_area_frontal: float = _param("m^2", 0.0, 100.0)
    windage_area_lateral: float = _param("m^2", 0.0, 100.0)
    wind_coefficient_surge: float = _param("-", 0.0, 5.0)
    wind_coefficient_sway: float = _param("-", 0.0, 5.0)
    wind_centre_of_effort_x: float = _param("m", -10.0, 10.0)


@dataclasses.dataclass(frozen=True)
class ThrusterParams:
    """Two rear thrusters: geometry, PWM-to-thrust map and response time.

    The steady thrust for the normalised PWM offset x in [0, 1] beyond the
    deadband is ``max_thrust_forward ((1 - e) x + e x^2)`` with ``e =
    thrust_expo`` (ArduPilot's ``MOT_THST_EXPO`` convention: 0 linear, 1
    quadratic), astern the same times ``reverse_ratio``
    (:func:`usv_docking.sim.dynamics.pwm_to_thrust`).
    """

    position_x: float = _param("m", -10.0, 10.0)
    lateral_offset: float = _param("m", 0.0, 10.0, lo_open=True)
    pwm_neutral: float = _param("us", 800.0, 2200.0)
    pwm_deadband: float = _param("us", 0.0, 200.0)
    pwm_min: float = _param("us", 800.0, 2200.0)
    pwm_max: float = _param("us", 800.0, 2200.0)
    max_thrust_forward: float = _param("N", 0.0, 1e4, lo_open=True)
    reverse_ratio: float = _param("-", 0.0, 1.0, lo_open=True)
    thrust_expo: float = _param("-", 0.0, 1.0)
    time_constant: float = _param("s", 0.0, 10.0)


@dataclasses.dataclass(frozen=True)
class IntegrationParams:
    """Numerical integration of the equations of motion."""

    max_substep: float = _param("s", 0.0, 0.1, lo_open=True)


@dataclasses.dataclass(frozen=True)
class ContactParams:
    """Hull-dock contact response."""

    enabled: bool = _param("-", kind="bool")
    restitution: float = _param("-", 0.0, 1.0)
    friction: float = _param("-", 0.0, 2.0)


@dataclasses.dataclass(frozen=True)
class CameraParams:
    """The bow fisheye (T265 fisheye1): intrinsics, frame rate and mount on base_link."""

    width: int = _param("px", 16, 8192, kind="int")
    height: int = _param("px", 16, 8192, kind="int")
    fx: float = _param("px", 1.0, 8192.0)
    fy: float = _param("px", 1.0, 8192.0)
    cx: float = _param("px", 0.0, 8192.0)
    cy: float = _param("px", 0.0, 8192.0)
    distortion: Tuple[float, float, float, float] = _param("-", -1.0, 1.0, kind="floats", size=4)
    fov_deg: float = _param("deg", 10.0, 360.0)
    rate_hz: float = _param("Hz", 0.0, 1000.0, lo_open=True)
    mount_x: float = _param("m", -10.0, 10.0)
    mount_y: float = _param("m", -10.0, 10.0)
    mount_z: float = _param("m", 0.0, 10.0, lo_open=True)
    mount_roll: float = _param("rad", -math.pi, math.pi)
    mount_pitch: float = _param("rad", -0.6, 0.6)
    mount_yaw: float = _param("rad", -math.pi, math.pi)


@dataclasses.dataclass(frozen=True)
class VioParams:
    """The T265's visual-inertial odometry: rate, drift, covariance and injected faults."""

    rate_hz: float = _param("Hz", 0.0, 10000.0, lo_open=True)
    origin_at_start: bool = _param("-", kind="bool")
    position_random_walk: float = _param("m/sqrt(s)", 0.0, 10.0)
    yaw_random_walk: float = _param("rad/sqrt(s)", 0.0, 10.0)
    distance_drift: float = _param("-", 0.0, 1.0)
    velocity_noise: float = _param("m/s", 0.0, 10.0)
    angular_velocity_noise: float = _param("rad/s", 0.0, 10.0)
    linear_covariance: float = _param("m^2", 0.0, 1e3)
    angular_covariance: float = _param("rad^2", 0.0, 1e3)
    low_confidence_duration: float = _param("s", 0.0, 1e3)
    jump_rate: float = _param("1/s", 0.0, 100.0)
    jump_position_std: float = _param("m", 0.0, 100.0)
    jump_yaw_std: float = _param("rad", 0.0, math.pi)
    nan_rate: float = _param("1/s", 0.0, 100.0)
    nan_duration: float = _param("s", 0.0, 100.0)
    dropout_rate: float = _param("1/s", 0.0, 100.0)
    dropout_duration: float = _param("s", 0.0, 100.0)
    schedule: Tuple[Dict[str, Any], ...] = _param("-", kind="schedule")


@dataclasses.dataclass(frozen=True)
class BoatConfig:
    """Everything in ``config/sim_boat.yaml``."""

    hull: HullParams
    thrusters: ThrusterParams
    integration: IntegrationParams
    contact: ContactParams
    camera: CameraParams
    vio: VioParams


# -------------------------------------------------------------------------- world


@dataclasses.dataclass(frozen=True)
class WindParams:
    """Wind: mean, gusts (first-order filtered noise) and the air it moves."""

    mean_speed: float = _param("m/s", 0.0, 50.0)
    from_direction: float = _param("rad", -2 * math.pi, 2 * math.pi)
    gust_std: float = _param("m/s", 0.0, 50.0)
    gust_time_constant: float = _param("s", 0.0, 1e4, lo_open=True)
    direction_std: float = _param("rad", 0.0, math.pi)
    direction_time_constant: float = _param("s", 0.0, 1e4, lo_open=True)
    air_density: float = _param("kg/m^3", 0.0, 5.0, lo_open=True)


@dataclasses.dataclass(frozen=True)
class CurrentParams:
    """A uniform, steady water current."""

    speed: float = _param("m/s", 0.0, 10.0)
    to_direction: float = _param("rad", -2 * math.pi, 2 * math.pi)


@dataclasses.dataclass(frozen=True)
class WaveParams:
    """Small wave-induced roll, pitch and heave of the hull (moves the camera only)."""

    roll_amplitude: float = _param("rad", 0.0, 0.5)
    roll_period: float = _param("s", 0.0, 100.0, lo_open=True)
    pitch_amplitude: float = _param("rad", 0.0, 0.5)
    pitch_period: float = _param("s", 0.0, 100.0, lo_open=True)
    heave_amplitude: float = _param("m", 0.0, 1.0)
    heave_period: float = _param("s", 0.0, 100.0, lo_open=True)


@dataclasses.dataclass(frozen=True)
class DockParams:
    """How the dock's pose is randomised per scene (its shape is ``config/dock.yaml``)."""

    distance: Tuple[float, float] = _param("m", 0.0, 1e3, kind="range")
    yaw: Tuple[float, float] = _param("rad", -math.pi, math.pi, kind="range")


@dataclasses.dataclass(frozen=True)
class SceneParams:
    """Ranges the scene's look is drawn from, uniformly, per seed (grey levels 0..255)."""

    water_gray: Tuple[float, float] = _param("gray", 0.0, 255.0, kind="range")
    dock_gray: Tuple[float, float] = _param("gray", 0.0, 255.0, kind="range")
    sky_horizon_gray: Tuple[float, float] = _param("gray", 0.0, 255.0, kind="range")
    sky_zenith_gray: Tuple[float, float] = _param("gray", 0.0, 255.0, kind="range")
    shore_gray: Tuple[float, float] = _param("gray", 0.0, 255.0, kind="range")
    building_gray: Tuple[float, float] = _param("gray", 0.0, 255.0, kind="range")
    brightness: Tuple[float, float] = _param("-", 0.05, 5.0, kind="range")
    sun_elevation: Tuple[float, float] = _param("rad", 0.0, math.pi / 2, kind="range")
    cloudiness: Tuple[float, float] = _param("-", 0.0, 1.0, kind="range")
    shore_height: Tuple[float, float] = _param("rad", 0.0, 0.5, kind="range")
    hill_count: Tuple[float, float] = _param("-", 0.0, 50.0, kind="range")
    hill_height: Tuple[float, float] = _param("rad", 0.0, 0.5, kind="range")
    hill_width: Tuple[float, float] = _param("rad", 0.0, math.pi, kind="range")
    tree_count: Tuple[float, float] = _param("-", 0.0, 50.0, kind="range")
    tree_width: Tuple[float, float] = _param("rad", 0.0, math.pi, kind="range")
    tree_height: Tuple[float, float] = _param("rad", 0.0, 0.5, kind="range")
    building_count: Tuple[float, float] = _param("-", 0.0, 100.0, kind="range")
    building_width: Tuple[float, float] = _param("rad", 0.0, 1.0, kind="range")
    building_height: Tuple[float, float] = _param("rad", 0.0, 0.5, kind="range")
    open_water_fraction: Tuple[float, float] = _param("-", 0.0, 1.0, kind="range")


@dataclasses.dataclass(frozen=True)
class RenderParams:
    """How frames are rendered: texture sizes, internal grids, sensor effects."""

    panorama_width: int = _param("px", 256, 16384, kind="int")
    panorama_height: int = _param("px", 128, 8192, kind="int")
    map_grid_step: int = _param("px", 1, 32, kind="int")
    water_grid_step: int = _param("px", 1, 32, kind="int")
    wave_tile_size: float = _param("m", 0.0, 1e3, lo_open=True)
    wave_texture_size: int = _param("px", 16, 4096, kind="int")
    wave_wavelength: Tuple[float, float] = _param("m", 0.0, 100.0, kind="range")
    wave_speed: float = _param("m/s", 0.0, 20.0)
    wave_contrast: float = _param("gray", 0.0, 128.0)
    wave_fade_distance: float = _param("m", 0.0, 1e3, lo_open=True)
    reflection_blur: float = _param("rad", 0.0, 0.5)
    water_reflectance_normal: float = _param("-", 0.0, 1.0)
    dock_reflection: bool = _param("-", kind="bool")
    dock_ambient: float = _param("-", 0.0, 1.0)
    seam_darkening: float = _param("-", 0.0, 1.0)
    edge_step: float = _param("rad", 0.0, 1.0, lo_open=True)
    vignetting: float = _param("-", 0.0, 1.0)
    noise_std: float = _param("gray", 0.0, 64.0)


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """Everything in ``config/sim_world.yaml``."""

    wind: WindParams
    current: CurrentParams
    waves: WaveParams
    dock: DockParams
    scene: SceneParams
    render: RenderParams


# ------------------------------------------------------------------------- loader

_SCHEDULE_KINDS = ("jump", "nan", "dropout")
_SCHEDULE_KEYS = {"kind", "time", "duration", "dx", "dy", "dyaw"}


def _number(value: Any, where: str) -> float:
    # bool is an int subclass: "true" for a mass is a typo, not 1 kg.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SimConfigError("%s: expected a number, got %r" % (where, value))
    v = float(value)
    if not math.isfinite(v):
        raise SimConfigError("%s: must be finite, got %r" % (where, value))
    return v


def _check_range(v: float, meta: Dict[str, Any], where: str) -> None:
    lo, hi, unit = meta["lo"], meta["hi"], meta["unit"]
    if lo is not None and (v < lo or (meta["lo_open"] and v == lo)):
        raise SimConfigError("%s: %r [%s] must be %s %g" % (where, v, unit, ">" if meta["lo_open"] else ">=", lo))
    if hi is not None and v > hi:
        raise SimConfigError("%s: %r [%s] must be <= %g" % (where, v, unit, hi))


def _schedule(value: Any, where: str) -> Tuple[Dict[str, Any], ...]:
    if value is None:
        return ()
    if not isinstance(value, list):
        raise SimConfigError("%s: expected a list of faults, got %r" % (where, value))
    out = []
    for i, entry in enumerate(value):
        w = "%s[%d]" % (where, i)
        if not isinstance(entry, dict):
            raise SimConfigError("%s: expected a mapping, got %r" % (w, entry))
        unknown = set(entry) - _SCHEDULE_KEYS
        if unknown:
            raise SimConfigError("%s: unknown key(s) %s" % (w, sorted(unknown)))
        kind = entry.get("kind")
        if kind not in _SCHEDULE_KINDS:
            raise SimConfigError("%s.kind: must be one of %s, got %r" % (w, _SCHEDULE_KINDS, kind))
        if "time" not in entry:
            raise SimConfigError("%s.time: missing key" % w)
        e = {"kind": kind}
        for key in ("time", "duration", "dx", "dy", "dyaw"):
            if key in entry:
                e[key] = _number(entry[key], "%s.%s" % (w, key))
        if e["time"] < 0.0 or e.get("duration", 0.0) < 0.0:
            raise SimConfigError("%s: time and duration must be >= 0" % w)
        if kind in ("nan", "dropout") and "duration" not in e:
            raise SimConfigError("%s.duration: missing key (needed for a %s fault)" % (w, kind))
        out.append(e)
    return tuple(out)


def _value(value: Any, meta: Dict[str, Any], where: str) -> Any:
    kind = meta["kind"]
    if kind == "bool":
        if not isinstance(value, bool):
            raise SimConfigError("%s: expected true or false, got %r" % (where, value))
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise SimConfigError("%s: expected an integer, got %r" % (where, value))
        _check_range(float(value), meta, where)
        return int(value)
    if kind == "float":
        v = _number(value, where)
        _check_range(v, meta, where)
        return v
    if kind == "range":
        if not isinstance(value, list) or len(value) != 2:
            raise SimConfigError("%s: expected [min, max], got %r" % (where, value))
        lo_v, hi_v = (_number(x, where) for x in value)
        _check_range(lo_v, meta, where)
        _check_range(hi_v, meta, where)
        if lo_v > hi_v:
            raise SimConfigError("%s: min %g > max %g" % (where, lo_v, hi_v))
        return (lo_v, hi_v)
    if kind == "floats":
        if not isinstance(value, list) or len(value) != meta["size"]:
            raise SimConfigError("%s: expected a list of %d numbers, got %r" % (where, meta["size"], value))
        vals = tuple(_number(x, where) for x in value)
        for v in vals:
            _check_range(v, meta, where)
        return vals
    if kind == "schedule":
        return _schedule(value, where)
    raise AssertionError("unknown parameter kind %r" % kind)  # a bug in this module


def _section(cls: Any, data: Any, where: str) -> Any:
    """Build dataclass ``cls`` from mapping ``data``; every field required, no extra keys."""
    if not isinstance(data, dict):
        raise SimConfigError("%s: expected a mapping, got %r" % (where, data))
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            close = difflib.get_close_matches(str(key), list(fields), n=1)
            hint = " (did you mean %r?)" % close[0] if close else ""
            raise SimConfigError("%s.%s: unknown key%s" % (where, key, hint))
    kwargs = {}
    for name, f in fields.items():
        key_where = "%s.%s" % (where, name)
        if name not in data:
            if f.metadata:
                raise SimConfigError("%s: missing key [%s]" % (key_where, f.metadata["unit"]))
            raise SimConfigError("%s: missing section" % key_where)
        if f.metadata:
            kwargs[name] = _value(data[name], dict(f.metadata), key_where)
        else:
            kwargs[name] = _section(_SECTION_TYPES[(cls, name)], data[name], key_where)
    return cls(**kwargs)


_SECTION_TYPES = {
    (BoatConfig, "hull"): HullParams,
    (BoatConfig, "thrusters"): ThrusterParams,
    (BoatConfig, "integration"): IntegrationParams,
    (BoatConfig, "contact"): ContactParams,
    (BoatConfig, "camera"): CameraParams,
    (BoatConfig, "vio"): VioParams,
    (WorldConfig, "wind"): WindParams,
    (WorldConfig, "current"): CurrentParams,
    (WorldConfig, "waves"): WaveParams,
    (WorldConfig, "dock"): DockParams,
    (WorldConfig, "scene"): SceneParams,
    (WorldConfig, "render"): RenderParams,
}


def default_config_path(name: str) -> str:
    """Path of a shipped config file (``sim_boat.yaml``, ``sim_world.yaml``) in this checkout.

    Resolves ``<package root>/config/<name>`` relative to this module, which
    holds in the source tree and the catkin devel space. An installed node
    should pass the path it got from rospkg instead.
    """
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    path = os.path.join(root, "config", name)
    if not os.path.isfile(path):
        raise SimConfigError("%s: default config not found at %s; pass the path explicitly" % (name, path))
    return path


def read_yaml(path: str) -> Dict[str, Any]:
    """Read a YAML mapping; a missing file or a YAML syntax error raises :class:`SimConfigError`."""
    try:
        with open(path) as f:
            data = yaml.safe_load(f)
    except OSError as e:
        raise SimConfigError("%s: cannot read: %s" % (path, e)) from e
    except yaml.YAMLError as e:
        raise SimConfigError("%s: not valid YAML: %s" % (path, e)) from e
    if not isinstance(data, dict):
        raise SimConfigError("%s: expected a mapping at the top level" % path)
    return data


def boat_config_from_dict(data: Dict[str, Any], source: str = "sim_boat") -> BoatConfig:
    """Validate a parsed ``sim_boat.yaml`` mapping (``source`` prefixes error messages)."""
    cfg = _section(BoatConfig, copy.deepcopy(data), source)
    t = cfg.thrusters
    if not t.pwm_min < t.pwm_neutral < t.pwm_max:
        raise SimConfigError("%s.thrusters: need pwm_min < pwm_neutral < pwm_max, got %g, %g, %g"
                             % (source, t.pwm_min, t.pwm_neutral, t.pwm_max))
    if t.pwm_neutral + t.pwm_deadband >= t.pwm_max or t.pwm_neutral - t.pwm_deadband <= t.pwm_min:
        raise SimConfigError("%s.thrusters.pwm_deadband: %g us leaves no thrust range" % (source, t.pwm_deadband))
    c = cfg.camera
    if not (0.0 <= c.cx <= c.width and 0.0 <= c.cy <= c.height):
        raise SimConfigError("%s.camera: principal point (%g, %g) outside the %dx%d image"
                             % (source, c.cx, c.cy, c.width, c.height))
    return cfg


def world_config_from_dict(data: Dict[str, Any], source: str = "sim_world") -> WorldConfig:
    """Validate a parsed ``sim_world.yaml`` mapping (``source`` prefixes error messages)."""
    cfg = _section(WorldConfig, copy.deepcopy(data), source)
    r = cfg.render
    if r.wave_wavelength[0] <= 0.0:
        raise SimConfigError("%s.render.wave_wavelength: must be > 0" % source)
    return cfg


def load_boat_config(path: Optional[str] = None) -> BoatConfig:
    """Load and validate ``sim_boat.yaml`` (the shipped one when ``path`` is None)."""
    path = path or default_config_path("sim_boat.yaml")
    return boat_config_from_dict(read_yaml(path), os.path.basename(path))


def load_world_config(path: Optional[str] = None) -> WorldConfig:
    """Load and validate ``sim_world.yaml`` (the shipped one when ``path`` is None)."""
    path = path or default_config_path("sim_world.yaml")
    return world_config_from_dict(read_yaml(path), os.path.basename(path))


def config_to_dict(cfg: Any) -> Dict[str, Any]:
    """A config (or one section) as the YAML's mapping: sections as dicts, tuples as lists.

    ``boat_config_from_dict(config_to_dict(cfg))`` gives ``cfg`` back, validated:
    how a config built in code (``dataclasses.replace``) is checked like a file.
    """
    out: Dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            out[f.name] = config_to_dict(v)
        elif isinstance(v, tuple):
            out[f.name] = [dict(x) if isinstance(x, dict) else x for x in v]
        else:
            out[f.name] = v
    return out


def check_parameter(cls: Any, name: str, value: Any, where: str) -> Any:
    """Validate ``value`` for field ``name`` of section ``cls`` (its type and range) as the loader does.

    Raises :class:`SimConfigError` naming ``where``; returns the value as the loader would store it.
    """
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if name not in fields or not fields[name].metadata:
        raise SimConfigError("%s: %s has no parameter %r" % (where, cls.__name__, name))
    return _value(value, dict(fields[name].metadata), where)


def parameter_table(cls: Any) -> List[Tuple[str, str, Any, Any]]:
    """(name, unit, lo, hi) of every parameter of a section class, for docs and tests."""
    return [(f.name, f.metadata["unit"], f.metadata["lo"], f.metadata["hi"]) for f in dataclasses.fields(cls)]
