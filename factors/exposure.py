"""When and from where a marker was seen: the exposure geometry shared by the vision factors.

A marker in a frame is exposed ``delay`` s after its keyframe (rolling shutter row) plus the
unknown residual camera time offset ``tau`` (a state, s: true exposure = stamp + tau). At the
exposure the camera pose is ``R_CG + tau W`` and ``p_C + tau p_C_rate`` (first order around the
stamp's pose from the UAV's solution, ``W = dR_CG/dt``), and the bird is carried from its keyframe:
``p_L + (delay + tau) v`` and ``R_GL dR exp(tau omega)`` (``dR`` the gyro's rotation over ``delay``,
``omega`` the bird's body rate: over a time offset of a few ms a bird yawing at 0.4 rad/s turns its
markers, 0.28 m off its centre, by about a millimetre, in opposite directions).

The UAV's reported position carries a slowly varying error ``e`` (a state, G, m): the true camera
centre is ``p_C - e``. With ``M = R_CG + tau W`` and
``D = dR exp(tau omega)`` and ``q = p_L + (delay + tau) v + R_GL D t_LF - (p_C - e) - tau p_C_rate`` the
marker centre in C is ``c = M q + dt`` and the ring normal ``n = M R_GL D e_z``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fgloc.base.geometry.so3 import exp, hat

E_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Exposure:
    """Data of one marker exposure (see the module docstring). Rates default to zero (no camera
    motion model: tau then only moves the bird); ``omega`` (bird body rate, rad/s, L) to zero."""

    R_CG: np.ndarray
    p_C: np.ndarray
    delay: float = 0.0
    dR: np.ndarray | None = None
    R_CG_rate: np.ndarray | None = None
    p_C_rate: np.ndarray | None = None
    omega: np.ndarray | None = None

    def normalized(self) -> "Exposure":
        """A copy with every optional field filled and arrays owned (safe to close over)."""
        return Exposure(
            np.array(self.R_CG, dtype=float),
            np.array(self.p_C, dtype=float),
            float(self.delay),
            np.eye(3) if self.dR is None else np.array(self.dR, dtype=float),
            np.zeros((3, 3)) if self.R_CG_rate is None else np.array(self.R_CG_rate, dtype=float),
            np.zeros(3) if self.p_C_rate is None else np.array(self.p_C_rate, dtype=float),
            np.zeros(3) if self.omega is None else np.array(self.omega, dtype=float),
        )


@dataclass
class MarkerView:
    """Centre ``c`` and normal ``n`` of a marker in C with their Jacobians (3x6 pose, 3x3 velocity,
    3x3 marker centre, 3x3 offset, 3x1 time offset, 3x3 UAV position error; the normal depends on
    pose and tau only)."""

    c: np.ndarray
    n: np.ndarray
    c_pose: np.ndarray
    c_velocity: np.ndarray
    c_marker: np.ndarray
    c_offset: np.ndarray
    c_tau: np.ndarray
    c_gnss: np.ndarray
    n_pose: np.ndarray
    n_tau: np.ndarray


def marker_view(
    exposure: Exposure,
    R_GL: np.ndarray,
    p_L: np.ndarray,
    v: np.ndarray,
    t_LF: np.ndarray,
    dt: np.ndarray,
    tau: float,
    gnss_error: np.ndarray,
) -> MarkerView:
    """The marker's centre and normal in C at the exposure, with Jacobians. With the pose
    increment ``R_GL <- R_GL exp(omega)``, ``p_L <- p_L + R_GL nu``."""
    e = exposure
    s = e.delay + tau
    M = e.R_CG + tau * e.R_CG_rate
    omega = np.zeros(3) if e.omega is None else e.omega
    D = e.dR if e.omega is None else e.dR @ exp(tau * omega)
    rotated_marker = D @ t_LF
    q = p_L + s * v + R_GL @ rotated_marker - e.p_C + gnss_error - tau * e.p_C_rate
    c = M @ q + dt
    normal_L = D @ E_Z
    n = M @ (R_GL @ normal_L)
    MR = M @ R_GL
    c_pose = np.hstack([-MR @ hat(rotated_marker), MR])
    n_pose = np.hstack([-MR @ hat(normal_L), np.zeros((3, 3))])
    # d/dtau exp(tau omega) = exp(tau omega) omega^, so the marker's rate is R D (omega x t_LF).
    c_tau = (e.R_CG_rate @ q + M @ (v - e.p_C_rate) + MR @ D @ np.cross(omega, t_LF)).reshape(3, 1)
    n_tau = (e.R_CG_rate @ (R_GL @ normal_L) + MR @ D @ np.cross(omega, E_Z)).reshape(3, 1)
    return MarkerView(c, n, c_pose, s * M, MR @ D, np.eye(3), c_tau, M, n_pose, n_tau)
