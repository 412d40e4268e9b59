"""A content digest of a recording: SHA-256 over what it holds, not over how the file was cut.

Two renders of the same scene with the same seed hold the same content but not the same file
bytes: the ``hilnav`` metadata record carries the creation time (``created_utc``) and the software
version (``software``), attachments carry their creation time, and the writer also ends blocks on
a wall-clock flush (``flush_interval_s``), so a slow run (numba compiling its kernels) cuts a
stream into more, shorter blocks. :func:`recording_digest` hashes, in a fixed order, every raw
source's bytes, frame offsets and int-ns times (CAN: every frame array), every truth channel's
arrays, every decoded channel's messages, the events, every attachment's name and bytes, and every
metadata record except those two volatile keys, each with its name, dtype and shape. It is the
same for the same content whatever day, version or block cutting wrote it, and changes when one
byte, one time or one truth sample does.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from daq.recording_reader import RecordingReader

#: metadata keys that depend on when and with which version a recording was written
VOLATILE_METADATA = frozenset({"created_utc", "software"})


def _arrays(h: hashlib._Hash, name: str, arrays: dict[str, np.ndarray]) -> None:
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(f"{name}/{key}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())


def recording_digest(path: str | Path) -> str:
    """SHA-256 (hex) of a recording's content (see the module docstring for what it leaves out)."""
    r = RecordingReader(path)  # raises HilnavError on a file that is not a readable recording
    h = hashlib.sha256()
    for name in sorted(r.metadata):
        rec = {k: v for k, v in r.metadata[name].items() if k not in VOLATILE_METADATA}
        h.update(repr((name, sorted(rec.items()))).encode())
    for name in sorted(r.sources):
        info = r.sources[name]
        h.update(repr(("source", name, info.kind, info.topic)).encode())
        if info.kind == "can":
            _arrays(h, name, r.read_can(name))
        else:
            data, offsets, t_ns = r.read_bytes(name)
            _arrays(h, name, {"data": np.frombuffer(data, np.uint8), "offsets": offsets, "t_ns": t_ns})
    for ch in r.truth_channels:
        _arrays(h, "truth/" + ch, r.read_truth(ch))
    for ch in r.decoded_channels:
        t_ns, msgs = r.read_decoded(ch)
        _arrays(h, "decoded/" + ch, {"t_ns": t_ns})
        h.update(repr(msgs).encode())
    h.update(repr(r.events()).encode())
    for name, data in sorted(r.attachments().items()):
        h.update(f"attachment/{name}:{len(data)}".encode())
        h.update(data)
    return h.hexdigest()
