"""Nothing changes on the wire: every built-in scene's render (default seed, a prefix of
``render_hashes.PREFIX_S`` seconds) has the content digest recorded in tests/data/render_hashes.json.

The full-length digests are in the same file and checked with ``python tests/render_hashes.py --check``
(about 30 s of CPU; too slow for every test run). The digest leaves out only the creation time and
the software version (daq.recording_digest); a file SHA-256 would differ between any two renders."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from render_hashes import HASHES, PREFIX_S, digests

from daq.recording_digest import recording_digest
from nav.exceptions import HilnavError
from sim.render import render_scene
from sim.scene import builtin_scenes


def test_the_hash_file_covers_every_built_in_scene_at_full_length_and_prefix() -> None:
    recorded = json.loads(HASHES.read_text())
    assert recorded["prefix_s"] == PREFIX_S
    assert set(recorded["prefix"]) == set(builtin_scenes()) == set(recorded["full"])


def test_every_built_in_scene_renders_the_recorded_bytes() -> None:
    recorded = json.loads(HASHES.read_text())["prefix"]
    assert digests(PREFIX_S) == recorded


def test_the_digest_ignores_the_wall_clock_and_sees_another_seed(tmp_path: Path) -> None:
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    render_scene("static", a, duration_s=2.0)
    render_scene("static", b, duration_s=2.0)  # another created_utc and other attachment times
    render_scene("static", c, duration_s=2.0, seed=2)  # other IMU and GNSS noise
    assert a.read_bytes() != b.read_bytes()
    assert recording_digest(a) == recording_digest(b) != recording_digest(c)


def test_the_digest_of_a_file_that_is_no_recording_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    with pytest.raises(HilnavError, match=r"bad\.mcap"):
        recording_digest(bad)
