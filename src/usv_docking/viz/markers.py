"""pbvs_node's rviz markers: the dock, the hull, the goal and every recent estimate, as data.

:func:`build_markers` turns one :class:`MarkerScene` (what pbvs_node knows in
one cycle) into a ``visualization_msgs/MarkerArray``; the node only calls it
while someone subscribes. Everything is in the world frame W; the dock is drawn
from the dock model (``config/dock.yaml``) at a pose W_T_D, the hull from
``config/pbvs.yaml``'s geometry at W_T_B.

Namespaces (each can be switched off in rviz's MarkerArray display):

========================  ==========================================================
``dock_belief``           the blocks (orange boxes) at the filtered belief
``docking_area``          the docking area at the belief (green fill and outline)
``dock_truth``            the blocks' outlines and the area at the simulator's truth (magenta)
``hull``                  the hull footprint (blue box) and its bow arrow at the boat's pose
``predock``, ``goal``     the pre-dock point P (cyan disc), the goal handed to the controller (red arrow)
``estimates``             the recent estimates: arrows (drawn as lines) with 2-sigma ellipses,
                          green accepted, red rejected, grey buffered or ignored; one LINE_LIST
                          per colour, so that 40 estimates cost a few markers, not 80
``rejections``            the filter's reason (``jump``, ``chi2``, ...) beside the newest rejected ones
``status``                text above the boat: phase, distance and heading error, counters
========================  ==========================================================

The first marker of every array is a ``DELETEALL``, so estimates that aged out
vanish without bookkeeping. Sizes are chosen for views of 1 to 12 m across.
No rospy: ``stamp`` is whatever the message header takes (a ``rospy.Time``).
"""

from __future__ import annotations

import math
from typing import Any, Dict, List, Mapping, NamedTuple, Optional, Sequence, Tuple

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from usv_docking.dock_model import DockModel
from usv_docking.geometry import Pose2D, quaternion_from_yaw
from usv_docking.pbvs.dock_filter import DockEstimate, FilterUpdate, world_covariance
from usv_docking.pbvs.success import HullGeometry

__all__ = ["COLOURS", "EstimateView", "MarkerScene", "estimate_view", "ellipse_points", "status_text",
           "build_markers"]

#: RGBA in [0, 1] of every kind of marker (the rviz test looks for some of these on screen).
COLOURS: Dict[str, Tuple[float, float, float, float]] = {
    "belief": (1.0, 0.55, 0.0, 1.0),
    "area": (0.15, 0.85, 0.25, 0.25),
    "area_edge": (0.15, 0.85, 0.25, 1.0),
    "truth": (0.95, 0.2, 0.95, 1.0),
    "hull": (0.2, 0.45, 1.0, 0.75),
    "bow": (0.6, 0.8, 1.0, 1.0),
    "predock": (0.0, 0.9, 0.9, 0.8),
    "goal": (1.0, 0.1, 0.1, 1.0),
    "accepted": (0.2, 1.0, 0.2, 0.9),
    "rejected": (1.0, 0.15, 0.15, 0.9),
    "other": (0.6, 0.6, 0.6, 0.7),
    "status": (1.0, 1.0, 0.3, 1.0),
}

#: Filter outcomes drawn as accepted (the rest of :data:`~usv_docking.pbvs.dock_filter.REJECT_REASONS`
#: are rejections; ``pending``/``ignored``/``reset`` are grey).
ACCEPTED_OUTCOMES = ("accepted", "initialised", "reinitialised")
_NEUTRAL_OUTCOMES = ("pending", "ignored", "reset")

_BLOCK_GAP = 0.04  # [m] between neighbouring drawn blocks, so that the blocks read as blocks
_LINE = 0.03  # [m] line width
_TEXT_HEIGHT = 0.22  # [m] height of the status text's lines (readable from 1 to 12 m views)
_REASON_HEIGHT = 0.12  # [m] the rejection reasons' text
_REASONS_SHOWN = 3  # rejection reasons written out (the newest); the older rejections are only red


class EstimateView(NamedTuple):
    """One estimate as drawn: where it put the dock, how sure, and what the filter made of it."""

    world: Pose2D  #: W_T_D^
    covariance: Optional[np.ndarray]  #: (2, 2) position covariance in W [m^2]; None: unknown
    outcome: str  #: the filter's outcome (``accepted``, ``chi2``, ...)
    detail: str
    #: the 2-sigma outline (n + 1, 2) in W, computed once (:func:`estimate_view`); None: from ``covariance``
    ellipse: Optional[np.ndarray] = None

    @property
    def accepted(self) -> bool:
        return self.outcome in ACCEPTED_OUTCOMES


class MarkerScene(NamedTuple):
    """What one cycle of pbvs_node draws; any pose may be None (not known yet)."""

    frame: str
    stamp: Any
    dock: DockModel
    hull: HullGeometry
    belief: Optional[Pose2D] = None  #: the filtered W_T_D
    truth: Optional[Pose2D] = None  #: the simulator's true W_T_D (None on the boat)
    boat: Optional[Pose2D] = None  #: W_T_B
    predock: Optional[Pose2D] = None  #: the pre-dock point P in W
    goal: Optional[Pose2D] = None  #: the goal handed to the controller
    estimates: Sequence[EstimateView] = ()
    status: str = ""


def estimate_view(est: DockEstimate, update: FilterUpdate) -> EstimateView:
    """An estimate and the filter's verdict on it, with its covariance rotated into W."""
    cov = np.asarray(est.covariance, dtype=float).reshape(3, 3)
    world_cov = None
    if np.all(np.isfinite(cov)) and np.any(cov != 0.0):
        boat_yaw = float(est.world.yaw) - float(est.relative.yaw)
        world_cov = world_covariance(cov, boat_yaw)[:2, :2]
    ring = ellipse_points((est.world.x, est.world.y), world_cov) if world_cov is not None else None
    return EstimateView(est.world, world_cov, update.outcome, update.detail, ring)


def ellipse_points(centre: Tuple[float, float], cov: np.ndarray, sigmas: float = 2.0, n: int = 16) -> np.ndarray:
    """(n + 1, 2) closed outline of the ``sigmas``-sigma ellipse of a 2x2 covariance around ``centre``."""
    vals, vecs = np.linalg.eigh(0.5 * (np.asarray(cov, dtype=float) + np.asarray(cov, dtype=float).T))
    radii = sigmas * np.sqrt(np.clip(vals, 0.0, None))
    a = np.linspace(0.0, 2.0 * math.pi, n + 1)
    unit = np.stack([np.cos(a) * radii[0], np.sin(a) * radii[1]], axis=1)
    return unit @ vecs.T + np.asarray(centre, dtype=float)


def status_text(phase: str, distance: float, heading_error: float, accepted: int, rejected: int,
                rules: Mapping[str, int], reason: str = "") -> str:
    """The status marker's lines: phase, distance [m] and heading error [rad] to the goal, counters."""
    d = "%.2f m" % distance if math.isfinite(distance) else "- m"
    h = "%+.1f deg" % math.degrees(heading_error) if math.isfinite(heading_error) else "- deg"
    counters = ["%s %d" % (k.replace("_", "-"), int(v)) for k, v in rules.items()]
    lines = ["%s  %s  heading %s" % (phase, d, h),
             "estimates %d accepted, %d rejected" % (accepted, rejected),
             " ".join(counters[:3]), " ".join(counters[3:])]
    if reason:
        lines.append(reason if len(reason) <= 36 else reason[:33] + "...")
    return "\n".join(ln for ln in lines if ln)


# --------------------------------------------------------------------------- building blocks


def _colour(name: str, alpha: Optional[float] = None) -> ColorRGBA:
    r, g, b, a = COLOURS[name]
    return ColorRGBA(r, g, b, a if alpha is None else alpha)


def _marker(scene: MarkerScene, ns: str, mid: int, kind: int, pose: Pose2D, z: float = 0.0) -> Marker:
    m = Marker()
    m.header.frame_id = scene.frame
    m.header.stamp = scene.stamp
    m.ns, m.id, m.type, m.action = ns, mid, kind, Marker.ADD
    m.pose.position.x, m.pose.position.y, m.pose.position.z = float(pose.x), float(pose.y), float(z)
    o = m.pose.orientation
    o.x, o.y, o.z, o.w = quaternion_from_yaw(float(pose.yaw))
    return m


def _points(xyz: np.ndarray) -> List[Point]:
    """geometry_msgs/Point list from an (N, 3) array, without genpy's keyword-argument constructor (the
    markers' main cost at 10 Hz: a thousand points a cycle)."""
    out = []
    new = Point.__new__
    for x, y, z in np.asarray(xyz, dtype=float).tolist():
        p = new(Point)
        p.x, p.y, p.z = x, y, z
        out.append(p)
    return out


def _arrow_segments(pose: Pose2D, length: float, z: float) -> np.ndarray:
    """(6, 3): an arrow along the pose's x as three segments (shaft and two head strokes)."""
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    tip = (pose.x + c * length, pose.y + s * length)
    h = 0.3 * length
    left = (tip[0] - h * math.cos(pose.yaw - 0.45), tip[1] - h * math.sin(pose.yaw - 0.45))
    right = (tip[0] - h * math.cos(pose.yaw + 0.45), tip[1] - h * math.sin(pose.yaw + 0.45))
    xy = [(pose.x, pose.y), tip, tip, left, tip, right]
    return np.array([(x, y, z) for x, y in xy])


def _rect_outline(x0: float, x1: float, y0: float, y1: float, z: float) -> List[Point]:
    return [Point(x0, y0, z), Point(x1, y0, z), Point(x1, y1, z), Point(x0, y1, z), Point(x0, y0, z)]


def _dock_blocks(scene: MarkerScene, pose: Pose2D) -> Marker:
    m = _marker(scene, "dock_belief", 0, Marker.CUBE_LIST, pose)
    s, fb = scene.dock.block_size, scene.dock.freeboard
    m.scale.x = m.scale.y = s - _BLOCK_GAP
    m.scale.z = fb
    m.points = [Point(float(x), float(y), fb / 2.0) for x, y in scene.dock.block_centres()]
    m.color = _colour("belief")
    return m


def _area(scene: MarkerScene, pose: Pose2D, ns: str, colour: str, fill: bool) -> List[Marker]:
    x0, x1, y0, y1 = scene.dock.docking_area()
    out = []
    if fill:
        m = _marker(scene, ns, 0, Marker.CUBE, pose.compose(Pose2D(0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.0)), 0.005)
        m.scale.x, m.scale.y, m.scale.z = x1 - x0, y1 - y0, 0.01
        m.color = _colour("area")
        out.append(m)
    m = _marker(scene, ns, 1, Marker.LINE_STRIP, pose)
    m.scale.x = _LINE
    m.points = _rect_outline(x0, x1, y0, y1, 0.02)
    m.color = _colour(colour)
    out.append(m)
    return out


def _dock_outline(scene: MarkerScene, pose: Pose2D) -> Marker:
    """The blocks' outlines (top edges) as a LINE_LIST: drawn over the belief's boxes, never hiding them."""
    m = _marker(scene, "dock_truth", 0, Marker.LINE_LIST, pose)
    m.scale.x = _LINE
    z = scene.dock.freeboard + 0.02
    for x0, x1, y0, y1 in scene.dock.contact_rectangles():
        c = _rect_outline(x0, x1, y0, y1, z)
        for a, b in zip(c[:-1], c[1:]):
            m.points.extend([a, b])
    m.color = _colour("truth")
    return m


def _hull(scene: MarkerScene, boat: Pose2D) -> List[Marker]:
    h = scene.hull
    body = _marker(scene, "hull", 0, Marker.CUBE, boat.compose(Pose2D(h.center_x, 0.0, 0.0)), 0.12)
    body.scale.x, body.scale.y, body.scale.z = h.length, h.width, 0.24
    body.color = _colour("hull")
    bow = _marker(scene, "hull", 1, Marker.ARROW, boat, 0.26)
    bow.scale.x, bow.scale.y, bow.scale.z = 0.5 * h.length + h.center_x + 0.15, 0.06, 0.1
    bow.color = _colour("bow")
    return [body, bow]


def _estimates(scene: MarkerScene) -> List[Marker]:
    out = []
    z = scene.dock.freeboard + 0.1  # above the blocks' tops: an estimate inside a wall stays visible
    rejected = [k for k, e in enumerate(scene.estimates)
                if not e.accepted and e.outcome not in _NEUTRAL_OUTCOMES][-_REASONS_SHOWN:]
    segments: Dict[str, List[np.ndarray]] = {"accepted": [], "rejected": [], "other": []}
    for k, e in enumerate(scene.estimates):
        colour = "accepted" if e.accepted else ("other" if e.outcome in _NEUTRAL_OUTCOMES else "rejected")
        segments[colour].append(_arrow_segments(e.world, 0.5, z))
        ring = e.ellipse
        if ring is None and e.covariance is not None and np.all(np.isfinite(e.covariance)):
            ring = ellipse_points((e.world.x, e.world.y), e.covariance)
        if ring is not None:
            pairs = np.repeat(ring, 2, axis=0)[1:-1]  # the closed outline as segments
            segments[colour].append(np.column_stack([pairs, np.full(len(pairs), z)]))
        if k in rejected:
            # rviz shows no hover text for arrows (and warns about a text field on them): write it out.
            t = _marker(scene, "rejections", k, Marker.TEXT_VIEW_FACING, e.world.compose(Pose2D(0.6, 0.0, 0.0)),
                        z + 0.15)
            t.scale.z = _REASON_HEIGHT
            t.color = _colour("rejected", 1.0)
            t.text = e.outcome
            out.append(t)
    for k, (colour, segs) in enumerate(segments.items()):
        if segs:
            m = _marker(scene, "estimates", k, Marker.LINE_LIST, Pose2D.identity())
            m.scale.x = _LINE
            m.points = _points(np.concatenate(segs))
            m.color = _colour(colour)
            out.append(m)
    return out


def build_markers(scene: MarkerScene) -> MarkerArray:
    """Every marker of one cycle, a ``DELETEALL`` first (see the module docstring)."""
    clear = Marker()
    clear.header.frame_id = scene.frame
    clear.header.stamp = scene.stamp
    clear.action = Marker.DELETEALL
    clear.pose.orientation.w = 1.0  # rviz warns about an all-zero quaternion, even on a DELETEALL
    markers = [clear]
    if scene.belief is not None:
        markers += _area(scene, scene.belief, "docking_area", "area_edge", fill=True)
        markers.append(_dock_blocks(scene, scene.belief))
    if scene.truth is not None:
        markers.append(_dock_outline(scene, scene.truth))
        markers += _area(scene, scene.truth, "dock_truth_area", "truth", fill=False)
    if scene.boat is not None:
        markers += _hull(scene, scene.boat)
    if scene.predock is not None:
        m = _marker(scene, "predock", 0, Marker.CYLINDER, scene.predock, 0.02)
        m.scale.x = m.scale.y = 0.4
        m.scale.z = 0.04
        m.color = _colour("predock")
        markers.append(m)
    if scene.goal is not None:
        m = _marker(scene, "goal", 0, Marker.ARROW, scene.goal, 0.3)
        m.scale.x, m.scale.y, m.scale.z = 0.7, 0.07, 0.14
        m.color = _colour("goal")
        markers.append(m)
    markers += _estimates(scene)
    if scene.status:
        # To the boat's left, clear of a dock it sits in (short lines: about 2.5 m wide).
        where = scene.boat.compose(Pose2D(0.0, 2.9, 0.0)) if scene.boat is not None else (
            scene.belief or Pose2D.identity())
        m = _marker(scene, "status", 0, Marker.TEXT_VIEW_FACING, Pose2D(where.x, where.y, 0.0), 0.3)
        m.scale.z = _TEXT_HEIGHT
        m.color = _colour("status")
        m.text = scene.status
        markers.append(m)
    return MarkerArray(markers=markers)
