"""3-DOF dynamics of the paper's USV: thrusters from PWM, wind, current, waves, hull-dock contact.

Model (Fossen, *Handbook of Marine Craft Hydrodynamics and Motion Control*,
2011, ch. 6-10), state ``eta = (x, y, yaw)`` of base_link in the world W and
``nu = (u, v, r)`` its velocity over ground in base_link (surge, sway [m/s],
yaw rate [rad/s]); with the water moving at ``nu_c`` (a steady, irrotational
current) and ``nu_r = nu - nu_c``:

    M_RB nu' + C_RB(nu) nu + M_A nu_r' + C_A(nu_r) nu_r + D(nu_r) nu_r = tau_thrust + tau_wind

``M_RB = diag(m, m, Iz)`` (centre of gravity at base_link), ``M_A = diag(a_u,
a_v, a_r)`` (added mass), the Coriolis/centripetal matrices include the Munk
moment ``(a_v - a_u) u_r v_r``, and ``D`` is linear plus quadratic damping per
axis. Thrust: each rear thruster follows its PWM command through a deadband,
saturation, a thrust curve from linear to quadratic in PWM (``thrust_expo``)
and a weaker reverse, then a first-order lag; the right thruster
sits at ``y = -lateral_offset``, so more right thrust yaws the boat left
(positive yaw, REP-103). Wind acts on the above-water hull through drag on the
apparent wind, with gusts as an Ornstein-Uhlenbeck process. Waves only roll,
pitch and heave the hull (for the camera), they do not push it.

Integration: classical RK4 in fixed substeps of at most ``max_substep``
(5 ms: one substep per 200 Hz step); the fastest pole is the thruster lag,
1/0.15 s ~ 7 1/s as shipped and 20 1/s at the 0.05 s of the fastest varied
plant (:mod:`usv_docking.sim.variation`; the hull's own are below ~3 1/s), so
RK4 at 5 ms (|lambda h| <= 0.1, stability limit 2.8) is far inside its
stability region. Contact is resolved after
each substep: the hull rectangle is tested against the dock (separating-axis
test on oriented rectangles), pushed out along the contact normal and given an
impulse that removes (restitution aside) the normal approach velocity, so it
cannot pass through a cube.

Pure Python floats (numpy only for setup): one 200 Hz step costs tens of
microseconds. No rospy.
"""

from __future__ import annotations

import dataclasses
import math
from typing import List, Optional, Sequence, Set, Tuple

import numpy as np

from usv_docking.dock_model import load_dock_model
from usv_docking.geometry import Pose2D
from usv_docking.sim.config import (
    BoatConfig,
    ContactParams,
    CurrentParams,
    HullParams,
    IntegrationParams,
    ThrusterParams,
    WaveParams,
    WindParams,
    WorldConfig,
)
from usv_docking.sim.world import DockLayout

__all__ = [
    "BoatState",
    "ContactEvent",
    "OrientedRect",
    "pwm_to_thrust",
    "UsvDynamics",
    "WindModel",
    "WaveMotion",
    "DockContact",
    "BoatSimulator",
]

TWO_PI = 2.0 * math.pi


@dataclasses.dataclass(frozen=True)
class BoatState:
    """Boat state: base_link pose in W, body velocity and the thrusters' actual thrust.

    ``x, y`` [m], ``yaw`` [rad] (not wrapped: continuous while integrating),
    ``u, v`` [m/s] and ``r`` [rad/s] over ground in base_link,
    ``thrust_left, thrust_right`` [N].
    """

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    u: float = 0.0
    v: float = 0.0
    r: float = 0.0
    thrust_left: float = 0.0
    thrust_right: float = 0.0

    @classmethod
    def at(cls, pose: Pose2D, u: float = 0.0, v: float = 0.0, r: float = 0.0) -> "BoatState":
        """A state at rest (or with the given body velocity) at ``pose``."""
        return cls(pose.x, pose.y, pose.yaw, u, v, r, 0.0, 0.0)

    def pose(self) -> Pose2D:
        """base_link in W as a validated :class:`Pose2D` (yaw wrapped)."""
        return Pose2D.make(self.x, self.y, self.yaw)

    def world_velocity(self) -> Tuple[float, float]:
        """Velocity of base_link over ground in W (vx, vy) [m/s]."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return c * self.u - s * self.v, s * self.u + c * self.v

    def as_tuple(self) -> Tuple[float, ...]:
        """(x, y, yaw, u, v, r, thrust_left, thrust_right), the integrator's state vector."""
        # Spelled out: dataclasses.astuple deep-copies and costs more than a physics step.
        return (self.x, self.y, self.yaw, self.u, self.v, self.r, self.thrust_left, self.thrust_right)


@dataclasses.dataclass(frozen=True)
class ContactEvent:
    """The hull touched the dock.

    ``time`` [s] of the substep, ``impact_speed`` [m/s] the approach speed of
    the hull point along the contact normal just before contact (>= 0),
    ``point`` (x, y) [m] in W, ``normal`` (x, y) unit vector in W from the dock
    into the hull, ``block`` the index of the nearest cube
    (:meth:`DockLayout.block_centres` order), ``depth`` [m] the penetration that
    was undone.
    """

    time: float
    impact_speed: float
    point: Tuple[float, float]
    normal: Tuple[float, float]
    block: int
    depth: float


@dataclasses.dataclass(frozen=True)
class OrientedRect:
    """A rectangle in the plane: centre (cx, cy) [m], yaw [rad], half extents (hx, hy) [m]."""

    cx: float
    cy: float
    yaw: float
    hx: float
    hy: float

    def corners(self) -> List[Tuple[float, float]]:
        """The four corners (x, y) [m], counter-clockwise."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        out = []
        for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
            lx, ly = sx * self.hx, sy * self.hy
            out.append((self.cx + c * lx - s * ly, self.cy + s * lx + c * ly))
        return out


def pwm_to_thrust(pwm: float, p: ThrusterParams) -> float:
    """Steady-state thrust [N] of one thruster for a PWM pulse width [us].

    Clipped to [pwm_min, pwm_max] (saturation), zero within ``pwm_neutral ±
    pwm_deadband``; beyond it the PWM offset is normalised to ``x`` in [0, 1]
    over what is left of the range, and the thrust is ``max_thrust_forward ((1
    - e) x + e x^2)`` ahead with ``e = thrust_expo`` (ArduPilot's
    ``MOT_THST_EXPO`` convention: 0 linear, the paper's mixer model; 1 thrust
    proportional to the offset squared, a fixed-pitch propeller on an ESC
    whose RPM is linear in PWM), ``reverse_ratio`` times that astern.
    """
    if not math.isfinite(pwm):
        raise ValueError("PWM is not finite: %r" % (pwm,))
    pwm = min(max(pwm, p.pwm_min), p.pwm_max)
    d = pwm - p.pwm_neutral
    # x ((1 - e) + e x), in this order so that e = 0 gives the linear map's floating-point
    # values (T_max offset / span) bit for bit.
    e = p.thrust_expo
    if d > p.pwm_deadband:
        span = p.pwm_max - p.pwm_neutral - p.pwm_deadband
        x = (d - p.pwm_deadband) / span
        return p.max_thrust_forward * (d - p.pwm_deadband) / span * ((1.0 - e) + e * x)
    if d < -p.pwm_deadband:
        span = p.pwm_neutral - p.pwm_deadband - p.pwm_min
        x = -(d + p.pwm_deadband) / span
        return p.reverse_ratio * p.max_thrust_forward * (d + p.pwm_deadband) / span * ((1.0 - e) + e * x)
    return 0.0


class UsvDynamics:
    """The equations of motion (see the module docstring) and a fixed-step RK4 integrator."""

    def __init__(self, hull: HullParams, thrusters: ThrusterParams, integration: IntegrationParams,
                 air_density: float = 1.18):
        self.hull = hull
        self.thrusters = thrusters
        self.max_substep = integration.max_substep
        h = hull
        self.m11 = h.mass + h.added_mass_surge
        self.m22 = h.mass + h.added_mass_sway
        self.m33 = h.yaw_inertia + h.added_inertia_yaw
        self._q_air = 0.5 * air_density

    def wind_force(self, yaw: float, u: float, v: float, wind: Sequence[float]) -> Tuple[float, float, float]:
        """Wind force/moment (X [N], Y [N], N [N m]) in base_link for wind (vx, vy) [m/s] in W."""
        c, s = math.cos(yaw), math.sin(yaw)
        # Apparent wind: air velocity relative to the moving hull, in base_link.
        wx = c * wind[0] + s * wind[1] - u
        wy = -s * wind[0] + c * wind[1] - v
        wn = math.hypot(wx, wy)
        h = self.hull
        fx = self._q_air * h.wind_coefficient_surge * h.windage_area_frontal * wn * wx
        fy = self._q_air * h.wind_coefficient_sway * h.windage_area_lateral * wn * wy
        return fx, fy, h.wind_centre_of_effort_x * fy

    def derivatives(self, s: Sequence[float], cmd_left: float, cmd_right: float,
                    wind: Sequence[float], current: Sequence[float]) -> Tuple[float, ...]:
        """Time derivative of the state tuple ``(x, y, yaw, u, v, r, T_l, T_r)``.

        ``cmd_*`` are the commanded (steady-state) thrusts [N], ``wind`` and
        ``current`` velocities (vx, vy) [m/s] in W.
        """
        _, _, psi, u, v, r, tl, tr = s
        h = self.hull
        c, sn = math.cos(psi), math.sin(psi)
        uc = c * current[0] + sn * current[1]
        vc = -sn * current[0] + c * current[1]
        ur, vr = u - uc, v - vc
        xw, yw, nw = self.wind_force(psi, u, v, wind)
        a_u, a_v = h.added_mass_surge, h.added_mass_sway
        m = h.mass
        fx = (tl + tr + xw + m * v * r + a_v * vr * r + a_u * r * vc
              - h.damping_surge_linear * ur - h.damping_surge_quadratic * abs(ur) * ur)
        fy = (yw - m * u * r - a_u * ur * r - a_v * r * uc
              - h.damping_sway_linear * vr - h.damping_sway_quadratic * abs(vr) * vr)
        mz = (self.thrusters.lateral_offset * (tr - tl) + nw - (a_v - a_u) * ur * vr
              - h.damping_yaw_linear * r - h.damping_yaw_quadratic * abs(r) * r)
        tau = self.thrusters.time_constant
        if tau > 0.0:
            dtl, dtr = (cmd_left - tl) / tau, (cmd_right - tr) / tau
        else:
            dtl = dtr = 0.0
        return (c * u - sn * v, sn * u + c * v, r, fx / self.m11, fy / self.m22, mz / self.m33, dtl, dtr)

    def rk4(self, s: Tuple[float, ...], h: float, cmd_left: float, cmd_right: float,
            wind: Sequence[float], current: Sequence[float]) -> Tuple[float, ...]:
        """One classical Runge-Kutta step of ``h`` seconds on the state tuple."""
        f = self.derivatives
        k1 = f(s, cmd_left, cmd_right, wind, current)
        s2 = tuple(a + 0.5 * h * b for a, b in zip(s, k1))
        k2 = f(s2, cmd_left, cmd_right, wind, current)
        s3 = tuple(a + 0.5 * h * b for a, b in zip(s, k2))
        k3 = f(s3, cmd_left, cmd_right, wind, current)
        s4 = tuple(a + h * b for a, b in zip(s, k3))
        k4 = f(s4, cmd_left, cmd_right, wind, current)
        out = tuple(a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4))
        if self.thrusters.time_constant <= 0.0:
            out = out[:6] + (cmd_left, cmd_right)
        return out

    def step(self, state: BoatState, pwm_left: float, pwm_right: float, dt: float,
             wind: Sequence[float] = (0.0, 0.0), current: Sequence[float] = (0.0, 0.0)) -> BoatState:
        """Advance ``state`` by ``dt`` [s] under constant PWM [us], wind and current (no contact)."""
        if not dt >= 0.0:
            raise ValueError("dt must be >= 0, got %r" % (dt,))
        cl = pwm_to_thrust(pwm_left, self.thrusters)
        cr = pwm_to_thrust(pwm_right, self.thrusters)
        s = state.as_tuple()
        n = max(1, int(math.ceil(dt / self.max_substep - 1e-9))) if dt > 0.0 else 0
        for _ in range(n):
            s = self.rk4(s, dt / n, cl, cr, wind, current)
        return BoatState(*s)


class WindModel:
    """Mean wind plus gusts: speed and direction each an Ornstein-Uhlenbeck process (seeded).

    ``from_direction`` is where the wind comes from (meteorological), so the air
    moves toward ``from_direction + pi``. The exact OU discretisation keeps the
    gust statistics independent of the step size.
    """

    def __init__(self, p: WindParams, seed: int = 0):
        self.p = p
        self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x3171D]))
        self._gust = float(self._rng.normal(0.0, p.gust_std))
        self._dir = float(self._rng.normal(0.0, p.direction_std))

    @property
    def speed(self) -> float:
        """Current wind speed [m/s] (never negative)."""
        return max(0.0, self.p.mean_speed + self._gust)

    @property
    def from_direction(self) -> float:
        """Direction the wind comes from now [rad] in W."""
        return self.p.from_direction + self._dir

    def velocity(self) -> Tuple[float, float]:
        """Air velocity (vx, vy) [m/s] in W."""
        sp, d = self.speed, self.from_direction
        return -sp * math.cos(d), -sp * math.sin(d)

    def step(self, dt: float) -> None:
        """Advance the gust processes by ``dt`` [s]."""
        p = self.p
        a = math.exp(-dt / p.gust_time_constant)
        b = math.exp(-dt / p.direction_time_constant)
        n1, n2 = self._rng.standard_normal(2)
        self._gust = a * self._gust + p.gust_std * math.sqrt(1.0 - a * a) * float(n1)
        self._dir = b * self._dir + p.direction_std * math.sqrt(1.0 - b * b) * float(n2)


class WaveMotion:
    """Wave-induced roll, pitch [rad] and heave [m] of the hull as a function of time (seeded).

    Each is a main sinusoid at the configured period plus a weaker one at an
    incommensurate period, with random phases, so the motion never repeats
    exactly; amplitudes are the peak of the main component.
    """

    _SECOND_RATIO = 1.37  # incommensurate with 1: no short common period
    _SECOND_SHARE = 0.3

    def __init__(self, p: WaveParams, seed: int = 0):
        self.p = p
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x3A7E5]))
        self._phases = [float(x) for x in rng.uniform(0.0, TWO_PI, 6)]

    def _signal(self, t: float, amp: float, period: float, k: int) -> float:
        w = TWO_PI / period
        return amp * (math.sin(w * t + self._phases[2 * k])
                      + self._SECOND_SHARE * math.sin(self._SECOND_RATIO * w * t + self._phases[2 * k + 1]))

    def attitude(self, t: float) -> Tuple[float, float, float]:
        """(roll [rad], pitch [rad], heave [m]) at simulated time ``t`` [s]."""
        p = self.p
        return (self._signal(t, p.roll_amplitude, p.roll_period, 0),
                self._signal(t, p.pitch_amplitude, p.pitch_period, 1),
                self._signal(t, p.heave_amplitude, p.heave_period, 2))


class DockContact:
    """Hull rectangle against the dock's rectangles: detection (SAT) and response.

    ``rects`` are the dock's cubes merged into rectangles
    (:meth:`DockLayout.contact_rectangles`) placed in W; ``blocks`` the cube
    centres in W (only to name the nearest cube in events). The dock is moored:
    it does not move.
    """

    def __init__(self, rects: Sequence[OrientedRect], blocks: np.ndarray, hull: HullParams,
                 params: ContactParams, inverse_mass: Tuple[float, float, float]):
        self.rects = list(rects)
        self.blocks = np.asarray(blocks, dtype=float).reshape(-1, 2)
        self.params = params
        self._half = (hull.length / 2.0, hull.width / 2.0)
        self._inv_m = inverse_mass
        # Broad phase: a rectangle farther than both circumradii cannot touch.
        r_hull = math.hypot(*self._half)
        self._reach = [r_hull + math.hypot(q.hx, q.hy) for q in self.rects]
        self._touching: Set[int] = set()

    @classmethod
    def for_dock(cls, dock_pose: Pose2D, layout: DockLayout, hull: HullParams, params: ContactParams,
                 inverse_mass: Tuple[float, float, float]) -> "DockContact":
        """Contact model of the dock ``layout`` at ``dock_pose`` (W_T_D)."""
        rects = []
        for x0, x1, y0, y1 in layout.contact_rectangles():
            cx, cy = dock_pose.transform_point((x0 + x1) / 2.0, (y0 + y1) / 2.0)
            rects.append(OrientedRect(cx, cy, dock_pose.yaw, (x1 - x0) / 2.0, (y1 - y0) / 2.0))
        c = layout.block_centres()
        blocks = np.array([dock_pose.transform_point(bx, by) for bx, by in c])
        return cls(rects, blocks, hull, params, inverse_mass)

    @property
    def in_contact(self) -> bool:
        """Whether the hull touched the dock in the last resolved substep."""
        return bool(self._touching)

    def hull_rect(self, state: BoatState) -> OrientedRect:
        """The hull's footprint as an :class:`OrientedRect` (centred on base_link)."""
        return OrientedRect(state.x, state.y, state.yaw, self._half[0], self._half[1])

    @staticmethod
    def penetration(a: OrientedRect, b: OrientedRect) -> Optional[Tuple[float, float, float, bool]]:
        """Separating-axis test: None if apart, else (depth [m], nx, ny, axis_of_b).

        The unit normal (nx, ny) points from ``b`` into ``a``; ``axis_of_b`` says
        whether the axis of least overlap is one of ``b``'s edge normals.
        """
        ca, sa = math.cos(a.yaw), math.sin(a.yaw)
        cb, sb = math.cos(b.yaw), math.sin(b.yaw)
        dx, dy = a.cx - b.cx, a.cy - b.cy
        best = None
        for k, (nx, ny) in enumerate(((ca, sa), (-sa, ca), (cb, sb), (-sb, cb))):
            ra = a.hx * abs(ca * nx + sa * ny) + a.hy * abs(-sa * nx + ca * ny)
            rb = b.hx * abs(cb * nx + sb * ny) + b.hy * abs(-sb * nx + cb * ny)
            d = dx * nx + dy * ny
            overlap = ra + rb - abs(d)
            if overlap <= 0.0:
                return None
            if best is None or overlap < best[0] - 1e-12:
                sign = 1.0 if d >= 0.0 else -1.0
                best = (overlap, sign * nx, sign * ny, k >= 2)
        return best

    def resolve(self, state: BoatState, t: float) -> Tuple[BoatState, List[ContactEvent]]:
        """Push the hull out of the dock and remove its approach velocity; report new contacts."""
        if not self.params.enabled:
            return state, []
        x, y, psi, u, v, r, tl, tr = state.as_tuple()
        events = []
        touching = set()
        for i, q in enumerate(self.rects):
            if math.hypot(x - q.cx, y - q.cy) > self._reach[i]:
                continue
            hull = OrientedRect(x, y, psi, self._half[0], self._half[1])
            pen = self.penetration(hull, q)
            if pen is None:
                continue
            depth, nx, ny, _ = pen
            px, py = self._contact_point(hull, q)
            # Positional correction first: the hull leaves the cube.
            x += nx * depth
            y += ny * depth
            c, s = math.cos(psi), math.sin(psi)
            rx, ry = px - x, py - y  # contact point relative to base_link, W
            # Velocity of the hull at the contact point, W.
            vx = c * u - s * v - r * ry
            vy = s * u + c * v + r * rx
            vn = vx * nx + vy * ny
            touching.add(i)
            if vn < 0.0:
                u, v, r = self._impulse(psi, u, v, r, rx, ry, nx, ny, vn, vx, vy)
            if i not in self._touching:
                b = int(np.argmin(np.hypot(self.blocks[:, 0] - px, self.blocks[:, 1] - py)))
                events.append(ContactEvent(t, max(0.0, -vn), (px, py), (nx, ny), b, depth))
        self._touching = touching
        return BoatState(x, y, psi, u, v, r, tl, tr), events

    @staticmethod
    def _contact_point(hull: OrientedRect, q: OrientedRect) -> Tuple[float, float]:
        # The centroid of the overlap region: for a corner driven into a face
        # it sits at that corner, for a face pressed flat against a face at the
        # middle of the touching strip, so a square hit does not spin the boat.
        poly = hull.corners()
        qc = q.corners()  # counter-clockwise
        for k in range(4):
            ax, ay = qc[k]
            bx, by = qc[(k + 1) % 4]
            ex, ey = bx - ax, by - ay
            out = []
            n = len(poly)
            for i in range(n):
                p1, p2 = poly[i], poly[(i + 1) % n]
                s1 = ex * (p1[1] - ay) - ey * (p1[0] - ax)
                s2 = ex * (p2[1] - ay) - ey * (p2[0] - ax)
                if s1 >= 0.0:
                    out.append(p1)
                if (s1 >= 0.0) != (s2 >= 0.0):
                    f = s1 / (s1 - s2)
                    out.append((p1[0] + f * (p2[0] - p1[0]), p1[1] + f * (p2[1] - p1[1])))
            poly = out
            if not poly:
                break
        if not poly:  # touching within round-off: the hull's nearest corner
            return min(hull.corners(), key=lambda c: math.hypot(c[0] - q.cx, c[1] - q.cy))
        area = cx = cy = 0.0
        n = len(poly)
        for i in range(n):
            x1, y1 = poly[i]
            x2, y2 = poly[(i + 1) % n]
            cr = x1 * y2 - x2 * y1
            area += cr
            cx += (x1 + x2) * cr
            cy += (y1 + y2) * cr
        if abs(area) < 1e-12:
            return sum(p[0] for p in poly) / n, sum(p[1] for p in poly) / n
        return cx / (3.0 * area), cy / (3.0 * area)

    def _impulse(self, psi, u, v, r, rx, ry, nx, ny, vn, vx, vy):
        # Impulse on the hull at the contact point, in base_link, with the
        # diagonal (rigid + added) mass matrix: j = -(1 + e) vn / (J M^-1 J^T).
        c, s = math.cos(psi), math.sin(psi)
        bnx, bny = c * nx + s * ny, -s * nx + c * ny
        brx, bry = c * rx + s * ry, -s * rx + c * ry
        im = self._inv_m
        jn = (bnx, bny, brx * bny - bry * bnx)
        kn = im[0] * jn[0] ** 2 + im[1] * jn[1] ** 2 + im[2] * jn[2] ** 2
        j = -(1.0 + self.params.restitution) * vn / kn
        u += im[0] * jn[0] * j
        v += im[1] * jn[1] * j
        r += im[2] * jn[2] * j
        # Coulomb friction along the contact, bounded by mu * j.
        tx, ty = -ny, nx
        vt = vx * tx + vy * ty
        btx, bty = c * tx + s * ty, -s * tx + c * ty
        jt_dir = (btx, bty, brx * bty - bry * btx)
        kt = im[0] * jt_dir[0] ** 2 + im[1] * jt_dir[1] ** 2 + im[2] * jt_dir[2] ** 2
        jt = -vt / kt
        lim = self.params.friction * j
        jt = max(-lim, min(lim, jt))
        u += im[0] * jt_dir[0] * jt
        v += im[1] * jt_dir[1] * jt
        r += im[2] * jt_dir[2] * jt
        return u, v, r


class BoatSimulator:
    """The boat in its world: dynamics + wind + current + dock contact, with time passed in.

    ``step(pwm_left, pwm_right, dt)`` advances the simulated time by ``dt``
    seconds (in substeps of at most ``integration.max_substep``) with the PWM
    held constant, and returns the contact events that began during it.
    """

    def __init__(self, boat: BoatConfig, world: WorldConfig, dock_pose: Pose2D,
                 start: Optional[BoatState] = None, seed: int = 0, dock_layout: Optional[DockLayout] = None):
        self.dynamics = UsvDynamics(boat.hull, boat.thrusters, boat.integration, world.wind.air_density)
        self.wind = WindModel(world.wind, seed)
        self.waves = WaveMotion(world.waves, seed)
        self.current = _current_velocity(world.current)
        layout = dock_layout if dock_layout is not None else load_dock_model()
        d = self.dynamics
        self.contact = DockContact.for_dock(dock_pose, layout, boat.hull, boat.contact,
                                            (1.0 / d.m11, 1.0 / d.m22, 1.0 / d.m33))
        self.state = start if start is not None else BoatState()
        self.t = 0.0
        self.thrust_command = (0.0, 0.0)

    def step(self, pwm_left: float, pwm_right: float, dt: float) -> List[ContactEvent]:
        """Advance by ``dt`` [s] with PWM [us] held; return contact events that began."""
        if not dt >= 0.0:
            raise ValueError("dt must be >= 0, got %r" % (dt,))
        d = self.dynamics
        cl = pwm_to_thrust(pwm_left, d.thrusters)
        cr = pwm_to_thrust(pwm_right, d.thrusters)
        self.thrust_command = (cl, cr)
        n = max(1, int(math.ceil(dt / d.max_substep - 1e-9))) if dt > 0.0 else 0
        events: List[ContactEvent] = []
        s = self.state.as_tuple()
        for k in range(n):
            h = dt / n
            self.wind.step(h)
            s = d.rk4(s, h, cl, cr, self.wind.velocity(), self.current)
            state, ev = self.contact.resolve(BoatState(*s), self.t + (k + 1) * h)
            s = state.as_tuple()
            events.extend(ev)
        self.state = BoatState(*s)
        self.t += dt
        return events

    def pose(self) -> Pose2D:
        """True pose of base_link in W."""
        return self.state.pose()

    def attitude(self) -> Tuple[float, float, float]:
        """Wave roll [rad], pitch [rad], heave [m] now."""
        return self.waves.attitude(self.t)


def _current_velocity(p: CurrentParams) -> Tuple[float, float]:
    return p.speed * math.cos(p.to_direction), p.speed * math.sin(p.to_direction)
