"""Slung-load dynamics: the bird as a spherical pendulum under the UAV, with drag, gusts and yaw.

Translational model (rope taut, massless, inextensible): the bird origin is
``p_L = p_A + l u`` with ``|u| = 1`` and ``p_A = p_B + R_GB p_BA`` the UAV's attach point. With the
relative specific force ``f = g + F_drag / m - a_A`` the constrained equation of motion is

    u'' = (f - (f . u) u) / l - |u'|^2 u,

integrated by classical RK4 at ``rate`` Hz (1 kHz default); after each step ``u`` is renormalized and
``u'`` projected onto the tangent plane, so ``|p_L - p_A| = l`` holds to rounding. Quadratic drag
acts on the air-relative velocity ``v_r = v_L - w`` (wind with gusts) and is anisotropic, as for a
slender bird: ``F_drag = -1/2 rho |v_r| (CdA_axial (v_r . y_L) y_L + CdA_cross (v_r - (v_r . y_L) y_L))``
with the bird's long axis ``y_L``; the cross-flow area includes the rope's share. The large
cross-flow drag is what damps lateral swing; the small axial drag sets the trailing angle.

Attitude: the bird hangs from its top, so ``z_L = -u`` (it tilts with the rope), and its forward
axis ``y_L`` lies at heading ``theta``, a damped torsional oscillator that weathervanes into the
airflow: ``theta'' = -k_w |v_rh| (sin(theta) v_rx - cos(theta) v_ry) - k_r sin(theta - psi_B)
- (c_0 + c_a |v_rh|) theta' + tau_gust`` (``v_rh`` the horizontal air-relative velocity, ``psi_B``
the UAV heading that the rope's torsional stiffness pulls toward, ``tau_gust`` filtered noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from fgloc.base.errors import SimulationError

GRAVITY_Z = -9.80665


@dataclass(frozen=True)
class BirdSpec:
    """Physical parameters of the bird: mass (kg), axial and cross-flow drag areas CdA (m^2), air
    density (kg/m^3),
    weathervane gain ``k_w`` (rad/s^2 per (m/s)^2 at 90 deg), rope torsion ``k_r`` (1/s^2), yaw
    damping ``c_0`` (1/s) and aerodynamic yaw damping ``c_a`` (1/m), gust torque sigma (rad/s^2) and
    its correlation time (s), height of the top surface above the origin (m, where the rope enters)."""

    mass: float = 1.6
    drag_area: float = 0.015  # axial CdA (m^2): nose into the airflow
    cross_drag_area: float = 0.08  # cross-flow CdA (m^2): broadside bird plus rope
    air_density: float = 1.225
    weathervane_gain: float = 0.16
    rope_torsion: float = 0.03
    yaw_damping: float = 0.05
    yaw_aero_damping: float = 0.06
    yaw_torque_sigma: float = 0.08
    yaw_torque_tau: float = 0.8
    top_height: float = 0.07


@dataclass
class PendulumForcing:
    """Inputs on the half-step grid ``t0 + i h / 2``: attach-point velocity and acceleration (m/s,
    m/s^2), wind (m/s), UAV heading (rad) and gust yaw torque (rad/s^2)."""

    t0: float
    h: float
    v_A: np.ndarray  # (2n+1, 3)
    a_A: np.ndarray  # (2n+1, 3)
    wind: np.ndarray  # (2n+1, 3)
    uav_heading: np.ndarray  # (2n+1,)
    yaw_torque: np.ndarray  # (2n+1,)

    @property
    def steps(self) -> int:
        """Number of integration steps n."""
        return (len(self.v_A) - 1) // 2

    def block(self, start: int, stop: int) -> np.ndarray:
        """(stop - start, 11) half-step rows ``[v_A - wind, a_A, cos psi, sin psi, tau]``."""
        return _forcing_rows(self.v_A[start:stop], self.a_A[start:stop], self.wind[start:stop], self.uav_heading[start:stop], self.yaw_torque[start:stop])


@dataclass
class SampledForcing:
    """The same inputs as :class:`PendulumForcing`, as functions of time evaluated one block of the
    half-step grid at a time: a 30-minute flight at 1 kHz has 3.6 million half steps, whose forcing
    would take ~1.5 GB as the integrator's Python rows and ~0.3 GB as arrays. Each function maps
    (M,) times to (M, 3) or (M,) values and must be pointwise, so a block equals the whole grid's rows."""

    t0: float
    h: float
    steps: int
    v_A: Callable[[np.ndarray], np.ndarray]
    a_A: Callable[[np.ndarray], np.ndarray]
    wind: Callable[[np.ndarray], np.ndarray]
    uav_heading: Callable[[np.ndarray], np.ndarray]
    yaw_torque: Callable[[np.ndarray], np.ndarray]

    def times(self, start: int, stop: int) -> np.ndarray:
        """Half-step times ``t0 + i h / 2`` for i in [start, stop)."""
        return self.t0 + 0.5 * self.h * np.arange(start, stop)

    def block(self, start: int, stop: int) -> np.ndarray:
        """(stop - start, 11) half-step rows, as :meth:`PendulumForcing.block`."""
        t = self.times(start, stop)
        return _forcing_rows(self.v_A(t), self.a_A(t), self.wind(t), self.uav_heading(t), self.yaw_torque(t))


def _forcing_rows(v_A: np.ndarray, a_A: np.ndarray, wind: np.ndarray, psi: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """The integrator's per-half-step inputs: base air-relative velocity, attach-point acceleration,
    cos/sin of the UAV heading and the gust torque."""
    return np.column_stack([v_A - wind, a_A, np.cos(psi), np.sin(psi), tau])


@dataclass
class PendulumState:
    """States on the integration grid ``t0 + j h``: rope direction ``u`` (A to L), its rate,
    the bird heading ``theta`` (forward axis from East toward North) and its rate."""

    t: np.ndarray
    u: np.ndarray  # (n+1, 3)
    u_dot: np.ndarray  # (n+1, 3)
    theta: np.ndarray  # (n+1,)
    theta_dot: np.ndarray  # (n+1,)


def equilibrium_direction(bird: BirdSpec, wind: np.ndarray, v_A: np.ndarray) -> np.ndarray:
    """Rope direction ``u`` at rest relative to the attach point: gravity plus steady drag."""
    k = 0.5 * bird.air_density * bird.cross_drag_area / bird.mass  # at rest the bird is not yet aligned
    v_r = np.asarray(v_A, float) - np.asarray(wind, float)
    f = np.array([0.0, 0.0, GRAVITY_Z]) - k * np.linalg.norm(v_r) * v_r
    return f / np.linalg.norm(f)


STEPS_PER_BLOCK = 20000  # integration steps whose forcing rows exist at once (~16 MB of Python floats)


def integrate_pendulum(
    forcing: PendulumForcing | SampledForcing,
    length: float,
    bird: BirdSpec,
    u0: np.ndarray,
    theta0: float,
    progress: Callable[[float], None] | None = None,
) -> PendulumState:
    """RK4 integration of the slung bird (module docstring) over the forcing's grid.

    The inner loop is plain Python floats on purpose: for a 8-dimensional state that is several
    times faster than numpy's per-call overhead. The forcing is turned into Python rows one block
    of steps at a time and the states go straight into one array, so memory is that array plus a
    block. ``progress(fraction)`` is called now and then."""
    n = forcing.steps
    if n < 1 or length <= 0:
        raise SimulationError("pendulum: empty time grid or non-positive rope length")
    h = forcing.h
    l = float(length)
    inv_l = 1.0 / l
    k_axial = 0.5 * bird.air_density * bird.drag_area / bird.mass
    k_cross = 0.5 * bird.air_density * bird.cross_drag_area / bird.mass
    k_w, k_r = bird.weathervane_gain, bird.rope_torsion
    c0, ca = bird.yaw_damping, bird.yaw_aero_damping
    sqrt, sin, cos = math.sqrt, math.sin, math.cos

    def rhs(f, ux, uy, uz, wx, wy, wz, th, thd):
        """Accelerations (u'', theta'') at one stage; the velocities are state components."""
        bx, by, bz, aax, aay, aaz, cpsi, spsi, tau = f
        rx = bx + l * wx  # air-relative bird velocity
        ry = by + l * wy
        rz = bz + l * wz
        sp = sqrt(rx * rx + ry * ry + rz * rz)
        st, ct = sin(th), cos(th)
        # long axis y_L: the heading direction projected onto the plane normal to z_L = -u
        hz = -(ct * ux + st * uy)  # h . z_L
        yx, yy, yz = ct + hz * ux, st + hz * uy, hz * uz
        yn = 1.0 / sqrt(yx * yx + yy * yy + yz * yz)
        kc = k_cross * sp
        kd = (k_axial * sp - kc) * (rx * yx + ry * yy + rz * yz) * yn * yn
        fx = -kd * yx - kc * rx - aax
        fy = -kd * yy - kc * ry - aay
        fz = GRAVITY_Z - kd * yz - kc * rz - aaz
        fu = fx * ux + fy * uy + fz * uz
        w2 = wx * wx + wy * wy + wz * wz
        sh = sqrt(rx * rx + ry * ry)
        return (
            (fx - fu * ux) * inv_l - w2 * ux,
            (fy - fu * uy) * inv_l - w2 * uy,
            (fz - fu * uz) * inv_l - w2 * uz,
            -k_w * sh * (st * rx - ct * ry) - k_r * (st * cpsi - ct * spsi) - (c0 + ca * sh) * thd + tau,
        )

    u0 = np.asarray(u0, float) / np.linalg.norm(u0)
    ux, uy, uz = u0
    wx = wy = wz = 0.0
    th, thd = float(theta0), 0.0
    states = np.empty((n + 1, 8))
    report_every = max(n // 50, 1)
    hh = 0.5 * h
    h6 = h / 6.0
    for first in range(0, n + 1, STEPS_PER_BLOCK):
        last = min(first + STEPS_PER_BLOCK, n + 1)  # states first..last-1, steps first..min(last, n)-1
        # One list per half step (a single index and unpack per RHS call), this block's only.
        F = forcing.block(2 * first, 2 * min(last, n) + 1).tolist()
        out = []
        for j in range(first, last):
            out.append((ux, uy, uz, wx, wy, wz, th, thd))
            if j == n:
                break
            i = 2 * (j - first)
            f0, f1, f2 = F[i], F[i + 1], F[i + 2]
            a1x, a1y, a1z, t1 = rhs(f0, ux, uy, uz, wx, wy, wz, th, thd)
            w2x, w2y, w2z, d2 = wx + hh * a1x, wy + hh * a1y, wz + hh * a1z, thd + hh * t1
            a2x, a2y, a2z, t2 = rhs(f1, ux + hh * wx, uy + hh * wy, uz + hh * wz, w2x, w2y, w2z, th + hh * thd, d2)
            w3x, w3y, w3z, d3 = wx + hh * a2x, wy + hh * a2y, wz + hh * a2z, thd + hh * t2
            a3x, a3y, a3z, t3 = rhs(f1, ux + hh * w2x, uy + hh * w2y, uz + hh * w2z, w3x, w3y, w3z, th + hh * d2, d3)
            w4x, w4y, w4z, d4 = wx + h * a3x, wy + h * a3y, wz + h * a3z, thd + h * t3
            a4x, a4y, a4z, t4 = rhs(f2, ux + h * w3x, uy + h * w3y, uz + h * w3z, w4x, w4y, w4z, th + h * d3, d4)
            ux += h6 * (wx + 2.0 * (w2x + w3x) + w4x)
            uy += h6 * (wy + 2.0 * (w2y + w3y) + w4y)
            uz += h6 * (wz + 2.0 * (w2z + w3z) + w4z)
            th += h6 * (thd + 2.0 * (d2 + d3) + d4)
            wx += h6 * (a1x + 2.0 * (a2x + a3x) + a4x)
            wy += h6 * (a1y + 2.0 * (a2y + a3y) + a4y)
            wz += h6 * (a1z + 2.0 * (a2z + a3z) + a4z)
            thd += h6 * (t1 + 2.0 * (t2 + t3) + t4)
            # Back onto the constraint manifold: |u| = 1, u . u' = 0 (keeps |p_L - p_A| = l exactly).
            norm = sqrt(ux * ux + uy * uy + uz * uz)
            ux, uy, uz = ux / norm, uy / norm, uz / norm
            radial = wx * ux + wy * uy + wz * uz
            wx, wy, wz = wx - radial * ux, wy - radial * uy, wz - radial * uz
            if not (abs(wx) + abs(wy) + abs(wz) < 1e3):
                raise SimulationError(f"pendulum integration diverged at t = {forcing.t0 + j * h:.3f} s")
            if progress is not None and j % report_every == 0:
                progress(j / n)
        states[first:last] = out
    t = forcing.t0 + h * np.arange(n + 1)
    return PendulumState(t, states[:, 0:3], states[:, 3:6], states[:, 6], states[:, 7])  # views: no copy of a 1 kHz series


def bird_rotation(u: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """(N, 3, 3) bird attitude ``R_GL`` from rope direction ``u`` (A to L) and heading ``theta``:
    ``z_L = -u``, forward axis ``y_L`` in the vertical plane of heading ``theta``."""
    z = -np.atleast_2d(u)
    h = np.column_stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)])
    x = np.cross(h, z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def bird_angular_velocity(u: np.ndarray, u_dot: np.ndarray, theta: np.ndarray, theta_dot: np.ndarray) -> np.ndarray:
    """(N, 3) body angular rate of :func:`bird_rotation` in L (rad/s), by differentiating the frame
    construction analytically: ``omega^ = R^T dR/dt``."""
    z = -np.atleast_2d(u)
    zd = -np.atleast_2d(u_dot)
    theta = np.asarray(theta, float)
    theta_dot = np.asarray(theta_dot, float)
    h = np.column_stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)])
    hd = theta_dot[:, None] * np.column_stack([-np.sin(theta), np.cos(theta), np.zeros_like(theta)])
    n = np.cross(h, z)
    nd = np.cross(hd, z) + np.cross(h, zd)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    x = n / norm
    xd = (nd - x * np.sum(x * nd, axis=1, keepdims=True)) / norm
    y = np.cross(z, x)
    # (R^T R')_{ij} = col_i . col_j'; omega_x = z . y' = -y . z', omega_y = x . z', omega_z = y . x'.
    return np.column_stack([-np.sum(y * zd, axis=1), np.sum(x * zd, axis=1), np.sum(y * xd, axis=1)])


def swing_angle(u: np.ndarray) -> np.ndarray:
    """(N,) angle of the rope from the vertical (rad)."""
    return np.arccos(np.clip(-np.atleast_2d(u)[:, 2], -1.0, 1.0))
