"""daq.sources, daq.clock: source syntax; real serial (pty, pyserial URL) and CAN (python-can virtual)."""

from __future__ import annotations

import os
import threading
import time

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from daq.clock import HostClock
from daq.hg1700 import decode_buffer
from daq.imu_profile import get_profile
from daq.source_specs import parse_can_spec, parse_serial_spec
from daq.sources import FLAG_ERROR, FLAG_EXTENDED, FLAG_REMOTE, FLAG_RX, CanSource, SerialSource
from hilnav.testing import PtyLink, hg1700_traffic
from nav.exceptions import HilnavError


class Collect:
    """A sink that keeps everything (what the logger would hand to the recording)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.reads: list[tuple[bytes, int]] = []
        self.batches: list[dict[str, np.ndarray]] = []
        self.events: list[tuple[str, int, str, str]] = []

    def on_bytes(self, source: str, data: bytes, t_ns: int) -> None:
        with self.lock:
            self.reads.append((data, t_ns))

    def on_can(self, source: str, batch: dict[str, np.ndarray]) -> None:
        with self.lock:
            self.batches.append(batch)

    def on_event(self, source: str, t_ns: int, kind: str, text: str) -> None:
        with self.lock:
            self.events.append((source, t_ns, kind, text))

    def data(self) -> bytes:
        with self.lock:
            return b"".join(d for d, _ in self.reads)

    def kinds(self) -> list[str]:
        with self.lock:
            return [e[2] for e in self.events]


def wait_until(cond, timeout_s: float = 5.0) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def run_source(src, sink):
    stop = threading.Event()
    th = threading.Thread(target=src.run, args=(stop, sink), daemon=True)
    th.start()
    return stop, th


# ----------------------------------------------------------------------------- syntax


def test_serial_spec_device_baud_profile():
    s = parse_serial_spec("imu=/dev/ttyUSB0@921600:profile=hg1700-ag62,format=8E1,rtscts=1")
    assert (s.name, s.kind, s.port, s.baud, s.profile, s.line_format, s.rtscts) == (
        "imu",
        "imu-serial",
        "/dev/ttyUSB0",
        921600,
        "hg1700-ag62",
        "8E1",
        True,
    )
    assert s.settings()["baud_bps"] == 921600
    assert s.read_interval_ms == 1.0 and s.settings()["read_interval_ms"] == 1.0
    assert parse_serial_spec("imu=/dev/ttyUSB0@921600:read_interval_ms=0").read_interval_ms == 0.0
    assert parse_can_spec("c=slcan:/dev/ttyACM0@500000:read_interval_ms=2.5").read_interval_ms == 2.5
    assert (
        "read_interval_ms" not in parse_can_spec("c=slcan:/dev/ttyACM0@500000:read_interval_ms=2").bus_kwargs
    )


def test_serial_spec_urls_with_colons_and_defaults():
    s = parse_serial_spec("imu=socket://127.0.0.1:7000@1M")
    assert (s.port, s.baud, s.profile) == ("socket://127.0.0.1:7000", 1_000_000, "hg1700-ag58")
    assert parse_serial_spec("x=loop://").port == "loop://"
    assert parse_serial_spec("x=loop://").baud == 1_000_000  # IMU default: the profile's line rate
    assert parse_serial_spec("x=loop://:profile=hg4930").baud == get_profile("hg4930").line_rate_bps
    g = parse_serial_spec("gps=spy:///dev/ttyACM0?file=/tmp/x.txt@115200:proto=ubx", gnss=True)
    assert (g.port, g.baud, g.kind) == ("spy:///dev/ttyACM0?file=/tmp/x.txt", 115200, "gnss-ubx")
    assert parse_serial_spec("gps=/dev/ttyACM0", gnss=True).kind == "gnss-mixed"
    assert parse_serial_spec("gps=/dev/ttyACM0", gnss=True).baud == 115200


@pytest.mark.parametrize(
    ("text", "gnss", "needle"),
    [
        ("imu=/dev/ttyUSB0@92160O", False, "bad baud rate '92160O'"),
        ("imu=/dev/ttyUSB0@-5", False, "bad baud rate"),
        ("imu=/dev/ttyUSB0@0", False, "bad baud rate"),
        ("imu=/dev/ttyUSB0@921600:profile=hg9999", False, "unknown profile 'hg9999'; allowed: hg1700-ag58"),
        (
            "imu=/dev/ttyUSB0@921600:parity=E",
            False,
            "unknown option 'parity'; allowed: format, profile, read_interval_ms, rtscts",
        ),
        ("imu=/dev/ttyUSB0@921600:format=9Z1", False, "unknown format '9Z1'"),
        ("imu=/dev/ttyUSB0@921600:rtscts=yes", False, "rtscts must be 0 or 1"),
        ("imu=/dev/ttyUSB0@921600:profile", False, "is not KEY=VALUE"),
        ("/dev/ttyUSB0@921600", False, "expected NAME=PORT"),
        ("9imu=/dev/ttyUSB0", False, "source name '9imu'"),
        ("gps=/dev/ttyACM0@115200:proto=rtcm", True, "unknown proto 'rtcm'; allowed: nmea, ubx, mixed"),
        ("gps=/dev/ttyACM0@115200:profile=hg1700-ag58", True, "unknown option 'profile'"),
        (
            "imu=/dev/ttyUSB0@921600:read_interval_ms=-1",
            False,
            "read_interval_ms must be a number of ms in 0..100",
        ),
        ("imu=/dev/ttyUSB0@921600:read_interval_ms=soon", False, "not 'soon'"),
    ],
)
def test_serial_spec_errors_are_one_line(text, gnss, needle):
    with pytest.raises(HilnavError) as err:
        parse_serial_spec(text, gnss=gnss)
    msg = str(err.value)
    assert needle in msg
    assert "\n" not in msg
    assert text in msg  # names the argument that was wrong


def test_can_spec():
    c = parse_can_spec(
        "imu_can=slcan:/dev/ttyACM1@1000000:sleep_after_open=0,tty_baudrate=115200,profile=hg1700"
    )
    assert (c.interface, c.channel, c.bitrate, c.profile) == ("slcan", "/dev/ttyACM1", 1_000_000, "hg1700")
    assert c.bus_kwargs == {"sleep_after_open": 0, "tty_baudrate": 115200}
    v = parse_can_spec("v=virtual:bus0")
    assert (v.interface, v.channel, v.bitrate, v.bus_kwargs) == ("virtual", "bus0", None, {})
    s = parse_can_spec("c=socketcan:can0@500k:receive_own_messages=false")
    assert (s.bitrate, s.bus_kwargs) == (500_000, {"receive_own_messages": False})


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("c=pcanx:PCAN_USBBUS1@500000", "unknown CAN interface 'pcanx'; allowed: canalystii"),
        ("c=udp_multicast:239.0.0.1", "refused"),
        ("c=socketcan", "expected NAME=INTERFACE:CHANNEL"),
        ("c=slcan:/dev/ttyACM0@fast", "bad bit rate 'fast'"),
        ("c=slcan:/dev/ttyACM0@500000:bitrate=1", "belongs in the INTERFACE:CHANNEL@BITRATE part"),
    ],
)
def test_can_spec_errors(text, needle):
    with pytest.raises(HilnavError) as err:
        parse_can_spec(text)
    assert needle in str(err.value)
    assert "\n" not in str(err.value)


# ----------------------------------------------------------------------------- clock


def test_host_clock_maps_monotonic_to_utc_once():
    clk = HostClock.start()
    assert 0 <= clk.uncertainty_ns < 1_000_000
    a = clk.now_ns()
    b = clk.now_ns()
    assert b >= a
    assert abs(a - time.time_ns()) < 50_000_000  # UTC at start, no NTP step in a test
    m = time.monotonic_ns()
    assert clk.to_monotonic_ns(clk.from_monotonic_ns(m)) == m
    arr = np.array([m, m + 1_000_000_007], dtype=np.int64)
    assert np.array_equal(clk.from_monotonic_ns(arr) - clk.from_monotonic_ns(m), [0, 1_000_000_007])
    meta = clk.metadata()
    assert int(meta["t0_utc_ns"]) == clk.t0_utc_ns and int(meta["t0_mono_ns"]) == clk.t0_mono_ns
    assert meta["t0_utc_iso"].endswith("Z")


# ----------------------------------------------------------------------------- serial


def test_serial_source_pyserial_url_loop():
    """loop:// (a pyserial URL): what is written comes back and is stored as reads with times."""
    src = SerialSource(parse_serial_spec("lp=loop://@115200"), HostClock.start())
    src.open_checked()
    sink = Collect()
    stop, th = run_source(src, sink)
    payload = bytes(range(256)) * 4
    for i in range(0, len(payload), 100):
        src._ser.write(payload[i : i + 100])
    assert wait_until(lambda: len(sink.data()) >= len(payload))
    stop.set()
    th.join(5)
    assert sink.data() == payload
    times = [t for _, t in sink.reads]
    assert times == sorted(times)
    assert src.stats.bytes == len(payload) and src.stats.reads == len(sink.reads)


def test_serial_source_pty_loss_and_reopen(tmp_path):
    """A pty that vanishes (EIO) is reported, re-opened behind the same path, and nothing read is lost."""
    link = PtyLink(tmp_path / "ttyIMU")
    src = SerialSource(
        parse_serial_spec(f"imu={link.link}@1000000"), HostClock.start(), backoff_s=(0.02, 0.1)
    )
    src.open_checked()
    sink = Collect()
    stop, th = run_source(src, sink)
    data, offsets = hg1700_traffic(1200)
    half = int(offsets[600])
    try:
        link.write_all(data[:half])
        assert wait_until(lambda: len(sink.data()) >= half)
        link.reopen(gap_s=0.15)  # unplug; re-plug 150 ms later
        assert wait_until(lambda: "source-reopened" in sink.kinds())
        link.write_all(data[half:])
        assert wait_until(lambda: len(sink.data()) >= len(data))
    finally:
        stop.set()
        th.join(5)
        link.close()
    assert sink.kinds()[:2] == ["source-lost", "source-reopened"]
    assert "read failed" in sink.events[0][3]
    assert src.stats.losses == 1 and src.stats.reopens == 1
    got = sink.data()
    assert got == data
    frames, st = decode_buffer(got)
    assert len(frames) == 1200 and st.checksum_errors == 0 and st.counter_gaps == 0


def test_serial_source_unreadable_device_is_one_line_error(tmp_path):
    src = SerialSource(parse_serial_spec(f"imu={tmp_path}/nope@921600"), HostClock.start())
    with pytest.raises(HilnavError) as err:
        src.open_checked()
    assert "cannot open --serial" in str(err.value) and "nope" in str(err.value)
    assert "\n" not in str(err.value)


# ----------------------------------------------------------------------------- CAN


def test_can_source_virtual_bus_frames_batches_and_flags():
    chan = f"t{time.monotonic_ns()}"
    src = CanSource(parse_can_spec(f"c=virtual:{chan}"), HostClock.start())
    src.open_checked()
    sink = Collect()
    stop, th = run_source(src, sink)
    tx = can.Bus(interface="virtual", channel=chan, preserve_timestamps=True)
    rng = np.random.default_rng(7)
    n = 3000
    sent = []
    try:
        for i in range(n):
            kind = i % 50
            if kind == 7:
                msg = can.Message(
                    arbitration_id=0x18FF1234,
                    is_extended_id=True,
                    data=rng.integers(0, 256, 8, dtype=np.uint8).tobytes(),
                )
            elif kind == 13:
                msg = can.Message(arbitration_id=0x321, is_extended_id=False, is_remote_frame=True, dlc=4)
            elif kind == 29:
                msg = can.Message(arbitration_id=0, is_error_frame=True, is_extended_id=False, data=b"\x04")
            else:
                dlc = int(rng.integers(0, 9))
                msg = can.Message(
                    arbitration_id=int(0x100 + i % 16),
                    is_extended_id=False,
                    data=rng.integers(0, 256, dlc, dtype=np.uint8).tobytes(),
                )
            msg.timestamp = 1_700_000_000.0 + i * 1e-4
            sent.append(msg)
            tx.send(msg)
            if i % 500 == 499:
                time.sleep(0.06)  # spread over > 100 ms so several batches form
        assert wait_until(lambda: src.stats.frames >= n)
    finally:
        stop.set()
        th.join(5)
        tx.shutdown()
    b = {k: np.concatenate([x[k] for x in sink.batches]) for k in sink.batches[0]}
    assert b["t_ns"].size == n and len(sink.batches) >= 2
    for x in sink.batches:  # batching: less than 100 ms of host time and at most 2000 frames per batch
        assert x["t_ns"][-1] - x["t_ns"][0] < 100_000_000 and x["t_ns"].size <= 2000
    assert np.all(np.diff(b["t_ns"]) >= 0)
    assert np.array_equal(b["arb_id"], [m.arbitration_id for m in sent])
    assert np.array_equal(b["dlc"], [m.dlc for m in sent])
    for i in (0, 7, 8, 13, 29, n - 1):
        m = sent[i]
        assert bytes(b["data"][i, : len(m.data)]) == bytes(m.data)
        assert not b["data"][i, len(m.data) :].any()
    fl = b["flags"]
    assert fl[7] & FLAG_EXTENDED and not fl[8] & FLAG_EXTENDED
    assert fl[13] & FLAG_REMOTE and fl[29] & FLAG_ERROR and np.all(fl & FLAG_RX)
    assert src.stats.error_frames == n // 50 + (1 if n % 50 > 29 else 0)
    # python-can's own time stamp (here the sender's, preserved) is kept next to the host time
    expect = np.round((1_700_000_000.0 + np.arange(n) * 1e-4) * 1e9).astype(np.int64)
    assert np.max(np.abs(b["hw_t_ns"] - expect)) < 1000


def test_can_source_bus_error_reopens_and_keeps_frames():
    """recv raising (the bus went away) → source-lost, re-open with back-off, frames before and after kept."""
    chan = f"t{time.monotonic_ns()}"
    src = CanSource(parse_can_spec(f"c=virtual:{chan}"), HostClock.start(), backoff_s=(0.02, 0.1))
    src.open_checked()
    sink = Collect()
    stop, th = run_source(src, sink)
    tx = can.Bus(interface="virtual", channel=chan)
    try:
        for i in range(100):
            tx.send(can.Message(arbitration_id=0x100, data=i.to_bytes(2, "little"), is_extended_id=False))
        assert wait_until(lambda: src.stats.frames >= 100)
        src._bus.shutdown()  # the adapter disappears under the reader
        assert wait_until(lambda: "source-reopened" in sink.kinds())
        for i in range(100, 200):
            tx.send(can.Message(arbitration_id=0x100, data=i.to_bytes(2, "little"), is_extended_id=False))
        assert wait_until(lambda: src.stats.frames >= 200)
    finally:
        stop.set()
        th.join(5)
        tx.shutdown()
    assert sink.kinds()[:2] == ["source-lost", "source-reopened"]
    data = np.concatenate([x["data"] for x in sink.batches])
    assert np.array_equal(data[:, 0].astype(int) | (data[:, 1].astype(int) << 8), np.arange(200))


def test_can_source_open_errors_are_one_line(tmp_path):
    link = PtyLink(tmp_path / "ttyCAN")
    try:
        src = CanSource(parse_can_spec(f"c=slcan:{link.link}@123456:sleep_after_open=0"), HostClock.start())
        with pytest.raises(HilnavError) as err:
            src.open_checked()
        assert "Invalid bitrate" in str(err.value) and "\n" not in str(err.value)
    finally:
        link.close()
    src = CanSource(parse_can_spec(f"c=slcan:{tmp_path}/none@500000:sleep_after_open=0"), HostClock.start())
    with pytest.raises(HilnavError, match="cannot open --can"):
        src.open_checked()


# ----------------------------------------------------------------------------- slcan parser


def _slcan_oracle():
    """python-can's own slcan line parser (its ``_recv_internal`` on queued lines), over loop://."""
    from can.interfaces.slcan import slcanBus

    bus = slcanBus(channel="loop://", sleep_after_open=0)
    while bus._read(0.0) is not None:  # drop the echoed open command
        pass

    def parse(line: str):
        bus._queue.put(line)
        msg, _ = bus._recv_internal(0.0)
        return msg

    return bus, parse


def _random_slcan_stream(rng: np.random.Generator, n: int) -> tuple[bytes, list[str]]:
    lines: list[str] = []
    for _ in range(n):
        r = rng.random()
        dlc = int(rng.integers(0, 9))
        data = rng.integers(0, 256, dlc, dtype=np.uint8).tobytes().hex()
        data = data.upper() if rng.random() < 0.7 else data  # adapters differ in hex case
        ts = f"{int(rng.integers(0, 60000)):04X}" if rng.random() < 0.2 else ""
        if r < 0.45:
            lines.append(f"t{int(rng.integers(0, 0x800)):03X}{dlc}{data}{ts}\r")
        elif r < 0.7:
            lines.append(f"T{int(rng.integers(0, 1 << 29)):08X}{dlc}{data}{ts}\r")
        elif r < 0.78:
            lines.append(f"r{int(rng.integers(0, 0x800)):03X}{dlc}{ts}\r")
        elif r < 0.84:
            lines.append(f"R{int(rng.integers(0, 1 << 29)):08X}{dlc}{ts}\r")
        else:  # command replies and errors the adapter interleaves: no frame
            lines.append(str(rng.choice(["\r", "z\r", "Z\r", "V1013\r", "\a", "F00\r"])))
    return "".join(lines).encode(), lines


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_parse_slcan_agrees_with_python_can_and_ignores_split_points(seed):
    from daq.slcan import parse_slcan

    rng = np.random.default_rng(seed)
    stream, lines = _random_slcan_stream(rng, 600)
    bus, oracle = _slcan_oracle()
    try:
        expect = [m for m in (oracle(ln) for ln in lines if ln[0] in "tTrR") if m is not None]
    finally:
        bus.shutdown()
    # feed in random pieces, carrying the unparsed tail like the source does
    cuts = np.sort(rng.integers(0, len(stream), 40))
    rest = b""
    got: list[dict[str, np.ndarray]] = []
    for piece in np.split(np.frombuffer(stream, np.uint8), cuts):
        buf = rest + piece.tobytes()
        fr, used, bad = parse_slcan(buf)
        assert bad == 0
        assert np.all(fr["end"] < used) and np.all(np.frombuffer(buf, np.uint8)[fr["end"]] == 13)
        rest = buf[used:]
        got.append(fr)
    assert rest == b""
    g = {k: np.concatenate([x[k] for x in got]) for k in got[0]}
    assert g["arb_id"].size == len(expect) > 300
    assert g["arb_id"].tolist() == [m.arbitration_id for m in expect]
    assert g["extended"].tolist() == [m.is_extended_id for m in expect]
    assert g["remote"].tolist() == [m.is_remote_frame for m in expect]
    assert g["dlc"].tolist() == [m.dlc for m in expect]
    for i, m in enumerate(expect):
        assert bytes(g["data"][i, : len(m.data)]) == bytes(m.data) and not g["data"][i, len(m.data) :].any()
    with_ts = [int(ln[-5:-1], 16) for ln in lines if ln[0] in "tTrR" and len(ln) > 0 and _has_ts(ln)]
    assert sorted(g["adapter_ms"][g["adapter_ms"] >= 0].tolist()) == sorted(with_ts)


def _has_ts(line: str) -> bool:
    idlen = 8 if line[0] in "TR" else 3
    dlc = int(line[1 + idlen])
    body = 2 + idlen + (0 if line[0] in "rR" else 2 * dlc)
    return len(line) - 1 == body + 4


def test_parse_slcan_counts_malformed_lines():
    from daq.slcan import parse_slcan

    buf = b"t12381122334455667788\rt12G2AABB\rt1239\rt1232AA\rT1234567\rt1232AABB\rxyz"
    fr, used, bad = parse_slcan(buf)
    # good: the first (dlc 8) and the last complete one; bad: hex G, dlc 9, short data, short ext id
    assert bad == 4
    assert fr["arb_id"].tolist() == [0x123, 0x123] and fr["dlc"].tolist() == [8, 2]
    assert bytes(fr["data"][1, :2]) == b"\xaa\xbb"
    assert buf[used:] == b"xyz"


def test_slcan_source_adapter_unplugged_and_replugged(tmp_path):
    """slcan adapter on a pty (commands written by python-can, lines parsed in bulk) vanishes and returns."""
    from daq.sources import SlcanSource, make_source
    from hilnav.testing import can_traffic, slcan_lines

    link = PtyLink(tmp_path / "ttyCAN")
    src = make_source(
        parse_can_spec(f"c=slcan:{link.link}@500000:sleep_after_open=0"),
        HostClock.start(),
        backoff_s=(0.02, 0.1),
    )
    assert isinstance(src, SlcanSource)
    src.open_checked()
    sink = Collect()
    stop, th = run_source(src, sink)
    cf = can_traffic(400, extended_every=3)
    lines = slcan_lines(cf["arb_id"], cf["dlc"], cf["data"], cf["flags"])
    try:
        link.write_all(b"".join(lines[:200]))
        assert wait_until(lambda: src.stats.frames >= 200)
        link.reopen(gap_s=0.1)
        assert wait_until(lambda: "source-reopened" in sink.kinds())
        time.sleep(0.05)
        link.write_all(b"\r\r" + b"".join(lines[200:]))  # replies to the re-open commands, then frames
        assert wait_until(lambda: src.stats.frames >= 400)
    finally:
        stop.set()
        th.join(5)
        link.close()
    assert sink.kinds()[:2] == ["source-lost", "source-reopened"]
    b = {k: np.concatenate([x[k] for x in sink.batches]) for k in sink.batches[0]}
    assert np.array_equal(b["arb_id"], cf["arb_id"]) and np.array_equal(b["data"], cf["data"])
    assert np.array_equal(b["flags"] & FLAG_EXTENDED, cf["flags"]) and np.all(b["hw_t_ns"] == -1)
    assert np.all(np.diff(b["t_ns"]) >= 0) and src.stats.malformed == 0


def test_usb_latency_timer_is_read_recorded_and_warned(tmp_path, monkeypatch):
    """A USB-serial adapter's latency timer (sysfs) lands in the source settings and a setup warning."""
    from daq.logger import Logger
    from daq.recording import RecordingReader
    from daq.sources import usb_serial_latency_ms

    link = PtyLink(tmp_path / "ttyUSB7")
    dev = os.path.basename(os.path.realpath(link.link))
    sysfs = tmp_path / "sysfs"
    (sysfs / dev).mkdir(parents=True)
    (sysfs / dev / "latency_timer").write_text("16\n")
    try:
        assert usb_serial_latency_ms(str(link.link), str(sysfs)) == 16
        assert usb_serial_latency_ms("socket://127.0.0.1:9", str(sysfs)) is None
        assert usb_serial_latency_ms(str(tmp_path / "none"), str(sysfs)) is None
        monkeypatch.setattr(SerialSource, "sysfs", str(sysfs))
        lg = Logger(tmp_path / "u.mcap", [parse_serial_spec(f"imu={link.link}@921600")], duration_s=0.3)
        lg.run()
    finally:
        link.close()
    r = RecordingReader(tmp_path / "u.mcap")
    assert r.sources["imu"].settings["latency_timer_ms"] == 16
    ev = [e for e in r.events() if e.kind == "setup-warning"]
    assert len(ev) == 1 and "latency timer of 16 ms" in ev[0].text


@pytest.mark.parametrize("interval_ms", [0.0, 5.0])
def test_read_interval_bounds_wakeups_and_keeps_every_byte(tmp_path, interval_ms):
    """read_interval_ms: reads at most every N ms (fewer wake-ups), bytes intact, times ≥ N ms apart."""
    link = PtyLink(tmp_path / "ttyIMU")
    spec = parse_serial_spec(f"imu={link.link}@1000000:read_interval_ms={interval_ms}")
    src = SerialSource(spec, HostClock.start())
    src.open_checked()
    sink = Collect()
    stop, th = run_source(src, sink)
    data, off = hg1700_traffic(1200)
    try:
        t0 = time.monotonic()
        for k in range(0, 1200, 6):  # one 10 ms cycle (6 frames) per write, every 2 ms: 5× real time
            link.write_all(data[int(off[k]) : int(off[k + 6]) if k + 6 < 1200 else len(data)])
            time.sleep(0.002)
        assert wait_until(lambda: len(sink.data()) >= len(data))
        elapsed_s = time.monotonic() - t0
    finally:
        stop.set()
        th.join(5)
        link.close()
    assert sink.data() == data
    t = np.array([x[1] for x in sink.reads])
    if interval_ms:
        assert np.diff(t).min() >= interval_ms * 1e6 * 0.999
        assert len(sink.reads) <= elapsed_s * 1e3 / interval_ms + 2


def test_parse_slcan_out_of_range_ids_are_malformed():
    """Review issue 3 #1: t800… and TFFFFFFFF… were accepted and later refused by the writer."""
    from daq.slcan import parse_slcan

    fr, used, bad = parse_slcan(b"t8001AA\rTFFFFFFFF0\rt7FF0\rT1FFFFFFF0\rT200000000\r")
    assert bad == 3 and used == 47
    assert fr["arb_id"].tolist() == [0x7FF, 0x1FFFFFFF] and fr["extended"].tolist() == [False, True]


def _fd_line(rng: np.random.Generator) -> str:
    code = int(rng.integers(0, 16))
    n = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64][code]
    data = rng.integers(0, 256, n, dtype=np.uint8).tobytes().hex().upper()
    letter = str(rng.choice(list("dDbB")))
    aid = f"{int(rng.integers(0, 1 << 29)):08X}" if letter in "DB" else f"{int(rng.integers(0, 0x800)):03X}"
    return f"{letter}{aid}{code:X}{data}\r"


def test_parse_slcan_fd_lines_are_kept_whole_like_python_can():
    """Review issue 3 #2: d/D/b/B lines were dropped without a count; python-can parses them."""
    from daq.slcan import parse_slcan

    rng = np.random.default_rng(5)
    lines = [_fd_line(rng) for _ in range(200)] + ["t1232AABB\r"]
    bus, oracle = _slcan_oracle()
    try:
        expect = [oracle(ln) for ln in lines]
    finally:
        bus.shutdown()
    fr, _, bad = parse_slcan("".join(lines).encode())
    assert bad == 0 and fr["data"].shape == (201, 64)
    assert fr["arb_id"].tolist() == [m.arbitration_id for m in expect]
    assert fr["fd"].tolist() == [m.is_fd for m in expect] and fr["brs"].tolist() == [
        m.bitrate_switch for m in expect
    ]
    assert fr["dlc"].tolist() == [len(m.data) for m in expect]
    for i, m in enumerate(expect):
        assert bytes(fr["data"][i, : len(m.data)]) == bytes(m.data) and not fr["data"][i, len(m.data) :].any()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    n_mut=st.integers(0, 12),
    junk=st.binary(max_size=40),
    cuts=st.lists(st.integers(0, 10_000), max_size=12),
)
def test_parse_slcan_fuzz_mutations_chunking_oracle_and_writer(seed, n_mut, junk, cuts):
    """Mutated streams: chunking never changes the result; every accepted line is what python-can
    parses from it; every accepted frame is one the recording writer stores (nothing refused later)."""
    import tempfile

    from daq.recording import RecordingWriter
    from daq.recording_format import CAN_FD
    from daq.slcan import parse_slcan

    rng = np.random.default_rng(seed)
    stream, _ = _random_slcan_stream(rng, 40)
    stream += "".join(_fd_line(rng) for _ in range(5)).encode()
    a = bytearray(stream + junk)
    for _ in range(n_mut):  # flip, delete or insert bytes
        i = int(rng.integers(0, len(a) + 1))
        op = rng.integers(0, 3)
        if op == 0 and i < len(a):
            a[i] = int(rng.integers(0, 256))
        elif op == 1 and i < len(a):
            del a[i]
        else:
            a.insert(i, int(rng.choice([13, 7, ord("t"), ord("T"), ord("d"), ord("0"), ord("F")])))
    buf = bytes(a)
    whole, used, bad = parse_slcan(buf)
    # chunking invariance (the source carries the unparsed tail)
    rest, parts, nbad = b"", [], 0
    for piece in np.split(np.frombuffer(buf, np.uint8), sorted(c % (len(buf) + 1) for c in cuts)):
        b2 = rest + piece.tobytes()
        fr, u2, bd = parse_slcan(b2)
        rest = b2[u2:]
        parts.append(fr)
        nbad += bd
    assert nbad == bad and rest == buf[used:]
    for k in whole:
        if k == "end":
            continue
        got = np.concatenate([p[k][:, :8] if k == "data" else p[k] for p in parts])
        ref = whole[k][:, :8] if k == "data" else whole[k]
        assert np.array_equal(got, ref), k
    # the oracle: python-can parses each accepted line to the same frame
    ends = whole["end"]
    starts = np.r_[
        0, np.flatnonzero((np.frombuffer(buf, np.uint8) == 13) | (np.frombuffer(buf, np.uint8) == 7)) + 1
    ]
    bus, oracle = _slcan_oracle()
    try:
        for i, e in enumerate(ends.tolist()):
            s0 = int(starts[np.searchsorted(starts, e, side="right") - 1])
            line = buf[s0:e].decode("ascii")
            if len(line) > 1 + (8 if line[0] in "TRDB" else 3) + 1 + 2 * int(whole["dlc"][i]) * (
                line[0] not in "rR"
            ):
                line = line[:-4]  # python-can does not read an adapter time stamp
            m = oracle(line)
            assert m is not None and m.arbitration_id == int(whole["arb_id"][i])
            assert m.is_extended_id == bool(whole["extended"][i]) and m.is_fd == bool(whole["fd"][i])
            if not m.is_remote_frame:
                assert bytes(whole["data"][i, : len(m.data)]) == bytes(m.data)
    finally:
        bus.shutdown()
    n = whole["arb_id"].size
    if n:
        flags = (
            np.where(whole["extended"], 1, 0)
            | np.where(whole["remote"], 2, 0)
            | np.where(whole["fd"], CAN_FD, 0)
        )
        with tempfile.TemporaryDirectory() as d, RecordingWriter(f"{d}/f.mcap", fsync=False) as w:
            w.add_source("c", "can")
            w.write_can(
                "c", np.arange(n), whole["arb_id"], whole["dlc"], whole["data"], flags.astype(np.uint8)
            )


def test_parse_slcan_time_stamp_with_a_non_hex_byte_is_malformed():
    """Found by the fuzz test: a 4-character time stamp holding a non-hex byte was accepted as a
    frame without a time stamp; it is a malformed line (counted, not stored)."""
    from daq.slcan import parse_slcan

    good, _, bad0 = parse_slcan(b"t1232AABB1A2F\r")
    assert bad0 == 0 and good["adapter_ms"].tolist() == [0x1A2F]
    fr, used, bad = parse_slcan(b"t1232AABB1\xce2F\rt1231CC\r")
    assert bad == 1 and used == 22
    assert fr["arb_id"].tolist() == [0x123] and fr["dlc"].tolist() == [1] and fr["data"][0, 0] == 0xCC
