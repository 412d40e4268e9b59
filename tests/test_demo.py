"""`hilnav demo`: its option checks. The demo itself (progress lines, the identified-vs-true table,
the aircraft render with the identified model, the free INS, one HTML report with its plots) runs
once at reduced length in tests/test_closed_loop.py, shared with the end-to-end checks there."""

from __future__ import annotations

from hilnav.cli import main


def test_demo_bad_options_are_one_line(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--drive-s", "30"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hilnav: error: --drive-s 30") and err.count("\n") == 1
    assert main(["demo", "--out", str(tmp_path), "--rate", "0"]) == 2
    assert "--rate 0" in capsys.readouterr().err
