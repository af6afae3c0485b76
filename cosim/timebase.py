"""The one place where simulated time ``t_s`` becomes UTC, UNIX and GPS time.

The scenario's ``epoch_utc`` (timezone-aware UTC) is ``t_s = 0``. GPS time runs ahead of UTC by
the leap seconds accumulated since 1980-01-06 (18 s since 2017-01-01; IERS Bulletin C).
"""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np
from numpy.typing import ArrayLike, NDArray

GPS_EPOCH_UTC = datetime(1980, 1, 6, tzinfo=UTC)
SECONDS_PER_WEEK = 604800.0

# (first UTC day the offset applies, GPS − UTC in seconds), IERS Bulletin C
_LEAP_SECONDS = [
    (datetime(1981, 7, 1, tzinfo=UTC), 1),
    (datetime(1982, 7, 1, tzinfo=UTC), 2),
    (datetime(1983, 7, 1, tzinfo=UTC), 3),
    (datetime(1985, 7, 1, tzinfo=UTC), 4),
    (datetime(1988, 1, 1, tzinfo=UTC), 5),
    (datetime(1990, 1, 1, tzinfo=UTC), 6),
    (datetime(1991, 1, 1, tzinfo=UTC), 7),
    (datetime(1992, 7, 1, tzinfo=UTC), 8),
    (datetime(1993, 7, 1, tzinfo=UTC), 9),
    (datetime(1994, 7, 1, tzinfo=UTC), 10),
    (datetime(1996, 1, 1, tzinfo=UTC), 11),
    (datetime(1997, 7, 1, tzinfo=UTC), 12),
    (datetime(1999, 1, 1, tzinfo=UTC), 13),
    (datetime(2006, 1, 1, tzinfo=UTC), 14),
    (datetime(2009, 1, 1, tzinfo=UTC), 15),
    (datetime(2012, 7, 1, tzinfo=UTC), 16),
    (datetime(2015, 7, 1, tzinfo=UTC), 17),
    (datetime(2017, 1, 1, tzinfo=UTC), 18),
]


def gps_minus_utc_s(epoch_utc: datetime) -> int:
    """Leap seconds GPS − UTC in force at ``epoch_utc``."""
    offset = 0
    for start, leap in _LEAP_SECONDS:
        if epoch_utc >= start:
            offset = leap
    return offset


def gps_seconds(epoch_utc: datetime, t_s: ArrayLike) -> NDArray[np.float64]:
    """Continuous GPS seconds since the GPS epoch at simulated times ``t_s``.

    The leap-second count of the scenario epoch is held for the whole scenario.
    """
    base = (epoch_utc - GPS_EPOCH_UTC).total_seconds() + gps_minus_utc_s(epoch_utc)
    return base + np.asarray(t_s, dtype=np.float64)


def gps_time(epoch_utc: datetime, t_s: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """GPS ``(week, tow_s)`` at simulated times ``t_s`` (full week number, no rollover)."""
    s = gps_seconds(epoch_utc, t_s)
    week = np.floor(s / SECONDS_PER_WEEK).astype(np.int64)
    return week, s - week * SECONDS_PER_WEEK


def unix_time_s(epoch_utc: datetime, t_s: ArrayLike) -> NDArray[np.float64]:
    """UNIX time (UTC seconds since 1970-01-01) at simulated times ``t_s``."""
    return epoch_utc.timestamp() + np.asarray(t_s, dtype=np.float64)
