"""GPS ↔ UTC time tags in integer nanoseconds.

``t_gps_ns``: ns since the GPS epoch 1980-01-06T00:00:00 on the GPS time scale (no leap
seconds). ``t_unix_ns``: ns since 1970-01-01T00:00:00 UTC, POSIX-style (leap seconds not
counted). GPS − UTC = ``leap_s`` whole seconds: 18 s since 2017-01-01 (the default); pass
the value valid for the recording's date (it is a parameter, never looked up).
"""

from __future__ import annotations

import datetime as _dt

import numpy as np

from nav.constants import NS_PER_S
from nav.exceptions import HilnavError

__all__ = [
    "DEFAULT_LEAP_S",
    "GPS_EPOCH_UNIX_S",
    "gps_from_datetime",
    "gps_to_utc_ns",
    "gps_week_tow",
    "utc_fields",
    "utc_to_gps_ns",
]

DEFAULT_LEAP_S = 18
GPS_EPOCH_UNIX_S = 315_964_800  #: 1980-01-06T00:00:00Z as POSIX seconds
WEEK_NS = 7 * 86_400 * NS_PER_S


def _leap(leap_s: int) -> int:
    if int(leap_s) != leap_s or not 0 <= leap_s <= 100:
        raise HilnavError(f"leap_s: {leap_s!r} must be a whole number of seconds in [0, 100]")
    return int(leap_s)


def gps_to_utc_ns(t_gps_ns: np.ndarray | int, leap_s: int = DEFAULT_LEAP_S) -> np.ndarray:
    """GPS-epoch ns → POSIX UTC ns (int64)."""
    return np.asarray(t_gps_ns, np.int64) + (GPS_EPOCH_UNIX_S - _leap(leap_s)) * NS_PER_S


def utc_to_gps_ns(t_unix_ns: np.ndarray | int, leap_s: int = DEFAULT_LEAP_S) -> np.ndarray:
    """POSIX UTC ns → GPS-epoch ns (int64)."""
    return np.asarray(t_unix_ns, np.int64) - (GPS_EPOCH_UNIX_S - _leap(leap_s)) * NS_PER_S


def gps_from_datetime(t: _dt.datetime, leap_s: int = DEFAULT_LEAP_S) -> int:
    """A UTC ``datetime`` (aware, or naive meaning UTC) → GPS-epoch ns, exact to the µs."""
    if t.tzinfo is None:
        t = t.replace(tzinfo=_dt.UTC)
    d = t - _dt.datetime(1970, 1, 1, tzinfo=_dt.UTC)
    unix_ns = (d.days * 86_400 + d.seconds) * NS_PER_S + d.microseconds * 1000
    return int(utc_to_gps_ns(unix_ns, leap_s))


def gps_week_tow(t_gps_ns: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
    """GPS-epoch ns → (week number, time of week in ns), both int64."""
    t = np.asarray(t_gps_ns, np.int64)
    return t // WEEK_NS, t % WEEK_NS


def utc_fields(t_unix_ns: np.ndarray | int) -> dict[str, np.ndarray]:
    """Vectorised civil date/time of POSIX ns: year, month, day, hour, minute, second, nanosecond (int64).

    Proleptic Gregorian calendar (days-from-civil inverse, H. Hinnant's algorithm).
    """
    t = np.asarray(t_unix_ns, np.int64)
    days = t // (86_400 * NS_PER_S)
    tod = t - days * 86_400 * NS_PER_S
    z = days + 719_468
    era = z // 146_097
    doe = z - era * 146_097
    yoe = (doe - doe // 1460 + doe // 36_524 - doe // 146_096) // 365
    y = yoe + era * 400
    doy = doe - (365 * yoe + yoe // 4 - yoe // 100)
    mp = (5 * doy + 2) // 153
    d = doy - (153 * mp + 2) // 5 + 1
    m = np.where(mp < 10, mp + 3, mp - 9)
    y = y + (m <= 2)
    sec = tod // NS_PER_S
    return {
        "year": y,
        "month": m,
        "day": d,
        "hour": sec // 3600,
        "minute": (sec // 60) % 60,
        "second": sec % 60,
        "nanosecond": tod % NS_PER_S,
    }
