"""HG1700-style serial codec: wire layout, round trips, carry quantisation, resynchronising decoder."""

from __future__ import annotations

import itertools
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from daq.hg1700 import (
    CONTROL_LEN,
    INERTIAL_LEN,
    Hg1700Decoder,
    Hg1700Encoder,
    decode_buffer,
    encode_counts,
    encode_frames,
    inertial_mask,
)
from daq.imu_profile import PROFILES, AxisMap, get_profile, profile_from_config, quantize_with_carry
from nav.constants import FT
from nav.exceptions import HilnavError

HYP = settings(max_examples=80, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
P = get_profile("hg1700-ag58")


def _signals(n: int, first_slot: int = 0, seed: int = 0):
    rng = np.random.default_rng(seed)
    m = int(inertial_mask(first_slot, n).sum())
    return (
        rng.normal(0, 1.0, (n, 3)),
        rng.normal(0, 20.0, (n, 3)),
        rng.normal(0, 0.01, (m, 3)),
        rng.normal(0, 0.2, (m, 3)),
    )


def _frames_of(buf: bytes, offsets: np.ndarray) -> list[bytes]:
    ends = [*offsets[1:].tolist(), len(buf)]
    return [buf[a:b] for a, b in zip(offsets.tolist(), ends, strict=True)]


def ref_decode(b: bytes) -> tuple[list[int], dict[str, int]]:
    """Byte-by-byte reference parser with the documented counter definitions (test oracle)."""
    i, n = 0, len(b)
    acc: list[int] = []
    c = {"checksum_errors": 0, "bytes_skipped": 0, "resyncs": 0, "truncated": 0}
    in_gap = False
    while i < n:
        if b[i] == 0x0E and (i + 1 == n or b[i + 1] in (1, 2)):
            ln = 0 if i + 1 == n else (20 if b[i + 1] == 1 else 44)
            if ln == 0 or i + ln > n:
                c["truncated"] += 1
            else:
                w = struct.unpack(f"<{ln // 2}H", b[i : i + ln])
                if sum(w[:-1]) & 0xFFFF == w[-1]:
                    acc.append(i)
                    in_gap = False
                    i += ln
                    continue
                c["checksum_errors"] += 1
        c["bytes_skipped"] += 1
        if not in_gap:
            c["resyncs"] += 1
        in_gap = True
        i += 1
    return acc, c


# ------------------------------------------------------------------------------ wire layout


def test_all_zero_control_message_test_vector():
    z = np.zeros((1, 3), np.int64)
    buf, off = encode_counts(z, z, np.zeros((0, 3)), np.zeros((0, 3)), 0, 0)
    assert buf == bytes.fromhex("0e01" + "00" * 16 + "0e01")
    assert off.tolist() == [0]


def test_layout_pattern_status_words_and_checksums():
    n = 24
    enc = Hg1700Encoder("hg1700-ag58", status1=0x0004, status2a=0x0007, status2b=31)
    rate, acc, dth, dv = _signals(n)
    buf, off = enc.encode(rate, acc, dth, dv)
    frames = _frames_of(buf, off)
    assert len(frames) == n
    assert [len(f) for f in frames] == [INERTIAL_LEN if k % 6 == 5 else CONTROL_LEN for k in range(n)]
    for k, f in enumerate(frames):
        w = struct.unpack(f"<{len(f) // 2}H", f)
        assert sum(w[:-1]) & 0xFFFF == w[-1]  # 16-bit word sum
        assert f[0] == 0x0E and f[1] == (2 if k % 6 == 5 else 1)
        r = struct.unpack("<3h", f[2:8])
        a = struct.unpack("<3h", f[8:14])
        s1, s2 = struct.unpack("<2H", f[14:18])
        assert np.array_equal(r, np.rint(rate[k] / P.rate_lsb_rad_s))
        assert np.array_equal(a, np.rint(acc[k] / P.accel_lsb_mps2))
        assert s1 & 3 == k % 4 and s1 & ~3 == 0x0004
        assert s2 == (0x0007 if k % 2 == 0 else 0x8000 | 31)
        if k % 6 == 5:
            d = struct.unpack("<6i", f[18:42])
            assert len(d) == 6


def test_profiles_scale_factors():
    assert P.dtheta_lsb_rad == 2.0**-33
    assert P.dv_lsb_mps == 2.0**-27 * 0.3048
    assert get_profile("hg1700-ag62").dv_lsb_mps == 2.0**-26 * 0.3048
    assert get_profile("HG4930").dv_lsb_mps == 2.0**-27 * FT
    assert P.rate_lsb_rad_s == 5.7220458984375e-4
    assert P.accel_lsb_mps2 == 0.011162109375
    with pytest.raises(HilnavError, match="hg1700-ag58, hg1700-ag62, hg4930"):
        get_profile("hg1701")


def test_frame_schedule_is_integer_exact():
    k = np.array([0, 1, 600, 600 * 3600 * 10 + 1])
    t = P.frame_time_ns(k, t0_ns=5)
    assert t.tolist() == [5, 5 + 1_666_666, 5 + 1_000_000_000, 5 + 36_000 * 10**9 + 1_666_666]


def test_axis_map_and_config():
    am = AxisMap.from_spec(["+y", "-x", "+z"])
    body = np.array([[1.0, 2.0, 3.0]])
    nat = am.to_native(body)
    assert nat.tolist() == [[2.0, -1.0, 3.0]]
    assert np.allclose(am.to_body(nat), body)
    assert np.allclose(am.matrix() @ body[0], nat[0])
    assert am.spec() == ("+y", "-x", "+z")
    prof = profile_from_config({"profile": "hg1700-ag62", "axes": ["+y", "-x", "+z"]}, where="imu.toml:[imu]")
    assert prof.axes == am and prof.dv_lsb_mps == PROFILES["hg1700-ag62"].dv_lsb_mps
    with pytest.raises(HilnavError, match=r"imu.toml:\[imu\].axes\[1\]"):
        profile_from_config({"profile": "hg1700-ag58", "axes": ["+x", "+q", "+z"]}, where="imu.toml:[imu]")
    rate = np.array([[0.1, 0.2, 0.3]] * 6)
    fr, _ = decode_buffer(
        encode_frames(am.to_native(rate), rate, np.zeros((1, 3)), np.zeros((1, 3)))[0], prof
    )
    assert np.abs(fr.to_body(fr.rate_rps) - rate).max() <= 0.5 * prof.rate_lsb_rad_s
    with pytest.raises(HilnavError, match="exactly once"):
        AxisMap.from_spec(["+x", "-x", "+z"])
    with pytest.raises(HilnavError, match="unknown key"):
        profile_from_config({"profile": "hg4930", "rate": 3})
    with pytest.raises(HilnavError, match=r"imu\.profile.*allowed"):
        profile_from_config({"profile": "ln200"})


# ------------------------------------------------------------------------------ quantisation


def test_quantize_with_carry_no_drift_and_blockwise_identical():
    x = np.full((1000, 3), 0.3 * 2.0**-33)
    c, r = quantize_with_carry(x, 2.0**-33)
    assert c.sum(axis=0).tolist() == [300, 300, 300]  # the running sum of 0.3 LSB
    assert np.trunc(x / 2.0**-33).sum() == 0  # truncation would lose all of it
    assert np.all(np.abs(r) <= 0.5)
    rng = np.random.default_rng(3)
    y = rng.normal(0, 1e-3, (5000, 3))
    c1, r1 = quantize_with_carry(y, 2.0**-33)
    parts, res = [], np.zeros(3)
    for a, b in ((0, 7), (7, 1999), (1999, 2000), (2000, 5000)):
        cp, res = quantize_with_carry(y[a:b], 2.0**-33, res)
        parts.append(cp)
    assert np.array_equal(np.concatenate(parts), c1) and np.allclose(res, r1)
    # cumulative error never exceeds half an LSB
    err = np.cumsum(c1, axis=0) - np.cumsum(y / 2.0**-33, axis=0)
    assert np.abs(err).max() <= 0.5 + 1e-6


def test_roundtrip_within_half_lsb_and_carry():
    n = 6 * 500 + 3
    rate, acc, dth, dv = _signals(n, seed=1)
    fr, st = decode_buffer(encode_frames(rate, acc, dth, dv)[0])
    assert st.frames == n and st.checksum_errors == st.bytes_skipped == st.counter_gaps == 0
    assert np.abs(fr.rate_rps - rate).max() <= 0.5 * P.rate_lsb_rad_s
    assert np.abs(fr.accel_mps2 - acc).max() <= 0.5 * P.accel_lsb_mps2
    ii = fr.is_inertial
    assert np.all(np.isnan(fr.dtheta_rad[~ii]))
    cum = np.cumsum(fr.dtheta_counts[ii].astype(np.int64), axis=0) - np.cumsum(dth / P.dtheta_lsb_rad, axis=0)
    assert np.abs(cum).max() <= 0.5 + 1e-6
    cum = np.cumsum(fr.dv_counts[ii].astype(np.int64), axis=0) - np.cumsum(dv / P.dv_lsb_mps, axis=0)
    assert np.abs(cum).max() <= 0.5 + 1e-6
    fr2, _ = decode_buffer(encode_frames(rate, acc, dth, dv, carry=False)[0])
    assert np.abs(fr2.dtheta_rad[ii] - dth).max() <= 0.5 * P.dtheta_lsb_rad
    assert np.abs(fr2.dv_mps[ii] - dv).max() <= 0.5 * P.dv_lsb_mps


def test_chunked_encoder_matches_one_call_and_offsets():
    n = 6 * 40
    rate, acc, dth, dv = _signals(n, first_slot=4, seed=2)
    whole, off = encode_frames(rate, acc, dth, dv, first_slot=4)
    enc = Hg1700Encoder(first_slot=4)
    out, slot, ii = [], 0, 0
    for size in (1, 5, 7, 100, 127):
        m = int(inertial_mask(4 + slot, size).sum())
        b, o = enc.encode(
            rate[slot : slot + size], acc[slot : slot + size], dth[ii : ii + m], dv[ii : ii + m]
        )
        assert o[0] == 0 and len(o) == size
        out.append(b)
        slot, ii = slot + size, ii + m
    assert b"".join(out) == whole
    fr, _ = decode_buffer(whole)
    assert np.array_equal(fr.offset, off)
    assert np.array_equal(fr.counter, (4 + np.arange(n)) % 4)


def test_encoder_rejects_bad_input():
    rate, acc, dth, dv = _signals(12)
    bad = rate.copy()
    bad[7, 1] = 40.0  # beyond the i16 rate range (±18.75 rad/s)
    with pytest.raises(HilnavError, match=r"rate_counts\[7\]"):
        encode_frames(bad, acc, dth, dv)
    with pytest.raises(HilnavError, match="dtheta_rad: expected shape"):
        encode_frames(rate, acc, dth[:1], dv)
    nan = acc.copy()
    nan[3, 0] = np.nan
    with pytest.raises(HilnavError, match=r"accel_mps2\[3\]"):
        encode_frames(rate, nan, dth, dv)
    with pytest.raises(HilnavError, match="allowed"):
        encode_frames(rate, acc, dth, dv, profile="nope")


def test_powerup_pattern_then_data():
    enc = Hg1700Encoder()
    b0, _ = enc.powerup(12)
    rate, acc, dth, dv = _signals(12, first_slot=12)
    b1, _ = enc.encode(rate, acc, dth, dv)
    fr, st = decode_buffer(b0 + b1)
    assert st.frames == 24 and st.powerup_frames == 12 and st.counter_gaps == 0
    assert np.all(fr.rate_counts[:12] == 0x5555) and np.all(
        fr.dtheta_counts[:12][fr.is_inertial[:12]] == 0x55555555
    )
    assert np.all((fr.status1[:12] & 0x000C) == 0)  # power-up BIT
    assert np.all(fr.powerup[:12]) and not np.any(fr.powerup[12:])
    assert np.all(np.isnan(fr.rate_rps[:12])) and np.all(np.isfinite(fr.rate_rps[12:]))


# ------------------------------------------------------------------------------ decoder


def test_bit_flip_truncation_garbage_exact_counters():
    n = 36
    rate = np.full((n, 3), 0.01)
    acc = np.full((n, 3), 1.0)
    m = int(inertial_mask(0, n).sum())
    buf, off = encode_frames(rate, acc, np.full((m, 3), 1e-5), np.full((m, 3), 1e-3))
    frames = _frames_of(buf, off)
    assert not any(0x0E in f[2:] for f in frames)  # no accidental headers inside frames
    f3 = bytearray(frames[3])
    f3[5] ^= 0x10  # bit flip in rate data → checksum error
    f11 = frames[11][:30]  # truncated inertial frame
    garbage = bytes([0x55, 0xAA, 0x00, 0x01, 0x02])
    stream = b"".join([*frames[:3], bytes(f3), *frames[4:11], f11, garbage, *frames[12:]])
    fr, st = decode_buffer(stream)
    assert st.frames == n - 2
    assert st.checksum_errors == 2  # frame 3, and cut frame 11 read as 44 B running into the garbage
    assert st.resyncs == 2
    assert st.bytes_skipped == len(f3) + len(f11) + len(garbage)
    assert st.counter_gaps == 2
    expect = [bytes(f) for k, f in enumerate(frames) if k not in (3, 11)]
    got = [
        stream[o : o + (44 if i else 20)]
        for o, i in zip(fr.offset.tolist(), fr.is_inertial.tolist(), strict=True)
    ]
    assert got == expect


def test_streaming_equals_whole_buffer_4k_chunks():
    rate, acc, dth, dv = _signals(6 * 400, seed=5)
    buf, _ = encode_frames(rate, acc, dth, dv)
    rng = np.random.default_rng(9)
    noisy = bytearray(buf)
    for p in rng.integers(0, len(buf), 30):
        noisy[p] ^= 1 << int(rng.integers(0, 8))
    noisy = bytes(noisy)
    whole, st = decode_buffer(noisy)
    dec = Hg1700Decoder()
    parts = [dec.feed(noisy[i : i + 4096]) for i in range(0, len(noisy), 4096)]
    parts.append(dec.finish())
    got = type(whole).concat(parts, P)
    assert np.array_equal(got.offset, whole.offset) and np.array_equal(got.dv_counts, whole.dv_counts)
    assert dec.stats == st
    ref_off, ref = ref_decode(noisy)
    assert whole.offset.tolist() == ref_off
    assert {k: getattr(st, k) for k in ref} == ref
    assert st.frames < 6 * 400 and st.checksum_errors > 0


@HYP
@given(st.binary(min_size=0, max_size=600))
def test_random_bytes_match_reference(data):
    fr, st = decode_buffer(data)
    ref_off, ref = ref_decode(data)
    assert fr.offset.tolist() == ref_off
    assert {k: getattr(st, k) for k in ref} == ref
    lens = np.where(fr.is_inertial, INERTIAL_LEN, CONTROL_LEN)
    assert st.bytes_skipped + int(lens.sum()) == len(data)


@st.composite
def mutated_streams(draw):
    n = draw(st.integers(6, 40))
    first = draw(st.integers(0, 11))
    seed = draw(st.integers(0, 2**32 - 1))
    rate, acc, dth, dv = _signals(n, first, seed)
    buf, off = encode_frames(rate, acc, dth, dv, first_slot=first)
    frames = _frames_of(buf, off)
    pieces, intact = [], []
    for f in frames:
        op = draw(st.sampled_from(["keep"] * 5 + ["flip", "cut", "garbage", "drop"]))
        if op == "flip":
            fb = bytearray(f)
            fb[draw(st.integers(0, len(f) - 1))] ^= 1 << draw(st.integers(0, 7))
            pieces.append(bytes(fb))
        elif op == "cut":
            pieces.append(f[: draw(st.integers(1, len(f) - 1))])
        elif op == "garbage":
            pieces.append(draw(st.binary(min_size=1, max_size=30)))
            pieces.append(f)
            intact.append(len(pieces) - 1)
        elif op == "keep":
            pieces.append(f)
            intact.append(len(pieces) - 1)
    return pieces, intact


@HYP
@given(mutated_streams(), st.lists(st.integers(0, 3000), max_size=8))
def test_mutated_streams_chunked_feeding(case, cuts):
    pieces, intact = case
    stream = b"".join(pieces)
    starts = np.concatenate([[0], np.cumsum([len(p) for p in pieces])]).tolist()
    whole, st_ = decode_buffer(stream)
    ref_off, ref = ref_decode(stream)
    assert whole.offset.tolist() == ref_off
    assert {k: getattr(st_, k) for k in ref} == ref
    got = set(whole.offset.tolist())
    # every intact frame is recovered (a false header in garbage could steal one only on a
    # 16-bit checksum match; derandomized examples make that deterministic)
    assert {starts[i] for i in intact} <= got
    dec = Hg1700Decoder()
    bounds = sorted({min(c, len(stream)) for c in cuts} | {0, len(stream)})
    parts = [dec.feed(stream[a:b]) for a, b in itertools.pairwise(bounds)]
    parts.append(dec.finish())
    assert sum(len(p) for p in parts) == len(whole)
    assert np.concatenate([p.offset for p in parts]).tolist() == whole.offset.tolist()
    assert dec.stats == st_
    assert dec.pending == 0


def test_counter_gap_counts_each_drop():
    rate, acc, dth, dv = _signals(60, seed=8)
    buf, off = encode_frames(rate, acc, dth, dv)
    frames = _frames_of(buf, off)
    drop = {4, 17, 30, 31, 40, 41, 42, 43}  # 1, 1, 2 in a row, 4 in a row (invisible to a 2-bit counter)
    _, st = decode_buffer(b"".join(f for k, f in enumerate(frames) if k not in drop))
    assert st.frames == 60 - len(drop) and st.bytes_skipped == 0 and st.resyncs == 0
    assert st.counter_gaps == 3


def test_fused_encoder_matches_the_numpy_steps() -> None:
    """Hg1700Encoder.encode runs one compiled pass; the numpy steps (taken when status1 is given)
    are its oracle: the same bytes, offsets, residuals and slot counter over consecutive blocks,
    with and without carry, from any first slot, including values on exact half-LSB ties."""
    rng = np.random.default_rng(11)
    for trial in range(60):
        first, carry = int(rng.integers(0, 12)), bool(trial % 2)
        fused, steps = (Hg1700Encoder(first_slot=first, carry=carry) for _ in range(2))
        for _ in range(3):
            n = int(rng.integers(1, 30))
            m = int(inertial_mask(fused.next_slot, n).sum())
            rate, acc = rng.normal(0, 0.5, (n, 3)), rng.normal(0, 10.0, (n, 3))
            dth, dv = rng.normal(0, 1e-4, (m, 3)), rng.normal(0, 1e-2, (m, 3))
            if trial % 3 == 0:  # ties: half-LSB multiples in every field
                rate = (rng.integers(-99, 99, (n, 3)) + 0.5) * P.rate_lsb_rad_s
                dth = (rng.integers(-99, 99, (m, 3)) + 0.5) * P.dtheta_lsb_rad
            a = fused.encode(rate, acc, dth, dv)
            b = steps.encode(rate, acc, dth, dv, status1=steps.status1)
            assert a[0] == b[0] and np.array_equal(a[1], b[1])
            assert np.array_equal(fused.residual, steps.residual) and fused.next_slot == steps.next_slot
    enc = Hg1700Encoder()
    z6, z1 = np.zeros((6, 3)), np.zeros((1, 3))
    with pytest.raises(HilnavError, match=r"rate_rps\[2\]: non-finite"):
        enc.encode(np.where(np.arange(6)[:, None] == 2, np.nan, z6), z6, z1, z1)
    with pytest.raises(HilnavError, match=r"accel_counts\[0\].*outside the field range"):
        enc.encode(z6, np.full((6, 3), 1e9), z1, z1)
    with pytest.raises(HilnavError, match=r"dtheta_counts\[0\].*outside the field range"):
        enc.encode(z6, z6, np.full((1, 3), 1e3), z1)
    assert enc.next_slot == 0 and not enc.residual.any()  # a refused block changes nothing
