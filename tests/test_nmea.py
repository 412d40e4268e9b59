"""NMEA generation (checked with pynmeagps), GPS↔UTC time, and the interleaved NMEA/UBX splitter."""

from __future__ import annotations

import datetime as dt
import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pynmeagps import NMEAReader

from daq.gnss_stream import GnssSplitter, split_gnss
from daq.gps_time import (
    GPS_EPOCH_UNIX_S,
    gps_from_datetime,
    gps_to_utc_ns,
    gps_week_tow,
    utc_fields,
    utc_to_gps_ns,
)
from daq.nmea import (
    SENTENCES,
    _nmea_sentences_reference,
    decode_nmea,
    nmea_checksum,
    nmea_sentences,
    parse_nmea,
    split_offsets,
)
from daq.ubx import ubx_frame, ubx_nav_pvt
from nav.constants import KNOT
from nav.exceptions import HilnavError

HYP = settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
EPOCH = dt.datetime(1980, 1, 6, tzinfo=dt.UTC)


def _expected_utc(t_gps_ns: int, leap_s: int) -> dt.datetime:
    """Independent path: datetime arithmetic on integer microseconds, rounded to 10 ms (ties up)."""
    cs = (t_gps_ns - leap_s * 10**9 + 5_000_000) // 10_000_000
    return EPOCH + dt.timedelta(microseconds=cs * 10_000)


def test_checksum_vectors():
    assert nmea_checksum(b"GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,") == 0x47
    assert nmea_checksum(b"GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W") == 0x6A


def test_gps_time_conversions():
    assert gps_from_datetime(dt.datetime(1980, 1, 6), leap_s=0) == 0
    t = gps_from_datetime(dt.datetime(2017, 1, 1, tzinfo=dt.UTC))
    assert t == (1_483_228_800 - GPS_EPOCH_UNIX_S + 18) * 10**9
    week, tow = gps_week_tow(t)
    assert int(week) == 1930 and int(tow) == 18 * 10**9  # GPS week 1930 began 2017-01-01
    assert int(utc_to_gps_ns(gps_to_utc_ns(t, 17), 17)) == t
    assert int(gps_to_utc_ns(t, 17)) - int(gps_to_utc_ns(t, 18)) == 10**9
    with pytest.raises(HilnavError, match="leap_s"):
        gps_to_utc_ns(t, leap_s=-1)


@HYP
@given(st.integers(0, 7_000_000_000 * 10**9))
def test_utc_fields_match_datetime(t_ns):
    f = utc_fields(np.array([t_ns]))
    d = dt.datetime(1970, 1, 1, tzinfo=dt.UTC) + dt.timedelta(microseconds=t_ns // 1000)
    got = tuple(int(f[k][0]) for k in ("year", "month", "day", "hour", "minute", "second"))
    assert got == (d.year, d.month, d.day, d.hour, d.minute, d.second)
    assert int(f["nanosecond"][0]) == t_ns % 10**9


def _random_epochs(n: int, seed: int):
    rng = np.random.default_rng(seed)
    t0 = gps_from_datetime(dt.datetime(2026, 12, 14, 23, 59, 50))
    t = t0 + np.cumsum(rng.integers(1_000_000, 200_000_000, n))
    lat = np.radians(rng.uniform(-89.9, 89.9, n))
    lon = np.radians(rng.uniform(-179.9, 179.9, n))
    h = rng.uniform(-400, 12_000, n)
    v = rng.normal(0, 40, (n, 3))
    return t, lat, lon, h, v


def test_generated_sentences_parse_to_same_values():
    n = 150
    t, lat, lon, h, v = _random_epochs(n, 1)
    rng = np.random.default_rng(2)
    sep = rng.uniform(-50, 50, n)
    hdop = rng.uniform(0.5, 9, n)
    sig = rng.uniform(0.1, 20, (n, 3))
    buf, off = nmea_sentences(
        t,
        lat,
        lon,
        h,
        v,
        which=SENTENCES,
        talker="GN",
        leap_s=18,
        quality=2,
        num_sv=7,
        hdop=hdop,
        geoid_sep_m=sep,
        sigma_enu_m=sig,
        rms_m=0.8,
    )
    pieces = split_offsets(buf, off)
    assert len(pieces) == 5 * n
    for k, s in enumerate(pieces):
        i = k // 5
        assert len(s) <= 82 and s.startswith(b"$GN") and s.endswith(b"\r\n")
        assert int(s[-4:-2], 16) == nmea_checksum(s[1:-5])
        m = NMEAReader.parse(s, validate=1)  # raises on a bad checksum
        exp = _expected_utc(int(t[i]), 18)
        if hasattr(m, "time") and m.msgID != "VTG":
            assert (m.time.hour, m.time.minute, m.time.second, m.time.microsecond) == (
                exp.hour,
                exp.minute,
                exp.second,
                exp.microsecond,
            )
        sog = float(np.hypot(v[i, 0], v[i, 1]))
        cog = float(np.degrees(np.arctan2(v[i, 0], v[i, 1])) % 360)
        if m.msgID in ("GGA", "RMC"):
            assert m.lat == pytest.approx(np.degrees(lat[i]), abs=0.5e-5 / 60 + 1e-12)
            assert m.lon == pytest.approx(np.degrees(lon[i]), abs=0.5e-5 / 60 + 1e-12)
        if m.msgID == "GGA":
            assert m.quality == 2 and m.numSV == 7
            assert m.alt == pytest.approx(h[i], abs=0.005 + 1e-9)
            assert m.sep == pytest.approx(sep[i], abs=0.005 + 1e-9)
            assert m.HDOP == pytest.approx(hdop[i], abs=0.05 + 1e-9)
        elif m.msgID == "RMC":
            assert m.status == "A" and m.posMode == "D"
            assert m.date == exp.date()
            assert m.spd == pytest.approx(sog / KNOT, abs=0.0005 + 1e-9)
            assert (m.cog - cog + 180) % 360 - 180 == pytest.approx(0, abs=0.005 + 1e-9)
        elif m.msgID == "VTG":
            assert m.sogk == pytest.approx(sog * 3.6, abs=0.0005 + 1e-9)
            assert m.sogn == pytest.approx(sog / KNOT, abs=0.0005 + 1e-9)
        elif m.msgID == "GST":
            assert m.stdLat == pytest.approx(sig[i, 1], abs=0.005 + 1e-9)
            assert m.stdLong == pytest.approx(sig[i, 0], abs=0.005 + 1e-9)
            assert m.stdAlt == pytest.approx(sig[i, 2], abs=0.005 + 1e-9)
            assert m.rangeRms == pytest.approx(0.8)
            assert m.stdMajor == pytest.approx(max(sig[i, 0], sig[i, 1]), abs=0.005 + 1e-9)
        elif m.msgID == "ZDA":
            assert (m.year, m.month, m.day) == (exp.year, exp.month, exp.day)
            assert s.split(b",")[2:4] == [b"%02d" % exp.day, b"%02d" % exp.month]


def test_exact_formatting_and_rounding_edges():
    t = np.array([gps_from_datetime(dt.datetime(2026, 12, 31, 23, 59, 59, 995000))])
    lat = np.radians([47.9999999999])
    lon = np.radians([-11.5])
    buf, off = nmea_sentences(
        t, lat, lon, np.array([545.4]), np.array([[0.0, 10.0, 0.0]]), which=("GGA", "RMC", "ZDA")
    )
    gga, rmc, zda = split_offsets(buf, off)
    assert gga.startswith(b"$GPGGA,000000.00,4800.00000,N,01130.00000,W,1,10,0.9,545.40,M,0.00,M,,*")
    assert rmc.startswith(b"$GPRMC,000000.00,A,4800.00000,N,01130.00000,W,19.438,000.00,010127,,,A*")
    assert zda.startswith(b"$GPZDA,000000.00,01,01,2027,00,00*")
    assert parse_nmea(gga).lat == pytest.approx(48.0)


def test_nmea_errors():
    t, lat, lon, h, v = _random_epochs(3, 0)
    with pytest.raises(HilnavError, match="allowed: GGA, RMC, VTG, GST, ZDA"):
        nmea_sentences(t, lat, lon, h, v, which=("GSA",))
    with pytest.raises(HilnavError, match="talker"):
        nmea_sentences(t, lat, lon, h, v, talker="gp")
    with pytest.raises(HilnavError, match=r"h_msl_m\[1\]"):
        nmea_sentences(t, lat, lon, np.array([0.0, np.nan, 0.0]), v)
    with pytest.raises(HilnavError, match="quality"):
        nmea_sentences(t, lat, lon, h, v, quality=3)
    with pytest.raises(HilnavError, match="NMEA sentence"):
        parse_nmea(b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*48\r\n")


# ------------------------------------------------------------------------------ splitter


def _mixed_stream(seed: int) -> tuple[list[bytes], list[str]]:
    t, lat, lon, h, v = _random_epochs(20, seed)
    nm, no = nmea_sentences(t, lat, lon, h, v, which=("GGA", "RMC", "VTG"))
    ub, uo = ubx_nav_pvt(t, lat, lon, h, v)
    nmea, ubx = split_offsets(nm, no), split_offsets(ub, uo)
    out, kinds = [], []
    for i in range(20):
        out += [*nmea[3 * i : 3 * i + 3], ubx[i]]
        kinds += ["nmea"] * 3 + ["ubx"]
    return out, kinds


def test_splitter_interleaved_with_garbage_and_bad_checksums():
    msgs, kinds = _mixed_stream(3)
    garbage = b"\x00\x11junk\r\n\xff"  # no '$', no 0xB5
    bad_nmea = bytearray(msgs[5])
    bad_nmea[10] ^= 0x01  # a digit changes → checksum mismatch
    bad_ubx = bytearray(msgs[7])
    bad_ubx[40] ^= 0x80
    pieces = [*msgs[:5], garbage, bytes(bad_nmea), *msgs[6:7], bytes(bad_ubx), *msgs[8:]]
    stream = b"".join(pieces)
    got, stats = split_gnss(stream)
    want = [m for k, m in enumerate(msgs) if k not in (5, 7)]
    assert [p.data for p in got] == want
    assert [p.kind for p in got] == [k for i, k in enumerate(kinds) if i not in (5, 7)]
    assert all(stream[p.offset : p.offset + len(p.data)] == p.data for p in got)
    assert stats.nmea_bad == 1 and stats.ubx_bad_checksum == 1
    assert stats.nmea == 59 and stats.ubx == 19 and stats.resyncs == 2
    assert stats.bytes_skipped == len(garbage) + len(bad_nmea) + len(bad_ubx)
    assert all(parse_nmea(p.data) for p in got if p.kind == "nmea")


@HYP
@given(
    st.integers(0, 1000),
    st.lists(st.integers(0, 6000), max_size=10),
    st.lists(st.tuples(st.integers(0, 79), st.binary(min_size=1, max_size=40)), max_size=6),
)
def test_splitter_chunked_equals_whole_and_recovers_intact(seed, cuts, inserts):
    msgs, _ = _mixed_stream(seed % 7)
    ins = dict(inserts)
    pieces, intact = [], []
    for k, m in enumerate(msgs):
        if k in ins:
            pieces.append(ins[k])
        pieces.append(m)
        intact.append(len(pieces) - 1)
    stream = b"".join(pieces)
    starts = np.concatenate([[0], np.cumsum([len(p) for p in pieces])]).tolist()
    whole, stats = split_gnss(stream)
    offs = {p.offset for p in whole}
    assert {starts[i] for i in intact} <= offs  # garbage can't steal a message without a checksum match
    assert stats.bytes_skipped + sum(len(p.data) for p in whole) == len(stream)
    sp = GnssSplitter()
    bounds = sorted({min(c, len(stream)) for c in cuts} | {0, len(stream)})
    got = [p for a, b in itertools.pairwise(bounds) for p in sp.feed(stream[a:b])] + sp.finish()
    assert got == whole and sp.stats == stats


@HYP
@given(st.binary(max_size=400))
def test_splitter_random_bytes_never_raise(data):
    got, stats = split_gnss(data)
    assert stats.bytes_skipped + sum(len(p.data) for p in got) == len(data)
    for p in got:
        if p.kind == "ubx":
            assert p.data[:2] == b"\xb5\x62" and ubx_frame(p.data[2], p.data[3], p.data[6:-2]) == p.data
        else:
            assert int(p.data.rstrip(b"\r\n")[-2:], 16) == nmea_checksum(p.data[1:].split(b"*")[0])


@HYP
@given(
    st.sampled_from(["GGA", "RMC", "VTG", "GST", "ZDA", "XYZ"]),
    st.lists(st.text(alphabet="0123456789.-NSEWAMVTK", max_size=9), max_size=16),
)
def test_parse_nmea_bad_fields_raise_hilnav_error_only(sid, fields):
    body = ("GP" + sid + "," + ",".join(fields)).encode()
    s = b"$" + body + b"*%02X\r\n" % nmea_checksum(body)
    try:
        parse_nmea(s)
    except HilnavError:
        pass


@pytest.mark.parametrize("which", [("GGA", "RMC"), ("RMC", "VTG", "GGA"), ("ZDA", "GGA", "GST")])
def test_decode_nmea_roundtrip_across_midnight(which):
    n = 120
    t, lat, lon, h, v = _random_epochs(n, 4)  # starts 10 s before midnight
    t = (t[0] // 10_000_000) * 10_000_000 + np.arange(n) * 130_000_000  # 10 ms grid, distinct epochs
    sep = np.linspace(-30, 30, n)
    buf, off = nmea_sentences(
        t, lat, lon, h, v, which=which, talker="GN", quality=4, num_sv=11, geoid_sep_m=sep, leap_s=17
    )
    d = decode_nmea(split_offsets(buf, off), leap_s=17)
    assert np.array_equal(d["t_gps_ns"], t)
    assert np.abs(np.degrees(d["lat_rad"] - lat)).max() <= 0.5e-5 / 60 + 1e-12
    assert np.abs(d["h_msl_m"] - h).max() <= 0.005 + 1e-9
    assert np.abs(d["h_ell_m"] - (h + sep)).max() <= 0.01 + 1e-9
    assert (d["quality"] == 4).all() and (d["num_sv"] == 11).all()
    if "RMC" in which:
        sog = np.hypot(v[:, 0], v[:, 1])
        # speed to 0.0005 kn, course to 0.005°: the velocity error is bounded by both
        tol = 0.0005 * KNOT + sog * np.radians(0.005) + 1e-9
        assert (np.abs(d["vel_enu_mps"][:, :2] - v[:, :2]).max(axis=1) <= tol).all()
    else:
        assert np.isnan(d["vel_enu_mps"]).all()
    assert np.isnan(d["vel_enu_mps"][:, 2]).all()


def test_decode_nmea_drops_undated_epochs_and_rejects_bad_checksum():
    t, lat, lon, h, v = _random_epochs(3, 5)
    gga = split_offsets(*nmea_sentences(t, lat, lon, h, v, which=("GGA",)))
    zda = split_offsets(*nmea_sentences(t[1:2], lat[1:2], lon[1:2], h[1:2], v[1:2], which=("ZDA",)))
    d = decode_nmea([gga[0], gga[1], zda[0], gga[2]])
    assert len(d["t_gps_ns"]) == 2  # epoch 0 had no date yet; epoch 1 is dated by its ZDA
    bad = gga[0][:-4] + b"00\r\n"
    with pytest.raises(HilnavError, match="NMEA sentence"):
        decode_nmea([bad])


# ------------------------------------------------------------------ fast kernel vs the reference formatter

_TIES_MIN = [59.999995, 59.9999949999, 59.99999500001, 0.000005, 0.0000049999, 30.000005, 12.345675]
_COG_DEG = [0.0, -0.0, 0.005, 0.004999, 90.0, 180.0, 270.0, 359.99, 359.995, 359.994999, 359.995001, 359.9999]


@st.composite
def _degrees(draw, lim: float) -> float:
    kind = draw(st.sampled_from(["any", "tie", "edge"]))
    if kind == "any":
        return draw(st.floats(-lim, lim, allow_nan=False))
    if kind == "edge":
        return draw(st.sampled_from([lim, -lim, 0.0, -0.0, 1e-12, -1e-12, lim - 1e-9, -lim + 1e-9]))
    d = draw(st.integers(0, int(lim) - 1))
    return draw(st.sampled_from([1.0, -1.0])) * (d + draw(st.sampled_from(_TIES_MIN)) / 60.0)


_value = st.one_of(
    st.floats(-1e4, 1e4, allow_nan=False),
    st.floats(-9e15, 9e15, allow_nan=False),  # huge, still an exact int64 count of 1e-3
    st.integers(-10**6, 10**6).map(lambda k: (k + 0.5) / 1000),  # x.xxx5 ties
    st.integers(-10**6, 10**6).map(lambda k: (k + 0.5) / 100),
    st.sampled_from([0.0, -0.0, -0.004, -0.005, 0.005, 0.05, -0.05, 0.0005]),
)


@st.composite
def _batch(draw):
    n = draw(st.integers(1, 6))
    t0 = draw(
        st.one_of(
            st.integers(-(2**62), 2**62 - 10**11),  # the whole allowed range (±2**62 ns)
            st.just(gps_from_datetime(dt.datetime(2026, 12, 31, 23, 59, 59, 990000))),
            st.just(gps_from_datetime(dt.datetime(1999, 12, 31, 23, 59, 59))),
        )
    )
    t = t0 + np.cumsum(draw(st.lists(st.integers(0, 10**10), min_size=n, max_size=n)))
    lat = np.radians([draw(_degrees(90.0)) for _ in range(n)])
    lon = np.radians([draw(_degrees(180.0)) for _ in range(n)])
    spd = np.array(draw(st.lists(st.floats(0, 300), min_size=n, max_size=n)))
    cog = np.radians([draw(st.one_of(st.floats(-720, 720), st.sampled_from(_COG_DEG))) for _ in range(n)])
    up = draw(st.lists(st.floats(-50, 50), min_size=n, max_size=n))
    v = np.stack([spd * np.sin(cog), spd * np.cos(cog), up], axis=1)
    v[np.array(spd) == 0, :2] = draw(st.sampled_from([0.0, -0.0]))
    arr = lambda s: np.array(draw(st.lists(s, min_size=n, max_size=n)))  # noqa: E731
    kw = dict(
        which=tuple(draw(st.lists(st.sampled_from(SENTENCES), min_size=1, max_size=7))),
        talker=draw(st.sampled_from(["GP", "GN", "GL", "GA", "BD", "QZ"])),
        leap_s=draw(st.integers(0, 100)),
        quality=arr(st.sampled_from([0, 1, 2, 4, 5, 6])),
        num_sv=arr(st.integers(0, 99)),
        hdop=arr(_value),
        geoid_sep_m=arr(_value),
        sigma_enu_m=np.abs(np.array(draw(st.lists(_value, min_size=3 * n, max_size=3 * n))).reshape(n, 3)),
        rms_m=arr(_value),
    )
    return (t, lat, lon, arr(_value), v), kw


@settings(max_examples=200, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(_batch())
def test_fast_sentences_byte_identical_to_reference(batch):
    args, kw = batch
    buf, off = nmea_sentences(*args, **kw)
    ref, ref_off = _nmea_sentences_reference(*args, **kw)
    assert buf == ref
    assert off.dtype == np.int64 and np.array_equal(off, ref_off)
    assert len(off) == len(args[0]) * len(kw["which"])


def test_fast_sentences_byte_identical_on_a_long_flight():
    """Bulk path as rendering uses it: 2000 epochs at 10 Hz across midnight, every sentence type."""
    t, lat, lon, h, v = _random_epochs(2000, 7)
    t = t[0] + np.arange(2000) * 100_000_000
    for which, talker in ((SENTENCES, "GN"), (("RMC", "GGA"), "GP"), (("ZDA",), "GA")):
        kw = dict(which=which, talker=talker, leap_s=18, quality=4, num_sv=12, sigma_enu_m=(0.02, 0.03, 0.05))
        buf, off = nmea_sentences(t, lat, lon, h, v, **kw)
        ref, ref_off = _nmea_sentences_reference(t, lat, lon, h, v, **kw)
        assert buf == ref and np.array_equal(off, ref_off)
    assert b",14,12,2026,00,00*" in buf and b",15,12,2026,00,00*" in buf  # the flight crossed midnight


def test_unused_fields_are_not_checked_and_out_of_range_values_raise():
    t, lat, lon, h, v = _random_epochs(4, 8)
    v[:, 2] = np.nan  # decoded recordings carry no vertical velocity; no sentence uses it
    kw = dict(which=("RMC", "ZDA"), hdop=np.nan, rms_m=np.inf)
    assert nmea_sentences(t, lat, lon, h, v, **kw)[0] == _nmea_sentences_reference(t, lat, lon, h, v, **kw)[0]
    huge = h.copy()
    huge[2] = 1e17  # 1e19 cm does not fit an int64 count: the old formatter printed garbage digits
    with pytest.raises(HilnavError, match=r"h_msl_m\[2\].*range"):
        nmea_sentences(t, lat, lon, huge, v, which=("GGA",))
    nmea_sentences(t, lat, lon, huge, v, which=("RMC",))  # altitude only goes into GGA
    bad_v = v.copy()
    bad_v[1, 0] = np.nan
    with pytest.raises(HilnavError, match=r"vel_enu_mps\[1\]: non-finite"):
        nmea_sentences(t, lat, lon, h, bad_v, which=("VTG",))
    bad_v[1, 0] = 1e300
    with pytest.raises(HilnavError, match=r"vel_enu_mps.*\[1\]"):
        nmea_sentences(t, lat, lon, h, bad_v, which=("RMC",))
    with pytest.raises(HilnavError, match=r"sigma_enu_m\[0\]"):
        nmea_sentences(t, lat, lon, h, v, which=("GST",), sigma_enu_m=(1e17, 1.0, 1.0))
    with pytest.raises(HilnavError, match="which: name at least one"):
        nmea_sentences(t, lat, lon, h, v, which=())
    with pytest.raises(HilnavError, match="talker"):
        nmea_sentences(t, lat, lon, h, v, talker="ΓΔ")
    with pytest.raises(HilnavError, match="leap_s"):
        nmea_sentences(t, lat, lon, h, v, leap_s=-1)
    for t_bad in (2**62 + 1, -(2**63)):
        with pytest.raises(HilnavError, match=r"t_gps_ns\[3\]: .* outside"):
            nmea_sentences(np.array([*t[:3], t_bad]), lat, lon, h, v)
    with pytest.raises(HilnavError, match="num_sv"):
        nmea_sentences(t, lat, lon, h, v, num_sv=100)
    with pytest.raises(HilnavError, match=r"lat_rad/lon_rad"):
        nmea_sentences(t, lat, lon + 4.0, h, v)
    buf, off = nmea_sentences(t[:0], lat[:0], lon[:0], h[:0], v[:0])
    assert buf == b"" and off.dtype == np.int64 and off.shape == (0,)


def test_fast_sentences_exact_bytes_at_field_edges():
    """Independent of the reference: literal expected fields where rounding carries or signs vanish."""
    t = np.array([gps_from_datetime(dt.datetime(2099, 12, 31, 23, 59, 59, 994999), leap_s=0) + 1000] * 3)
    lat = np.radians([-(12 + 59.999995 / 60), -1e-12, 90.0])
    lon = np.radians([-180.0, 179.9999999999, -0.0])
    cog = np.radians([359.995, 359.994999, 0.0])
    v = np.stack([10 * KNOT * np.sin(cog), 10 * KNOT * np.cos(cog), np.zeros(3)], axis=1)
    buf, off = nmea_sentences(
        t, lat, lon, np.array([-0.004, -0.005001, 1e16]), v, which=("GGA", "RMC", "VTG", "GST", "ZDA"),
        talker="GN", leap_s=0, quality=np.array([0, 5, 6]), num_sv=np.array([0, 7, 99]),
        hdop=np.array([0.05, 0.15, 99.94]), geoid_sep_m=-0.0, sigma_enu_m=(2.0, 1.0, 0.125), rms_m=-0.005,
    )  # fmt: skip
    s = [p[: p.index(b"*")] for p in split_offsets(buf, off)]
    # 23:59:59.995 rounds (ties up) into the next day, month, year and century; 0.05 → 0.0 (tie to even)
    assert s[0] == b"$GNGGA,000000.00,1300.00000,S,18000.00000,W,0,00,0.0,0.00,M,0.00,M,,"
    assert s[1] == b"$GNRMC,000000.00,V,1300.00000,S,18000.00000,W,10.000,000.00,010100,,,N"
    assert s[2] == b"$GNVTG,000.00,T,,M,10.000,N,18.520,K,N"  # 359.995° → 360.00 → 000.00
    assert s[3] == b"$GNGST,000000.00,0.00,2.00,1.00,90.0,1.00,2.00,0.12"  # 0.125 → 0.12: ties to even
    assert s[4] == b"$GNZDA,000000.00,01,01,2100,00,00"
    assert s[5] == b"$GNGGA,000000.00,0000.00000,S,18000.00000,E,5,07,0.2,-0.01,M,0.00,M,,"
    assert s[7] == b"$GNVTG,359.99,T,,M,10.000,N,18.520,K,F"
    assert s[10] == b"$GNGGA,000000.00,9000.00000,N,00000.00000,E,6,99,99.9,10000000000000000.00,M,0.00,M,,"
    assert all(int(p[-4:-2], 16) == nmea_checksum(p[1:-5]) for p in split_offsets(buf, off))


def test_widest_fields_fit_the_preallocated_bound():
    """Largest magnitudes the range checks let through: output equals the reference and stays in bound."""
    from daq.nmea_format import CODES, max_sentence_len

    n = 2
    t = np.array([-(2**62), 2**62])
    big2 = np.array([-9.2e16, 9.2e16])  # |x|·100 just below 2**63
    v = np.array([[2.5e15, 0.0, 0.0], [0.0, -2.5e15, 0.0]])  # ground speed in km/h·1000 just below 2**63
    kw = dict(
        talker="GN", leap_s=100, quality=6, num_sv=99, hdop=np.array([-9.2e17, 9.2e17]), geoid_sep_m=big2,
        sigma_enu_m=np.abs(np.stack([big2, big2, big2], axis=1)), rms_m=big2,
    )  # fmt: skip
    args = (t, np.radians([-90.0, 90.0]), np.radians([-180.0, 180.0]), big2, v)
    out = {}
    for w in SENTENCES:
        buf, off = nmea_sentences(*args, which=(w,), **kw)
        assert buf == _nmea_sentences_reference(*args, which=(w,), **kw)[0]
        lens = np.diff(np.append(off, len(buf)))
        assert len(lens) == n and lens.max() <= max_sentence_len(CODES[w])
        out[w] = buf
    assert b",-92000000000000000.00,M,-92000000000000000.00,M,," in out["GGA"]  # altitude, separation
    assert b",-920000000000000000.0," in out["GGA"]  # HDOP
    assert b",9000.00000,N,18000.00000,E," in out["GGA"] and b",9000.00000,S,18000.00000,W," in out["GGA"]


@HYP
@given(
    st.integers(0, 1000),
    st.lists(
        st.tuples(
            st.integers(0, 79), st.sampled_from(["cut", "flip", "drop_tail", "dup"]), st.integers(0, 10**6)
        ),
        max_size=8,
    ),
    st.lists(st.integers(0, 6000), max_size=8),
)
def test_splitter_cut_and_flipped_messages(seed, damage, cuts):
    """Messages cut short, with a flipped bit, losing their tail or doubled: every untouched message is
    recovered exactly at its offset, no damaged one is accepted, the libraries parse every accepted
    piece, and chunked feeding gives the same result."""
    from pyubx2 import UBXReader

    msgs, _ = _mixed_stream(seed % 7)
    how = {k: (op, x) for k, op, x in damage}
    pieces, intact, damaged = [], [], []
    for k, m in enumerate(msgs):
        op, x = how.get(k, ("", 0))
        if op == "cut":  # the line/frame stops early and the next message follows
            pieces.append(m[: 1 + x % (len(m) - 1)])
            damaged.append(len(pieces) - 1)
        elif op == "flip":
            b = bytearray(m)
            b[x % len(b)] ^= 1 << (x % 8)
            pieces.append(bytes(b))
            damaged.append(len(pieces) - 1)
        elif op == "drop_tail":
            pieces.append(m[:-2])
            damaged.append(len(pieces) - 1)
        elif op == "dup":
            pieces.append(m)
            intact.append(len(pieces) - 1)
            pieces.append(m)
            intact.append(len(pieces) - 1)
        else:
            pieces.append(m)
            intact.append(len(pieces) - 1)
    stream = b"".join(pieces)
    starts = np.concatenate([[0], np.cumsum([len(p) for p in pieces])]).tolist()
    whole, stats = split_gnss(stream)
    by_off = {p.offset: p.data for p in whole}
    for i in intact:  # a cut/flipped neighbour never takes an intact message with it
        assert by_off.get(starts[i]) == pieces[i]
    assert stats.bytes_skipped + sum(len(p.data) for p in whole) == len(stream)
    for p in whole:
        if p.kind == "nmea":
            assert parse_nmea(p.data.rstrip(b"\r\n")) is not None
        else:
            assert UBXReader.parse(p.data, validate=1) is not None
    for i in damaged:  # one flipped bit or a cut never passes either checksum/length check
        assert by_off.get(starts[i]) != pieces[i]
    sp = GnssSplitter()
    bounds = sorted({min(c, len(stream)) for c in cuts} | {0, len(stream)})
    got = [p for a, b in itertools.pairwise(bounds) for p in sp.feed(stream[a:b])] + sp.finish()
    assert got == whole and sp.stats == stats
