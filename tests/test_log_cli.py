"""`hilnav log info|export|recover` through hilnav.cli.main (and once as the real console script).

Recordings are real MCAP files holding HG1700-style frames from daq.hg1700's encoder, NMEA
from daq.nmea, CAN frames and truth; exports are read back with numpy, csv and python-can's
BLF/ASC readers."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from daq.export import column_names
from daq.hg1700 import encode_counts, inertial_mask
from daq.nmea import nmea_sentences
from daq.recording import CAN_EXTENDED, CAN_REMOTE, RecordingReader, RecordingWriter
from hilnav.cli import main
from nav.exceptions import HilnavError

NS = 1_000_000_000
T0 = 1_700_000_000 * NS  # UTC-like host times


def _imu_bytes(n: int, rng: np.random.Generator) -> tuple[bytes, np.ndarray, dict]:
    m = int(inertial_mask(0, n).sum())
    counts = {
        "rate": rng.integers(-3000, 3000, (n, 3)),
        "accel": rng.integers(-3000, 3000, (n, 3)),
        "dth": rng.integers(-(10**6), 10**6, (m, 3)),
        "dv": rng.integers(-(10**6), 10**6, (m, 3)),
    }
    data, off = encode_counts(
        counts["rate"], counts["accel"], counts["dth"], counts["dv"], np.arange(n) % 4, 0
    )
    return data, off, counts


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    rng = np.random.default_rng(11)
    p = tmp_path_factory.mktemp("cli") / "drive.mcap"
    n = 1200  # 2 s of 600 Hz slots
    data, off, counts = _imu_bytes(n, rng)
    # corrupt one control frame's checksum (frame 7, a control frame) → one checksum error
    bad = bytearray(data)
    bad[off[7] + 5] ^= 0x40
    data = bytes(bad)
    t_frames = T0 + (np.arange(n, dtype=np.int64) * NS) // 600
    # the logger view: reads of ~100 B, stamped at the time of their last byte's frame
    cuts = np.arange(0, len(data), 100)
    t_reads = t_frames[np.searchsorted(off, np.minimum(cuts + 99, len(data) - 1), side="right") - 1]
    # one 0.3 s outage: shift the reads after the middle
    t_reads = t_reads.copy()
    t_reads[len(cuts) // 2 :] += 300_000_000
    ng = 20
    gdata, goff = nmea_sentences(
        T0 + np.arange(ng) * 100_000_000,
        np.full(ng, 0.97),
        np.full(ng, 0.65),
        np.full(ng, 150.0),
        np.zeros((ng, 3)),
        which=("GGA", "RMC", "VTG"),
    )
    gt = T0 + (np.arange(len(goff)) // 3) * 100_000_000
    k = 50
    can_ = {
        "t_ns": T0 + np.arange(k, dtype=np.int64) * 10_000_000,
        "arb_id": np.where(np.arange(k) % 5 == 0, 0x18FF1234, 0x174).astype(np.uint32),
        "dlc": np.full(k, 8, np.uint8),
        "data": rng.integers(0, 256, (k, 8), dtype=np.uint8),
    }
    can_["dlc"][3] = 3
    can_["flags"] = np.where(can_["arb_id"] > 0x7FF, CAN_EXTENDED, 0).astype(np.uint8)
    can_["flags"][4] |= CAN_REMOTE
    tt = T0 + np.arange(100, dtype=np.int64) * 10_000_000
    truth = {
        "vel_enu_mps": rng.normal(size=(100, 3)),
        "q_bl": rng.normal(size=(100, 4)),
        "omega_bl_b_rps": rng.normal(size=(100, 3)),
        "h_m": rng.normal(size=100),
    }
    with RecordingWriter(p, metadata={"note": "cli test"}) as w:
        w.add_source("imu", "imu-serial", settings={"profile": "hg1700-ag58", "baud": 1_000_000})
        w.add_source("gps", "gnss-nmea")
        w.add_source("bus", "can")
        for c, t in zip(cuts.tolist(), t_reads.tolist(), strict=True):
            w.write_bytes("imu", data[c : c + 100], t)
        w.write_frames("gps", gdata, goff, gt)
        w.write_can("bus", can_["t_ns"], can_["arb_id"], can_["dlc"], can_["data"], can_["flags"])
        w.write_truth("trajectory", tt, **truth)
        w.write_event("imu", T0 + NS, "source-lost", "EIO on /dev/ttyUSB0")
        w.attach("scene.toml", b"x = 1\n", "application/toml")
    return p, {
        "counts": counts,
        "t_frames": t_frames,
        "off": off,
        "data": data,
        "can": can_,
        "truth": truth,
        "tt": tt,
        "gdata": gdata,
        "goff": goff,
        "gt": gt,
    }


def _run(capsys: pytest.CaptureFixture, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_info_json_counts_and_codec_statistics(rec: tuple[Path, dict], capsys: pytest.CaptureFixture) -> None:
    p, exp = rec
    rc, out, _ = _run(capsys, "log", "info", str(p), "--json")
    assert rc == 0
    info = json.loads(out)
    imu = info["sources"]["imu"]
    assert len(exp["data"]) == 200 * 144  # 200 cycles of 5 control + 1 inertial frame
    assert imu["kind"] == "imu-serial" and imu["pieces"] == 288  # in 100-byte reads
    assert imu["data_bytes"] == 28800
    dec = imu["decoded"]
    assert dec["frames"] == 1199 and dec["checksum_errors"] == 1 and dec["counter_gaps"] >= 1
    assert dec["resyncs"] == 1 and dec["bytes_skipped"] == 20
    assert imu["gaps"] == 1 and 0.3 < imu["largest_gap_s"] < 0.32
    assert abs(imu["duration_s"] - (2.3 - 1 / 600)) < 0.01
    gps = info["sources"]["gps"]
    assert gps["decoded"]["by_type"] == {"GGA": 20, "RMC": 20, "VTG": 20} and gps["decoded"]["nmea_bad"] == 0
    assert gps["gaps"] == 0  # 3 sentences per 10 Hz epoch: bursts are not gaps
    bus = info["sources"]["bus"]
    assert bus["frames"] == 50 and bus["by_id"] == {"0x174": 40, "0x18ff1234": 10}
    # (n - 1) / span: 50 frames 10 ms apart are 100 frames/s
    assert bus["extended"] == 10 and bus["remote"] == 1 and abs(bus["frames_per_s"] - 100.0) < 1e-6
    assert info["truth"]["trajectory"]["rows"] == 100
    assert info["truth"]["trajectory"]["arrays"]["q_bl"] == ["float64", [4]]
    assert info["events"] == [
        {"t_ns": T0 + NS, "source": "imu", "kind": "source-lost", "text": "EIO on /dev/ttyUSB0"}
    ]
    assert info["attachments"] == {"scene.toml": {"media_type": "application/toml", "bytes": 6}}
    assert info["metadata"]["recording"] == {"note": "cli test"} and not info["recovered"]


def test_info_finds_a_missing_gnss_epoch(tmp_path: Path) -> None:
    from daq.log_info import recording_info

    n = 200
    data, off = nmea_sentences(T0 + np.arange(n) * 100_000_000, np.full(n, 0.97), np.full(n, 0.65),
                               np.full(n, 150.0), np.zeros((n, 3)), which=("GGA", "RMC", "VTG", "GST", "ZDA"))
    epoch = np.arange(len(off)) // 5
    t = T0 + epoch * 100_000_000 + (np.arange(len(off)) % 5) * 6_000_000  # a 24 ms burst per epoch
    keep = epoch != 120  # the receiver skipped one epoch
    pieces = [data[a:b] for a, b in zip(off, [*off[1:], len(data)], strict=True)]
    kept = [p for p, k in zip(pieces, keep, strict=True) if k]
    koff = np.concatenate([[0], np.cumsum([len(p) for p in kept])[:-1]]).astype(np.int64)
    with RecordingWriter(tmp_path / "g.mcap") as w:
        w.add_source("gps", "gnss-nmea")
        w.write_frames("gps", b"".join(kept), koff, t[keep])
    g = recording_info(tmp_path / "g.mcap")["sources"]["gps"]
    assert g["gaps"] == 1 and g["first_gap_at_ns"] == T0 + 121 * 100_000_000
    assert g["decoded"]["by_type"]["GGA"] == n - 1


def test_info_text(rec: tuple[Path, dict], capsys: pytest.CaptureFixture) -> None:
    rc, out, _ = _run(capsys, "log", "info", str(rec[0]))
    assert rc == 0
    assert "source imu [imu-serial]" in out and "checksum_errors=1" in out and "2023-11-14T22:13:20" in out
    assert "source-lost: EIO on /dev/ttyUSB0" in out and "attachment scene.toml" in out


def test_export_npz_round_trip(rec: tuple[Path, dict], capsys: pytest.CaptureFixture, tmp_path: Path) -> None:
    p, exp = rec
    rc, out, _ = _run(capsys, "log", "export", str(p), "-o", str(tmp_path), "--format", "npz")
    assert rc == 0 and len(out.split()) == 6
    fix = np.load(tmp_path / "gps_fix.npz")  # GNSS solutions in SI from the GGA/RMC sentences
    assert fix["t_gps_ns"].size == 20 and np.all(fix["source"] == 0)
    assert np.allclose(fix["lat_rad"], 0.97, atol=1e-8) and np.allclose(fix["lon_rad"], 0.65, atol=1e-8)
    assert np.allclose(fix["h_msl_m"], 150.0) and np.allclose(fix["vel_e_mps"], 0.0)
    assert np.all(np.diff(fix["t_gps_ns"]) == 100_000_000)
    raw = np.load(tmp_path / "imu.npz")
    assert raw["data"].tobytes() == exp["data"] and raw["length"].sum() == len(exp["data"])
    imu = np.load(tmp_path / "imu_imu.npz")
    good = np.ones(1200, bool)
    good[7] = False  # the corrupted frame is dropped by the codec
    assert np.array_equal(imu["offset"], exp["off"][good])
    assert np.array_equal(imu["rate_counts"], exp["counts"]["rate"][good])
    lsb = 2.0**-33  # hg1700-ag58 Δθ LSB, rad
    ins = imu["msg_id"] == 2
    assert np.array_equal(imu["dtheta_rad"][ins], exp["counts"]["dth"] * lsb)
    # each frame's time is the receive time of the read that completed it (no earlier than its own slot)
    assert np.all(imu["t_ns"] >= exp["t_frames"][good]) and np.all(np.diff(imu["t_ns"]) >= 0)
    bus = np.load(tmp_path / "bus.npz")
    for k, v in exp["can"].items():
        assert np.array_equal(bus[k], v), k
    tr = np.load(tmp_path / "truth_trajectory.npz")
    assert np.array_equal(tr["t_ns"], exp["tt"]) and np.array_equal(tr["q_bl"], exp["truth"]["q_bl"])


def test_export_csv_units_in_column_names(
    rec: tuple[Path, dict], capsys: pytest.CaptureFixture, tmp_path: Path
) -> None:
    p, exp = rec
    rc, _, _ = _run(capsys, "log", "export", str(p), "-o", str(tmp_path), "--format", "csv")
    assert rc == 0
    with open(tmp_path / "truth_trajectory.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0] == [
        "t_ns",
        "vel_e_mps",
        "vel_n_mps",
        "vel_u_mps",
        "q_bl_0",
        "q_bl_1",
        "q_bl_2",
        "q_bl_3",
        "omega_bl_b_x_rps",
        "omega_bl_b_y_rps",
        "omega_bl_b_z_rps",
        "h_m",
    ]
    assert int(rows[1][0]) == exp["tt"][0] and float(rows[5][2]) == exp["truth"]["vel_enu_mps"][4, 1]
    assert float(rows[100][11]) == exp["truth"]["h_m"][99] and len(rows) == 101
    with open(tmp_path / "imu_imu.csv") as f:
        r = csv.DictReader(f)
        first = next(r)
        assert {"t_ns", "rate_x_rps", "dv_z_mps", "accel_y_mps2"} <= set(r.fieldnames or [])
    assert float(first["rate_x_counts"]) == exp["counts"]["rate"][0, 0]
    with open(tmp_path / "bus.csv") as f:
        b = list(csv.DictReader(f))
    assert b[3]["data_hex"] == exp["can"]["data"][3, :3].tobytes().hex() and b[0]["is_extended"] == "1"
    with open(tmp_path / "gps_sentences.csv") as f:
        g = list(csv.DictReader(f))
    assert len(g) == 60 and g[0]["text_or_hex"].startswith("$GPGGA") and int(g[3]["t_ns"]) == exp["gt"][3]
    assert (
        column_names("c_bl", (3, 3))[4] == "c_bl_22" and column_names("acc_ned_mps2", (3,))[2] == "acc_d_mps2"
    )


@pytest.mark.parametrize("fmt", ["blf", "asc"])
def test_export_can_to_vector_formats(
    rec: tuple[Path, dict], capsys: pytest.CaptureFixture, tmp_path: Path, fmt: str
) -> None:
    p, exp = rec
    rc, out, _ = _run(capsys, "log", "export", str(p), "-o", str(tmp_path), "--format", fmt)
    assert rc == 0 and out.strip() == str(tmp_path / f"bus.{fmt}")
    reader = (
        can.BLFReader(str(tmp_path / "bus.blf")) if fmt == "blf" else can.ASCReader(str(tmp_path / "bus.asc"))
    )
    msgs = list(reader)
    c = exp["can"]
    assert len(msgs) == 50
    assert [m.arbitration_id for m in msgs] == c["arb_id"].tolist()
    assert [m.is_extended_id for m in msgs] == (c["arb_id"] > 0x7FF).tolist()
    assert msgs[4].is_remote_frame and not msgs[5].is_remote_frame
    for i, m in enumerate(msgs):
        if not m.is_remote_frame:
            assert bytes(m.data) == c["data"][i, : c["dlc"][i]].tobytes(), i
    # ASC stores times relative to the first frame, BLF absolute: compare intervals (µs resolution)
    t = np.array([m.timestamp for m in msgs])
    assert np.allclose(t - t[0], (c["t_ns"] - c["t_ns"][0]) / 1e9, atol=1e-6)


def test_export_blf_without_can_source_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    p = tmp_path / "nocan.mcap"
    with RecordingWriter(p) as w:
        w.add_source("imu", "imu-serial")
    rc, _, err = _run(capsys, "log", "export", str(p), "--format", "blf", "-o", str(tmp_path / "o"))
    assert (
        rc == 2 and err.startswith("hilnav: error:") and "no CAN source" in err and "imu [imu-serial]" in err
    )


def test_recover_cli_reports_kept_and_lost(
    rec: tuple[Path, dict], capsys: pytest.CaptureFixture, tmp_path: Path
) -> None:
    _p, exp = rec
    # an unfinished file: several flushed chunks, then the tail of a torn chunk
    src = tmp_path / "torn.mcap"
    with RecordingWriter(src) as w:
        w.add_source("imu", "imu-serial")
        for i in range(10):
            w.write_bytes("imu", exp["data"][i * 100 : (i + 1) * 100], T0 + i * NS)
            w.flush()
        size_at_last_flush = src.stat().st_size
    buf = src.read_bytes()[:size_at_last_flush]
    src.write_bytes(buf + b"\x06" + (5000).to_bytes(8, "little") + b"partial chunk")
    rc, _, err = _run(capsys, "log", "info", str(src))
    assert rc == 2 and "hilnav log recover" in err and "Traceback" not in err and err.count("\n") == 1
    rc, out, _ = _run(capsys, "log", "recover", str(src), "-o", str(tmp_path / "fixed.mcap"))
    assert rc == 0
    assert "recovered 10 messages" in out and "/raw/imu: 10 messages" in out
    assert "lost: 22 bytes after the last intact record" in out
    r = RecordingReader(tmp_path / "fixed.mcap")
    assert r.read_bytes("imu")[0] == exp["data"][:1000]
    assert r.metadata["hilnav.recovery"]["lost_tail_bytes"] == "22"
    rc, out, _ = _run(capsys, "log", "recover", str(src), "--json")
    rep = json.loads(out)
    assert rep["messages"] == 10 and rep["output"].endswith("torn.recovered.mcap") and not rep["finished"]
    assert rep["start_ns"] == T0 and rep["end_ns"] == T0 + 9 * NS
    rc, out, _ = _run(capsys, "log", "info", rep["output"])
    assert rc == 0 and "(recovered)" in out


def test_bad_files_give_one_line_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture, rec: tuple[Path, dict]
) -> None:
    rng = np.random.default_rng(5)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(rng.integers(0, 256, 3000, dtype=np.uint8).tobytes())
    trunc = tmp_path / "trunc.mcap"
    trunc.write_bytes(rec[0].read_bytes()[:-100])
    magic = tmp_path / "magic.mcap"
    magic.write_bytes(b"\x89MCAP1\r\n" + rec[0].read_bytes()[8:])
    other = tmp_path / "other.mcap"
    from mcap.writer import Writer as McapWriter

    with open(other, "wb") as f:
        mw = McapWriter(f)
        mw.start("", "someone else")
        mw.add_message(mw.register_channel("/x", "json", 0), 1, b"{}", 1)
        mw.finish()
    for argv, pat in [
        (["log", "info", str(junk)], "not an MCAP file"),
        (["log", "export", str(junk), "-o", str(tmp_path / "e")], "not an MCAP file"),
        (["log", "recover", str(junk)], "not an MCAP file"),
        (["log", "info", str(trunc)], "not finished"),
        (["log", "export", str(trunc)], "hilnav log recover"),
        (["log", "info", str(tmp_path / "none.mcap")], "no such file"),
        (["log", "info", str(magic)], "not an MCAP file"),
        (["log", "info", str(other)], "not a hilnav recording"),
        (["log", "export", str(other), "-o", str(tmp_path / "e2")], "not a hilnav recording"),
        (["log", "view", str(trunc)], "hilnav log recover"),
    ]:
        rc, out, err = _run(capsys, *argv)
        assert rc == 2, argv
        assert err.startswith("hilnav: error: ") and pat in err and err.count("\n") == 1, (argv, err)
        assert "Traceback" not in err and out == ""


def test_view_adds_foxglove_channels(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from pynmeagps import NMEAReader

    from daq.ubx import ubx_nav_pvt
    from daq.view import parse_gga

    p = tmp_path / "sim.mcap"
    n = 50
    t = np.arange(n, dtype=np.int64) * 100_000_000
    lat, lon = np.radians(55.75 + 1e-5 * np.arange(n)), np.radians(-37.6 + 1e-5 * np.arange(n))
    gdata, goff = nmea_sentences(T0 + t, lat, lon, np.full(n, 150.0), np.zeros((n, 3)), which=("GGA", "RMC"),
                                 geoid_sep_m=14.0)
    udata, uoff = ubx_nav_pvt(T0 + t, lat, lon, np.full(n, 170.0), np.zeros((n, 3)))
    q = np.tile([0.9238795, 0.0, 0.0, 0.3826834], (n, 1))
    imu, ioff, _ = _imu_bytes(600, np.random.default_rng(1))
    with RecordingWriter(p) as w:
        w.add_source("gps", "gnss-nmea")
        w.add_source("ubx", "gnss-ubx")
        w.add_source("imu", "imu-serial")
        w.write_frames("gps", gdata, goff, np.repeat(t, 2))
        w.write_frames("ubx", udata, uoff, t)
        w.write_frames("imu", imu, ioff, (np.arange(600, dtype=np.int64) * NS) // 600)
        w.write_truth("trajectory", t, lat_rad=lat, lon_rad=lon, h_m=np.full(n, 170.0),
                      pos_enu_m=np.ones((n, 3)), q_bl=q, vel_enu_mps=np.zeros((n, 3)))
        w.write_event("gps", 5, "source-lost", "x")
        w.set_metadata("render", {"seed": "7"})
    rc, out, _ = _run(capsys, "log", "view", str(p), "--rate", "5")
    assert rc == 0 and "/decoded/gps_fix" in out and "/decoded/truth_pose" in out
    r = RecordingReader(tmp_path / "sim.view.mcap")
    assert r.decoded_channels == ["gps_fix", "imu_imu", "truth_fix", "truth_pose", "truth_vel", "ubx_fix"]
    tf, fixes = r.read_decoded("gps_fix")
    assert tf.tolist() == t[::2].tolist()  # 10 Hz decimated to 5 Hz
    ref = NMEAReader.parse(gdata[: goff[1]])  # the library parses the same sentence
    assert abs(fixes[0]["latitude"] - ref.lat) < 1e-9 and abs(fixes[0]["longitude"] - ref.lon) < 1e-9
    assert abs(fixes[0]["altitude"] - 164.0) < 1e-6 and parse_gga(gdata[goff[1]:goff[2]]) is None  # RMC
    _, uf = r.read_decoded("ubx_fix")
    assert abs(uf[0]["latitude"] - 55.75) < 1e-7 and uf[0]["position_covariance_type"] == 2
    _, poses = r.read_decoded("truth_pose")
    # shown in the X-forward display frame (q_B^L ⊗ Rz(+90°)): Foxglove's +X arrow is body +Y, the nose
    o = poses[0]["pose"]["orientation"]
    from nav.frames import quat_to_dcm

    q_dl = np.array([o["w"], o["x"], o["y"], o["z"]])
    assert np.allclose(quat_to_dcm(q_dl) @ [1.0, 0, 0], quat_to_dcm(q[0]) @ [0, 1.0, 0], atol=1e-7)
    assert np.allclose(quat_to_dcm(q_dl) @ [0, 0, 1.0], quat_to_dcm(q[0]) @ [0, 0, 1.0], atol=1e-7)
    assert r.decoded_schema("truth_pose")[0] == "foxglove.PoseInFrame"
    # the copy keeps everything else
    assert r.read_bytes("gps")[0] == gdata and r.read_bytes("ubx")[0] == udata
    assert r.metadata["render"] == {"seed": "7"} and len(r.events()) == 1
    assert np.array_equal(r.read_truth("trajectory")["q_bl"], q)


def test_console_script_subprocess(rec: tuple[Path, dict]) -> None:
    exe = Path(sys.executable).parent / "hilnav"
    r = subprocess.run(
        [str(exe), "log", "info", str(rec[0]), "--json", "--no-decode"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["sources"]["bus"]["frames"] == 50 and "decoded" not in info["sources"]["imu"]
    r = subprocess.run(
        [str(exe), "log", "info", str(rec[0]) + ".nope"], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2 and r.stderr.startswith("hilnav: error:") and "Traceback" not in r.stderr


def _strict(data: bytes) -> dict:
    def bad(c: str) -> None:
        raise ValueError(f"non-JSON constant {c}")

    return json.loads(data, parse_constant=bad)


def test_view_writes_strict_json_gga_without_accuracy_is_unknown(tmp_path: Path, capsys) -> None:
    """Review issue 3 #4: GGA fixes got NaN covariance with type 2 and an empty altitude gave NaN —
    JSON.parse (Foxglove) rejects NaN. Now zeros + type 0 per row, no fix without altitude."""
    from daq.nmea import nmea_checksum
    from daq.ubx import ubx_nav_pvt

    n = 6
    t = np.arange(n, dtype=np.int64) * 200_000_000
    lat, lon = np.radians(np.full(n, 55.75)), np.radians(np.full(n, 37.6))
    gdata, goff = nmea_sentences(T0 + t, lat, lon, np.full(n, 150.0), np.zeros((n, 3)), which=("GGA",))
    udata, uoff = ubx_nav_pvt(T0 + t, lat, lon, np.full(n, 170.0), np.zeros((n, 3)))
    body = b"GPGGA,120000.00,5545.0000,N,03736.0000,E,1,08,0.9,,M,14.0,M,,"
    no_alt = b"$" + body + b"*%02X\r\n" % nmea_checksum(body)
    pieces, times = [], []
    for i in range(n):  # one mixed source: GGA, NAV-PVT, and a GGA with an empty altitude
        g = gdata[goff[i] : (goff[i + 1] if i + 1 < n else None)]
        u = udata[uoff[i] : (uoff[i + 1] if i + 1 < n else None)]
        pieces += [g, u, no_alt]
        times += [t[i], t[i] + 5_000_000, t[i] + 10_000_000]
    data = b"".join(pieces)
    off = np.cumsum([0] + [len(x) for x in pieces[:-1]])
    p = tmp_path / "mixed.mcap"
    with RecordingWriter(p) as w:
        w.add_source("gnss", "gnss-mixed")
        w.write_frames("gnss", data, off, np.array(times, np.int64))
    rc, _, _ = _run(capsys, "log", "view", str(p), "--rate", "1000")
    assert rc == 0
    r = RecordingReader(tmp_path / "mixed.view.mcap")
    raw = [_strict(d) for _, _, d in r.iter_messages(["/decoded/gnss_fix"])]
    assert len(raw) == 2 * n  # the altitude-less GGA gives no fix
    types = [m["position_covariance_type"] for m in raw]
    assert types == [0, 2] * n
    for m in raw[0::2]:
        assert m["position_covariance"] == [0.0] * 9 and abs(m["altitude"] - 150.0) < 1e-6
    assert all(m["position_covariance"][0] > 0 for m in raw[1::2])
    with pytest.raises(HilnavError, match="NaN"):  # the writer itself refuses non-JSON numbers
        with RecordingWriter(tmp_path / "nan.mcap") as w:
            w.write_scalars("x", np.array([1]), v=np.array([np.nan]))


def _can_imu_recording(p: Path, settings: dict) -> tuple[np.ndarray, np.ndarray]:
    from daq.can_profile import CanProfile
    from daq.recording_format import CAN_FD

    prof = CanProfile()
    rng = np.random.default_rng(3)
    m = 30
    dth, dv = rng.normal(0, 1e-4, (m, 3)), rng.normal(0, 1e-3, (m, 3))
    fr = prof.encode_inertial(dth, dv, carry=False)
    keep = np.ones(len(fr), bool)
    keep[4 * 10 + 3] = False  # the status frame of cycle 10: cycle 10 incomplete, cycle 11 intact
    keep[4 * 20 : 4 * 21] = False  # cycle 20 lost whole: a counter gap
    fr = fr.take(np.flatnonzero(keep))
    n = len(fr)
    t = T0 + np.arange(n, dtype=np.int64) * 2_500_000
    with RecordingWriter(p) as w:
        w.add_source("bus", "can", settings=settings)
        w.write_can("bus", t, fr.arb_id, fr.dlc, fr.data, np.zeros(n, np.uint8))
        fd = np.zeros((1, 64), np.uint8)
        w.write_can("bus", [t[-1] + 1], [0x7F0], [64], fd, [CAN_FD])  # an FD frame the profile skips
    return dth, dv


def test_info_and_export_decode_can_imu_with_the_profile_the_source_names(tmp_path, capsys) -> None:
    p = tmp_path / "c.mcap"
    dth, dv = _can_imu_recording(p, {"dbc": "hg1700", "bitrate": 1_000_000})
    rc, out, _ = _run(capsys, "log", "info", str(p), "--json")
    bus = json.loads(out)["sources"]["bus"]
    assert rc == 0 and bus["fd"] == 1
    d = bus["decoded"]
    # the counter skips at cycle 11 (cycle 10's status, which carries it, is lost) and at cycle 21
    assert (d["cycles"], d["incomplete_cycles"], d["counter_gaps"], d["cycles_missed"]) == (29, 1, 2, 2)
    rc, _, _ = _run(capsys, "log", "export", str(p), "-o", str(tmp_path / "x"))
    imu = np.load(tmp_path / "x" / "bus_imu.npz")
    ok = imu["complete"]
    ref = np.delete(np.arange(30), 20)  # decoded cycles ↔ true cycles
    assert np.array_equal(imu["counter"][ok], ref[ok])
    assert np.allclose(imu["dtheta_x_rad"][ok], dth[ref[ok], 0], atol=2.0**-33)
    assert np.allclose(imu["dv_z_mps"][ok], dv[ref[ok], 2], atol=2.0**-27 * 0.3048)
    assert np.isnan(imu["dtheta_x_rad"][~ok]).sum() == 0 and ok.sum() == 28
    # a CAN source naming no profile: raw statistics only; --dbc/--mapping name one
    p2 = tmp_path / "bare.mcap"
    _can_imu_recording(p2, {})
    rc, out, _ = _run(capsys, "log", "info", str(p2), "--json")
    assert "cycles" not in json.loads(out)["sources"]["bus"]["decoded"]
    mp = tmp_path / "map.toml"
    mp.write_text(
        "[mapping]\n"
        + "".join(f'delta_angle_{a} = ["HG_DELTA_{a.upper()}", "DELTA_ANGLE_{a.upper()}"]\n' for a in "xyz")
        + 'counter = ["HG_STATUS", "COUNTER"]\n'
    )
    from daq.can_profile import BUILTIN_DBC

    rc, out, _ = _run(
        capsys, "log", "info", str(p2), "--json", "--dbc", str(BUILTIN_DBC), "--mapping", str(mp)
    )
    d = json.loads(out)["sources"]["bus"]["decoded"]
    assert rc == 0 and d["cycles"] == 29 and d["counter_gaps"] == 2


@pytest.mark.parametrize(
    ("toml", "needle"),
    [
        ('[mapping]\nwarp = ["A", "B"]\n', "key 'warp' is no CAN field"),
        ('[mapping]\ncounter = ["HG_STATUS"]\n', "key 'counter' must be \\[MESSAGE, SIGNAL\\]"),
        ('[mapping]\ncounter = ["NOPE", "COUNTER"]\n', "no message 'NOPE'"),
        ("[mapping\n", "not readable TOML"),
    ],
)
def test_bad_user_mapping_is_one_line(tmp_path, capsys, toml, needle) -> None:
    from daq.source_specs import parse_can_spec

    p = tmp_path / "c.mcap"
    _can_imu_recording(p, {})
    mp = tmp_path / "m.toml"
    mp.write_text(toml)
    for cmd in ("info", "export"):
        assert main(["log", cmd, str(p), "--mapping", str(mp)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("hilnav: error: ") and err.count("\n") == 1
        assert __import__("re").search(needle, err), err
    with pytest.raises(HilnavError, match=needle):  # the logger's source option checks the same
        parse_can_spec(f"c=virtual:x@500000:mapping={mp}")
    with pytest.raises(HilnavError, match="DBC file not found"):
        parse_can_spec(f"c=virtual:x@500000:dbc={tmp_path / 'none.dbc'}")
    ok = tmp_path / "ok.toml"
    ok.write_text('[mapping]\ncounter = ["HG_STATUS", "COUNTER"]\n')
    spec = parse_can_spec(f"c=virtual:x@500000:dbc=hg1700,mapping={ok}")
    assert spec.settings()["mapping"] == str(ok) and spec.settings()["dbc"] == "hg1700"
    assert "dbc" not in spec.bus_kwargs and "mapping" not in spec.bus_kwargs
