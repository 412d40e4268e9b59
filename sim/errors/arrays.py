"""Validation of the (N, 3) input arrays of the error streams: one message format for all."""

from __future__ import annotations

import numpy as np

from nav.exceptions import HilnavError


def rows3(where: str, name: str, a: np.ndarray | None, rows: int | None) -> np.ndarray | None:
    """``a`` as a finite float64 (rows, 3) array (rows None: any N ≥ 0), None passed through;
    else HilnavError "where: name has shape …, expected (rows, 3)" / "… a non-finite value at row i"."""
    if a is None:
        return None
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or (rows is not None and a.shape[0] != rows):
        want = "(N, 3)" if rows is None else f"({rows}, 3)"
        raise HilnavError(f"{where}: {name} has shape {a.shape}, expected {want}")
    if np.isfinite(np.add.reduce(a, axis=None)):  # a NaN or ±inf anywhere makes the sum non-finite
        return a
    bad = ~np.isfinite(a)  # (or the sum overflowed)
    if bad.any():
        raise HilnavError(f"{where}: {name} has a non-finite value at row {int(np.argwhere(bad)[0, 0])}")
    return a
