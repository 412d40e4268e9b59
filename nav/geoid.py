"""Geoid undulation N (EGM96 above the WGS-84 ellipsoid): heights above the ellipsoid inside,
heights above mean sea level on the wire, h_MSL = h_ellipsoid − N.

The grid is NGA's EGM96 geoid on the 15′ × 15′ global grid (the grid NGA publishes with its
interpolation program, WW15MGH), as PROJ distributes it (``egm96_15.gtx`` of Debian's
``proj-data`` 9.1.1, SHA-256 c02a6eb7…26a0; EGM96 is a U.S. Government work, NIMA/NGA and
NASA GSFC, 1996, public domain). It is shipped here as ``nav/data/egm96-15.npz``: 721 rows from
90° S to 90° N by 1440 columns from 180° W, every 0.25°, the undulation rounded to whole
centimetres (≤ 5 mm) and stored per row as its first value followed by the differences along
longitude (``dn_cm``, int16; a cumulative sum restores it exactly): 0.95 MB instead of 4.2 MB.

Interpolation: bicubic convolution (Keys, a = −½) over the 4 × 4 surrounding nodes, longitude
wrapping at ±180°, latitude clamped to the poles' rows. Against NGA's own check points (the
output its interpolation program prints for the six test points it ships, OUTINTPT.DAT) it agrees
within 1.2 cm; bilinear interpolation on the same grid is off by up to 5.6 cm there, and on a
30′ (1°) subsample of it by up to 2.9 m (12 m) over the globe. A receiver prints N to 0.1 m (GGA)
or 1 mm (UBX NAV-PVT ``height − hMSL``).

The sphere (``nav.earth.SPHERE``) has no geoid: scenes on it report N = 0 (:func:`undulation_for`).
"""

from __future__ import annotations

import functools
from importlib import resources

import numpy as np

from nav.exceptions import HilnavError

__all__ = ["GEOID_MODELS", "ellipsoid_height_m", "msl_height_m", "undulation_for", "undulation_m"]

#: the geoid models an Earth model can carry: "egm96" (WGS-84), "none" (N = 0: the sphere)
GEOID_MODELS = ("egm96", "none")

_STEP_DEG = 0.25
_ROWS, _COLS = 721, 1440


@functools.cache
def _grid() -> np.ndarray:
    """The EGM96 15′ grid in metres, shape (721, 1440): row i at latitude −90° + i/4, column j at
    longitude −180° + j/4 (loaded once)."""
    with resources.files("nav").joinpath("data/egm96-15.npz").open("rb") as f, np.load(f) as z:
        dn = z["dn_cm"]
        if dn.shape != (_ROWS, _COLS) or float(z["step_deg"]) != _STEP_DEG:
            raise HilnavError(f"nav/data/egm96-15.npz: expected a {_ROWS}x{_COLS} grid every "
                              f"{_STEP_DEG} deg, found {dn.shape} every {float(z['step_deg'])} deg")
        return np.cumsum(dn, axis=1, dtype=np.int32) * 0.01


def _keys(t: np.ndarray) -> np.ndarray:
    """Keys' cubic-convolution kernel (a = −½) at offsets t (nodes at 0, ±1, ±2)."""
    t = np.abs(t)
    t2, t3 = t * t, t * t * t
    near = 1.5 * t3 - 2.5 * t2 + 1.0
    far = -0.5 * t3 + 2.5 * t2 - 4.0 * t + 2.0
    return np.where(t < 1.0, near, np.where(t < 2.0, far, 0.0))


def undulation_m(lat_rad: np.ndarray | float, lon_rad: np.ndarray | float) -> np.ndarray:
    """EGM96 geoid height N above the WGS-84 ellipsoid, m, at geodetic latitude/longitude (rad;
    any longitude, it wraps); broadcasts its arguments. HilnavError for a latitude outside ±90°
    or a non-finite input."""
    lat = np.asarray(lat_rad, dtype=float)
    lon = np.asarray(lon_rad, dtype=float)
    lat, lon = np.broadcast_arrays(lat, lon)
    if not (np.all(np.isfinite(lat)) and np.all(np.isfinite(lon))):
        raise HilnavError("geoid: latitude/longitude must be finite")
    if np.any(np.abs(lat) > 0.5 * np.pi * (1.0 + 1e-12)):
        raise HilnavError(f"geoid: latitude {np.degrees(np.abs(lat).max()):.6f} deg is beyond ±90 deg")
    g = _grid()
    y = (np.degrees(lat) + 90.0) / _STEP_DEG
    x = np.mod(np.degrees(lon) + 180.0, 360.0) / _STEP_DEG
    i = np.minimum(np.floor(y).astype(np.int64), _ROWS - 1)
    j = np.floor(x).astype(np.int64) % _COLS
    fy, fx = y - i, x - np.floor(x)
    out = np.zeros(lat.shape)
    for di in (-1, 0, 1, 2):
        rows = np.clip(i + di, 0, _ROWS - 1)
        wy = _keys(fy - di)
        for dj in (-1, 0, 1, 2):
            out += g[rows, (j + dj) % _COLS] * (wy * _keys(fx - dj))
    return out


def undulation_for(geoid: str, lat_rad: np.ndarray | float, lon_rad: np.ndarray | float) -> np.ndarray:
    """N in m of the named geoid model (``GEOID_MODELS``): "egm96", or "none" (zeros: the sphere)."""
    if geoid == "egm96":
        return undulation_m(lat_rad, lon_rad)
    if geoid == "none":
        return np.zeros(np.broadcast(np.asarray(lat_rad), np.asarray(lon_rad)).shape)
    raise HilnavError(f"geoid model {geoid!r} unknown; allowed: {', '.join(GEOID_MODELS)}")


def msl_height_m(h_ellipsoid_m: np.ndarray | float, lat_rad: np.ndarray | float,
                 lon_rad: np.ndarray | float) -> np.ndarray:
    """Height above mean sea level (the EGM96 geoid) from the height above the ellipsoid, m."""
    return np.asarray(h_ellipsoid_m, dtype=float) - undulation_m(lat_rad, lon_rad)


def ellipsoid_height_m(h_msl_m: np.ndarray | float, lat_rad: np.ndarray | float,
                       lon_rad: np.ndarray | float) -> np.ndarray:
    """Height above the WGS-84 ellipsoid from the height above mean sea level (EGM96), m."""
    return np.asarray(h_msl_m, dtype=float) + undulation_m(lat_rad, lon_rad)
