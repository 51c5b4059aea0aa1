"""The importers' pure conversions: Euler sequences and quaternion orders, NED/FRD and ENU/FLU to
fgloc's ENU/RFU, GPS/UTC/Unix time bases (properties and known values)."""

from __future__ import annotations

import os

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fgloc.importers import conventions as cv
from fgloc.importers.timebase import gps_from_unix, gps_from_week, unix_from_gps, unix_from_iso

SETTINGS = settings(max_examples=int(os.environ.get("FGLOC_HYPOTHESIS_EXAMPLES", 100)), deadline=None)
angles = st.tuples(st.floats(-np.pi, np.pi), st.floats(-1.5, 1.5), st.floats(-np.pi, np.pi)).map(np.array)


@SETTINGS
@given(angles, st.sampled_from(list(cv.WorldFrame)), st.sampled_from(list(cv.BodyFrame)), st.sampled_from(["ZYX", "XYZ", "zyx", "ZXY"]))
def test_conversions_invert(euler, world, body, sequence):
    R = cv.euler_to_matrices(euler[None], sequence)
    np.testing.assert_allclose(cv.euler_to_matrices(cv.matrices_to_euler(R, sequence), sequence), R, atol=1e-12)
    R_GX = cv.attitude_to_flight(R, world, body)
    np.testing.assert_allclose(cv.attitude_from_flight(R_GX, world, body), R, atol=1e-12)
    assert abs(np.linalg.det(R_GX[0]) - 1.0) < 1e-12
    q = cv.matrices_to_wxyz(R)
    np.testing.assert_allclose(cv.quaternions_to_matrices(q, cv.QuaternionOrder.WXYZ), R, atol=1e-12)
    np.testing.assert_allclose(cv.quaternions_to_matrices(np.roll(q, -1, axis=1), cv.QuaternionOrder.XYZW), R, atol=1e-12)


@SETTINGS
@given(st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5)).map(np.array), st.sampled_from(list(cv.BodyFrame)), angles)
def test_body_vectors_turn_with_the_attitude(vector, body, euler):
    # A vector in the log's body axes, rotated into the world, is the same vector whichever way converted.
    R = cv.euler_to_matrices(euler[None], "ZYX")[0]
    in_enu = cv.world_to_enu(cv.WorldFrame.NED) @ R @ vector
    R_GX = cv.attitude_to_flight(R[None], cv.WorldFrame.NED, body)[0]
    np.testing.assert_allclose(R_GX @ cv.vectors_to_flight(vector[None], body)[0], in_enu, atol=1e-12)


def test_known_attitudes():
    # Level, nose north (NED/FRD): fgloc's body (x right, y forward, z up) is aligned with ENU.
    level_north = cv.euler_to_matrices(np.zeros((1, 3)), "ZYX")
    np.testing.assert_allclose(cv.attitude_to_flight(level_north, cv.WorldFrame.NED, cv.BodyFrame.FRD)[0], np.eye(3), atol=1e-15)
    # Nose east (yaw 90 deg in NED): the body's forward axis points east.
    east = cv.attitude_to_flight(cv.euler_to_matrices(np.array([[np.pi / 2, 0, 0]]), "ZYX"), cv.WorldFrame.NED, cv.BodyFrame.FRD)[0]
    np.testing.assert_allclose(east[:, 1], [1, 0, 0], atol=1e-15)
    # ROS: identity in ENU/FLU faces east; 10 deg roll right (FRD) lowers the right wing.
    np.testing.assert_allclose(cv.attitude_to_flight(np.eye(3)[None], cv.WorldFrame.ENU, cv.BodyFrame.FLU)[0][:, 1], [1, 0, 0], atol=1e-15)
    roll = cv.attitude_to_flight(cv.euler_to_matrices(np.array([[0, 0, np.radians(10)]]), "ZYX"), cv.WorldFrame.NED, cv.BodyFrame.FRD)[0]
    assert roll[2, 0] < -0.17
    # A yaw rate to the right (FRD +z, down) is a negative rate about fgloc's up axis.
    np.testing.assert_allclose(cv.vectors_to_flight(np.array([[0.0, 0.0, 1.0]]), cv.BodyFrame.FRD), [[0.0, 0.0, -1.0]])
    np.testing.assert_allclose(cv.local_to_enu(np.array([[1.0, 2.0, 3.0]]), cv.WorldFrame.NED), [[2.0, 1.0, -3.0]])


def test_time_bases():
    # GPS week 1930 began at 2017-01-01 00:00:00 GPS, 18 leap seconds after UTC midnight.
    assert gps_from_unix(1483228800.0, 18) == gps_from_week(1930, 18.0)
    assert unix_from_iso(np.array(["2017-01-01T00:00:00Z", "2017-01-01T01:00:00.250+01:00"])).tolist() == [1483228800.0, 1483228800.25]
    np.testing.assert_allclose(unix_from_gps(gps_from_unix(np.array([1.7e9, 1.7e9 + 0.123456]), 18), 18), [1.7e9, 1.7e9 + 0.123456], atol=1e-6)
