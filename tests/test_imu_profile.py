"""IMU line rate per profile (issue 13 item 4): the HG4930-family async link is RS-422 1 Mbit/s 8N1,
settable, and the logger's spec parser and the render's recording metadata take it from the profile."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from daq.hg1700 import CONTROL_LEN, INERTIAL_LEN
from daq.imu_profile import PROFILES, get_profile, profile_from_config
from daq.recording_reader import RecordingReader
from daq.source_specs import parse_serial_spec
from nav.exceptions import HilnavError
from sim.render import render_scene
from sim.scene import Scene, load_scene


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_every_builtin_profile_is_the_hg4930_async_link(name: str) -> None:
    p = get_profile(name)
    assert (p.line_rate_bps, p.line_format, p.line) == (1_000_000, "8N1", "RS-422 asynchronous")
    # 5 × 20 B + 44 B per 10 ms at 10 bits a byte: 144 kbit/s, 14 % of the line
    assert p.frame_wire_bits_per_s() == (5 * CONTROL_LEN + INERTIAL_LEN) * 10 * 100 == 144_000


def test_line_rate_is_settable_and_checked() -> None:
    p = profile_from_config({"profile": "hg4930", "line_rate_bps": 4_000_000})
    assert p.line_rate_bps == 4_000_000 and p.name == "hg4930"
    with pytest.raises(HilnavError, match=r"imu.line_rate_bps: expected a positive integer bit/s, got 'f"):
        profile_from_config({"profile": "hg4930", "line_rate_bps": "fast"})
    with pytest.raises(HilnavError, match=r"line_rate_bps: .*144000 bit/s of messages do not fit a 115200"):
        profile_from_config({"profile": "hg4930", "line_rate_bps": 115_200})
    with pytest.raises(HilnavError, match="line_rate_bps must be a positive integer"):
        replace(get_profile("hg1700-ag58"), line_rate_bps=0)


def test_logger_spec_takes_the_profiles_line_rate_unless_given() -> None:
    assert parse_serial_spec("imu=/dev/ttyUSB0:profile=hg4930").baud == 1_000_000
    assert parse_serial_spec("imu=/dev/ttyUSB0").baud == get_profile("hg1700-ag58").line_rate_bps
    assert parse_serial_spec("imu=/dev/ttyUSB0@921600:profile=hg4930").baud == 921_600  # still settable
    assert parse_serial_spec("gps=/dev/ttyACM0", gnss=True).baud == 115_200  # GNSS keeps its own


def test_render_metadata_names_the_profiles_line(tmp_path: Path) -> None:
    out = tmp_path / "s.mcap"
    render_scene("static", out, duration_s=1.0)
    s = RecordingReader(out).sources["imu"].settings
    assert (s["baud"], s["line"], s["line_format"]) == (1_000_000, "RS-422 asynchronous", "8N1")
    data = load_scene("static").scene.model_dump(exclude_none=True)
    data["outputs"]["imu_serial"]["baud"] = 921_600
    render_scene(Scene.model_validate(data), tmp_path / "b.mcap", duration_s=1.0)
    assert RecordingReader(tmp_path / "b.mcap").sources["imu"].settings["baud"] == 921_600
