"""A device's own schedule recovered from receive times: slot indices and the clock fit.

A logger stamps *reads*: each byte chunk gets the host time at which the read returned, so a
frame's receive time is the arrival of its last byte plus a variable latency (scheduling, read
batching, USB polling) — never earlier than the frame was sent. The device itself sends on a
fixed schedule (an HG1700-style IMU: 600 Hz message slots, every 6th an inertial frame; a CAN
IMU: 100 Hz cycles) and numbers its messages with a short rolling counter. Two steps turn the
receive times into the device's times on the recording clock:

1. :func:`assign_slots` — the slot index of every message. Pass 1 takes, between consecutive
   messages, the smallest slot step that agrees with the rolling counter (mod ``modulus``) and
   with the message type (inertial messages only in slots ``≡ every − 1 (mod every)``), i.e. it
   trusts the counter for short losses. Pass 2 looks for losses longer than the counter can
   tell (whole counter periods): the lower envelope of ``receive time − slot · period`` over
   ``window_s`` after a message against the one before it; a step of at least half an
   ambiguity period (``lcm(modulus, every)`` slots) means that many slots were lost. A logger
   stall shorter than the window delays a burst of reads but not the envelope after it.
2. :func:`envelope_fit` — the line ``t = offset + (1 + drift) · nominal`` under all points
   (lower envelope: a message cannot be received before it was sent) that is closest to them on
   average, i.e. the lower convex hull's edge over the mean nominal time (its slope bounded by
   :data:`MAX_DRIFT`: a burst of frames in one read is no clock running fast). Its residual is the
   receive latency above the fastest message. Exactly scheduled times (a rendered recording)
   give the schedule back to the ns.

Integer ns throughout where times are outputs; the fits use float64 on values relative to the
first point (sub-ns over days).
"""

from __future__ import annotations

from dataclasses import dataclass
from math import gcd

import numba
import numpy as np

__all__ = ["MAX_DRIFT", "ClockFit", "assign_slots", "envelope_fit", "fitted_times"]

MAX_DRIFT = 1e-3  #: largest clock drift fitted (1000 ppm; quartz and host clocks are within ±100 ppm)


@dataclass(frozen=True)
class ClockFit:
    """Recording clock vs a device's schedule: ``t_rec = nominal + offset + drift·(nominal − nominal0)``.

    ``offset_ns``: recording-clock time minus the device's nominal time at its first point;
    ``drift_ppm``: rate of the recording clock against the device's, minus 1, in ppm;
    ``residual_rms_ns``: RMS of the receive times above the fitted line (the latency beyond the
    fastest message); ``n``: points fitted; ``method``: how.
    """

    offset_ns: int
    drift_ppm: float
    residual_rms_ns: float
    n: int
    method: str
    nominal0_ns: int = 0  #: the device's nominal time of the first point (the drift's pivot)
    residual_max_ns: float = 0.0  #: largest latency above the line
    gaps: int = 0  #: breaks in the device schedule (lost messages) found while fitting


@numba.njit(cache=True)
def _pass1(counter, inertial, t, modulus, every):  # pragma: no cover - compiled
    """Smallest counter-consistent steps; a step the message type forces to be longer (an inertial
    message off its slot) is moved back to the largest receive-time jump since the previous
    inertial message — where the messages were lost — so that every slot stays ≡ true (mod lcm)."""
    n = counter.size
    k = np.empty(n, np.int64)
    bad = 0
    if n == 0:
        return k, bad
    last = every - 1
    tries = every + 1
    k0 = np.int64(counter[0] % modulus)
    ok = False
    for _ in range(tries):
        if ((k0 % every) == last) == inertial[0]:
            ok = True
            break
        k0 += modulus
    if not ok:
        k0 = np.int64(counter[0] % modulus)
        bad += 1
    k[0] = k0
    li = 0 if inertial[0] else -1
    for i in range(1, n):
        d = (np.int64(counter[i]) - np.int64(counter[i - 1])) % modulus
        if d == 0:
            d = modulus
        k_min = k[i - 1] + d
        kk = k_min
        ok = False
        for _ in range(tries):
            if ((kk % every) == last) == inertial[i]:
                ok = True
                break
            kk += modulus
        if not ok:
            kk = k_min
            bad += 1
        bump = kk - k_min
        if bump > 0 and i - max(li, 0) > 1:
            j = i
            best = t[i] - t[i - 1]
            for q in range(max(li + 1, 1), i):
                if t[q] - t[q - 1] > best:
                    best = t[q] - t[q - 1]
                    j = q
            for q in range(j, i):
                k[q] += bump
        k[i] = kk
        if inertial[i]:
            li = i
    return k, bad


@numba.njit(cache=True)
def _forward_min(r, w):  # pragma: no cover - compiled
    """out[i] = min(r[i : i + w]) by a monotone deque, O(n)."""
    n = r.size
    out = np.empty(n)
    dq = np.empty(n, np.int64)
    head = 0
    tail = 0
    for j in range(n - 1, -1, -1):
        while tail > head and r[dq[tail - 1]] >= r[j]:
            tail -= 1
        dq[tail] = j
        tail += 1
        while dq[head] >= j + w:
            head += 1
        out[j] = r[dq[head]]
    return out


@numba.njit(cache=True)
def _pass2(k, t_rel, period, w, spacing):  # pragma: no cover - compiled
    """Add whole ambiguity periods where the receive-time envelope steps; returns (k, gaps)."""
    n = k.size
    r = t_rel - k * period
    fmin = _forward_min(r, w)
    out = np.empty(n, np.int64)
    dq = np.empty(n, np.int64)
    rc = np.empty(n)
    head = 0
    tail = 0
    shift = 0
    gaps = 0
    amb = spacing * period
    for i in range(n):
        while head < tail and dq[head] <= i - 1 - w:
            head += 1
        if i > 0 and tail > head:
            bmin = rc[dq[head]]
            step = (fmin[i] - shift * period) - bmin
            m = 0
            if step > 0.5 * amb:
                m = np.int64(np.floor(step / amb + 0.5))
            elif step < -0.5 * amb:  # the envelope fell: undo an earlier over-count, never below d = 1
                m = np.int64(np.ceil(step / amb - 0.5))
                lo = -((k[i] + shift - out[i - 1] - 1) // spacing)
                if m < lo:
                    m = lo
            if m != 0:
                shift += m * spacing
                gaps += 1
                head = tail  # a new segment: the envelope before the break no longer applies
        out[i] = k[i] + shift
        rc[i] = r[i] - shift * period
        while tail > head and rc[dq[tail - 1]] >= rc[i]:
            tail -= 1
        dq[tail] = i
        tail += 1
    return out, gaps


def assign_slots(
    counter: np.ndarray,
    inertial: np.ndarray,
    t_ns: np.ndarray,
    *,
    modulus: int,
    every: int,
    rate_hz: float,
    window_s: float = 2.0,
) -> tuple[np.ndarray, int]:
    """Slot index (int64, from 0 ≤ first < lcm(modulus, every)) of each received message.

    ``counter``: the message's rolling counter (mod ``modulus``); ``inertial``: True where the
    message may only sit in slots ``≡ every − 1 (mod every)`` (all True with ``every = 1``);
    ``t_ns``: receive times (non-decreasing); ``rate_hz``: slot rate. Returns (slots, number of
    messages whose counter/type fit no slot — a different device or corrupted counters).
    """
    c = np.ascontiguousarray(counter, np.int64)
    ins = np.ascontiguousarray(inertial, np.bool_)
    t = np.asarray(t_ns, np.int64)
    k, bad = _pass1(c, ins, t, int(modulus), int(every))
    if k.size < 2:
        return k, int(bad)
    t_rel = (t - t[0]).astype(np.float64)
    spacing = modulus * every // gcd(modulus, every) if ins.any() else modulus
    w = max(2, round(window_s * rate_hz))
    k2, _ = _pass2(k, t_rel, 1e9 / rate_hz, w, int(spacing))
    return k2, int(bad)


@numba.njit(cache=True)
def _lower_hull_edge(x, y):  # pragma: no cover - compiled
    """(i, j) of the lower convex hull edge spanning mean(x); x non-decreasing."""
    n = x.size
    hull = np.empty(n, np.int64)
    h = 0
    for i in range(n):
        if h >= 1 and x[i] == x[hull[h - 1]]:  # equal x: keep the lower point
            if y[i] < y[hull[h - 1]]:
                h -= 1
            else:
                continue
        while h >= 2:
            a = hull[h - 2]
            b = hull[h - 1]
            cross = (x[b] - x[a]) * (y[i] - y[a]) - (y[b] - y[a]) * (x[i] - x[a])
            if cross <= 0.0:
                h -= 1
            else:
                break
        hull[h] = i
        h += 1
    if h == 1:
        return hull[0], hull[0]
    xm = 0.0
    for i in range(n):
        xm += x[i]
    xm /= n
    for e in range(h - 1):
        if x[hull[e + 1]] >= xm:
            return hull[e], hull[e + 1]
    return hull[h - 2], hull[h - 1]


def envelope_fit(nominal_ns: np.ndarray, t_ns: np.ndarray, method: str = "lower-envelope", *,
                 fit_drift: bool = True, min_span_ns: int = 0) -> ClockFit:
    """Fit ``t ≥ nominal + offset + drift·(nominal − nominal[0])`` from below (see module doc).

    ``nominal_ns`` (non-decreasing) the device's own times, ``t_ns`` the receive times; with
    ``fit_drift=False``, under two distinct nominal times or a nominal span under
    ``min_span_ns`` (the slope of a few jittered points over a short span is noise, not drift)
    only the offset is fitted (the minimum of ``t − nominal``).
    """
    x0 = np.asarray(nominal_ns, np.int64)
    t = np.asarray(t_ns, np.int64)
    n = x0.size
    if n == 0:
        return ClockFit(0, 0.0, 0.0, 0, method)
    d = t - x0
    d0 = int(d[0])
    x = (x0 - x0[0]).astype(np.float64)
    y = (d - d0).astype(np.float64)
    drift = 0.0
    a = float(y.min())
    if fit_drift and n >= 2 and x[-1] > x[0] and x[-1] - x[0] >= min_span_ns:
        i, j = _lower_hull_edge(x, y)
        if x[j] > x[i]:
            drift = (y[j] - y[i]) / (x[j] - x[i])
            a = y[i] - drift * x[i]
            if abs(drift) > MAX_DRIFT:  # e.g. one read holding many frames: no clock runs that far off
                drift = float(np.clip(drift, -MAX_DRIFT, MAX_DRIFT))
                a = float((y - drift * x).min())  # the best envelope of the largest plausible slope
    res = y - (a + drift * x)
    # the offset as int + int: a float at 1e18 ns has 256 ns steps
    return ClockFit(d0 + round(a), float(drift * 1e6), float(np.sqrt(np.mean(res**2))), int(n), method,
                    int(x0[0]), float(res.max()))


def fitted_times(fit: ClockFit, nominal_ns: np.ndarray) -> np.ndarray:
    """The recording-clock times (int64 ns) the fit gives the device's nominal times."""
    x = np.asarray(nominal_ns, np.int64)
    rel = x - fit.nominal0_ns
    corr = np.rint(rel.astype(np.float64) * (fit.drift_ppm * 1e-6)).astype(np.int64)
    return x + fit.offset_ns + corr
