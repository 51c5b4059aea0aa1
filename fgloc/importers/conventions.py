"""Angle, axis and unit conventions of raw logs, converted to the flight format's (pure functions).

The flight format wants ``R_GX`` with G = ENU and X a body frame with x right, y forward, z up
(RFU), Hamilton quaternions scalar first, SI units. Logs come in NED with FRD bodies (INS exports,
PX4), ENU with FLU bodies (ROS REP-103), Euler angles in any sequence, scalar-last quaternions,
degrees, g and millimetres. Everything here is a pure function of arrays; the importer applies them.
"""

from __future__ import annotations

from enum import Enum

import numpy as np
from scipy.spatial.transform import Rotation

from fgloc.base.geometry.so3 import wxyz_to_xyzw, xyzw_to_wxyz

STANDARD_GRAVITY = 9.80665  # m/s^2, the "g" of accelerometer logs


class WorldFrame(str, Enum):
    """The local-level frame a log's attitudes and local positions are in."""

    ENU = "enu"
    NED = "ned"


class BodyFrame(str, Enum):
    """The body axes of a log's attitudes and IMU vectors."""

    RFU = "rfu"  # x right, y forward, z up (fgloc's B and L)
    FLU = "flu"  # x forward, y left, z up (ROS REP-103)
    FRD = "frd"  # x forward, y right, z down (aerospace, PX4, most INS)


class QuaternionOrder(str, Enum):
    """Where a log puts the scalar part of its (Hamilton) quaternions."""

    WXYZ = "wxyz"
    XYZW = "xyzw"


class Quantity(str, Enum):
    """What a column measures: decides which units fit it."""

    ANGLE = "angle"
    RATE = "angular rate"
    ACCELERATION = "acceleration"
    LENGTH = "length"
    TIME = "time"


# Scale to SI of each unit a spec may name, per quantity.
UNITS: dict[Quantity, dict[str, float]] = {
    Quantity.ANGLE: {"rad": 1.0, "deg": np.pi / 180.0, "degE7": 1e-7 * np.pi / 180.0},  # degE7: PX4's and MAVLink's int32 lat/lon
    Quantity.RATE: {"rad/s": 1.0, "deg/s": np.pi / 180.0},
    Quantity.ACCELERATION: {"m/s^2": 1.0, "g": STANDARD_GRAVITY, "mg": 1e-3 * STANDARD_GRAVITY},
    Quantity.LENGTH: {"m": 1.0, "cm": 0.01, "mm": 0.001},
    Quantity.TIME: {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9},
}

# R_ENU_world: world coordinates to ENU coordinates.
_WORLD_TO_ENU = {WorldFrame.ENU: np.eye(3), WorldFrame.NED: np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])}
# R_body_RFU: RFU coordinates to the log's body coordinates (v_body = R v_rfu).
_RFU_TO_BODY = {
    BodyFrame.RFU: np.eye(3),
    BodyFrame.FLU: np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    BodyFrame.FRD: np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
}


def world_to_enu(world: WorldFrame) -> np.ndarray:
    """``R_ENU,world`` (3, 3)."""
    return _WORLD_TO_ENU[WorldFrame(world)].copy()


def rfu_to_body(body: BodyFrame) -> np.ndarray:
    """``R_body,RFU`` (3, 3): a vector in RFU coordinates to the log's body coordinates."""
    return _RFU_TO_BODY[BodyFrame(body)].copy()


def euler_to_matrices(angles: np.ndarray, sequence: str) -> np.ndarray:
    """(N, 3) angles (rad), the i-th about the i-th axis of ``sequence`` (scipy's convention:
    upper case intrinsic, e.g. ``ZYX`` = yaw, pitch, roll; lower case extrinsic), to (N, 3, 3)
    rotations ``R_world,body``."""
    return Rotation.from_euler(sequence, angles).as_matrix()


def matrices_to_euler(R: np.ndarray, sequence: str) -> np.ndarray:
    """Inverse of :func:`euler_to_matrices` (for writing logs in tests and exports)."""
    return Rotation.from_matrix(R).as_euler(sequence)


def quaternions_to_matrices(q: np.ndarray, order: QuaternionOrder) -> np.ndarray:
    """(N, 4) Hamilton quaternions in ``order`` to (N, 3, 3) rotations (normalized first)."""
    xyzw = q if QuaternionOrder(order) is QuaternionOrder.XYZW else wxyz_to_xyzw(q)
    return Rotation.from_quat(xyzw).as_matrix()


def matrices_to_wxyz(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations to (N, 4) quaternions, fgloc's order (w, x, y, z)."""
    return xyzw_to_wxyz(Rotation.from_matrix(R).as_quat())


def attitude_to_flight(R_world_body: np.ndarray, world: WorldFrame, body: BodyFrame) -> np.ndarray:
    """(N, 3, 3) log attitudes ``R_world,body`` to the flight format's ``R_G,X`` (ENU, RFU)."""
    return world_to_enu(world) @ R_world_body @ rfu_to_body(body)


def attitude_from_flight(R_GX: np.ndarray, world: WorldFrame, body: BodyFrame) -> np.ndarray:
    """Inverse of :func:`attitude_to_flight`."""
    return world_to_enu(world).T @ R_GX @ rfu_to_body(body).T


def vectors_to_flight(vectors: np.ndarray, body: BodyFrame) -> np.ndarray:
    """(N, 3) body-frame vectors (rates, specific forces) to RFU coordinates."""
    return vectors @ rfu_to_body(body)  # v_rfu = R^T v_body, row-wise


def local_to_enu(positions: np.ndarray, world: WorldFrame) -> np.ndarray:
    """(N, 3) local-level positions in ``world`` axes to ENU."""
    return positions @ world_to_enu(world).T
