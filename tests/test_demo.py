"""`hilnav demo`: the closed loop at reduced length — progress lines, the identified-vs-true table,
the aircraft render with the identified model, the free INS, one HTML report with its plots."""

from __future__ import annotations

import re

import pytest

from hilnav.cli import main


@pytest.mark.slow
def test_demo_short_loop_writes_one_report(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--drive-s", "180", "--flight-s", "60", "--rate", "2.5"]) == 0
    text = capsys.readouterr().out
    for k in range(1, 7):
        assert f"[{k}/6]" in text  # progress, step by step
    assert "arw_deg_per_sqrt_h = 0.125" in text  # the true parameters are printed
    assert re.search(r"gyro bias x\s+identified\s+\S+ ± \S+\s+true", text)
    assert "imu → imu: served 2592000, logged 2592000 (byte for byte)" in text  # 180 s × 600 × 24 B
    page = out / "report" / "index.html"
    assert text.strip().splitlines()[-1].endswith(f"report: {page.resolve()}")
    html = page.read_text()
    assert "the recording equals the served stream byte for byte" in html
    assert "accel bias y" in html and "GNSS delay" in html
    assert (out / "report" / "navigation.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "report" / "identify" / "index.html").is_file()
    assert 'src="navigation.png"' in html and 'href="identify/index.html"' in html
    assert (out / "identified-errors.toml").read_text().startswith("schema")
    # the aircraft was rendered with the identified model (the file is attached to the render)
    from daq.recording_reader import RecordingReader

    r = RecordingReader(out / "cessna-pattern-identified.mcap")
    assert "identified-errors" in r.metadata["recording"]["imu_error_model"]


def test_demo_bad_options_are_one_line(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--drive-s", "30"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hilnav: error: --drive-s 30") and err.count("\n") == 1
    assert main(["demo", "--out", str(tmp_path), "--rate", "0"]) == 2
    assert "--rate 0" in capsys.readouterr().err
