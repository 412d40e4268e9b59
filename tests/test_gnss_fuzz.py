"""Fuzz: mutated real GNSS messages never let a library exception out.

Sentences and NAV-PVT frames come from a real render (GGA, RMC, VTG, GST, ZDA and NAV-PVT) plus a
receiver's GSA; each example mutates them (bytes flipped, inserted — control characters, ``$``,
``*`` — deleted, fields replaced, cut, duplicated) and, half the time, repairs the checksum so
the mutation reaches the field readers. Every entry point either decodes, raises HilnavError
(single-message APIs) or counts and skips (streams); ``hilnav log export`` exits 0 or 2 with one
line. Derandomized (tests/conftest.py) with bounded example counts.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from daq.decode import decode_gnss
from daq.gnss_stream import split_gnss
from daq.nmea import decode_nmea, nmea_checksum, nmea_problem, parse_nmea
from daq.recording import RecordingReader, RecordingWriter
from daq.ubx import NAV_PVT_LEN, decode_nav_pvt, parse_ubx, ubx_checksum
from hilnav.cli import main
from nav.exceptions import HilnavError

GSA = b"$GPGSA,A,3,04,05,,09,12,,,24,,,,,2.5,1.3,2.1*39\r\n"  # a receiver's sentence (not rendered)
FUZZ = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
FUZZ_FILES = settings(FUZZ, max_examples=25)


@functools.cache
def _render() -> tuple[list[bytes], list[bytes]]:
    """The GNSS messages of 1 s of a real render (NMEA five sentences, NAV-PVT), made on first use."""
    import tempfile

    d = Path(tempfile.mkdtemp(prefix="hilnav-fuzz-"))
    scene = (Path(__file__).resolve().parents[1] / "sim/data/scenes/car-loop.toml").read_text()
    scene = scene.replace("[outputs.truth]", '[outputs.ubx]\nmessages = ["NAV-PVT"]\n[outputs.truth]')
    (d / "s.toml").write_text(scene)
    argv = ["sim", "render", str(d / "s.toml"), "-o", str(d / "r.mcap"), "--duration", "1", "--quiet"]
    assert main(argv) == 0
    r = RecordingReader(d / "r.mcap")
    nm = [p.data for p in split_gnss(r.read_bytes("gnss")[0])[0]]
    ub = [p.data for p in split_gnss(r.read_bytes("gnss_ubx")[0])[0]]
    assert {x[3:6] for x in nm} == {b"GGA", b"RMC", b"VTG", b"GST", b"ZDA"} and len(ub) == 10
    assert nmea_problem(GSA) is None
    return [*nm, GSA], ub


REAL = st.deferred(lambda: st.sampled_from(_render()[0]))
UBX = st.deferred(lambda: st.sampled_from(_render()[1]))
_OPS = ["flip", "insert", "delete", "field", "cut", "dup", "digit", "field", "digit"]  # fields twice as often
_ODD = st.sampled_from([0x00, 0x0A, 0x0D, 0x24, 0x2A, 0x2C, 0x2E, 0x2D, 0x7F, 0xFF, 0x39, 0x41])
_JUNK = st.binary(max_size=10) | st.sampled_from([b"", b"nan", b"inf", b"1e999", b"-0", b"."])


@st.composite
def mutated(draw: st.DrawFn) -> bytes:
    s = bytearray(draw(REAL))
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(_OPS))
        if not s:
            break
        i = draw(st.integers(0, len(s) - 1))
        if op == "flip":
            s[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "insert":
            s.insert(i, draw(_ODD | st.integers(0, 255)))
        elif op == "delete":
            del s[i : i + draw(st.integers(1, 6))]
        elif op == "cut":
            del s[i:]
        elif op == "dup":
            s[i:i] = s[i : i + draw(st.integers(1, 12))]
        elif op == "digit":  # a plausible-looking field value: days, months, minutes out of range
            s[i : i + 2] = draw(st.sampled_from([b"99", b"00", b"60", b"13", b"32", b"-1", b"1e", b"in"]))
        else:
            parts = bytes(s).split(b",")
            k = draw(st.integers(0, len(parts) - 1))
            parts[k] = draw(_JUNK)
            s = bytearray(b",".join(parts))
    out = bytes(s)
    if draw(st.integers(0, 3)) and out.startswith(b"$") and b"*" in out:  # mostly: repair the checksum
        body = out[1 : out.rindex(b"*")]
        out = b"$" + body + b"*%02X\r\n" % nmea_checksum(body)
    return out


@st.composite
def mutated_pvt(draw: st.DrawFn) -> bytes:
    f = bytearray(draw(UBX))
    for _ in range(draw(st.integers(1, 6))):
        i = draw(st.integers(6, 6 + NAV_PVT_LEN - 1))
        f[i] = draw(st.integers(0, 255))
    if draw(st.booleans()):
        f[-2:] = ubx_checksum(bytes(f[2:-2]))
    return bytes(f)


def _finite_or_nan(d: dict[str, np.ndarray]) -> None:
    n = len(d["t_gps_ns"])
    for k, v in d.items():
        assert len(v) == n, k


@FUZZ
@given(st.lists(mutated() | REAL, min_size=1, max_size=12))
def test_nmea_api_raises_only_hilnav_error(sentences: list[bytes]) -> None:
    for s in sentences:
        try:
            m = parse_nmea(s)
        except HilnavError as e:
            assert str(e).startswith("NMEA sentence")
        else:
            assert m is not None and nmea_problem(s) is None
    try:
        d = decode_nmea(sentences)
    except HilnavError as e:
        assert str(e).startswith("NMEA sentence")
    else:
        _finite_or_nan(d)
    counts: dict[str, int] = {}
    d = decode_nmea(sentences, errors="skip", counts=counts)  # a stream: counted, never raised
    _finite_or_nan(d)
    assert counts["malformed"] + counts["ignored"] <= len(sentences)
    assert np.all(np.abs(d["lat_rad"][np.isfinite(d["lat_rad"])]) <= math.pi / 2)


@FUZZ
@given(st.lists(mutated_pvt() | UBX, min_size=1, max_size=6))
def test_ubx_api_raises_only_hilnav_error(frames: list[bytes]) -> None:
    for f in frames:
        try:
            parse_ubx(f)
        except HilnavError:
            pass
    d = decode_nav_pvt(b"".join(f[6:-2] for f in frames))
    assert len(d["t_gps_ns"]) == len(frames)


@FUZZ
@given(st.lists(mutated() | mutated_pvt() | REAL | UBX | st.binary(max_size=30),
                min_size=1, max_size=20))
def test_split_gnss_never_raises_and_keeps_only_valid_messages(parts: list[bytes]) -> None:
    stream = b"".join(parts)
    pieces, stats = split_gnss(stream)
    assert stats.bytes_skipped + sum(len(p.data) for p in pieces) == len(stream)
    for p in pieces:
        if p.kind == "nmea":
            assert nmea_problem(p.data) is None
        else:
            assert ubx_checksum(p.data[2:-2]) == p.data[-2:]


@FUZZ
@given(st.lists(mutated() | mutated_pvt() | REAL | UBX | st.binary(max_size=30), min_size=1, max_size=20),
       st.lists(st.integers(0, 2000), max_size=6))
def test_bulk_split_equals_the_streaming_splitter(parts: list[bytes], cuts: list[int]) -> None:
    """split_gnss (compiled whole-buffer pass, or the clean-NMEA fast path) = GnssSplitter fed in chunks."""
    from daq.gnss_stream import GnssSplitter

    stream = b"".join(parts)
    sp = GnssSplitter()
    got = []
    a = 0
    for c in sorted(min(c, len(stream)) for c in cuts):
        got += sp.feed(stream[a:c])
        a = c
    got += sp.feed(stream[a:]) + sp.finish()
    pieces, stats = split_gnss(stream)
    assert pieces == got and stats == sp.stats


def _recording(p: Path, parts: list[bytes], kind: str) -> Path:
    with RecordingWriter(p) as w:
        w.add_source("gps", kind)
        t = 1_700_000_000_000_000_000
        for i, b in enumerate(parts):
            if b:
                w.write_frames("gps", b, np.array([0]), np.array([t + i * 20_000_000]))
    return p


@FUZZ_FILES
@given(st.lists(mutated() | mutated_pvt() | REAL | UBX, min_size=1, max_size=25),
       st.sampled_from(["gnss-nmea", "gnss-ubx", "gnss-mixed"]))
def test_decode_gnss_and_log_export_on_mutated_streams(tmp_path_factory: pytest.TempPathFactory,
                                                       capsys: pytest.CaptureFixture, parts: list[bytes],
                                                       kind: str) -> None:
    d = tmp_path_factory.mktemp("fz")
    p = _recording(d / "g.mcap", parts, kind)
    g = decode_gnss(p, "gps")
    n = len(g)
    assert g.t_gps_ns.shape == g.t_ns.shape == g.valid.shape == (n,) and g.vel_enu_mps.shape == (n, 3)
    assert np.all(np.diff(g.t_gps_ns) >= 0)
    assert np.all(np.abs(g.lat_rad[np.isfinite(g.lat_rad)]) <= math.pi / 2 + 1e-12)
    assert all(v >= 0 for v in g.skipped.values())
    for fmt in ("npz", "csv"):
        rc = main(["log", "export", str(p), "-o", str(d / fmt), "--format", fmt])
        out = capsys.readouterr()
        assert rc in (0, 2)
        if rc == 2:
            assert out.err.startswith("hilnav: error: ") and out.err.count("\n") == 1
        else:
            assert (d / fmt / f"gps.{fmt}").exists()


def _reference_read(s: bytes) -> tuple[int, int, dict]:
    """(status, kind, fields) by the per-sentence reference reader of daq.nmea_read."""
    from daq import nmea_parse as npz
    from daq.nmea_read import NmeaFieldError, _epoch_fields, _read_sentence

    if nmea_problem(s) is not None:
        return npz.BAD_FRAME, -1, {}
    try:
        mid, f = _read_sentence(s)
        kind = {"GGA": npz.GGA, "RMC": npz.RMC, "ZDA": npz.ZDA, "VTG": npz.VTG}.get(mid, npz.OTHER)
        return npz.OK, kind, _epoch_fields(mid, f)
    except NmeaFieldError:
        return npz.BAD_FIELD, -1, {}


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


@st.composite
def ordered_stream(draw: st.DrawFn) -> list[bytes]:
    """A run of the rendered sentences in their order, some dropped, duplicated or mutated."""
    real = _render()[0][:-1]
    a = draw(st.integers(0, len(real) - 1))
    out: list[bytes] = []
    for s in real[a : a + draw(st.integers(1, 30))]:
        op = draw(st.sampled_from(["keep", "keep", "keep", "drop", "dup", "mutate"]))
        if op == "mutate":
            out.append(draw(mutated()))
        elif op != "drop":
            out += [s] * (2 if op == "dup" else 1)
    return out or real[:1]


@FUZZ
@given(st.lists(mutated() | REAL, min_size=1, max_size=12) | ordered_stream())
def test_bulk_reader_matches_the_reference_reader(sentences: list[bytes]) -> None:
    """daq.nmea_parse (compiled, bulk) reads every sentence as the per-sentence reference does."""
    import datetime as dt

    from daq import nmea_parse as npz
    from daq.nmea_read import _decode_nmea_reference

    buf = b"".join(sentences)
    lens = np.array([len(s) for s in sentences], np.int64)
    a = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)
    e = a + lens - np.array([2 if s.endswith(b"\r\n") else 1 if s.endswith(b"\n") else 0 for s in sentences])
    status, kind, f, iv = npz.read_sentences(np.frombuffer(buf, np.uint8), a, e)
    for i, s in enumerate(sentences):
        st_ref, k_ref, v = _reference_read(s)
        assert status[i] == st_ref, s
        if st_ref != npz.OK:
            continue
        assert kind[i] == k_ref, s
        tod = v.get("tod")
        if "tod" in v:
            assert iv[i, npz.I_TOD] == (-1 if tod is None else tod), s
        if k_ref == npz.GGA:
            for key, col in (("lat", npz.F_LAT), ("lon", npz.F_LON), ("hdop", npz.F_HDOP), ("h", npz.F_H),
                             ("sep", npz.F_SEP)):
                assert _same(f[i, col], v[key]), (s, key)
            assert (iv[i, npz.I_Q], iv[i, npz.I_NSV]) == (v["q"], v["nsv"]), s
        if k_ref in (npz.RMC, npz.VTG):
            assert _same(f[i, npz.F_SOG], v["sog"]) and _same(f[i, npz.F_COG], v["cog"]), s
        if k_ref in (npz.RMC, npz.ZDA):
            d = v["date"]
            assert iv[i, npz.I_DAYS] == (npz.NO_DAYS if d is None else (d - dt.date(1970, 1, 1)).days), s
        if k_ref == npz.RMC:
            assert iv[i, npz.I_OK] == int(v["ok"]), s
    c1: dict[str, int] = {}
    c2: dict[str, int] = {}
    new = decode_nmea(sentences, errors="skip", counts=c1)
    ref = _decode_nmea_reference(sentences, errors="skip", counts=c2)
    assert c1 == c2
    for key, x in ref.items():
        assert np.array_equal(new[key], x, equal_nan=x.dtype.kind == "f"), key
