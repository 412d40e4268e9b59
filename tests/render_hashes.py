"""Content digests of every built-in scene's render, to show that a refactor changed nothing on the wire.

``tests/data/render_hashes.json`` holds, for each built-in scene (``hilnav sim scenes``) rendered
with its default seed, the :func:`daq.recording_digest.recording_digest` of the full-length
render and of a :data:`PREFIX_S`-second prefix (``--duration``). The digest covers every MCAP
record's bytes except the creation time and software version (a plain file SHA-256 differs
between two renders of the same scene for those alone). ``tests/test_render_hashes.py`` checks
the prefixes on every test run; the full lengths (about 30 s of CPU for all five scenes) are
checked by hand after a change that could touch the wire:

    .venv/bin/python tests/render_hashes.py --check          # full length and prefixes
    .venv/bin/python tests/render_hashes.py --write          # record them anew (only on purpose)
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HASHES = Path(__file__).resolve().parent / "data" / "render_hashes.json"
#: length of the prefix the test suite renders, s (covers a take-off roll, the car's static start)
PREFIX_S = 45.0


def digests(duration_s: float | None, names: list[str] | None = None) -> dict[str, str]:
    """Scene name → content digest of its render with the default seed (``duration_s`` None: full)."""
    from daq.recording_digest import recording_digest
    from sim.render import render_scene
    from sim.scene import builtin_scenes

    out: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in names or sorted(builtin_scenes()):
            path = Path(tmp) / f"{name}.mcap"
            render_scene(name, path, duration_s=duration_s)
            out[name] = recording_digest(path)
            path.unlink()
    return out


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true", help="record the digests anew")
    ap.add_argument("--check", action="store_true", help="compare with the recorded digests (default)")
    ap.add_argument("--prefix-only", action="store_true", help="only the prefixes (what the tests check)")
    args = ap.parse_args(argv)
    now = {"prefix_s": PREFIX_S, "prefix": digests(PREFIX_S)}
    if not args.prefix_only:
        now["full"] = digests(None)
    if args.write:
        HASHES.write_text(json.dumps(now, indent=2, sort_keys=True) + "\n")
        print(f"wrote {HASHES}")
        return 0
    old = json.loads(HASHES.read_text())
    bad = 0
    for part in ("prefix", "full"):
        for name, digest in now.get(part, {}).items():
            same = old[part].get(name) == digest
            bad += not same
            print(f"{part:6s} {name:22s} {'same' if same else 'DIFFERENT'} {digest}")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
