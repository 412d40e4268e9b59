"""A progress bar on stderr for long identifications (tqdm; silent when not on a terminal)."""

from __future__ import annotations

from types import TracebackType


class Progress:
    """``with Progress(total, enabled) as bar: bar.update(k)``; a no-op when disabled."""

    def __init__(self, total: int, *, enabled: bool, desc: str = "") -> None:
        self._bar = None
        if enabled:
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc=desc, unit="step", leave=False)

    def update(self, k: int = 1) -> None:
        if self._bar is not None:
            self._bar.update(k)

    def __enter__(self) -> Progress:
        return self

    def __exit__(
        self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._bar is not None:
            self._bar.close()
