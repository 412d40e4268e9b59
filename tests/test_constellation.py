"""The seeded GPS-like constellation (issue 13 item 2): satellite count and DOPs vary along a run,
the position noise applied is σ·DOP/DOP_ref, and the receiver prints what was applied."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pynmeagps import NMEAReader
from pyubx2 import UBXReader

from daq.recording_reader import RecordingReader
from nav.constants import OMEGA_EARTH
from sim.errors.constellation import GM_EARTH, GPS_A_M, ConstellationGeometry, Dops
from sim.errors.gnss import GnssErrorStream
from sim.errors.model_file import Constellation, load_error_model
from sim.render import render_scene

HOUR_NS = 3600 * 10**9


def _dops(seed: int, lat_deg: float, t_ns: np.ndarray) -> tuple[ConstellationGeometry, Dops]:
    g = ConstellationGeometry(Constellation(), seed)
    n = len(t_ns)
    lat, lon = np.full(n, math.radians(lat_deg)), np.full(n, math.radians(37.6))
    return g, g.dops(t_ns, lat, lon, np.full(n, 200.0))


def test_satellites_fly_gps_orbits() -> None:
    g = ConstellationGeometry(Constellation(), 1)
    period = 2 * math.pi * math.sqrt(GPS_A_M**3 / GM_EARTH)
    assert period == pytest.approx(43_082, abs=10)  # one orbit in half a sidereal day (43 082 s)
    t = np.array([0.0, 3600.0, period])
    r = g.satellites_ecef(t)
    assert r.shape == (3, 30, 3)
    np.testing.assert_allclose(np.linalg.norm(r, axis=-1), GPS_A_M, rtol=1e-12)
    # after one orbit a satellite is back in inertial space: in ECEF the Earth turned by Ω·T
    ang = OMEGA_EARTH * t[2]
    c, s = math.cos(ang), math.sin(ang)
    back = r[2] @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # rotate ECEF → inertial
    np.testing.assert_allclose(back, r[0], atol=1e-3)
    assert np.abs(np.degrees(np.arcsin(r[..., 2] / GPS_A_M))).max() <= 55.0 + 1e-9  # inclination 55°


@pytest.mark.parametrize("lat", [0.0, 55.75, 75.0])
def test_visibility_and_dops_vary_within_gps_like_ranges(lat: float) -> None:
    t = np.arange(0, 2 * HOUR_NS, 10**9)
    g, d = _dops(172, lat, t)
    assert 5 <= d.num_sv.min() and d.num_sv.max() <= 14 and len(np.unique(d.num_sv)) >= 3
    assert 0.5 < np.median(d.hdop) < 1.5 and 1.2 < np.median(d.pdop) < 2.6
    np.testing.assert_allclose(d.pdop**2, d.hdop**2 + d.vdop**2, rtol=1e-12)
    np.testing.assert_allclose(d.hdop**2, d.edop**2 + d.ndop**2, rtol=1e-12)
    assert np.ptp(d.hdop) > 0.1  # not constant over the run
    # visible = above the 10° mask, counted independently from the geometry
    lat_r, lon_r = math.radians(lat), math.radians(37.6)
    up = np.array([math.cos(lat_r) * math.cos(lon_r), math.cos(lat_r) * math.sin(lon_r), math.sin(lat_r)])
    sat = g.satellites_ecef(t[::600] * 1e-9)
    a, e2 = 6_378_137.0, 0.00669437999014
    rn = a / math.sqrt(1 - e2 * math.sin(lat_r) ** 2)
    rx = np.array([(rn + 200) * up[0], (rn + 200) * up[1], (rn * (1 - e2) + 200) * math.sin(lat_r)])
    los = sat - rx
    elev = np.degrees(np.arcsin(los @ up / np.linalg.norm(los, axis=-1)))
    np.testing.assert_array_equal((elev >= 10.0).sum(axis=1), d.num_sv[::600])


def test_seeded_and_repeatable() -> None:
    t = np.arange(0, HOUR_NS, 10 * 10**9)
    _, a = _dops(5, 48.0, t)
    _, b = _dops(5, 48.0, t)
    _, c = _dops(6, 48.0, t)
    np.testing.assert_array_equal(a.pdop, b.pdop)
    assert not np.array_equal(a.pdop, c.pdop)


def test_position_noise_is_sigma_times_dop_over_reference() -> None:
    model = load_error_model("hg1700-ag58")
    assert model.gnss is not None and model.gnss.constellation is not None
    plain = model.model_copy(update={"gnss": model.gnss.model_copy(update={"constellation": None})})
    t = np.arange(1, 1801, dtype=np.int64) * 10**9
    pos = np.column_stack([np.full(1800, math.radians(55.75)), np.full(1800, math.radians(37.6)),
                           np.full(1800, 300.0)])
    vel = np.zeros((1800, 3))
    with_dop = GnssErrorStream(model, seed=3).apply(t, pos, vel)
    without = GnssErrorStream(plain, seed=3).apply(t, pos, vel)
    tr = with_dop.truth
    sig = np.array(model.gnss.position.sigma_m)  # type: ignore[union-attr]
    ref = np.array(model.gnss.constellation.ref_dop_enu)
    scale = tr["pos_sigma_enu_m"] / sig
    np.testing.assert_allclose(scale[:, 2], tr["vdop"] / ref[2], rtol=1e-12)
    np.testing.assert_allclose(np.hypot(scale[:, 0] * ref[0], scale[:, 1] * ref[1]), tr["hdop"], rtol=1e-12)
    # the same realisation, scaled: noise / σ(t) equals the unscaled noise / σ
    np.testing.assert_allclose(tr["pos_noise_enu_m"] / tr["pos_sigma_enu_m"],
                               without.truth["pos_noise_enu_m"] / sig, rtol=1e-12, atol=1e-15)
    assert with_dop.valid.all()


def test_receiver_prints_the_applied_sigma_and_geometry(tmp_path: Path) -> None:
    out = tmp_path / "p.mcap"
    render_scene("cessna-pattern", out, duration_s=4.0)
    rec = RecordingReader(out)
    tr = rec.read_truth("gnss")
    keep = tr["valid"].astype(bool)
    data, off, _ = rec.read_bytes("gnss")
    msgs = [NMEAReader.parse(data[off[i] : off[i + 1]]) for i in range(len(off) - 1)]
    gga = [m for m in msgs if m.msgID == "GGA"]
    gst = [m for m in msgs if m.msgID == "GST"]
    sig = tr["pos_sigma_enu_m"][keep]
    for k, (a, b) in enumerate(zip(gga, gst, strict=False)):
        assert a.numSV == tr["num_sv"][keep][k]
        assert a.HDOP == pytest.approx(tr["hdop"][keep][k], abs=0.051)
        assert (b.stdLat, b.stdLong, b.stdAlt) == pytest.approx((sig[k, 1], sig[k, 0], sig[k, 2]), abs=0.0051)
    u, uo, _ = rec.read_bytes("gnss_ubx")
    pvt = UBXReader.parse(u[uo[0] : uo[1]])
    assert pvt.numSV == tr["num_sv"][keep][0]
    assert pvt.pDOP == pytest.approx(tr["pdop"][keep][0], abs=0.006)
    assert pvt.hAcc / 1000 == pytest.approx(math.hypot(sig[0, 0], sig[0, 1]), abs=0.001)
    assert pvt.vAcc / 1000 == pytest.approx(sig[0, 2], abs=0.001)


def test_dops_per_second_do_not_depend_on_the_chunks() -> None:
    model = load_error_model("hg1700-ag58")
    assert model.gnss is not None  # no receiver delay: the geometry is evaluated at pos itself
    model = model.model_copy(update={"gnss": model.gnss.model_copy(update={"delay_s": 0.0})})
    t = np.arange(1, 601, dtype=np.int64) * 100_000_000  # 10 Hz for 60 s
    n = len(t)
    pos = np.column_stack([np.full(n, math.radians(48.0)), np.linspace(0.1, 0.1001, n), np.full(n, 500.0)])
    vel = np.zeros((n, 3))
    whole = GnssErrorStream(model, seed=9).apply(t, pos, vel).truth
    s = GnssErrorStream(model, seed=9)
    parts = [s.apply(t[a:b], pos[a:b], vel[a:b]).truth for a, b in ((0, 137), (137, 138), (138, n))]
    for k in ("num_sv", "hdop", "pdop", "pos_sigma_enu_m", "pos_noise_enu_m"):
        np.testing.assert_array_equal(np.concatenate([p[k] for p in parts]), whole[k])
    # held within each second, at the geometry of the second's first epoch
    sec = t // 10**9
    g = ConstellationGeometry(model.gnss.constellation, 9)  # type: ignore[union-attr]
    first = np.flatnonzero(np.concatenate([[True], sec[1:] != sec[:-1]]))
    d = g.dops(t[first], pos[first, 0], pos[first, 1], pos[first, 2])
    np.testing.assert_array_equal(whole["pdop"], np.repeat(d.pdop, np.diff(np.append(first, n))))
