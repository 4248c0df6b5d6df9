"""Read one displacement column of a ``targets.csv`` as a uniformly sampled series.

``optivib track`` writes one row per frame and target with a ``valid`` flag;
spectral analysis needs a gap-free, uniformly sampled record.  This module
bridges the two: it picks the target, fills short gaps by linear
interpolation and, for variable-frame-rate recordings, resamples onto a
uniform time grid.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._errors import OptivibError

__all__ = ["Series", "load_series", "unit_from_column"]

logger = logging.getLogger(__name__)

#: at least this many valid samples are needed
MIN_VALID_SAMPLES = 8
#: at most this fraction of the samples may be invalid (and interpolated)
MAX_INVALID_FRACTION = 0.20
#: timestamps count as irregular when max |dt - median(dt)| exceeds this fraction of median(dt)
IRREGULAR_DT_FRACTION = 0.01

_UNIT_SUFFIX = re.compile(r"_(mm|px|m)$")
_TRUE = {"1", "true", "yes"}
_FALSE = {"0", "false", "no"}


@dataclass(frozen=True)
class Series:
    """Result of :func:`load_series`: one uniformly sampled, gap-free series.

    Attributes
    ----------
    t_s : (n_samples,) ndarray
        Uniform sample times, s (``t_s[0]`` is the first valid sample).
    values : (n_samples,) ndarray
        Finite values of ``column``, in ``unit``.
    valid : (n_samples,) ndarray of bool
        True where the value was measured, False where it was filled by
        linear interpolation across invalid samples (after resampling: True
        where both bracketing original samples were valid).
    fs_hz : float
        Sampling rate, Hz: ``1 / median(dt)``, refined to ``(n - 1) / (t_s[-1] - t_s[0])``
        when the timestamps are regular.
    column : str
        Column read.
    unit : str
        Unit parsed from the column suffix (``"mm"``, ``"px"``, ``"m"``), or
        ``""`` when the name has none of these suffixes.
    target : str or None
        Target name (``target`` column), None if the file has no such column.
    source : str
        Path of the CSV file.
    n_interpolated : int
        Number of invalid samples filled by interpolation.
    resampled : bool
        True if irregular timestamps were resampled onto a uniform grid.
    """

    t_s: np.ndarray
    values: np.ndarray
    valid: np.ndarray
    fs_hz: float
    column: str
    unit: str
    target: str | None
    source: str
    n_interpolated: int = 0
    resampled: bool = False

    def __post_init__(self):
        for name, dtype in (("t_s", float), ("values", float), ("valid", bool)):
            arr = np.array(getattr(self, name), dtype=dtype)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "fs_hz", float(self.fs_hz))

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


def unit_from_column(column: str) -> str:
    """Unit from the column-name suffix: ``_mm`` -> ``"mm"``, ``_px``, ``_m``; else ``""``.

    >>> unit_from_column("dy_mm"), unit_from_column("x_px"), unit_from_column("Z_m"), unit_from_column("valid")
    ('mm', 'px', 'm', '')
    """
    m = _UNIT_SUFFIX.search(column)
    return m.group(1) if m else ""


def load_series(csv_path: str | os.PathLike, column: str = "dy_mm", target: str | None = None, *,
                resample: str = "linear") -> Series:
    """Read ``column`` of one target from a ``targets.csv`` as a uniform, gap-free series.

    Parameters
    ----------
    csv_path : path
        ``targets.csv`` written by ``optivib track``, or any CSV with a header
        holding ``t_s`` (seconds) and ``column``.  Optional columns:
        ``target`` (name, several targets per file) and ``valid`` (1/0;
        without it a sample is valid when its value is finite).
    column : str, default "dy_mm"
        Column to read; its unit is taken from the suffix (``_mm``, ``_px``, ``_m``).
    target : str, optional
        Target name; required when the file holds more than one target.
    resample : {"linear", "cubic"}, default "linear"
        Interpolation used to put irregular timestamps on a uniform grid:
        piecewise linear, or a not-a-knot cubic spline
        (:class:`scipy.interpolate.CubicSpline`), which attenuates high
        frequencies far less (see Notes).

    Returns
    -------
    Series
        Uniformly sampled series with the sampling rate ``fs_hz = 1/median(dt)``
        (for regular timestamps the mean interval, ``(n-1)/(t_last - t_first)``,
        which is not biased by timestamps rounded on writing).

    Raises
    ------
    OptivibError
        One line naming the file and the problem: file missing or unreadable,
        ``column`` or ``t_s`` missing (lists the columns), unknown target or
        several targets and none chosen (lists the names), a non-numeric
        value, duplicate timestamps, fewer than 8 valid samples, or more than
        20 % invalid samples.

    Notes
    -----
    * Rows are sorted by ``t_s``.  Invalid samples (``valid == 0`` or a
      non-finite value) at the start and end are dropped; interior ones are
      filled by linear interpolation in time, with a logged warning giving
      the count.  Linear filling removes energy at high frequency inside the
      gaps; with at most 20 % filled samples the effect on tone frequencies
      is small but a broadband ASD is biased low in proportion to the filled
      fraction.
    * If ``max |dt - median(dt)| > 1 %`` of ``median(dt)`` (variable frame
      rate), the series is resampled onto ``t_s[0] + k * median(dt)``
      (logged warning).  Neither interpolation shifts a tone's frequency, but
      both attenuate it.  Linear interpolation at offset ``u`` (fraction of a
      sample) has gain ``|1 - u + u exp(2j pi f / fs)|``: at worst
      ``cos(pi f / fs)``, on average over ``u`` about 1 - 2 % at ``fs/10``,
      9 % at ``fs/5`` and 14 % at ``fs/3`` (measured on jittered 60 Hz
      sampling); the cubic spline loses 0.2 % at ``fs/5`` and 4 % at
      ``fs/3``.  A file whose timestamps are only *rounded* (e.g. to 1 ms at
      60 fps, dt alternating 16/17 ms) also counts as irregular.

    .. warning:: With the default linear resampling, amplitudes above about
       ``fs/10`` read low by several per cent; use ``resample="cubic"`` when
       they matter.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "targets.csv"
    >>> rows = ["frame,t_s,target,dy_mm,valid"]
    >>> rows += [f"{i},{i / 50:.3f},T1,{0.1 * i:.1f},1" for i in range(10)]
    >>> _ = p.write_text("\\n".join(rows) + "\\n")
    >>> s = load_series(p, "dy_mm")
    >>> s.fs_hz, s.unit, s.target, len(s)
    (50.0, 'mm', 'T1', 10)
    """
    if resample not in ("linear", "cubic"):
        raise OptivibError(f"resample {resample!r}: expected 'linear' or 'cubic'")
    from ..io._csvfile import read_csv_columns

    path = Path(csv_path)
    tab = read_csv_columns(path)
    header = tab.header

    missing = [c for c in ("t_s", column) if c not in header]
    if missing:
        what = " and ".join(repr(c) for c in missing)
        raise OptivibError(f"{path}: no column {what}; available: {', '.join(header)}")

    chosen: str | None = None
    rows = np.arange(len(tab))
    if "target" in header:
        groups = tab.groups("target")
        names = list(groups)
        if target is None:
            if len(names) > 1:
                raise OptivibError(f"{path}: holds {len(names)} targets ({', '.join(names)}); "
                                   "choose one (--target / target=)")
            chosen = names[0] if names else None
        else:
            chosen = str(target)
            if chosen not in names:
                raise OptivibError(f"{path}: no target {chosen!r}; targets in the file: {', '.join(names)}")
            rows = groups[chosen]
    elif target is not None:
        raise OptivibError(f"{path}: no 'target' column, so target {target!r} cannot be selected")

    flags = [("valid", (_TRUE, _FALSE))] if "valid" in header else []
    t, v, *valid = tab.checked([("t_s", None), (column, None), *flags], rows)
    ok = (valid[0] if valid else np.ones(rows.size, bool)) & np.isfinite(v) & np.isfinite(t)
    where = f"{path}" + (f" target {chosen!r}" if chosen is not None else "")
    t, v, ok, fs_hz, n_filled, resampled = _uniform(t, v, ok, where=where, column=column, resample=resample)
    return Series(t_s=t, values=v, valid=ok, fs_hz=fs_hz, column=column, unit=unit_from_column(column),
                  target=chosen, source=str(path), n_interpolated=n_filled, resampled=bool(resampled))


def _uniform(t: np.ndarray, v: np.ndarray, ok: np.ndarray, *, where: str, column: str, resample: str = "linear"):
    """Check, sort, trim, gap-fill and (if irregular) resample one record, as :func:`load_series` describes.

    Returns ``(t, v, ok, fs_hz, n_filled, resampled)``; errors name ``where``.
    """
    n_rows = int(t.shape[0])
    n_valid = int(np.count_nonzero(ok))
    if n_valid < MIN_VALID_SAMPLES:
        raise OptivibError(f"{where}: only {n_valid} valid samples in {column!r}; "
                           f"at least {MIN_VALID_SAMPLES} are needed")
    n_bad = n_rows - n_valid
    if n_bad > MAX_INVALID_FRACTION * n_rows:
        raise OptivibError(f"{where}: {n_bad} of {n_rows} samples of {column!r} are invalid "
                           f"({100.0 * n_bad / n_rows:.0f} %); at most {100 * MAX_INVALID_FRACTION:.0f} % "
                           "can be interpolated")

    # keep rows with a timestamp, in time order
    has_t = np.isfinite(t)
    t, v, ok = t[has_t], v[has_t], ok[has_t]
    order = np.argsort(t, kind="stable")
    t, v, ok = t[order], v[order], ok[order]
    dup = np.flatnonzero(np.diff(t) <= 0)
    if dup.size:
        raise OptivibError(f"{where}: {dup.size} duplicate timestamps in 't_s' (first at t_s = {t[dup[0]]:.9g})")

    # drop invalid samples at both ends, fill the interior ones
    good = np.flatnonzero(ok)
    first, last = int(good[0]), int(good[-1])
    n_trimmed = first + (t.shape[0] - 1 - last)
    t, v, ok = t[first:last + 1], v[first:last + 1], ok[first:last + 1]
    n_filled = int(np.count_nonzero(~ok))
    if n_filled or n_trimmed:
        v = np.where(ok, v, np.interp(t, t[ok], v[ok]))
        logger.warning("%s: %d invalid samples of %s linearly interpolated, %d dropped at the ends "
                       "(%d rows)", where, n_filled, column, n_trimmed + int(np.count_nonzero(~has_t)), n_rows)

    dt = np.diff(t)
    dt_med = float(np.median(dt))
    jitter = float(np.max(np.abs(dt - dt_med)))
    resampled = jitter > IRREGULAR_DT_FRACTION * dt_med
    if resampled:
        n_new = int(np.floor((t[-1] - t[0]) / dt_med + 1e-9)) + 1
        t_new = t[0] + np.arange(n_new) * dt_med
        if resample == "cubic":
            from scipy.interpolate import CubicSpline

            v = CubicSpline(t, v, bc_type="not-a-knot")(t_new)
        else:
            v = np.interp(t_new, t, v)
        ok = np.interp(t_new, t, ok.astype(float)) >= 1.0 - 1e-9
        logger.warning("%s: irregular timestamps (max |dt - median| = %.3g s, %.1f %% of %.6g s); "
                       "resampled %d samples onto a uniform %.6g Hz grid (%d samples) by %s interpolation",
                       where, jitter, 100.0 * jitter / dt_med, dt_med, t.shape[0], 1.0 / dt_med, n_new,
                       "cubic-spline" if resample == "cubic" else "linear")
        t = t_new
        fs_hz = 1.0 / dt_med
    else:
        # regular: the mean interval is the better estimate, as it is not biased by timestamps
        # rounded on writing (the median of 1 us-rounded 60 Hz intervals is off by up to 3e-5)
        fs_hz = (t.shape[0] - 1) / (t[-1] - t[0])
    return t, v, ok, float(fs_hz), n_filled, bool(resampled)


