"""CAN profile: shipped DBC, numpy packer bit-exact with cantools, round trips, python-can virtual bus."""

from __future__ import annotations

import uuid

import can
import cantools
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from daq.can_profile import BUILTIN_DBC, CanFrames, CanProfile, MessagePacker, from_messages, to_messages
from nav.constants import FT
from nav.exceptions import HilnavError

HYP = settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])

CUSTOM_DBC = """VERSION ""

NS_ :

BS_:

BU_: IMU

BO_ 2566852606 MOTO_EXT: 8 IMU
 SG_ M_A : 7|12@0- (0.5,-3) [-1027|1020.5] "" IMU
 SG_ M_B : 11|4@0+ (1,0) [0|15] "" IMU
 SG_ M_C : 23|32@0- (1,0) [-2147483648|2147483647] "" IMU
 SG_ L_D : 56|8@1+ (0.25,10) [10|73.75] "" IMU

BO_ 512 SHORT_STD: 3 IMU
 SG_ DTH : 0|12@1- (0.001,0) [-2.048|2.047] "rad" IMU
 SG_ DV : 12|12@1- (0.01,0) [-20.48|20.47] "ft/s" IMU

BO_ 513 STAT_STD: 1 IMU
 SG_ CNT : 0|4@1+ (1,0) [0|15] "" IMU
"""


@pytest.fixture(scope="module")
def prof() -> CanProfile:
    return CanProfile()


def _random_raw(p: MessagePacker, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return {k: rng.integers(*p.raw_range(k), endpoint=True, size=n) for k in p.signals}


def _cantools_bytes(msg, raw: dict[str, np.ndarray], i: int) -> bytes:
    phys = {
        k: int(v[i]) * msg.get_signal_by_name(k).scale + msg.get_signal_by_name(k).offset
        for k, v in raw.items()
    }
    return msg.encode(phys, scaling=True, padding=False, strict=False)


def test_builtin_dbc_layout(prof):
    db = prof.db
    ids = {m.name: m.frame_id for m in db.messages}
    assert ids == {
        "HG_RATE": 0x120,
        "HG_ACCEL": 0x121,
        "HG_DELTA_X": 0x123,
        "HG_DELTA_Y": 0x124,
        "HG_DELTA_Z": 0x125,
        "HG_STATUS": 0x126,
    }
    dx = db.get_message_by_name("HG_DELTA_X")
    s = dx.get_signal_by_name("DELTA_ANGLE_X")
    assert (s.start, s.length, s.byte_order, s.is_signed, s.scale) == (0, 32, "little_endian", True, 2.0**-33)
    s = dx.get_signal_by_name("DELTA_VELOCITY_X")
    assert (s.start, s.length, s.scale) == (32, 32, 2.0**-27 * FT)
    text = BUILTIN_DBC.read_text()
    assert "little-endian" in text and "1 Mbit/s" in text and "0.3048" in text
    assert prof.inertial_messages == ["HG_DELTA_X", "HG_DELTA_Y", "HG_DELTA_Z", "HG_STATUS"]
    assert prof.control_messages == ["HG_RATE", "HG_ACCEL"]
    assert all(m.comment for m in db.messages)


@HYP
@given(st.integers(0, 2**32 - 1))
def test_packer_bit_exact_with_cantools_builtin(seed):
    rng = np.random.default_rng(seed)
    prof = CanProfile()
    for name, p in prof.packers.items():
        msg = prof.db.get_message_by_name(name)
        raw = _random_raw(p, rng, 8)
        data = p.encode_raw(raw)
        for i in range(8):
            want = _cantools_bytes(msg, raw, i)
            assert data[i, : msg.length].tobytes() == want
            assert not data[i, msg.length :].any()
            dec = msg.decode(want, scaling=False)
            got = p.decode_raw(data[i : i + 1])
            assert {k: int(v[0]) for k, v in got.items()} == dec


@HYP
@given(st.integers(0, 2**32 - 1))
def test_packer_bit_exact_custom_dbc_motorola_extended_offsets(seed):
    db = cantools.database.load_string(CUSTOM_DBC, database_format="dbc")
    rng = np.random.default_rng(seed)
    for msg in db.messages:
        p = MessagePacker(msg)
        raw = _random_raw(p, rng, 6)
        data = p.encode_raw(raw)
        for i in range(6):
            assert data[i, : msg.length].tobytes() == _cantools_bytes(msg, raw, i)
        # physical encode: random values in range, cantools' round-half-even included
        phys = {}
        for s in msg.signals:
            lo, hi = p.raw_range(s.name)
            phys[s.name] = (rng.uniform(lo, hi, 6)) * s.scale + s.offset
        data = p.encode(phys)
        for i in range(6):
            want = msg.encode({k: float(v[i]) for k, v in phys.items()}, scaling=True, strict=False)
            assert data[i, : msg.length].tobytes() == want
            d = msg.decode(want)
            got = p.decode(data[i : i + 1])
            for k in d:
                assert got[k][0] == pytest.approx(d[k], rel=0, abs=1e-12)


def test_round_half_even_like_cantools():
    db = cantools.database.load_string(CUSTOM_DBC, database_format="dbc")
    msg = db.get_message_by_name("SHORT_STD")
    p = MessagePacker(msg)
    # 0.0125/0.01 = 1.25 → 1; 0.025/0.01 = 2.5 → 2 (half-even), 0.035/0.01 = 3.5 → 4
    for v in (0.0125, 0.025, 0.035, -0.025):
        data = p.encode({"DTH": np.array([0.0]), "DV": np.array([v])})
        assert data[0, :3].tobytes() == msg.encode({"DTH": 0.0, "DV": v})


def test_inertial_roundtrip_carry_and_status(prof):
    rng = np.random.default_rng(4)
    m = 2000
    dth = rng.normal(0, 0.01, (m, 3))
    dv = rng.normal(0, 0.2, (m, 3))
    t = 1_000_000 + np.arange(m, dtype=np.int64) * 10_000_000
    fr = prof.encode_inertial(dth, dv, first_cycle=254, t_ns=t)
    assert len(fr) == 4 * m
    assert fr.arb_id[:8].tolist() == [0x123, 0x124, 0x125, 0x126] * 2
    assert fr.dlc[:4].tolist() == [8, 8, 8, 5]
    d = prof.decode_inertial(fr)
    assert d["complete"].all() and np.array_equal(d["t_ns"], t)
    assert d["counter"][:3].tolist() == [254, 255, 0]
    assert np.array_equal(d["status1"] & 3, (254 + np.arange(m)) % 4)
    assert d["status2"][:2].tolist() == [0x0001, 0x8000 | 25]
    lsb_a, lsb_v = 2.0**-33, 2.0**-27 * FT
    cum = np.cumsum(np.rint(d["dtheta_rad"] / lsb_a), axis=0) - np.cumsum(dth / lsb_a, axis=0)
    assert np.abs(cum).max() <= 0.5 + 1e-6
    cum = np.cumsum(np.rint(d["dv_mps"] / lsb_v), axis=0) - np.cumsum(dv / lsb_v, axis=0)
    assert np.abs(cum).max() <= 0.5 + 1e-6
    d2 = prof.decode_inertial(prof.encode_inertial(dth, dv, carry=False))
    assert np.abs(d2["dtheta_rad"] - dth).max() <= 0.5 * lsb_a
    assert np.abs(d2["dv_mps"] - dv).max() <= 0.5 * lsb_v


def test_blockwise_inertial_encoding_equals_one_call(prof):
    rng = np.random.default_rng(5)
    dth, dv = rng.normal(0, 0.01, (300, 3)), rng.normal(0, 0.2, (300, 3))
    whole = prof.encode_inertial(dth, dv)
    res = np.zeros((2, 3))
    parts = [
        prof.encode_inertial(dth[a:b], dv[a:b], first_cycle=a, residual=res)
        for a, b in ((0, 1), (1, 150), (150, 300))
    ]
    assert np.array_equal(CanFrames.concat(parts).data, whole.data)


def test_control_frames_and_lost_frames(prof):
    rng = np.random.default_rng(6)
    rate, acc = rng.normal(0, 1, (60, 3)), rng.normal(0, 20, (60, 3))
    fr = prof.encode_control(rate, acc, first_slot=250)
    d = prof.decode_control(fr)
    assert np.abs(d["rate_rps"] - rate).max() <= 0.5 * 2.0**-20 * 600
    assert np.abs(d["accel_mps2"] - acc).max() <= 0.5 * 2.0**-14 * 600 * FT
    assert d["rate_counter"][:7].tolist() == [250, 251, 252, 253, 254, 255, 0]
    inert = prof.encode_inertial(rng.normal(0, 0.01, (10, 3)), rng.normal(0, 0.2, (10, 3)))
    keep = np.ones(len(inert), bool)
    keep[4 * 3 + 1] = False  # cycle 3 loses its Y frame
    mixed = CanFrames.concat([inert.take(np.flatnonzero(keep)), fr])
    di = prof.decode_inertial(mixed)
    assert di["complete"].tolist() == [k != 3 for k in range(10)]
    assert np.isnan(di["dtheta_rad"][3, 1]) and np.isfinite(di["dtheta_rad"][3, [0, 2]]).all()


def test_virtual_bus_send_receive(prof):
    rng = np.random.default_rng(7)
    fr = prof.encode_inertial(
        rng.normal(0, 0.01, (25, 3)),
        rng.normal(0, 0.2, (25, 3)),
        t_ns=np.arange(25, dtype=np.int64) * 10_000_000,
    )
    channel = f"hilnav-test-{uuid.uuid4().hex}"
    with (
        can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) as tx,
        can.Bus(interface="virtual", channel=channel) as rx,
    ):
        for msg in to_messages(fr):
            tx.send(msg)
        got = []
        while len(got) < len(fr):
            m = rx.recv(timeout=2.0)
            assert m is not None, "frame lost on the virtual bus"
            got.append(m)
        assert rx.recv(timeout=0.01) is None
    back = from_messages(got)
    assert np.array_equal(back.arb_id, fr.arb_id) and np.array_equal(back.data, fr.data)
    assert np.array_equal(back.dlc, fr.dlc) and not back.is_extended.any()
    assert np.array_equal(back.t_ns, fr.t_ns)
    a, b = prof.decode_inertial(back), prof.decode_inertial(fr)
    assert np.array_equal(a["dtheta_rad"], b["dtheta_rad"]) and np.array_equal(a["dv_mps"], b["dv_mps"])


def test_user_dbc_with_mapping_and_factor(tmp_path):
    path = tmp_path / "mine.dbc"
    path.write_text(CUSTOM_DBC)
    prof = CanProfile(
        path,
        {
            "delta_angle_x": ("SHORT_STD", "DTH"),
            "delta_velocity_x": ("SHORT_STD", "DV", FT),
            "counter": ("STAT_STD", "CNT"),
        },
    )
    dth = np.array([[0.5, 0, 0], [-0.25, 0, 0], [0.001, 0, 0]])
    dv = np.array([[1.0, 0, 0], [-2.0, 0, 0], [0.3048, 0, 0]])  # m/s, sent as ft/s
    fr = prof.encode_inertial(dth, dv, first_cycle=14, carry=False)
    assert fr.arb_id.tolist() == [512, 513] * 3 and fr.dlc.tolist() == [3, 1] * 3
    d = prof.decode_inertial(fr)
    assert d["counter"].tolist() == [14, 15, 0]
    assert np.abs(d["dv_mps"][:, 0] - dv[:, 0]).max() <= 0.005 * FT
    assert np.abs(d["dtheta_rad"][:, 0] - dth[:, 0]).max() <= 0.0005
    assert np.isnan(d["dtheta_rad"][:, 1]).all()
    ext = MessagePacker(
        cantools.database.load_string(CUSTOM_DBC, database_format="dbc").get_message_by_name("MOTO_EXT")
    )
    assert ext.is_extended and ext.frame_id == 0x18FF0FFE


def test_errors(tmp_path, prof):
    with pytest.raises(HilnavError, match="not found"):
        CanProfile(tmp_path / "none.dbc")
    bad = tmp_path / "bad.dbc"
    bad.write_text("BO_ what is this\n")
    with pytest.raises(HilnavError, match="invalid DBC"):
        CanProfile(bad)
    with pytest.raises(HilnavError, match="unknown field 'delta_theta_x'"):
        CanProfile(None, {"delta_theta_x": ("HG_DELTA_X", "DELTA_ANGLE_X")})
    with pytest.raises(HilnavError, match="no message 'HG_NOPE'"):
        CanProfile(None, {"delta_angle_x": ("HG_NOPE", "DELTA_ANGLE_X")})
    with pytest.raises(HilnavError, match="no signal 'DA'"):
        CanProfile(None, {"delta_angle_x": ("HG_DELTA_X", "DA")})
    with pytest.raises(HilnavError, match=r"HG_DELTA_X.DELTA_ANGLE_X\[1\]: raw value"):
        prof.encode_inertial(np.array([[0.0, 0, 0], [1.0, 0, 0]]), np.zeros((2, 3)))
    with pytest.raises(HilnavError, match="must both be"):
        prof.encode_inertial(np.zeros((2, 3)), np.zeros((3, 3)))


@HYP
@given(
    st.lists(
        st.tuples(
            st.sampled_from([0x120, 0x121, 0x122, 0x123, 0x124, 0x125, 0x126, 0x7FF]),
            st.binary(min_size=8, max_size=8),
            st.integers(0, 8),
            st.booleans(),
        ),
        max_size=60,
    )
)
def test_decoding_arbitrary_frames_matches_cantools_per_frame(frames):
    """Random ids, DLCs and id types: a frame counts only with the message's id type and a DLC holding
    the message; a message repeating in the open cycle starts a new one (review issue 3 #3: the
    last one used to win, merging two cycles into one that looked complete)."""
    prof = CanProfile()
    n = len(frames)
    dlc = np.array([f[2] if f[3] else 8 for f in frames], np.uint8)  # half the frames keep DLC 8
    ext = np.array([f[3] and f[2] % 2 == 1 for f in frames], bool)
    fr = CanFrames(
        np.array([f[0] for f in frames], np.uint32),
        dlc,
        np.frombuffer(b"".join(f[1] for f in frames), np.uint8).reshape(n, 8).copy(),
        ext,
        np.arange(n, dtype=np.int64),
    )
    d = prof.decode_inertial(fr)
    length = {prof.packers[m].frame_id: prof.packers[m].length for m in prof.inertial_messages}
    # reference: walk the frames; 0x123..0x125 fill the open cycle in order, a frame not after the
    # open cycle's last one starts a new cycle (a byte-identical repeat of the last is a duplicate)
    cycles, cur, last = [], {}, None
    for i, a in enumerate(fr.arb_id.tolist()):
        if a in (0x123, 0x124, 0x125, 0x126) and not ext[i] and dlc[i] >= length[a]:
            if last is not None and a <= last:
                if a == last and fr.data[cur[a]].tobytes() == fr.data[i].tobytes():
                    continue
                cycles.append(cur)
                cur = {}
            cur[a] = i
            last = a
            if a == 0x126:
                cycles.append(cur)
                cur, last = {}, None
    if cur:
        cycles.append(cur)
    assert len(d.get("complete", [])) == len(cycles)
    for c, cyc in enumerate(cycles):
        assert d["complete"][c] == (len(cyc) == 4)
        for axis, mid in enumerate((0x123, 0x124, 0x125)):
            a = "XYZ"[axis]
            if mid in cyc:
                ref = prof.db.decode_message(mid, fr.data[cyc[mid]].tobytes())
                assert d["dtheta_rad"][c, axis] == ref[f"DELTA_ANGLE_{a}"]
                assert d["dv_mps"][c, axis] == ref[f"DELTA_VELOCITY_{a}"]
            else:
                assert np.isnan(d["dtheta_rad"][c, axis])
        if 0x126 in cyc:
            ref = prof.db.decode_message(0x126, fr.data[cyc[0x126]].tobytes()[:5])
            assert (d["counter"][c], d["status1"][c], d["status2"][c]) == (
                ref["COUNTER"],
                ref["STATUS1"],
                ref["STATUS2"],
            )
            assert d["t_ns"][c] == cyc[0x126]
        else:
            assert d["t_ns"][c] == -1


def _cycles(prof: CanProfile, m: int, seed: int):
    rng = np.random.default_rng(seed)
    dth = rng.normal(0, 1e-4, (m, 3))
    dv = rng.normal(0, 1e-3, (m, 3))
    fr = prof.encode_inertial(dth, dv, carry=False)
    return fr, prof.decode_inertial(fr)


def test_lost_status_frame_never_merges_two_cycles_and_short_dlc_is_missing():
    """Review issue 3 #3 repro: status of cycle 0 dropped → was 2 cycles, both complete."""
    prof = CanProfile()
    fr, clean = _cycles(prof, 3, 1)
    keep = np.ones(len(fr), bool)
    keep[3] = False  # HG_STATUS of cycle 0
    d = prof.decode_inertial(fr.take(np.flatnonzero(keep)))
    assert d["complete"].tolist() == [False, True, True]
    assert d["counter"][1:].tolist() == [1, 2]
    assert np.array_equal(d["dtheta_rad"], clean["dtheta_rad"]) and np.array_equal(
        d["dv_mps"], clean["dv_mps"]
    )
    short = fr.take(np.arange(len(fr)))
    short.dlc[4] = 2  # HG_DELTA_X of cycle 1 with DLC 2: missing, not Δv = 0
    d2 = prof.decode_inertial(short)
    assert d2["complete"].tolist() == [True, False, True] and np.isnan(d2["dtheta_rad"][1, 0])
    # a whole cycle lost: the counter gap says so
    d3 = prof.decode_inertial(fr.take(np.r_[0:4, 8:12]))
    assert d3["counter"].tolist() == [0, 2] and d3["counter_gap"].tolist() == [0, 1]


@HYP
@given(st.integers(0, 2**32 - 1), st.floats(0, 0.3), st.floats(0, 0.3), st.floats(0, 0.3))
def test_drops_duplicates_reorders_recover_every_intact_cycle(seed, p_drop, p_dup, p_reorder):
    """Random drops, adjacent duplicates and in-cycle reorders of a valid stream: every intact cycle in
    send order is recovered exactly; a complete cycle with no counter gap is exactly the true cycle of
    its counter (a reordered cycle is split, incomplete — never merged)."""
    prof = CanProfile()
    m = 21
    fr, clean = _cycles(prof, m, seed)
    rng = np.random.default_rng(seed)
    order, intact = [0, 1, 2, 3], [True]  # cycle 0 clean: the counter before any damage is known
    for k in range(1, m):
        idx = [4 * k + j for j in range(4)]
        moved = rng.random() < p_reorder
        if moved:
            idx[:3] = rng.permutation(idx[:3]).tolist()
        kept = [i for i in idx if rng.random() >= p_drop]
        intact.append(len(kept) == 4 and kept == sorted(kept))
        for i in kept:
            order.append(i)
            if rng.random() < p_dup:
                order.append(i)
    d = prof.decode_inertial(fr.take(np.array(order, np.int64)))
    comp = np.flatnonzero(d["complete"])
    got = {int(d["counter"][c]): c for c in comp}
    assert len(got) == len(comp)  # no counter twice
    for k in np.flatnonzero(intact):
        c = got[int(k)]
        assert np.array_equal(d["dtheta_rad"][c], clean["dtheta_rad"][k])
        assert np.array_equal(d["dv_mps"][c], clean["dv_mps"][k])
    for c in comp:
        if d["counter_gap"][c] == 0:
            k = int(d["counter"][c])
            assert np.array_equal(d["dtheta_rad"][c], clean["dtheta_rad"][k])
            assert np.array_equal(d["dv_mps"][c], clean["dv_mps"][k])


@HYP
@given(st.integers(0, 2**32 - 1), st.floats(0, 0.4))
def test_decode_control_with_drops_matches_the_clean_slots(seed, p_drop):
    prof = CanProfile()
    rng = np.random.default_rng(seed)
    n = 30
    fr = prof.encode_control(rng.normal(0, 0.1, (n, 3)), rng.normal(0, 2, (n, 3)))
    clean = prof.decode_control(fr)
    per = len(fr) // n
    keep = np.flatnonzero(rng.random(len(fr)) >= p_drop)
    d = prof.decode_control(fr.take(keep))
    intact = [k for k in range(n) if all(per * k + j in set(keep.tolist()) for j in range(per))]
    comp = {int(d["rate_counter"][c]): c for c in np.flatnonzero(d["complete"])}
    for k in intact:
        c = comp[k]
        assert np.array_equal(d["rate_rps"][c], clean["rate_rps"][k])
        assert np.array_equal(d["accel_mps2"][c], clean["accel_mps2"][k])
