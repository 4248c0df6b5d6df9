"""Rolling frequency tracking: the spectrum of each target's displacement over a sliding window.

Every ``hop_s`` (default half the window) of source time, the last ``window_s`` of each series is
resampled onto a uniform grid at its median sampling interval (linear interpolation across the
invalid samples, which must be at most ``max_gap_fraction`` of the window), and its strongest
peaks are found with :func:`optivib.signal.amplitude_spectrum` and
:func:`optivib.signal.find_peaks` - the same code as ``optivib spectrum``.  The natural-frequency
trend that structural monitoring watches is the sequence of these peaks.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ["RollingPeaks", "WindowPeaks"]


@dataclass(frozen=True)
class WindowPeaks:
    """Peaks of one window of one series: ``f_hz`` and ``amplitude`` (in ``unit``), largest first."""

    target: str
    column: str
    t_start_s: float
    t_end_s: float
    f_hz: np.ndarray
    amplitude: np.ndarray
    unit: str


class RollingPeaks:
    """Sliding-window peaks of the series ``(target, column)`` fed by :meth:`add`.

    Parameters
    ----------
    window_s : float
        Window length, s (60 s by default in ``optivib monitor``).
    hop_s : float, optional
        Time between windows, s (default ``window_s / 2``: half overlap).
    n_peaks : int
        Peaks kept per window.
    max_gap_fraction : float
        A window with more invalid (or missing) samples than this fraction gives no peaks.
    """

    def __init__(self, window_s: float, hop_s: float | None = None, n_peaks: int = 3,
                 max_gap_fraction: float = 0.2):
        self.window_s = float(window_s)
        self.hop_s = float(hop_s) if hop_s else self.window_s / 2
        self.n_peaks = int(n_peaks)
        self.max_gap_fraction = float(max_gap_fraction)
        self._buf: dict[tuple[str, str], deque] = {}
        self._next: dict[tuple[str, str], float] = {}

    def add(self, target: str, column: str, t_s: np.ndarray, value: np.ndarray, valid: np.ndarray,
            unit: str) -> list[WindowPeaks]:
        """Append samples (in time order) and return the windows they completed."""
        key = (target, column)
        buf = self._buf.setdefault(key, deque())
        out = []
        for t, v, ok in zip(np.asarray(t_s, float), np.asarray(value, float), np.asarray(valid, bool)):
            buf.append((t, v if ok and np.isfinite(v) else np.nan))
            if key not in self._next:
                self._next[key] = t + self.window_s
            if t >= self._next[key]:
                while buf and buf[0][0] < t - self.window_s:
                    buf.popleft()
                res = self._peaks(target, column, buf, unit)
                if res is not None:
                    out.append(res)
                self._next[key] = t + self.hop_s
        return out

    def _peaks(self, target, column, buf, unit) -> WindowPeaks | None:
        from ..signal import amplitude_spectrum, find_peaks

        t = np.array([b[0] for b in buf])
        v = np.array([b[1] for b in buf])
        if t.size < 16:
            return None
        dt = float(np.median(np.diff(t)))
        if not dt > 0:
            return None
        n = int(np.floor((t[-1] - t[0]) / dt)) + 1
        ok = np.isfinite(v)
        if ok.sum() < (1.0 - self.max_gap_fraction) * n or ok.sum() < 16:
            return None
        grid = t[0] + dt * np.arange(n)
        x = np.interp(grid, t[ok], v[ok])
        spec = amplitude_spectrum(x, 1.0 / dt, unit=unit)
        pk = find_peaks(spec, n_peaks=self.n_peaks)
        return WindowPeaks(target, column, float(t[0]), float(t[-1]), pk.f_hz.copy(), pk.amplitude.copy(), unit)
