"""Geoid heights (issue 13 item 2): EGM96 undulation from the shipped 15′ grid; heights above the
ellipsoid inside, above MSL on the wire (GGA altitude + separation, UBX height/hMSL).

Reference values: NGA's EGM96 check points, the geoid heights its interpolation program prints for
the six test points distributed with the 15′ grid (WW15MGH.GRD's README, OUTINTPT.DAT)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pynmeagps import NMEAReader
from pyubx2 import UBXReader

from daq.recording_reader import RecordingReader
from nav.exceptions import HilnavError
from nav.geoid import ellipsoid_height_m, msl_height_m, undulation_for, undulation_m
from sim.render import render_scene
from sim.scene import Scene, load_scene

#: (latitude °, longitude ° east, N m): NGA OUTINTPT.DAT
NGA_POINTS = [
    (38.6281550, 269.7791550, -31.628),
    (-14.6212170, 305.0211140, -2.969),
    (46.8743190, 102.4487290, -43.575),
    (-23.6174460, 133.8747120, 15.871),
    (38.6254730, 359.9995000, 50.066),  # across the 0° meridian: the grid wraps
    (-0.4667440, 0.0023000, 17.329),
]


@pytest.mark.parametrize(("lat", "lon", "n"), NGA_POINTS)
def test_undulation_at_ngas_check_points(lat: float, lon: float, n: float) -> None:
    got = float(undulation_m(math.radians(lat), math.radians(lon)))
    assert got == pytest.approx(n, abs=0.015)  # bicubic on the 15′ grid (cm-rounded): ≤ 1.2 cm here
    # the same point with its longitude in (−180°, 180°]
    assert float(undulation_m(math.radians(lat), math.radians(lon - 360.0))) == pytest.approx(got, abs=1e-9)


def test_undulation_is_smooth_vectorised_and_checked() -> None:
    lat = np.radians(np.linspace(-90.0, 90.0, 7))
    n = undulation_m(lat[:, None], np.radians(np.linspace(-180, 180, 5))[None, :])
    assert n.shape == (7, 5) and np.all(np.abs(n) < 110)  # the geoid lies within ±107 m
    assert np.ptp(n[0]) < 1e-9 and np.ptp(n[-1]) < 1e-9  # one value at each pole
    assert float(undulation_m(math.radians(55.75), math.radians(37.6))) == pytest.approx(14.5, abs=0.1)
    h = np.array([0.0, 100.0])
    np.testing.assert_allclose(ellipsoid_height_m(msl_height_m(h, 0.7, 0.3), 0.7, 0.3), h, atol=1e-12)
    np.testing.assert_array_equal(undulation_for("none", np.zeros(3), np.zeros(3)), 0.0)
    with pytest.raises(HilnavError, match="beyond ±90 deg"):
        undulation_m(math.radians(91.0), 0.0)
    with pytest.raises(HilnavError, match="must be finite"):
        undulation_m(np.nan, 0.0)
    with pytest.raises(HilnavError, match="geoid model 'egm2008' unknown; allowed: egm96, none"):
        undulation_for("egm2008", 0.0, 0.0)


def test_the_sphere_has_no_egm96() -> None:
    data = load_scene("static").scene.model_dump(exclude_none=True)
    data["environment"] = {"earth": "sphere", "geoid": "egm96"}
    with pytest.raises(ValueError, match="geoid 'egm96' is referred to the WGS-84 ellipsoid"):
        Scene.model_validate(data)
    data["environment"] = {"earth": "sphere"}
    assert Scene.model_validate(data).environment.geoid_model == "none"


def _static_at(lat: float, lon: float, h_msl: float) -> Scene:
    """The static scene at (lat, lon), h_msl above MSL, with an ideal GNSS (no noise, no delay)."""
    data = load_scene("static").scene.model_dump(exclude_none=True)
    data["initial"].update(lat_deg=lat, lon_deg=(lon + 180.0) % 360.0 - 180.0, h_m=h_msl)
    data["sensors"]["gnss"] = {"rate_hz": 1}
    data["outputs"]["nmea"] = {"sentences": ["GGA"]}
    data["outputs"]["ubx"] = {"messages": ["NAV-PVT"]}
    return Scene.model_validate(data)


@pytest.mark.parametrize(("lat", "lon", "n"), [NGA_POINTS[0], NGA_POINTS[2], NGA_POINTS[5]])
def test_gnss_heights_on_the_wire_at_known_points(tmp_path: Path, lat: float, lon: float, n: float) -> None:
    out = tmp_path / "g.mcap"
    render_scene(_static_at(lat, lon, 250.0), out, duration_s=3.0)
    rec = RecordingReader(out)
    assert rec.metadata["recording"]["geoid"] == "egm96"
    data, off, _ = rec.read_bytes("gnss")
    gga = NMEAReader.parse(data[off[0] : off[1]])
    assert gga.msgID == "GGA"
    assert gga.alt == pytest.approx(250.0, abs=0.005)  # MSL, as the scene gave it
    assert gga.sep == pytest.approx(n, abs=0.02)  # EGM96 separation, printed to 1 cm
    u, uo, _ = rec.read_bytes("gnss_ubx")
    pvt = UBXReader.parse(u[uo[0] : uo[1]])
    assert pvt.hMSL == pytest.approx(250_000, abs=1)  # mm
    assert (pvt.height - pvt.hMSL) / 1000 == pytest.approx(n, abs=0.015)
    truth = rec.read_truth("gnss")
    np.testing.assert_allclose(truth["h_m"], 250.0 + truth["geoid_sep_m"], atol=1e-9)  # inside: ellipsoid
    np.testing.assert_allclose(truth["geoid_sep_m"], n, atol=0.015)


def test_noisy_fix_separation_follows_the_reported_position(tmp_path: Path) -> None:
    out = tmp_path / "p.mcap"
    render_scene("cessna-pattern", out, duration_s=5.0)
    rec = RecordingReader(out)
    u, uo, _ = rec.read_bytes("gnss_ubx")
    for k in range(0, len(uo) - 1, 10):
        pvt = UBXReader.parse(u[uo[k] : uo[k + 1]])
        n = float(undulation_m(math.radians(pvt.lat), math.radians(pvt.lon)))
        assert (pvt.height - pvt.hMSL) / 1000 == pytest.approx(n, abs=0.0015)
