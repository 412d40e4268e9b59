"""UBX NAV-PVT: numpy-packed frames checked with pyubx2, and the bulk decoder."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pyubx2 import UBXMessage, UBXReader

from daq.gps_time import gps_from_datetime
from daq.nmea import split_offsets
from daq.ubx import NAV_PVT_LEN, decode_nav_pvt, parse_ubx, ubx_checksum, ubx_frame, ubx_nav_pvt
from nav.exceptions import HilnavError

HYP = settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
WEEK_NS = 7 * 86_400 * 10**9


def test_poll_vector_and_checksum_vs_pyubx2():
    assert ubx_frame(0x01, 0x07, b"") == bytes.fromhex("b562010700000819")
    payload = bytes(range(92))
    ref = UBXMessage("NAV", "NAV-PVT", 0, payload=payload).serialize()
    assert ubx_frame(0x01, 0x07, payload) == ref
    assert ubx_checksum(ref[2:-2]) == ref[-2:]


def _epochs(n: int, seed: int):
    rng = np.random.default_rng(seed)
    t0 = gps_from_datetime(dt.datetime(2026, 2, 28, 23, 59, 58))
    t = t0 + np.cumsum(rng.integers(1, 300_000_000, n))
    return (
        t,
        np.radians(rng.uniform(-90, 90, n)),
        np.radians(rng.uniform(-180, 180, n)),
        rng.uniform(-400, 20_000, n),
        rng.normal(0, 60, (n, 3)),
    )


@HYP
@given(st.integers(0, 2**32 - 1))
def test_nav_pvt_parses_with_pyubx2_to_same_values(seed):
    t, lat, lon, h, v = _epochs(5, seed)
    hm = h - 47.25
    buf, off = ubx_nav_pvt(
        t,
        lat,
        lon,
        h,
        v,
        h_msl_m=hm,
        leap_s=18,
        num_sv=12,
        h_acc_m=0.8,
        v_acc_m=1.6,
        s_acc_mps=0.05,
        head_acc_rad=np.radians(2.5),
        pdop=1.27,
    )
    assert off.tolist() == [0, 100, 200, 300, 400] and len(buf) == 500
    for i, fr in enumerate(split_offsets(buf, off)):
        m = UBXReader.parse(fr, validate=1)
        assert m.identity == "NAV-PVT"
        assert m.iTOW == (int(t[i]) % WEEK_NS) // 10**6
        utc = dt.datetime(1980, 1, 6, tzinfo=dt.UTC) + dt.timedelta(
            microseconds=(int(t[i]) - 18 * 10**9) // 1000
        )
        assert (m.year, m.month, m.day, m.hour, m.min, m.second) == (
            utc.year,
            utc.month,
            utc.day,
            utc.hour,
            utc.minute,
            utc.second,
        )
        assert m.nano == (int(t[i]) - 18 * 10**9) % 10**9
        assert m.lat == pytest.approx(np.degrees(lat[i]), abs=0.5e-7 + 1e-12)
        assert m.lon == pytest.approx(np.degrees(lon[i]), abs=0.5e-7 + 1e-12)
        assert abs(m.height - h[i] * 1e3) <= 0.5 and abs(m.hMSL - hm[i] * 1e3) <= 0.5
        assert abs(m.velN - v[i, 1] * 1e3) <= 0.5 and abs(m.velE - v[i, 0] * 1e3) <= 0.5
        assert abs(m.velD + v[i, 2] * 1e3) <= 0.5
        assert abs(m.gSpeed - np.hypot(v[i, 0], v[i, 1]) * 1e3) <= 0.5
        head = np.degrees(np.arctan2(v[i, 0], v[i, 1])) % 360
        assert (m.headMot - head + 180) % 360 - 180 == pytest.approx(0, abs=0.5e-5 + 1e-9)
        assert (m.fixType, m.gnssFixOk, m.numSV, m.hAcc, m.vAcc, m.sAcc) == (3, 1, 12, 800, 1600, 50)
        assert m.validDate == m.validTime == m.fullyResolved == 1
        assert m.headAcc == pytest.approx(2.5, abs=1e-5) and m.pDOP == pytest.approx(1.27)


def test_decode_nav_pvt_roundtrip():
    t, lat, lon, h, v = _epochs(200, 11)
    buf, _ = ubx_nav_pvt(t, lat, lon, h, v)
    frames = np.frombuffer(buf, np.uint8).reshape(200, 100)
    d = decode_nav_pvt(frames[:, 6 : 6 + NAV_PVT_LEN])
    assert np.array_equal(d["t_gps_ns"], t)  # UTC date/time + nano carries the exact ns
    assert np.abs(np.degrees(d["lat_rad"] - lat)).max() <= 0.5e-7 + 1e-12
    assert np.abs(d["h_ell_m"] - h).max() <= 0.0005 + 1e-9
    assert np.abs(d["vel_enu_mps"] - v).max() <= 0.0005 + 1e-9
    assert (d["fix_type"] == 3).all()
    assert parse_ubx(buf[:100]).identity == "NAV-PVT"


def test_ubx_errors():
    t, lat, lon, h, v = _epochs(2, 0)
    with pytest.raises(HilnavError, match="fix_type"):
        ubx_nav_pvt(t, lat, lon, h, v, fix_type=7)
    with pytest.raises(HilnavError, match=r"hAcc\[0\]"):
        ubx_nav_pvt(t, lat, lon, h, v, h_acc_m=-1.0)
    with pytest.raises(HilnavError, match="lat_rad"):
        ubx_nav_pvt(t, lat + 3.0, lon, h, v)
    with pytest.raises(HilnavError, match="not a multiple of 92"):
        decode_nav_pvt(b"\x00" * 91)
    with pytest.raises(HilnavError, match="UBX frame"):
        parse_ubx(bytes.fromhex("b562010700000818"))


@HYP
@given(st.binary(min_size=92, max_size=92 * 4).filter(lambda b: len(b) % 92 == 0))
def test_decode_nav_pvt_arbitrary_payloads_agree_with_pyubx2(payloads):
    d = decode_nav_pvt(payloads)
    for i in range(len(payloads) // 92):
        m = UBXReader.parse(ubx_frame(0x01, 0x07, payloads[92 * i : 92 * (i + 1)]))
        assert np.degrees(d["lat_rad"][i]) == pytest.approx(m.lat, abs=1e-12)
        assert np.degrees(d["lon_rad"][i]) == pytest.approx(m.lon, abs=1e-12)
        assert d["h_ell_m"][i] == pytest.approx(m.height * 1e-3) and d["num_sv"][i] == m.numSV
        assert d["vel_enu_mps"][i].tolist() == pytest.approx([m.velE * 1e-3, m.velN * 1e-3, -m.velD * 1e-3])
        assert d["itow_ms"][i] == m.iTOW


def test_compiled_nav_pvt_matches_the_numpy_steps():
    """ubx_nav_pvt packs in one compiled pass; the structured-array steps are its oracle: the same
    bytes for random epochs (any sign, ties on the last digit, per-epoch accuracies, every fix type),
    and out-of-range values still get the steps' error."""
    from daq.ubx import _nav_pvt_compiled, _nav_pvt_steps

    rng = np.random.default_rng(8)
    for trial in range(40):
        n = int(rng.integers(1, 50))
        t = 1_450_000_000 * 10**9 + np.cumsum(rng.integers(1, 10**9, n))
        lat, lon = rng.uniform(-1.5, 1.5, n), rng.uniform(-3.1, 3.1, n)
        h = rng.normal(0, 3000, n)
        v = rng.normal(0, 50, (n, 3))
        if trial % 4 == 0:  # ties: half a unit of the last digit
            h = (rng.integers(-10**6, 10**6, n) + 0.5) / 1e3
            v[:, 0] = (rng.integers(-10**5, 10**5, n) + 0.5) / 1e3
        fix = int(trial % 6)
        nsv, hacc, hmsl = rng.integers(0, 30, n), rng.uniform(0, 9, n), h - 20.0 if trial % 2 else None
        kw = {"fix_type": fix, "num_sv": nsv, "h_acc_m": hacc, "pdop": 1.25, "h_msl_m": hmsl, "leap_s": 18}
        args = (t, lat, lon, h, v, hmsl, 18, fix, nsv, hacc, 3.0, 0.1, 0.01, 1.25, 20)
        got = ubx_nav_pvt(t, lat, lon, h, v, **kw)
        want = _nav_pvt_steps(*args)
        assert got[0] == want[0] and np.array_equal(got[1], want[1]), trial
        assert _nav_pvt_compiled(*args) is not None  # the compiled pass took these, no fallback
    with pytest.raises(HilnavError, match=r"NAV-PVT height\[1\].*outside the field range"):
        ubx_nav_pvt(t[:2], lat[:2], lon[:2], np.array([0.0, 3e6]), v[:2])
    with pytest.raises(HilnavError, match=r"NAV-PVT numSV\[0\]"):
        ubx_nav_pvt(t[:2], lat[:2], lon[:2], h[:2], v[:2], num_sv=300)
