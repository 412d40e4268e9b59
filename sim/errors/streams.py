"""Named, independent random streams from one master seed.

A stream's identity is its name, e.g. ``"gyro/x/white"``: the spawn key of its
``numpy.random.SeedSequence`` is the first four little-endian 32-bit words of
SHA-256(name), so the realisation of one term depends only on (master seed, name),
never on which other terms exist or the order they are drawn in.

The bit generator is SFC64 and the normals are numpy's ziggurat: a stream's draws are exactly
those of ``numpy.random.Generator(numpy.random.SFC64(SeedSequence(seed, spawn_key=K)))`` —
``standard_normal()`` for normals, ``random()`` for uniforms — produced by the compiled loop of
:mod:`sim.errors.ziggurat`. (Until 2026-12 the streams were PCG64 draws through numpy; the
switch changed every realisation once, for a 2.2× faster draw.)
"""

from __future__ import annotations

import hashlib

import numpy as np

from nav.exceptions import HilnavError
from sim.errors import ziggurat


def stream_key(name: str) -> tuple[int, ...]:
    """The stable spawn key of a named stream (4 × uint32 from SHA-256 of the UTF-8 name)."""
    digest = hashlib.sha256(name.encode("utf-8")).digest()
    return tuple(int.from_bytes(digest[4 * i : 4 * i + 4], "little") for i in range(4))


def check_seed(seed: int) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise HilnavError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def stream_seed(seed: int, name: str) -> np.random.SeedSequence:
    """The SeedSequence of the named stream of a master seed (every random stream of a scene —
    sensor errors, GNSS, wind — is keyed this way)."""
    return np.random.SeedSequence(check_seed(seed), spawn_key=stream_key(name))


def stream(seed: int, name: str) -> np.random.Generator:
    """The numpy generator of the named stream (the reference for :class:`Stream`'s draws)."""
    return np.random.Generator(np.random.SFC64(stream_seed(seed, name)))


class Stream:
    """The named stream as a resumable state: consecutive draws continue one sequence.

    ``state`` (uint64[4], SFC64's a, b, c, counter) is what compiled kernels advance in place
    (:func:`sim.errors.ziggurat.fill`); :meth:`normals` and :meth:`uniform` use the same state.
    """

    __slots__ = ("name", "state")

    def __init__(self, seed: int, name: str) -> None:
        self.name = name
        st = stream(seed, name).bit_generator.state["state"]["state"]
        self.state = np.array(st, dtype=np.uint64)

    def normals(self, n: int, out: np.ndarray | None = None) -> np.ndarray:
        """The next n standard normals (into ``out[:n]`` if given)."""
        buf = np.empty(n) if out is None else out
        ziggurat.fill(self.state, buf, n)
        return buf[:n]

    def uniform(self) -> float:
        """The next uniform in [0, 1)."""
        return float(ziggurat.uniform(self.state))


def normals(seed: int, name: str, n: int) -> np.ndarray:
    """The first n standard normal draws of the named stream."""
    return Stream(seed, name).normals(n)
