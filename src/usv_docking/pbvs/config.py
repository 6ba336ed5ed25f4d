"""pbvs.yaml's supervisor, geometry and node sections, validated (the filter's is in dock_filter).

Each section is a frozen dataclass whose fields carry their unit, text and
range (:func:`~usv_docking.pbvs.dock_filter.config_param`); :func:`load_pbvs_config`
reads all four sections, takes defaults for missing keys and raises
:class:`~usv_docking.pbvs.dock_filter.PbvsConfigError` for anything unknown or out
of range, or for values that contradict each other (:func:`check_config`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, NamedTuple, Optional

from usv_docking.pbvs.dock_filter import FilterConfig, PbvsConfigError, config_from_mapping, config_param
from usv_docking.pbvs.success import DockGeometry, HullGeometry, turning_radius

__all__ = ["SupervisorConfig", "GeometryConfig", "NodeConfig", "PbvsConfig", "load_pbvs_config", "check_config",
           "commit_x", "predock_x"]


@dataclasses.dataclass(frozen=True)
class SupervisorConfig:
    """Every phase-machine parameter (``~supervisor/<name>`` of pbvs_node); see ``config/pbvs.yaml``."""

    predock_distance: float = config_param(2.5, "m", "pre-dock point P this far outside the opening, on the axis",
                                     0.0, 50.0, lo_open=True)
    predock_radius: float = config_param(0.4, "m", "APPROACH -> ALIGN within this of P (> controller arrival_radius)",
                                   0.0, 10.0, lo_open=True)
    realign_radius: float = config_param(1.0, "m", "ALIGN -> APPROACH when drifted this far from P", 0.0, 20.0,
                                   lo_open=True)
    align_heading_tol: float = config_param(0.26, "rad", "ALIGN -> FINAL below this heading error (15 deg)", 0.0,
                                      math.pi, lo_open=True)
    align_lateral_tol: float = config_param(0.4, "m", "ALIGN -> FINAL within this of the axis", 0.0, 5.0, lo_open=True)
    final_lookahead: float = config_param(1.0, "m", "FINAL carrot this far ahead of the boat along the axis", 0.0, 10.0,
                                    lo_open=True)
    final_goal_inset: float = config_param(0.0, "m", "final goal this far inside D along x (controller stops short)",
                                     -0.5, 0.5)
    final_cross_track_ki: float = config_param(0.1, "1/s", "FINAL integral line-of-sight gain on the cross-track "
                                               "error (0: pure pursuit)", 0.0, 5.0)
    final_cross_track_max: float = config_param(0.4, "m", "FINAL carrot moved at most this far across the axis",
                                                0.0, 2.0)
    final_max_lateral: float = config_param(0.55, "m", "TRACK -> APPROACH beyond this off the axis, before the "
                                            "commit line", 0.0, 5.0, lo_open=True)
    final_max_heading: float = config_param(0.7, "rad", "TRACK -> APPROACH beyond this heading error, before the commit line (40 deg)", 0.0,
                                            math.pi, lo_open=True)
    final_misalign_time: float = config_param(0.5, "s", "misalignment (or a boat beside the dock past the commit line) must last this long", 0.0, 60.0)
    turn_clearance: float = config_param(0.1, "m", "room kept between the turning hull and the dock's mouth", 0.0, 5.0)
    final_pause_rejections: int = config_param(3, "-", "TRACK -> HOLD, and DOCKED holds still (goal = own pose), "
                                               "after this many consecutive rejected estimates (0: never)", 0, 1000)
    final_freeze_distance: float = config_param(
        2.5, "m", "in FINAL and DOCKED, within this of D the dock belief is frozen (freeze_belief): the last "
        "metres run on VIO, which drifts centimetres over them, not on close-up estimates (0: never)", 0.0, 20.0)
    stall_time: float = config_param(
        3.0, "s", "TRACK past the commit line moving less than stall_progress along the axis for this long is "
        "stalled: PUSH near the goal, BACK_OUT further out (0: never)", 0.0, 60.0)
    stall_progress: float = config_param(0.03, "m", "progress along the dock axis below which the boat is stalled",
                                         0.0, 1.0, lo_open=True)
    push_max_to_go: float = config_param(
        0.6, "m", "stalled with at most this left to the final goal: PUSH (further out, wedged at the mouth: "
        "BACK_OUT)", 0.0, 2.0)
    push_distance: float = config_param(0.5, "m", "PUSH's goal this far ahead of the boat along the axis (more "
                                        "thrust than the creep onto a goal)", 0.0, 2.0, lo_open=True)
    push_time: float = config_param(3.0, "s", "a PUSH that makes no progress this long gives way to TRACK",
                                    0.0, 60.0, lo_open=True)
    backout_distance: float = config_param(
        0.15, "m", "BACK_OUT's goal this far astern of the boat along its heading (inside the controller's arrival "
        "radius, so it creeps astern holding its yaw)", 0.0, 1.0, lo_open=True)
    backout_timeout: float = config_param(30.0, "s", "BACK_OUT that has not reached the commit line this long "
                                          "approaches again from where it is", 0.0, 120.0, lo_open=True)
    docked_margin: float = config_param(0.0, "m", "DOCKED needs the footprint this far inside the area", 0.0, 0.5)
    docked_heading_tol: float = config_param(0.26, "rad", "DOCKED needs the heading error below this (15 deg)", 0.0,
                                       math.pi, lo_open=True)
    docked_dwell: float = config_param(1.0, "s", "DOCKED conditions must hold this long", 0.0, 60.0)
    docked_hold_inset: float = config_param(
        0.25, "m", "DOCKED holds its goal this much further into the dock than the final goal: the controller "
        "stops within its arrival radius (0.2 m) of a goal, so from where DOCKED is declared the hull creeps on; one "
        "that came to rest at the area's stern edge would have no room left for a gust to push it back (the back "
        "wall stops it if the belief puts the goal beyond)", 0.0, 0.5)
    search_spin: bool = config_param(True, "-", "SEARCH turns the boat in place to bring the dock into view")
    search_yaw_step: float = config_param(0.5, "rad", "SEARCH goal yaw this far ahead of the boat's (CCW)", -math.pi,
                                    math.pi)
    search_timeout: float = config_param(120.0, "s", "ABORTED if SEARCH finds no dock this long (0: never)", 0.0, 1e5)
    hold_abort_timeout: float = config_param(15.0, "s", "a filter hold this long while docking: forget the belief "
                                             "and SEARCH again (ABORTED past the commit line or after "
                                             "hold_research_max re-searches)", 0.0, 1e5, lo_open=True)
    hold_research_max: int = config_param(3, "-", "re-searches after long holds before ABORTED (0: abort at once)",
                                          0, 1000)
    docking_timeout: float = config_param(300.0, "s", "ABORTED if not DOCKED this long after start (0: never)", 0.0,
                                    1e5)


@dataclasses.dataclass(frozen=True)
class GeometryConfig:
    """Hull and dock dimensions (``~geometry/<name>``): paper Table "Hardware specifications"."""

    hull_length: float = config_param(1.1, "m", "hull footprint length", 0.0, 20.0, lo_open=True)
    hull_width: float = config_param(0.78, "m", "hull footprint width", 0.0, 20.0, lo_open=True)
    hull_center_x: float = config_param(0.0, "m", "footprint centre ahead of base_link", -10.0, 10.0)
    area_length: float = config_param(1.5, "m", "docking area along the dock axis", 0.0, 50.0, lo_open=True)
    area_width: float = config_param(1.5, "m", "docking area across the dock axis", 0.0, 50.0, lo_open=True)
    footprint_length: float = config_param(2.5, "m", "dock's outer footprint along the axis", 0.0, 50.0, lo_open=True)
    footprint_width: float = config_param(2.5, "m", "dock's outer footprint across the axis", 0.0, 50.0, lo_open=True)
    success_max_heading_error: float = config_param(0.349066, "rad", "success rule: heading error at most this "
                                                    "(20 deg)", 0.0, math.pi, lo_open=True)

    def __post_init__(self) -> None:
        if self.footprint_length < self.area_length or self.footprint_width < self.area_width:
            raise PbvsConfigError("geometry/footprint_* must be at least geometry/area_*")
        if self.hull_width > self.area_width or self.hull_length > self.area_length:
            raise PbvsConfigError("geometry: the hull (%.2f x %.2f m) does not fit the docking area (%.2f x %.2f m)"
                                  % (self.hull_length, self.hull_width, self.area_length, self.area_width))

    @property
    def hull(self) -> HullGeometry:
        return HullGeometry(self.hull_length, self.hull_width, self.hull_center_x)

    @property
    def dock(self) -> DockGeometry:
        return DockGeometry(self.area_length, self.area_width, self.footprint_length, self.footprint_width)


@dataclasses.dataclass(frozen=True)
class NodeConfig:
    """What pbvs_node itself reads (``~node/<name>``); not used by this library."""

    rate_hz: float = config_param(10.0, "Hz", "supervisor cycle and tf2 broadcast rate", 0.1, 200.0)
    dock_frame: str = config_param("dock", "-", "tf2 child frame of the filtered W_T_D")
    goal_frame: str = config_param("dock_goal", "-", "tf2 child frame of the goal handed to the controller")
    autostart: bool = config_param(False, "-", "start docking at launch (else wait for the start service)")
    reset_filter_on_start: bool = config_param(True, "-", "forget the dock belief on every start")


class PbvsConfig(NamedTuple):
    """All of ``config/pbvs.yaml``, validated."""

    filter: FilterConfig
    supervisor: SupervisorConfig
    geometry: GeometryConfig
    node: NodeConfig


_SECTIONS = {"filter": FilterConfig, "supervisor": SupervisorConfig, "geometry": GeometryConfig,
             "node": NodeConfig}


def load_pbvs_config(params: Optional[Mapping[str, Any]]) -> PbvsConfig:
    """Validate pbvs_node's private parameters (``rospy.get_param("~")`` or the parsed YAML).

    Sections ``filter``, ``supervisor``, ``geometry``, ``node``; a missing key
    takes its default, anything unknown or out of range raises
    :class:`PbvsConfigError`. Keys outside these sections are ignored only if
    they are not mappings (so the node may keep scalar params of its own).
    """
    params = dict(params or {})
    for key, value in params.items():
        if key not in _SECTIONS and isinstance(value, Mapping):
            raise PbvsConfigError("unknown parameter section %r (expected %s)" % (key, ", ".join(_SECTIONS)))
    out = {}
    for name, cls in _SECTIONS.items():
        section = params.get(name) or {}
        if not isinstance(section, Mapping):
            raise PbvsConfigError("%s must be a mapping, got %r" % (name, section))
        out[name] = config_from_mapping(cls, section, name)
    cfg = PbvsConfig(**out)
    check_config(cfg.supervisor, cfg.geometry)
    return cfg


def predock_x(config: SupervisorConfig, geometry: GeometryConfig) -> float:
    """x in D of the pre-dock point P [m]: ``predock_distance`` outside the opening."""
    return geometry.dock.opening_x - config.predock_distance


def commit_x(config: SupervisorConfig, geometry: GeometryConfig) -> float:
    """x in D of the commit line [m]: in front of it the hull can still turn in place clear of the dock."""
    return geometry.dock.mouth_x - turning_radius(geometry.hull) - config.turn_clearance


def check_config(config: SupervisorConfig, geometry: GeometryConfig) -> None:
    """Cross-checks between parameters; raises :class:`PbvsConfigError`."""
    c = config
    if predock_x(c, geometry) > commit_x(c, geometry):
        raise PbvsConfigError(
            "supervisor/predock_distance %.2f m puts the pre-dock point (x = %.2f m in D) inside the commit "
            "line (x = %.2f m): the hull could not turn there clear of the dock; use at least %.2f m"
            % (c.predock_distance, predock_x(c, geometry), commit_x(c, geometry),
               geometry.dock.opening_x - commit_x(c, geometry)))
    if c.realign_radius <= c.predock_radius:
        raise PbvsConfigError("supervisor/realign_radius must exceed supervisor/predock_radius")
    if c.final_max_lateral <= c.align_lateral_tol or c.final_max_heading <= c.align_heading_tol:
        raise PbvsConfigError("supervisor/final_max_* must exceed supervisor/align_*_tol, or TRACK could "
                              "leave right after ALIGN")
