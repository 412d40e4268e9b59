"""One host clock for a recording: CLOCK_MONOTONIC, mapped to UTC once at start.

Every host time stamp the logger writes is ``t_utc_ns = t0_utc_ns + (monotonic_ns − t0_mono_ns)``
(integer ns). The mapping is sampled once, so an NTP step during a drive cannot make time run
backwards or jump inside a recording; the pair (t0_mono_ns, t0_utc_ns) and the sampling
uncertainty are stored in the recording's metadata so either time base can be recovered.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class HostClock:
    """Monotonic host clock mapped to UTC.

    t0_mono_ns: CLOCK_MONOTONIC at the mapping instant, ns.
    t0_utc_ns: UTC (CLOCK_REALTIME, Unix epoch) at the same instant, ns.
    uncertainty_ns: half the width of the monotonic bracket around the realtime read, ns.
    """

    t0_mono_ns: int
    t0_utc_ns: int
    uncertainty_ns: int = 0

    @classmethod
    def start(cls, tries: int = 8) -> HostClock:
        """Sample the mapping: realtime read bracketed by two monotonic reads, tightest of ``tries``."""
        best: tuple[int, int, int] | None = None
        for _ in range(max(1, tries)):
            m0 = time.monotonic_ns()
            u = time.time_ns()
            m1 = time.monotonic_ns()
            width = m1 - m0
            if best is None or width < best[0]:
                best = (width, (m0 + m1) // 2, u)
        assert best is not None
        return cls(t0_mono_ns=best[1], t0_utc_ns=best[2], uncertainty_ns=(best[0] + 1) // 2)

    def now_ns(self) -> int:
        """Current host time, UTC ns from the monotonic clock."""
        return self.t0_utc_ns + (time.monotonic_ns() - self.t0_mono_ns)

    def from_monotonic_ns(self, mono_ns: int | np.ndarray) -> int | np.ndarray:
        """Map CLOCK_MONOTONIC ns (int or int64 array) to UTC ns on this recording's time base."""
        if isinstance(mono_ns, np.ndarray):
            return mono_ns.astype(np.int64) + np.int64(self.t0_utc_ns - self.t0_mono_ns)
        return int(mono_ns) + (self.t0_utc_ns - self.t0_mono_ns)

    def to_monotonic_ns(self, utc_ns: int | np.ndarray) -> int | np.ndarray:
        """Inverse of :meth:`from_monotonic_ns`."""
        if isinstance(utc_ns, np.ndarray):
            return utc_ns.astype(np.int64) - np.int64(self.t0_utc_ns - self.t0_mono_ns)
        return int(utc_ns) - (self.t0_utc_ns - self.t0_mono_ns)

    def metadata(self) -> dict[str, str]:
        """The mapping as a metadata record (all values strings, integers in ns)."""
        return {
            "time_base": "utc_ns = t0_utc_ns + (clock_monotonic_ns - t0_mono_ns)",
            "t0_mono_ns": str(self.t0_mono_ns),
            "t0_utc_ns": str(self.t0_utc_ns),
            "uncertainty_ns": str(self.uncertainty_ns),
            "t0_utc_iso": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(self.t0_utc_ns // 1_000_000_000))
            + f".{self.t0_utc_ns % 1_000_000_000:09d}Z",
        }
