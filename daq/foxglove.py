"""Foxglove well-known JSON schemas hilnav emits, and builders of their JSON messages.

Foxglove's map, 3-D, plot and log panels understand these schema names with JSON message
encoding and no extension: ``foxglove.LocationFix`` (GNSS fixes, degrees/metres),
``foxglove.PoseInFrame`` (truth attitude/position in the local ENU frame), ``foxglove.Log``
(recording events) and plain JSON-schema objects for scalars and vectors (plot panel paths
such as ``/decoded/truth_vel.vel_enu_mps[0]``). Times are ``{"sec", "nsec"}`` objects.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nav.exceptions import HilnavError

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}


def _vec(title: str, names: str) -> dict:
    return {"title": title, "type": "object", "properties": {c: {"type": "number"} for c in names}}


SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.LocationFix": {
        "title": "foxglove.LocationFix",
        "description": "A navigation satellite fix for any Global Navigation Satellite System",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "latitude": {"type": "number", "description": "Latitude in degrees"},
            "longitude": {"type": "number", "description": "Longitude in degrees"},
            "altitude": {"type": "number", "description": "Altitude in meters"},
            "position_covariance": {
                "type": "array",
                "items": {"type": "number"},
                "minItems": 9,
                "maxItems": 9,
            },
            "position_covariance_type": {
                "title": "foxglove.PositionCovarianceType",
                "oneOf": [
                    {"title": t, "const": i}
                    for i, t in enumerate(("UNKNOWN", "APPROXIMATED", "DIAGONAL_KNOWN", "KNOWN"))
                ],
            },
        },
    },
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame",
        "description": "A timestamped pose for an object or reference frame in 3D space",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "pose": {
                "title": "foxglove.Pose",
                "type": "object",
                "properties": {
                    "position": _vec("foxglove.Vector3", "xyz"),
                    "orientation": _vec("foxglove.Quaternion", "xyzw"),
                },
            },
        },
    },
    "foxglove.Log": {
        "title": "foxglove.Log",
        "description": "A log message (hilnav events add source, kind and text)",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "level": {
                "title": "foxglove.LogLevel",
                "oneOf": [
                    {"title": t, "const": i}
                    for i, t in enumerate(("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"))
                ],
            },
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer", "minimum": 0},
            "source": {"type": "string"},
            "kind": {"type": "string"},
            "text": {"type": "string"},
        },
    },
}


def stamp(t_ns: int) -> dict[str, int]:
    """Foxglove time object from integer ns."""
    s, ns = divmod(int(t_ns), 1_000_000_000)
    return {"sec": s, "nsec": ns}


def decimate(t_ns: np.ndarray, max_rate_hz: float) -> np.ndarray:
    """Indices keeping at most one sample per 1/max_rate_hz interval (first of each bin)."""
    t = np.asarray(t_ns, np.int64)
    if t.size == 0:
        return np.zeros(0, np.int64)
    period = round(1e9 / max_rate_hz)
    b = (t - t[0]) // period
    return np.flatnonzero(np.r_[True, b[1:] != b[:-1]])


def _rows(x: Any, n: int, k: int | None, name: str) -> np.ndarray:
    a = np.asarray(x, np.float64)
    shape = (n,) if k is None else (n, k)
    if a.shape != shape:
        raise HilnavError(f"{name}: shape {a.shape}, expected {shape}")
    return a


def location_fixes(
    t_ns: np.ndarray,
    lat_deg: np.ndarray,
    lon_deg: np.ndarray,
    alt_m: np.ndarray,
    cov_enu_m2: np.ndarray | None = None,
    frame_id: str = "gnss",
) -> list[dict]:
    """foxglove.LocationFix messages; cov_enu_m2 (N,3,3) or (N,3) diagonal, metres².

    A row whose covariance is not finite (no accuracy known) gets zeros and type 0 (UNKNOWN);
    positions must be finite (JSON has no NaN).
    """
    t = np.asarray(t_ns, np.int64)
    n = t.size
    lat, lon, alt = (
        _rows(v, n, None, k) for v, k in ((lat_deg, "lat_deg"), (lon_deg, "lon_deg"), (alt_m, "alt_m"))
    )
    cov = None
    ctype = np.zeros(n, np.int64)
    if cov_enu_m2 is not None:
        c = np.asarray(cov_enu_m2, np.float64)
        if c.shape == (n, 3):
            c = c[:, :, None] * np.eye(3)
            ctype[:] = 2
        elif c.shape == (n, 3, 3):
            ctype[:] = 3
        else:
            raise HilnavError(f"cov_enu_m2: shape {c.shape}, expected ({n}, 3) or ({n}, 3, 3)")
        c = c.reshape(n, 9)
        unknown = ~np.isfinite(c).all(axis=1)  # no accuracy for this fix: zeros, type 0 (UNKNOWN)
        c[unknown] = 0.0
        ctype[unknown] = 0
        cov = c.tolist()
    for a, k in ((lat, "lat_deg"), (lon, "lon_deg"), (alt, "alt_m")):
        if not np.isfinite(a).all():
            raise HilnavError(f"{k}: value at index {int(np.argmax(~np.isfinite(a)))} is not finite")
    ctype_l = ctype.tolist()
    out = []
    for i, (ti, la, lo, al) in enumerate(
        zip(t.tolist(), lat.tolist(), lon.tolist(), alt.tolist(), strict=True)
    ):
        out.append(
            {
                "timestamp": stamp(ti),
                "frame_id": frame_id,
                "latitude": la,
                "longitude": lo,
                "altitude": al,
                "position_covariance": cov[i] if cov else [0.0] * 9,
                "position_covariance_type": ctype_l[i],
            }
        )
    return out


#: q_B^D: the display frame D (X forward, Y left, Z up) in body axes (X right wing, Y forward, Z up):
#: +90° about Z. Foxglove draws a pose's arrow along its +X; q_B^L ⊗ Q_DISPLAY_IN_BODY = q_D^L
#: makes that arrow the aircraft's nose instead of its right wing.
Q_DISPLAY_IN_BODY = np.array([np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)])


def display_attitude(q_bl: np.ndarray) -> np.ndarray:
    """q_D^L = q_B^L ⊗ q_D^B (scalar-first, (N, 4)): attitude of the X-forward display frame."""
    from nav.frames import quat_mul

    return quat_mul(np.asarray(q_bl, np.float64), Q_DISPLAY_IN_BODY)


def poses(t_ns: np.ndarray, pos_enu_m: np.ndarray, q_bl: np.ndarray, frame_id: str = "enu") -> list[dict]:
    """foxglove.PoseInFrame messages; q_bl scalar-first Hamilton q_B^L → Foxglove (x, y, z, w)."""
    t = np.asarray(t_ns, np.int64)
    n = t.size
    p = _rows(pos_enu_m, n, 3, "pos_enu_m")
    q = _rows(q_bl, n, 4, "q_bl")
    return [
        {
            "timestamp": stamp(ti),
            "frame_id": frame_id,
            "pose": {
                "position": {"x": pi[0], "y": pi[1], "z": pi[2]},
                "orientation": {"x": qi[1], "y": qi[2], "z": qi[3], "w": qi[0]},
            },
        }
        for ti, pi, qi in zip(t.tolist(), p.tolist(), q.tolist(), strict=True)
    ]


def scalars(title: str, t_ns: np.ndarray, **arrays: np.ndarray) -> tuple[dict, list[dict]]:
    """A JSON schema with one property per array (number, or array of numbers) and the messages."""
    t = np.asarray(t_ns, np.int64)
    props: dict[str, Any] = {"timestamp": _TIME}
    cols: dict[str, list] = {}
    for k, v in arrays.items():
        a = np.asarray(v, np.float64)
        if a.ndim == 0 or a.shape[0] != t.size:
            raise HilnavError(f"scalars {title}: array {k!r} shape {a.shape}, leading dim must be {t.size}")
        props[k] = {"type": "number"} if a.ndim == 1 else {"type": "array", "items": {"type": "number"}}
        cols[k] = a.reshape(t.size, -1).tolist() if a.ndim > 1 else a.tolist()
    schema = {"title": title, "type": "object", "properties": props}
    msgs = [{"timestamp": stamp(ti), **{k: c[i] for k, c in cols.items()}} for i, ti in enumerate(t.tolist())]
    return schema, msgs


def log_message(t_ns: int, level: int, message: str, name: str) -> dict:
    """A foxglove.Log message (level 2 INFO, 3 WARNING, 4 ERROR)."""
    return {
        "timestamp": stamp(t_ns),
        "level": int(level),
        "message": message,
        "name": name,
        "file": "",
        "line": 0,
    }
