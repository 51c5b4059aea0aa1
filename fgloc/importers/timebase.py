"""Time bases of raw logs, converted to GPS time (s since 1980-01-06 00:00:00 GPS; pure functions).

Every source of an import is put on the GPS time scale, then the flight's zero (``time_zero``) is
subtracted: GNSS/INS exports give GPS week and seconds of week, ROS bags UTC Unix stamps, loggers
milliseconds since boot with a known boot time, videos presentation timestamps. UTC differs from
GPS time by the leap seconds announced since 1980 (18 s since 2017-01-01); the spec states them.
"""

from __future__ import annotations

from enum import Enum

import numpy as np
import pandas as pd

SECONDS_PER_WEEK = 604800.0
GPS_EPOCH_UNIX = 315964800.0  # the GPS epoch 1980-01-06T00:00:00Z in Unix seconds
CURRENT_LEAP_SECONDS = 18  # GPS - UTC since 2017-01-01


class TimeBase(str, Enum):
    """What a time column counts."""

    GPS = "gps"  # seconds since the GPS epoch
    GPS_WEEK_SECONDS = "gps_week_seconds"  # seconds of a GPS week (week from a column or the spec)
    UNIX = "unix"  # UTC seconds since 1970 (ROS stamps, most loggers with a clock)
    UTC = "utc"  # ISO 8601 UTC date-time strings
    BOOT = "boot"  # since the logger booted: ``offset`` is the boot's GPS time
    RELATIVE = "relative"  # already flight seconds (after time_zero), plus ``offset``


def gps_from_week(week: np.ndarray | float, seconds_of_week: np.ndarray) -> np.ndarray:
    """GPS seconds of (week, seconds of week)."""
    return np.asarray(week, float) * SECONDS_PER_WEEK + np.asarray(seconds_of_week, float)


def gps_from_unix(unix: np.ndarray, leap_seconds: float) -> np.ndarray:
    """GPS seconds of UTC Unix seconds."""
    return np.asarray(unix, float) - GPS_EPOCH_UNIX + leap_seconds


def unix_from_gps(gps: np.ndarray, leap_seconds: float) -> np.ndarray:
    """Inverse of :func:`gps_from_unix`."""
    return np.asarray(gps, float) + GPS_EPOCH_UNIX - leap_seconds


def unix_from_iso(strings: np.ndarray) -> np.ndarray:
    """UTC Unix seconds of ISO 8601 strings (a zone suffix is honoured, none means UTC); raises
    ValueError on a string that is no date-time."""
    stamps = pd.to_datetime(pd.Series(strings, dtype=str), utc=True, format="ISO8601")
    return (stamps - pd.Timestamp("1970-01-01", tz="UTC")).dt.total_seconds().to_numpy(float)
