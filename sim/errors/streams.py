"""Named, independent random streams from one master seed.

A stream's identity is its name, e.g. ``"gyro/x/white"``: the spawn key of its
``numpy.random.SeedSequence`` is the first four little-endian 32-bit words of
SHA-256(name), so the realisation of one term depends only on (master seed, name),
never on which other terms exist or the order they are drawn in.
"""

from __future__ import annotations

import hashlib

import numpy as np

from nav.exceptions import HilnavError


def stream_key(name: str) -> tuple[int, ...]:
    """The stable spawn key of a named stream (4 × uint32 from SHA-256 of the UTF-8 name)."""
    digest = hashlib.sha256(name.encode("utf-8")).digest()
    return tuple(int.from_bytes(digest[4 * i : 4 * i + 4], "little") for i in range(4))


def check_seed(seed: int) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise HilnavError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def stream(seed: int, name: str) -> np.random.Generator:
    """The generator of the named stream under the master seed."""
    ss = np.random.SeedSequence(check_seed(seed), spawn_key=stream_key(name))
    return np.random.Generator(np.random.PCG64(ss))


def normals(seed: int, name: str, n: int) -> np.ndarray:
    """n standard normal draws of the named stream."""
    return stream(seed, name).standard_normal(n)
