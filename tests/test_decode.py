"""daq.decode / daq.schedule: decoded streams on the recording clock (rendered and synthetic recordings)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from daq.decode import decode_gnss, decode_imu, decode_recording, pick_gnss_source, piece_time
from daq.gnss_stream import split_gnss
from daq.recording import RecordingReader, RecordingWriter
from daq.schedule import assign_slots, envelope_fit, fitted_times
from hilnav.cli import main
from hilnav.testing import gnss_mixed_traffic, hg1700_traffic, nmea_traffic
from nav.exceptions import HilnavError

NS = 1_000_000_000
T0 = 1_700_000_000 * NS  # a logger's UTC clock


@pytest.fixture(scope="module")
def car(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """20 s of car-loop (HG1700 serial + CAN + NMEA, truth with errors) and a NAV-PVT copy of it."""
    d = tmp_path_factory.mktemp("car")
    scene = (Path(__file__).resolve().parents[1] / "sim/data/scenes/car-loop.toml").read_text()
    scene = scene.replace("[outputs.truth]", '[outputs.ubx]\nmessages = ["NAV-PVT"]\n[outputs.truth]')
    (d / "car.toml").write_text(scene)
    assert main(["sim", "render", str(d / "car.toml"), "-o", str(d / "car.mcap"), "--duration", "20",
                 "--quiet"]) == 0
    return d / "car.mcap"


def test_rendered_imu_times_are_interval_ends_and_match_the_truth(car: Path) -> None:
    r = RecordingReader(car)
    imu = decode_imu(r, "imu")
    err = r.read_truth("imu_errors")
    ideal = r.read_truth("ideal_imu")
    # the render sends the inertial message of frame f at (f+1)·10 ms: the END of its Δθ/Δv interval,
    # which is also the time of the truth rows of that interval
    assert np.array_equal(imu.t_ns, err["t_ns"]) and np.array_equal(imu.t_ns, ideal["t_ns"])
    assert imu.t_ns[0] == 10_000_000 and np.all(np.diff(imu.t_ns) == 10_000_000)
    lsb = 2.0**-33
    d = imu.dtheta_rad - ideal["dtheta_rad"] - err["gyro_dtheta_error_rad"]
    assert np.abs(d).max() <= lsb  # carry quantisation: within one LSB per frame
    assert np.abs(imu.dv_mps - ideal["dv_mps"] - err["accel_dv_error_mps"]).max() <= 2.0**-27 * 0.3048
    assert imu.dt_s == 0.01 and not imu.gap_before.any() and imu.profile == "hg1700-ag58"
    assert np.array_equal(imu.index, np.arange(len(imu)))
    c = imu.clock
    assert c is not None and c.offset_ns == 0 and c.drift_ppm == 0.0 and c.gaps == 0 and c.n == 6 * len(imu)
    assert c.residual_max_ns <= 1.0  # control slots are rounded to whole ns on the schedule
    # the CAN copy: the same increments at the same times (its cycle starts at the interval end)
    can = decode_imu(r, "imu_can")
    assert np.array_equal(can.t_ns, imu.t_ns) and np.array_equal(can.dtheta_rad, imu.dtheta_rad)
    assert np.array_equal(can.dv_mps, imu.dv_mps) and can.clock is not None and can.clock.residual_max_ns == 0


def test_rendered_gnss_epochs_carry_their_tag_on_the_scene_clock(car: Path) -> None:
    r = RecordingReader(car)
    tr = r.read_truth("gnss")
    for src, kind in (("gnss", 0), ("gnss_ubx", 1)):
        g = decode_gnss(r, src)
        assert np.array_equal(g.t_ns, tr["t_ns"]) and np.array_equal(g.t_gps_ns, tr["gps_ns"])
        # the satellite count the receiver reports is the render's constellation model's, epoch by epoch
        assert np.all(g.kind == kind) and g.valid.all() and np.array_equal(g.n_sat, tr["num_sv"])
        assert g.clock is not None and g.clock.drift_ppm == 0.0 and g.clock.residual_max_ns == 0.0
        # measured = truth + the rendered position noise (≤ a few m) and velocity noise
        dn = (g.lat_rad - tr["lat_rad"]) * 6.4e6
        assert np.abs(dn - tr["pos_noise_enu_m"][:, 1]).max() < 0.05
        dv = g.vel_enu_mps[:, :2] - tr["vel_enu_mps"][:, :2] - tr["vel_noise_enu_mps"][:, :2]
        assert np.abs(dv).max() < (0.01 if kind == 0 else 0.002)
        assert np.isnan(g.vel_enu_mps[:, 2]).all() == (kind == 0)
        assert sum(g.skipped.values()) == (len(g) if kind == 0 else 0)  # NMEA: the GST sentences are ignored
        assert g.skipped.get("nmea_ignored", 0) == (len(g) if kind == 0 else 0)


def test_decode_recording_picks_sources_and_lists_them_when_ambiguous(car: Path, tmp_path: Path) -> None:
    # NMEA and UBX of one receiver: NAV-PVT (3-D velocity with accuracy) is taken, and it says so
    d = decode_recording(car)
    assert d.gnss is not None and d.gnss.source == "gnss_ubx" and np.all(d.gnss.kind == 1)
    assert d.gnss_choice.startswith("preferred over gnss [gnss-nmea]") and "NAV-PVT" in d.gnss_choice
    n = decode_recording(car, gnss_source="gnss")  # the override
    assert n.gnss is not None and n.gnss.source == "gnss" and n.gnss_choice == "named by the caller"
    assert np.all(n.gnss.kind == 0) and len(n.gnss) == len(d.gnss)
    d = decode_recording(car, gnss_source="gnss_ubx")
    assert d.imu is not None and d.imu.source == "imu"  # the serial IMU beside its CAN copy
    assert d.gnss is not None and d.gnss.source == "gnss_ubx" and set(d.clocks) == {"imu", "gnss_ubx"}
    # a mixed stream ranks above NMEA; two of the best kind cannot be told apart: both listed
    two = _logged(tmp_path / "two.mcap", [], {"rx1": "gnss-ubx", "rx2": "gnss-ubx", "nm": "gnss-nmea"})
    with pytest.raises(HilnavError, match=r"3 GNSS sources \(rx1 \[gnss-ubx\], rx2 \[gnss-ubx\], "
                       r"nm \[gnss-nmea\]\) and 2 of them of the preferred kind gnss-ubx; name the one"):
        decode_recording(two)
    mixed = _logged(tmp_path / "mixed.mcap", [], {"nm": "gnss-nmea", "mx": "gnss-mixed"})
    assert pick_gnss_source(RecordingReader(mixed)) == (
        "mx", "preferred over nm [gnss-nmea]: a mixed stream may carry UBX NAV-PVT (3-D velocity and its "
        "accuracy) beside NMEA")
    assert pick_gnss_source(RecordingReader(two), "rx2") == ("rx2", "named by the caller")
    one = _logged(tmp_path / "one.mcap", [], {"nm": "gnss-nmea"})
    assert pick_gnss_source(RecordingReader(one)) == ("nm", "the recording's only GNSS source")
    assert d.metadata["recording.scene"] == "car-loop" and "gnss.lever_arm_b_m" not in d.metadata
    with pytest.raises(HilnavError, match="no source 'nope'"):
        decode_recording(car, imu_source="nope")
    with pytest.raises(HilnavError, match=r"source 'gnss' \[gnss-nmea\] is no IMU source"):
        decode_recording(car, imu_source="gnss")


def _logged(p: Path, reads: list[tuple[str, bytes, int]], kinds: dict[str, str],
            settings: dict[str, dict] | None = None) -> Path:
    with RecordingWriter(p) as w:
        for name, kind in kinds.items():
            w.add_source(name, kind, settings=(settings or {}).get(name, {}))
        for name, data, t in reads:
            w.write_frames(name, data, np.array([0]), np.array([t]))
    return p


def _polled_reads(byte_t: np.ndarray, stream: bytes, rng: np.random.Generator, name: str
                  ) -> list[tuple[str, bytes, int]]:
    """A logger polling a port: every 0.2–2.5 ms (and a 20–60 ms stall now and then) a read returns
    every byte sent by then, stamped 20 µs + exponential(30 µs) later."""
    reads, pos, tau = [], 0, int(byte_t[0])
    while pos < len(stream):
        stall = int(rng.uniform(2e7, 6e7)) if rng.random() < 0.005 else 0
        tau += int(rng.uniform(200_000, 2_500_000)) + stall
        end = int(np.searchsorted(byte_t, tau, side="right"))
        if end > pos:
            reads.append((name, stream[pos:end], tau + 20_000 + int(rng.exponential(30_000))))
            pos = end
    return reads


def test_logged_serial_reads_split_frames_jitter_and_a_lost_frame(tmp_path: Path) -> None:
    """A polled 921.6 kBd port (reads end anywhere, stalls), one inertial frame lost, the device's
    clock 50 ppm fast: the schedule, the lost frame and the drift come back."""
    data, off = hg1700_traffic(600 * 10)  # 10 s of slots
    ends = np.append(off[1:], len(data))
    drop = 6 * 300 + 5  # the inertial message of frame 300
    keep = np.ones(len(off), bool)
    keep[drop] = False
    nominal = ((np.arange(len(off)) + 1) * NS) // 600  # slot ends on the device's clock
    t_end = T0 + 123_456 + np.rint(nominal * (1 + 50e-6)).astype(np.int64)  # on the host clock
    stream = b"".join(data[a:b] for a, b, k in zip(off, ends, keep, strict=True) if k)
    ln = (ends - off)[keep]
    # byte j of a frame of L bytes leaves (L − 1 − j) byte times (10 bit at 921600 Bd) before its end
    within = np.concatenate([np.arange(n)[::-1] for n in ln])
    byte_t = np.repeat(t_end[keep], ln) - (within * 10 * NS) // 921_600
    rng = np.random.default_rng(5)
    reads = _polled_reads(byte_t, stream, rng, "imu")
    assert len({len(b) for _, b, _ in reads}) > 20  # reads of many sizes, frames split across them
    p = _logged(tmp_path / "s.mcap", reads, {"imu": "imu-serial"}, {"imu": {"profile": "hg1700-ag58"}})
    imu = decode_imu(p, "imu")
    assert len(imu) == 999 and imu.gap_before.sum() == 1 and imu.gap_before[300]
    assert np.array_equal(imu.index, np.delete(np.arange(1000), 300))
    assert imu.skipped["inertial_lost"] == 1 and imu.skipped["slots_lost"] == 1
    e = imu.t_ns - np.delete(t_end[5::6], 300)
    assert e.min() >= 0 and e.max() < 150_000  # never before the frame ended, at most the fastest read after
    assert np.all(imu.receive_t_ns >= imu.t_ns - 1)  # the lower envelope (to the ns it is rounded to)
    assert imu.clock is not None and imu.clock.drift_ppm == pytest.approx(50.0, abs=5.0)
    assert imu.clock.offset_ns - (T0 + 123_456) < 150_000


def test_schedule_long_loss_beyond_the_counter_and_a_logger_stall() -> None:
    """13 inertial cycles lost (the counter wraps: only the receive times tell) and a 0.5 s stall
    that delays reads but loses nothing."""
    k_true = np.arange(6 * 400)
    lost = (k_true >= 6 * 100) & (k_true < 6 * 113)
    k_true = k_true[~lost]
    ins = k_true % 6 == 5
    t = T0 + ((k_true + 1) * NS) // 600
    rng = np.random.default_rng(1)
    rx = t + rng.integers(20_000, 800_000, len(t))
    stall = (t > T0 + 2 * NS) & (t < T0 + int(2.5 * NS))
    rx[stall] = T0 + int(2.5 * NS) + 1_000_000  # the logger slept: everything in one late read
    rx = np.maximum.accumulate(rx)
    k, bad = assign_slots(k_true % 4, ins, rx, modulus=4, every=6, rate_hz=600)
    assert bad == 0 and np.array_equal(k - k[0], k_true - k_true[0])
    fit = envelope_fit(((k + 1) * NS) // 600, rx)
    tt = fitted_times(fit, ((k + 1) * NS) // 600)
    assert np.abs(tt - t).max() < 100_000 and np.all(tt - t >= 0)
    # two counter periods (12 slots) lost right after the stall: found by the envelope too
    k2 = np.concatenate([k_true[:700], k_true[712:]])
    rx2 = np.concatenate([rx[:700], rx[712:]])
    s2, _ = assign_slots(k2 % 4, k2 % 6 == 5, rx2, modulus=4, every=6, rate_hz=600)
    assert np.array_equal(s2 - s2[0], k2 - k2[0])


def test_envelope_fit_exact_schedule_and_offset_only() -> None:
    x = np.arange(0, 10 * NS, 10_000_000, dtype=np.int64)
    fit = envelope_fit(x, x + 5)
    assert (fit.offset_ns, fit.drift_ppm, fit.residual_rms_ns) == (5, 0.0, 0.0)
    assert np.array_equal(fitted_times(fit, x), x + 5)
    one = envelope_fit(x[:1], x[:1] + 7)
    assert one.offset_ns == 7 and one.n == 1
    empty = envelope_fit(x[:0], x[:0])
    assert empty.n == 0


def test_mixed_nmea_and_ubx_epochs_merge_and_map_to_the_logger_clock(tmp_path: Path) -> None:
    stream = gnss_mixed_traffic(50)  # per 10 Hz epoch: GGA + RMC + NAV-PVT
    pieces, _ = split_gnss(stream)
    t_gps0 = 1_400_000_000 * NS
    reads = []
    for i, q in enumerate(pieces):  # each message read on its own, 2 ms after its epoch + 1 ms per message
        ep = i // 3
        reads.append(("gps", q.data, T0 + ep * 100_000_000 + 2_000_000 + (i % 3) * 1_000_000))
    p = _logged(tmp_path / "g.mcap", reads, {"gps": "gnss-mixed"})
    g = decode_gnss(p, "gps")
    assert len(g) == 50 and np.all(g.kind == 1)  # one row per epoch, the NAV-PVT's values
    assert np.array_equal(g.t_gps_ns, t_gps0 + np.arange(50) * 100_000_000)
    assert np.array_equal(g.receive_t_ns, T0 + np.arange(50) * 100_000_000 + 2_000_000)
    assert np.array_equal(g.t_ns, g.receive_t_ns)  # exact: the first message of each epoch, no jitter
    assert g.clock is not None and g.clock.offset_ns == T0 + 2_000_000 - t_gps0
    assert np.allclose(g.h_ell_m, 165.0) and not np.isnan(g.vel_enu_mps).any()


def test_nmea_only_epochs_and_no_velocity_up(tmp_path: Path) -> None:
    data, _ = nmea_traffic(30)
    p = _logged(tmp_path / "n.mcap", [("gps", data, T0)], {"gps": "gnss-nmea"})
    g = decode_gnss(p, "gps")
    assert len(g) == 30 and np.all(g.kind == 0) and np.isnan(g.vel_enu_mps[:, 2]).all()
    assert np.allclose(g.vel_enu_mps[:, :2], [8.0, 12.0], atol=1e-3)
    assert g.clock is not None and g.clock.n == 30


@pytest.mark.parametrize(
    "bad",
    [
        b"$GPZDA,100433.90,03,26,2026,00,00*6B\r\n",  # checksum-valid, month 26
        b"$\nGPZDA,100244.40,01,06,2026,00,00*60\r\n",  # checksum over the bytes fails, LF inside
        b"hello\r\n",
        b"$GPGGA,1$2345.00,4807.038,N*00\r\n",
    ],
)
def test_export_counts_and_skips_the_bad_sentences(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                   bad: bytes) -> None:
    good, _ = nmea_traffic(10)
    p = _logged(tmp_path / "b.mcap", [("gps", good[:300] + bad + good[300:], T0)], {"gps": "gnss-nmea"})
    assert main(["log", "export", str(p), "-o", str(tmp_path / "x")]) == 0
    fix = np.load(tmp_path / "x" / "gps_fix.npz")
    assert fix["t_gps_ns"].size in (9, 10)  # the sentence the bad bytes cut may take its epoch along
    g = decode_gnss(p, "gps")
    assert sum(g.skipped[k] for k in ("nmea_bad", "nmea_malformed", "bytes_skipped")) >= 1
    capsys.readouterr()


def test_can_imu_cycles_lost_beyond_the_counter_period_and_jittered_receive_times(tmp_path: Path) -> None:
    """CAN cycles received with host jitter; one cycle lost, and 3.01 s lost (the 8-bit counter wraps)."""
    from daq.can_profile import CanProfile

    prof = CanProfile()
    m = 1200
    rng = np.random.default_rng(9)
    dth, dv = rng.normal(0, 1e-4, (m, 3)), rng.normal(0, 1e-3, (m, 3))
    k = len(prof.inertial_messages)
    t_send = T0 + (np.arange(m, dtype=np.int64) + 1)[:, None] * 10_000_000 + np.arange(k) * 135_000
    fr = prof.encode_inertial(dth, dv, carry=False, t_ns=t_send.reshape(-1))
    lost = np.zeros(m, bool)
    lost[100] = True
    lost[500:801] = True  # 301 cycles: more than one counter period (256)
    keep = np.repeat(~lost, k)
    fr = fr.take(np.flatnonzero(keep))
    rx = np.maximum.accumulate(fr.t_ns + rng.integers(30_000, 2_000_000, len(fr)))
    with RecordingWriter(tmp_path / "c.mcap") as w:
        w.add_source("bus", "can", settings={"dbc": "hg1700"})
        w.write_can("bus", rx, fr.arb_id, fr.dlc, fr.data, np.zeros(len(fr), np.uint8))
    imu = decode_imu(tmp_path / "c.mcap", "bus")
    idx = np.flatnonzero(~lost)
    assert len(imu) == len(idx) and np.array_equal(imu.index, idx - idx[0])
    assert np.flatnonzero(imu.gap_before).tolist() == [100, 499] and imu.skipped["inertial_lost"] == 302
    assert np.array_equal(imu.dtheta_rad, np.round(dth[idx] / 2.0**-33) * 2.0**-33)
    e = imu.t_ns - t_send[idx, 0]
    assert e.min() >= 0 and e.max() < 100_000  # at the fastest reception, never before the cycle began
    assert imu.clock is not None and abs(imu.clock.drift_ppm) < 5


def test_bad_recordings_are_one_clear_error(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(HilnavError):
        decode_recording(junk)
    p = tmp_path / "can.mcap"
    with RecordingWriter(p) as w:
        w.add_source("bus", "can")
        w.write_can("bus", [T0], [0x123], [8], np.zeros((1, 8), np.uint8), [0])
    d = decode_recording(p)  # a CAN source naming no profile is no IMU source …
    assert d.imu is None and d.gnss is None and d.clocks == {}
    with pytest.raises(HilnavError, match="pass its DBC"):  # … and asked for, it says what is missing
        decode_imu(p, "bus")
    data, _ = hg1700_traffic(60)
    q = _logged(tmp_path / "imu.mcap", [("imu", data, T0)], {"imu": "imu-serial"})
    d = decode_recording(q)
    assert d.imu is not None and len(d.imu) == 10 and d.gnss is None
    c = d.imu.clock  # one read holding all 60 frames: no schedule in the times, the drift stays bounded
    assert c is not None and c.n == 60 and abs(c.drift_ppm) <= 1000
    assert np.all(np.abs(np.diff(d.imu.t_ns) - 10_000_000) <= 10_000) and d.imu.t_ns[-1] == T0
    garbage = _logged(tmp_path / "g.mcap", [("imu", bytes(range(256)) * 4, T0)], {"imu": "imu-serial"})
    e = decode_imu(garbage, "imu")
    assert len(e) == 0 and e.skipped["bytes_skipped"] == 1024


def test_gnss_clock_drift_over_minutes_and_offset_only_when_short(tmp_path: Path) -> None:
    """NAV-PVT epochs received with jitter by a host clock 30 ppm fast: drift found over 3 min; a
    30 s excerpt is fitted with an offset only (its slope would be noise)."""
    from daq.ubx import ubx_nav_pvt

    n = 1800  # 3 min at 10 Hz
    t_gps = 1_450_000_000 * NS + np.arange(n, dtype=np.int64) * 100_000_000
    z = np.zeros(n)
    data, off = ubx_nav_pvt(t_gps, z + 0.96, z + 0.65, z + 150.0, np.zeros((n, 3)))
    host = T0 + np.rint((t_gps - t_gps[0]) * (1 + 30e-6)).astype(np.int64)
    rng = np.random.default_rng(4)
    rx = host + 200_000 + rng.integers(0, 3_000_000, n)  # 0.2 ms transfer + up to 3 ms latency
    ends = np.append(off[1:], len(data))
    reads = [("gps", data[a:b], int(t)) for a, b, t in zip(off, ends, rx, strict=True)]
    g = decode_gnss(_logged(tmp_path / "long.mcap", reads, {"gps": "gnss-ubx"}), "gps")
    assert g.clock is not None and g.clock.drift_ppm == pytest.approx(30.0, abs=3.0)
    e = g.t_ns - (host + 200_000)
    assert e.min() >= -100_000 and e.max() < 150_000
    short = decode_gnss(_logged(tmp_path / "short.mcap", reads[:300], {"gps": "gnss-ubx"}), "gps")
    assert short.clock is not None and short.clock.drift_ppm == 0.0
    assert short.clock.offset_ns == int((rx[:300] - t_gps[:300]).min())


def test_imu_time_is_the_end_of_the_increment_against_the_trajectory(tmp_path: Path) -> None:
    """Independent of how the render labels its truth rows: during a 20 °/s turn with raised-cosine
    ramps, each decoded Δθ matches the body rate integrated over the 10 ms BEFORE its t_ns (and
    not the 10 ms after)."""
    scene = (
        'route = [{ segment = "straight", speed_mps = 10, duration_s = 3 },\n'
        '         { segment = "turn", angle_deg = 90, yaw_rate_dps = 20, speed_mps = 10 },\n'
        '         { segment = "stop", duration_s = 5 }]\n'
        '[scene]\nname = "turn"\nduration_s = 20\nseed = 5\n'
        '[vehicle]\nkind = "car"\n[initial]\nlat_deg = 55.0\nlon_deg = 37.0\nh_m = 180.0\n'
        '[sensors.imu]\n[outputs.imu_serial]\nprofile = "hg1700-ag58"\n[outputs.truth]\nrate_hz = 100\n'
    )
    (tmp_path / "turn.toml").write_text(scene)
    argv = ["sim", "render", str(tmp_path / "turn.toml"), "-o", str(tmp_path / "t.mcap"), "--quiet"]
    assert main(argv) == 0
    r = RecordingReader(tmp_path / "t.mcap")
    imu = decode_imu(r, "imu")
    tr = r.read_truth("trajectory")
    t, w = tr["t_ns"], tr["omega_bl_b_radps"]
    assert np.all(np.diff(t) == 10_000_000) and np.abs(w[:, 2]).max() > 0.3  # the turn happened
    inner = np.isin(imu.t_ns, t[1:-1])
    assert inner.sum() >= len(imu) - 2
    i = np.searchsorted(t, imu.t_ns[inner])
    d = imu.dtheta_rad[inner]
    before = 0.5 * (w[i - 1] + w[i]) * 0.01  # trapezoid over [t − 10 ms, t]
    after = 0.5 * (w[i] + w[i + 1]) * 0.01
    e_before, e_after = np.abs(d - before).max(), np.abs(d - after).max()
    assert e_before < 1.5e-6  # Earth rate (7.3e-5 rad/s · 10 ms) + the trapezoid's error
    assert e_after > 10 * e_before


def test_piece_time_merge_equals_the_binary_search() -> None:
    """piece_time's one-pass merge (sorted positions) gives what a binary search per byte gives:
    the piece holding the byte, the first piece for bytes before it, any order of positions."""
    rng = np.random.default_rng(11)
    for _ in range(300):
        m = int(rng.integers(0, 30))
        off = np.sort(rng.integers(0, 100, m))  # repeated offsets: empty pieces
        t = rng.integers(0, 10**9, m)
        pos = np.sort(rng.integers(-5, 120, int(rng.integers(0, 50))))
        if rng.random() < 0.2:
            pos = pos[::-1].copy()
        idx = np.maximum(np.searchsorted(off, pos, side="right") - 1, 0)
        ref = t[idx] if m else np.zeros(len(pos), np.int64)
        got = piece_time(off, t, pos)
        assert got.dtype == ref.dtype and np.array_equal(got, ref), (off, pos)
