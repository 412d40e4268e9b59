"""The `hilnav` command line: help, version, and the one-line error contract."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hilnav import cli
from nav.exceptions import HilnavError


def test_help_lists_demo(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(["--help"])
    assert exc.value.code == 0
    assert "demo" in capsys.readouterr().out


def test_no_command_prints_help_and_fails(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main([]) == 2
    assert "usage: hilnav" in capsys.readouterr().out


def test_hilnav_error_is_one_line_exit_2(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def boom(args: object) -> int:
        raise HilnavError("scene.toml: key 'rate_hz' must be > 0, got -5")

    parser = cli.build_parser()
    real_parse = parser.parse_args

    def parse(argv: list[str] | None = None):  # type: ignore[no-untyped-def]
        ns = real_parse(["demo"])
        ns.func = boom
        return ns

    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    monkeypatch.setattr(parser, "parse_args", parse)
    assert cli.main(["demo"]) == 2
    err = capsys.readouterr().err
    assert err == "hilnav: error: scene.toml: key 'rate_hz' must be > 0, got -5\n"


def test_console_script_runs_as_module() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "hilnav", "--version"], capture_output=True, text=True, check=True
    )
    assert out.stdout.startswith("hilnav ")


def test_demo_out_that_cannot_be_a_folder_is_one_line(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert cli.main(["demo", "--out", str(blocker / "x")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hilnav: error: --out ") and "cannot create the output folder" in err
    assert err.count("\n") == 1
