"""Integer nanosecond time stamps (EuRoC/ASL files: 19 digits, more than a float64 holds exactly)."""

from __future__ import annotations

from typing import Callable, Iterable

import numpy as np

from .._errors import OptivibError

__all__ = ["ns_stamps_s"]


def ns_stamps_s(cells: Iterable, where: Callable[[int, str], str]) -> tuple[np.ndarray, np.ndarray]:
    """``(t_ns, t_s)``: the cells as int64 nanoseconds, exactly, and as float64 seconds.

    ``where(i, cell)`` names the ``i``-th cell for the one-line error when it is not an integer.

    >>> ns_stamps_s(["1403636579758555392", " 1403636579763555584"], lambda i, c: f"row {i}")[0].tolist()
    [1403636579758555392, 1403636579763555584]
    """
    cells = [str(c).strip() for c in cells]
    ns = np.empty(len(cells), dtype=np.int64)
    for i, c in enumerate(cells):
        try:
            ns[i] = int(c)
        except ValueError:
            raise OptivibError(f"{where(i, c)}: expected an integer time stamp in ns, got {c!r}") from None
    return ns, ns * 1e-9
