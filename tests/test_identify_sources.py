"""`hilnav identify` on recordings with several GNSS sources, and its bad-input paths that the
main identify tests do not reach: which GNSS source is used (UBX NAV-PVT over NMEA by default,
`--gnss-source` to override) and where that is recorded; a broken IMU stream, an IMU gap and an
unknown source name give one line and exit 2 for both `run` and `report`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from daq.recording_reader import RecordingReader
from daq.recording_writer import RecordingWriter
from hilnav.cli import main
from identify.drive_plan import error_model_toml, scene_toml
from sim.errors import load_error_model
from sim.render import render_scene
from sim.scene import load_scene


@pytest.fixture(scope="module")
def both(tmp_path_factory) -> Path:
    """A 10-min identification drive with the receiver's NMEA and UBX NAV-PVT as two sources."""
    tmp = tmp_path_factory.mktemp("both")
    (tmp / "em.toml").write_text(error_model_toml(gnss_vel_sigma_mps=0.05))
    text = scene_toml(660.0, error_model=str(tmp / "em.toml"), static_s=60.0)
    (tmp / "s.toml").write_text(text + '[outputs.ubx]\nmessages = ["NAV-PVT"]\n')
    p = tmp / "both.mcap"
    render_scene(load_scene(tmp / "s.toml"), p)
    assert {n: s.kind for n, s in RecordingReader(p).sources.items()} == {
        "imu": "imu-serial", "gnss": "gnss-nmea", "gnss_ubx": "gnss-ubx"}
    return p


def test_nav_pvt_is_taken_over_nmea_and_recorded(both: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "e.toml"
    assert main(["identify", "run", str(both), "-o", str(out), "--json", "--quiet"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["imu_source"] == "imu" and s["gnss_source"] == "gnss_ubx"
    assert s["gnss_source_reason"].startswith("preferred over gnss [gnss-nmea]")
    assert "NAV-PVT" in s["gnss_source_reason"]
    prov = load_error_model(out).provenance
    assert prov is not None and prov.settings["gnss_source"] == "gnss_ubx"
    assert prov.settings["imu_source"] == "imu"
    # the override: NMEA; the same drive gives the same biases within their standard errors
    args = ["identify", "run", str(both), "-o", str(out), "--json", "--quiet", "--gnss-source", "gnss"]
    assert main(args) == 0
    n = json.loads(capsys.readouterr().out)
    assert n["gnss_source"] == "gnss" and n["gnss_source_reason"] == "named by the caller"
    assert load_error_model(out).provenance.settings["gnss_source"] == "gnss"
    d = np.subtract(n["gyro_bias_deg_per_h"][:2], s["gyro_bias_deg_per_h"][:2])
    assert np.all(np.abs(d) < np.array(s["gyro_bias_se_deg_per_h"][:2])), d
    # the plain line says which sources were used
    assert main(["identify", "run", str(both), "-o", str(out), "--quiet"]) == 0
    assert "sources: IMU imu, GNSS gnss_ubx (preferred over gnss [gnss-nmea]" in capsys.readouterr().out


def _copy(src: Path, dst: Path, imu: tuple[bytes, np.ndarray, np.ndarray] | None = None) -> Path:
    """``src`` rewritten source by source (metadata kept), the IMU bytes replaced by ``imu``."""
    r = RecordingReader(src)
    with RecordingWriter(dst, metadata=dict(r.metadata.get("recording", {}))) as w:
        for name, info in r.sources.items():
            w.add_source(name, info.kind, settings=info.settings)
        for name in r.sources:
            data, off, t = imu if (imu is not None and name == "imu") else r.read_bytes(name)
            w.write_frames(name, data, off, t)
    return dst


@pytest.mark.parametrize("cmd", ["run", "report"])
def test_broken_imu_stream_gap_and_unknown_source_exit_2(both: Path, tmp_path: Path, capsys, cmd) -> None:
    out = str(tmp_path / ("o.toml" if cmd == "run" else "rep"))
    data, off, t = RecordingReader(both).read_bytes("imu")
    # a broken stream: the IMU source holds noise, no frame decodes
    junk = np.random.default_rng(3).integers(0, 256, len(data) // 50, dtype=np.uint8).tobytes()
    p = _copy(both, tmp_path / "junk.mcap", (junk, np.array([0]), t[:1]))
    assert main(["identify", cmd, str(p), "-o", out, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no IMU increments" in err and len(err.splitlines()) == 1, err
    # 1.5 s of the IMU stream lost (a cable pulled): longer than the loops can bridge
    cut = (t >= t[0] + 300 * 10**9) & (t < t[0] + 301_500_000_000)
    a, b = off[np.argmax(cut)], off[len(cut) - np.argmax(cut[::-1])]
    keep = ~cut
    gap = data[:a] + data[b:]
    noff = np.where(off[keep] >= b, off[keep] - (b - a), off[keep])
    p = _copy(both, tmp_path / "gap.mcap", (gap, noff, t[keep]))
    assert main(["identify", cmd, str(p), "-o", out, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "IMU gap of 1.5" in err and "at t = 300" in err and len(err.splitlines()) == 1, err
    # a source name that is not there: the sources are listed
    assert main(["identify", cmd, str(both), "-o", out, "--quiet", "--gnss-source", "nope"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no source 'nope'" in err and "gnss_ubx [gnss-ubx]" in err and len(err.splitlines()) == 1, err
    assert not Path(out).exists()
