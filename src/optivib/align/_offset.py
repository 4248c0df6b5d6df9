"""Time alignment of two measurement streams from their motion, and their comparison.

A vision measurement (camera clock, e.g. 60 Hz) and a contact reference
(controller / encoder clock at 1000 Hz, an IMU at 500 Hz) of the same motion
run on different clocks: their time bases differ by a constant offset and,
over long records, by a slow linear drift.  :func:`estimate_offset` finds
both from the motion itself (cross-correlation, then a least-squares fit of
the continuous offset); :func:`compare_series` puts the reference onto the
vision times and summarises the difference, as in the vision-versus-contact
comparisons of Yang et al. (Figs. 9 and 14).

Clock convention (used everywhere in this module)::

    t_b_aligned = t_b + offset_s + drift * (t_b - t_ref_s)

maps a time ``t_b`` of stream *b* onto the clock of stream *a*: the motion
seen by *b* at ``t_b`` is seen by *a* at ``t_b_aligned``, i.e.
``x_a(t) ~ x_b(t - offset_s)`` without drift.  A positive ``offset_s``
means *b*'s clock is behind *a*'s (an event is stamped earlier by *b*).
``drift`` is dimensionless (s per s; 50 ppm = 5e-5).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from .._errors import OptivibError

__all__ = ["Comparison", "TimeOffset", "apply_offset", "compare_series", "estimate_offset"]

logger = logging.getLogger(__name__)

#: fewest samples accepted in a stream
MIN_SAMPLES = 32
#: default common-grid rate is the higher stream rate, at most this
FS_CAP_HZ = 1000.0
#: and at most this many grid samples over the joint span (memory and FFT time)
MAX_GRID_SAMPLES = 2**21
#: max_offset_s may be at most this fraction of the shorter record
MAX_OFFSET_FRACTION = 0.5
#: a lag is searched only where the streams overlap by at least this fraction of the shorter record
MIN_OVERLAP_FRACTION = 0.5
#: below this peak normalised correlation the streams share too little motion.  Two records of the
#: same motion correlate by > 0.9; a false lock of periodic motion on a wrong lag (e.g. clocks
#: seconds apart) typically reaches 0.2-0.4
MIN_CORRELATION = 0.5
#: a separate correlation peak with 1 - r below FACTOR * (1 - r_peak) + FLOOR makes the offset ambiguous (warning)
AMBIGUOUS_U_FACTOR, AMBIGUOUS_U_FLOOR = 2.0, 1e-4
#: timestamps are irregular when max |dt - median(dt)| exceeds this fraction of median(dt)
IRREGULAR_DT_FRACTION = 0.01
#: without band_hz the faster stream is low-passed at this fraction of the slower stream's rate
ANTI_ALIAS_FRACTION = 0.4
#: Butterworth order of the (zero-phase, so effectively doubled) filters
FILTER_ORDER = 4
#: Gauss-Newton iterations of the refinement, and the step (s) at which it has converged
MAX_ITERATIONS = 30
TAU_TOLERANCE_S = 1e-10
#: least-squares segments for the drift fit: about this long, between these counts
SEGMENT_S = 5.0
MIN_SEGMENTS, MAX_SEGMENTS = 4, 12


@dataclass(frozen=True)
class TimeOffset:
    """Clock offset (and drift) between two streams; result of :func:`estimate_offset`.

    Convention: ``t_b_aligned = t_b + offset_s + drift * (t_b - t_ref_s)``
    maps stream *b*'s time onto stream *a*'s clock (see
    :func:`apply_offset`); without drift ``x_a(t) ~ x_b(t - offset_s)``.

    Attributes
    ----------
    offset_s : float
        Offset at ``t_ref_s``, s.
    sigma_offset_s : float
        Its standard uncertainty, s.
    drift : float
        Linear clock drift of *b* relative to *a*, s/s (dimensionless;
        ``5e-5`` = 50 ppm).  0 when not estimated.
    sigma_drift : float
        Its standard uncertainty; NaN when the drift was not estimated.
    t_ref_s : float
        Reference time of the drift, on *b*'s clock, s.  With a drift it is
        the weighted centroid of the segment times, where the offset and drift
        estimates are uncorrelated; without one, the centre of the overlap.
    correlation : float
        Peak normalised cross-correlation (Pearson coefficient over the
        overlap) of the two streams at the coarse offset, in ``[-1, 1]``.
    n_overlap : int
        Samples of the slower stream used in the least-squares refinement.
    method : str
        ``"xcorr+lsq"`` or, with drift, ``"xcorr+lsq+segments(K)"``.
    """

    offset_s: float
    sigma_offset_s: float
    drift: float = 0.0
    sigma_drift: float = math.nan
    t_ref_s: float = 0.0
    correlation: float = math.nan
    n_overlap: int = 0
    method: str = "given"

    def __post_init__(self):
        for name in ("offset_s", "sigma_offset_s", "drift", "sigma_drift", "t_ref_s", "correlation"):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "n_overlap", int(self.n_overlap))

    def to_dict(self) -> dict:
        """Plain-JSON dict (NaN -> None)."""
        out = {}
        for name in ("offset_s", "sigma_offset_s", "drift", "sigma_drift", "t_ref_s", "correlation"):
            v = getattr(self, name)
            out[name] = v if math.isfinite(v) else None
        out["n_overlap"] = self.n_overlap
        out["method"] = self.method
        return out


def apply_offset(t_s, offset) -> np.ndarray:
    """Map times of stream *b* onto stream *a*'s clock: ``t + offset_s + drift * (t - t_ref_s)``.

    Parameters
    ----------
    t_s : array_like
        Times of stream *b*, s.
    offset : TimeOffset or float or None
        A :class:`TimeOffset`, a constant offset in s, or None (no change).

    Returns
    -------
    ndarray
        Times on *a*'s clock, s (float array of the same shape).

    Examples
    --------
    >>> apply_offset([0.0, 10.0], TimeOffset(0.5, 0.001, drift=1e-3, t_ref_s=0.0)).tolist()
    [0.5, 10.51]
    >>> apply_offset([1.0], -0.25).tolist()
    [0.75]
    """
    t = np.asarray(t_s, dtype=float)
    if offset is None:
        return t.copy()
    if isinstance(offset, TimeOffset):
        return t + offset.offset_s + offset.drift * (t - offset.t_ref_s)
    try:
        off = float(offset)
    except (TypeError, ValueError):
        raise OptivibError(f"offset {offset!r}: expected a TimeOffset or an offset in s") from None
    if not math.isfinite(off):
        raise OptivibError(f"offset {offset!r}: expected a finite offset in s")
    return t + off


# ---------------------------------------------------------------------------------------------------------------
# input checks and resampling


def _stream(t, x, name: str, min_samples: int = MIN_SAMPLES):
    """Finite samples of one stream, sorted by time; one-line errors naming ``t_<name>_s`` / ``x_<name>``."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if t.ndim != 1 or x.ndim != 1 or t.shape != x.shape:
        raise OptivibError(f"t_{name}_s, x_{name}: expected two 1-D arrays of equal length, "
                           f"got shapes {t.shape} and {x.shape}")
    ok = np.isfinite(t) & np.isfinite(x)
    t, x = t[ok], x[ok]
    if t.size < min_samples:
        raise OptivibError(f"x_{name}: only {t.size} finite samples, at least {min_samples} are needed")
    order = np.argsort(t, kind="stable")
    t, x = t[order], x[order]
    dup = np.flatnonzero(np.diff(t) <= 0)
    if dup.size:
        raise OptivibError(f"t_{name}_s: {dup.size} duplicate timestamps (first at {t[dup[0]]:.9g} s)")
    return t, x


def _rate(t: np.ndarray) -> float:
    """Mean sampling rate, Hz, robust to dropped samples.

    Each interval counts as ``round(dt / median(dt))`` sample periods, so a
    gap of three missing frames counts four and timestamps rounded on writing
    (60 Hz at 1 ms: 16 and 17 ms) count one each; the rate is the number of
    periods over the span.

    >>> t = np.delete(np.arange(100) / 60.0, [10, 11, 12])
    >>> round(_rate(t), 9)
    60.0
    """
    dt = np.diff(t)
    periods = np.maximum(np.rint(dt / float(np.median(dt))), 1.0)
    return float(np.sum(periods)) / float(t[-1] - t[0])


def _is_regular(t: np.ndarray) -> bool:
    dt = np.diff(t)
    med = float(np.median(dt))
    return float(np.max(np.abs(dt - med))) <= IRREGULAR_DT_FRACTION * med


def _uniform(t: np.ndarray, x: np.ndarray):
    """``(t, x)`` if the timestamps are regular, else linear interpolation onto ``t0 + k / rate``."""
    if _is_regular(t):
        return t, x
    fs = _rate(t)
    n = int(np.floor((t[-1] - t[0]) * fs + 1e-9)) + 1
    tu = t[0] + np.arange(n) / fs
    return tu, np.interp(tu, t, x)


def _band(band_hz, nyquist_hz: float):
    """``(f_lo_hz or None, f_hi_hz or None)`` checked against the slower stream's Nyquist frequency."""
    if band_hz is None:
        return None
    try:
        lo, hi = band_hz
    except (TypeError, ValueError):
        raise OptivibError(f"band_hz {band_hz!r}: expected (f_lo_hz, f_hi_hz); either may be None") from None
    lo = None if lo is None or float(lo) == 0.0 else float(lo)
    hi = None if hi is None else float(hi)
    if lo is None and hi is None:
        return None
    for v in (lo, hi):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise OptivibError(f"band_hz {band_hz!r}: expected frequencies > 0 in Hz")
    if lo is not None and hi is not None and lo >= hi:
        raise OptivibError(f"band_hz {band_hz!r}: expected f_lo_hz < f_hi_hz")
    for v in (lo, hi):
        if v is not None and v >= nyquist_hz:
            raise OptivibError(f"band_hz {band_hz!r}: expected frequencies below {nyquist_hz:.6g} Hz, "
                               "the Nyquist frequency of the slower stream")
    return lo, hi


def _filter(x: np.ndarray, fs_hz: float, lo, hi) -> np.ndarray:
    """Zero-phase Butterworth band-, low- or high-pass (no time shift, so no offset bias)."""
    from scipy.signal import butter, sosfiltfilt

    nyq = 0.5 * fs_hz
    if hi is not None and hi >= 0.99 * nyq:
        hi = None  # nothing to remove at this rate
    if lo is None and hi is None:
        return x
    if lo is not None and hi is not None:
        sos = butter(FILTER_ORDER, [lo, hi], btype="bandpass", output="sos", fs=fs_hz)
    elif hi is not None:
        sos = butter(FILTER_ORDER, hi, btype="lowpass", output="sos", fs=fs_hz)
    else:
        sos = butter(FILTER_ORDER, lo, btype="highpass", output="sos", fs=fs_hz)
    padlen = min(x.size - 1, 3 * (2 * sos.shape[0] + 1))
    return sosfiltfilt(sos, x - np.mean(x), padlen=padlen)


def _flat(x: np.ndarray) -> bool:
    """True when ``x`` has no variation beyond rounding (the correlation is then undefined)."""
    scale = float(np.max(np.abs(x))) if x.size else 0.0
    return not (float(np.std(x)) > 1e-12 * max(scale, 1e-300))


# ---------------------------------------------------------------------------------------------------------------
# coarse stage: normalised cross-correlation on a common grid


def _grid_values(t: np.ndarray, x: np.ndarray, t0: float, dt: float):
    """Index of the first grid point inside the record and the linearly interpolated values there."""
    i0 = int(math.ceil((t[0] - t0) / dt - 1e-9))
    i1 = int(math.floor((t[-1] - t0) / dt + 1e-9))
    tg = t0 + np.arange(i0, i1 + 1) * dt
    return i0, np.interp(tg, t, x)


def _normalised_xcorr(ga: np.ndarray, gb: np.ndarray, shift: int):
    """Pearson correlation over the overlap for every lag, by six FFT correlations.

    Returns ``(m, r, n)``: lag in samples (``x_a[k] ~ x_b[k - m]``), the
    correlation coefficient at that lag and the number of overlapping samples.
    ``shift`` is ``ia0 - ib0``, the difference of the grid start indices.
    """
    from scipy.signal import correlate, correlation_lags

    def xc(u, v):
        return correlate(u, v, mode="full", method="fft")

    ones_a, ones_b = np.ones_like(ga), np.ones_like(gb)
    n = np.rint(xc(ones_a, ones_b))
    sxy = xc(ga, gb)
    sx = xc(ga, ones_b)
    sy = xc(ones_a, gb)
    sxx = xc(ga * ga, ones_b)
    syy = xc(ones_a, gb * gb)
    lags = correlation_lags(ga.size, gb.size, mode="full") + shift
    with np.errstate(invalid="ignore", divide="ignore"):
        cov = sxy - sx * sy / n
        va = sxx - sx * sx / n
        vb = syy - sy * sy / n
        r = cov / np.sqrt(va * vb)
    r = np.where((n >= 2) & (va > 0) & (vb > 0) & np.isfinite(r), r, np.nan)
    return lags, r, n


def _coarse(ta, xa, tb, xb, max_offset_s: float, fs_hz: float, band):
    """Integer-lag maximum of the normalised correlation, refined by a parabola: ``(tau_s, r_peak)``."""
    dt = 1.0 / fs_hz
    t0 = min(ta[0], tb[0])
    ia0, ga = _grid_values(ta, xa, t0, dt)
    ib0, gb = _grid_values(tb, xb, t0, dt)
    if band is not None:
        ga = _filter(ga, fs_hz, *band)
        gb = _filter(gb, fs_hz, *band)
    ga = ga - np.mean(ga)
    gb = gb - np.mean(gb)
    for g, name in ((ga, "a"), (gb, "b")):
        if _flat(g):
            raise OptivibError(f"x_{name}: flat signal (no motion{' in band_hz' if band is not None else ''}); "
                               "the correlation that aligns the streams is undefined")
    lags, r, n = _normalised_xcorr(ga, gb, ia0 - ib0)
    dur_min = min(ta[-1] - ta[0], tb[-1] - tb[0])
    m_max = int(math.floor(max_offset_s * fs_hz + 1e-9))
    ok = (np.abs(lags) <= m_max) & (n * dt >= MIN_OVERLAP_FRACTION * dur_min) & np.isfinite(r)
    if not np.any(ok):
        raise OptivibError(
            f"no overlap: stream a spans {ta[0]:.6g} to {ta[-1]:.6g} s, stream b {tb[0]:.6g} to {tb[-1]:.6g} s; "
            f"within max_offset_s = {max_offset_s:g} s they never overlap by {MIN_OVERLAP_FRACTION:.0%} of the "
            "shorter record (apply a coarse offset first)")
    idx = np.flatnonzero(ok)
    lo_i, hi_i = int(idx[0]), int(idx[-1])
    rr = np.where(ok, r, -np.inf)
    k = int(np.argmax(rr))
    r_peak = float(r[k])
    if r_peak < MIN_CORRELATION:
        raise OptivibError(f"too little common motion: the streams correlate by at most {r_peak:.3g} within "
                           f"+-{max_offset_s:g} s (need {MIN_CORRELATION:g}); check the columns, their signs "
                           "and time bases, or widen max_offset_s")
    if k in (lo_i, hi_i) or not (ok[k - 1] and ok[k + 1]):
        raise OptivibError(
            f"correlation peak at lag {lags[k] * dt:.6g} s, the edge of the searched range "
            f"{lags[lo_i] * dt:.6g} to {lags[hi_i] * dt:.6g} s (limited by max_offset_s = {max_offset_s:g} s and "
            "by the overlap of the records); increase max_offset_s or apply a coarse offset first")
    # parabola through the peak and its neighbours (sub-sample)
    y0, y1, y2 = r[k - 1], r[k], r[k + 1]
    den = y0 - 2.0 * y1 + y2
    delta = 0.5 * (y0 - y2) / den if den < 0 else 0.0
    delta = float(np.clip(delta, -0.5, 0.5))
    r_interp = float(y1 - 0.25 * (y0 - y2) * delta)
    _warn_ambiguous(r, ok, k, lags, dt)
    return (lags[k] + delta) * dt, r_interp


def _warn_ambiguous(r, ok, k, lags, dt) -> None:
    """Log a warning when a separate correlation peak nearly matches the main one (periodic motion).

    With ``u = 1 - r`` the unexplained fraction, a lag competes with the
    main peak when ``u < 2 u_peak + 1e-4``; the warning is given when such
    lags form more than one connected range (a dip separates them).
    """
    u_peak = 1.0 - float(r[k])
    level = 1.0 - (AMBIGUOUS_U_FACTOR * u_peak + AMBIGUOUS_U_FLOOR)
    high = ok & (np.nan_to_num(r, nan=-np.inf) >= level)
    i, j = k, k
    while i > 0 and high[i - 1]:
        i -= 1
    while j < high.size - 1 and high[j + 1]:
        j += 1
    high[i:j + 1] = False
    if np.any(high):
        m = int(np.flatnonzero(high)[np.argmax(r[high])])
        logger.warning("offset ambiguous: a second correlation peak at lag %.6g s (r = %.6f) nearly matches the "
                       "main one at %.6g s (r = %.6f), e.g. periodic motion; the estimate may be off by a period "
                       "(narrow max_offset_s or use a record with transient motion)",
                       lags[m] * dt, r[m], lags[k] * dt, r[k])


# ---------------------------------------------------------------------------------------------------------------
# fine stage: least squares of the continuous offset


@dataclass(frozen=True)
class _Fit:
    tau_s: float
    sigma_tau_s: float
    gain: float
    n: int
    rms: float
    t_centre_s: float  # mean observation time, on the observations' clock


def _newey_west_bandwidth(res: np.ndarray) -> int:
    """Bartlett-kernel bandwidth: the Newey-West rule, widened to twice the residual correlation length."""
    n = res.size
    rule = int(math.floor(4.0 * (n / 100.0) ** (2.0 / 9.0)))
    r = res - np.mean(res)
    var = float(np.dot(r, r))
    length = 0
    if var > 0:
        nfft = 1 << int(math.ceil(math.log2(2 * n)))
        spec = np.fft.rfft(r, nfft)
        acf = np.fft.irfft(spec * np.conj(spec), nfft)[: n // 4] / var
        below = np.flatnonzero(acf < 0.1)
        length = int(below[0]) if below.size else n // 4
    return int(min(max(rule, 2 * length), max(n // 10, 1)))


def _lsq(ts, ys, spline, dspline, sgn: float, tau0: float, margin_s: float, lims) -> _Fit | None:
    """Gauss-Newton fit of ``y_i = c + g * D(t_i + sgn * tau)`` for ``(c, g, tau)``.

    ``D`` is a cubic spline of the faster stream.  The uncertainty of ``tau``
    is the larger of the ordinary least-squares one (white residuals) and a
    Newey-West (Bartlett kernel) heteroscedasticity-and-autocorrelation
    consistent sandwich estimate, so that correlated residuals (model
    mismatch, filtered noise) do not make it optimistic.  Returns None when
    the segment holds too little motion to fit.
    """
    q_lo, q_hi = lims
    keep = (ts + sgn * tau0 >= q_lo + margin_s) & (ts + sgn * tau0 <= q_hi - margin_s)
    t, y = ts[keep], ys[keep]
    if t.size < 8:
        return None
    u = spline(t + sgn * tau0)
    A = np.column_stack([np.ones_like(u), u])
    (c, g), *_ = np.linalg.lstsq(A, y, rcond=None)
    tau = float(tau0)
    for _ in range(MAX_ITERATIONS):
        q = t + sgn * tau
        u = spline(q)
        J = np.column_stack([np.ones_like(u), u, g * sgn * dspline(q)])
        r = y - c - g * u
        try:
            step, *_ = np.linalg.lstsq(J, r, rcond=None)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(step)):
            return None
        c, g, tau = c + step[0], g + step[1], tau + float(step[2])
        if abs(tau - tau0) > margin_s:
            return None  # walked off: no well-defined minimum here
        if abs(step[2]) < TAU_TOLERANCE_S:
            break
    q = t + sgn * tau
    u = spline(q)
    J = np.column_stack([np.ones_like(u), u, g * sgn * dspline(q)])
    r = y - c - g * u
    n, p = t.size, 3
    JtJ = J.T @ J
    try:
        bread = np.linalg.inv(JtJ)
    except np.linalg.LinAlgError:
        return None
    if not (np.all(np.isfinite(bread)) and bread[2, 2] > 0):
        return None
    s2 = float(np.dot(r, r)) / max(n - p, 1)
    var_ols = s2 * bread[2, 2]
    L = _newey_west_bandwidth(r)
    h = J * r[:, None]
    meat = h.T @ h
    for lag in range(1, L + 1):
        gam = h[lag:].T @ h[:-lag]
        meat += (1.0 - lag / (L + 1.0)) * (gam + gam.T)
    var_hac = float((bread @ meat @ bread)[2, 2]) * n / max(n - p, 1)
    sigma = math.sqrt(max(var_ols, var_hac))
    if not math.isfinite(sigma) or g <= 0:
        return None
    return _Fit(tau_s=tau, sigma_tau_s=sigma, gain=float(g), n=int(n), rms=math.sqrt(s2),
                t_centre_s=float(np.mean(t)))


# ---------------------------------------------------------------------------------------------------------------


def estimate_offset(t_a_s, x_a, t_b_s, x_b, *, max_offset_s: float, fs_hz: float | None = None,
                    drift: bool = False, band_hz=None, n_segments: int | None = None) -> TimeOffset:
    """Clock offset (and optionally drift) between two streams of the same motion.

    The streams may be sampled at different, even irregular, rates (a 60 Hz
    camera against a 1000 Hz encoder or 500 Hz IMU record).  Convention::

        t_b_aligned = t_b + offset_s + drift * (t_b - t_ref_s)

    maps *b*'s times onto *a*'s clock, so that ``x_a(t) ~ x_b(t - offset_s)``
    (see :func:`apply_offset`).  Typically *a* is the vision measurement and
    *b* the reference.

    Parameters
    ----------
    t_a_s, x_a : (n_a,) array_like
        Times (s) and values of stream *a*.  Non-finite samples are dropped.
    t_b_s, x_b : (n_b,) array_like
        Times (s) and values of stream *b*, in the same unit as *a* up to a
        positive scale factor (a gain is fitted) and an additive constant.
        The two must correlate positively: negate one if their axes point
        opposite ways.
    max_offset_s : float
        Largest ``|offset_s|`` searched, s; at most half the shorter record.
        For larger clock differences apply a coarse offset first.
    fs_hz : float, optional
        Rate of the common grid of the cross-correlation, Hz.  Default: the
        higher stream rate, at most 1000 Hz (and at most 2**21 grid samples).
    drift : bool, default False
        Also estimate a linear clock drift, from the offsets of
        ``n_segments`` consecutive segments regressed on time.
    band_hz : (f_lo_hz, f_hi_hz), optional
        Zero-phase Butterworth band-pass applied to both streams before
        correlating and fitting; either edge may be None (high- or low-pass
        only).  Use it to drop a slow drift of one sensor (e.g. an integrated
        IMU) or motion only one of them sees.  Edges must lie below the
        slower stream's Nyquist frequency.
    n_segments : int, optional
        Segments of the drift fit (default: one per ~5 s of overlap, 4 to 12).

    Returns
    -------
    TimeOffset
        ``offset_s`` with ``sigma_offset_s``; with ``drift=True`` also
        ``drift``, ``sigma_drift`` and their reference time ``t_ref_s``.

    Raises
    ------
    OptivibError
        Arrays of different lengths, fewer than 32 finite samples, duplicate
        timestamps, ``max_offset_s`` not positive or larger than half the
        shorter record, no overlap of the records within ``+-max_offset_s``,
        a flat stream or too little common motion (peak correlation < 0.5),
        a correlation peak at the edge of the searched lags, a bad
        ``band_hz``, or too few segments with motion for the drift.

    Notes
    -----
    1. **Coarse.** Both streams are linearly interpolated onto one uniform
       grid (``fs_hz``), optionally band-passed, and their *normalised*
       cross-correlation -- the Pearson coefficient over the overlapping part
       at every lag, from six FFT correlations
       (:func:`scipy.signal.correlate`) -- is maximised over the lags with
       ``|lag| <= max_offset_s`` and at least 50 % overlap.  A parabola
       through the peak and its neighbours gives a sub-sample lag.
       Normalising per lag matters: a plain correlation favours lags of large
       overlap and is biased by a non-zero mean over the overlap.
    2. **Fine.** The slower stream's own samples ``y_i`` (no interpolation
       of the coarse data) are fitted by ``c + g * D(t_i -+ offset)``, where
       ``D`` is a cubic spline of the faster stream, low-passed (zero-phase)
       at 0.4 times the slower rate so that it holds only what the slower
       stream can see (or band-passed with ``band_hz``).  Gauss-Newton on
       ``(c, g, offset)`` converges in a few steps from the coarse value.
    3. **Uncertainty.** From the curvature of the residual sum of squares at
       the optimum: ``sigma**2 = s**2 [(J^T J)^-1]_tt`` with the residual
       variance ``s**2``, the Cramer-Rao bound ``sigma_noise / (rms(dx/dt) *
       sqrt(n))`` for white residuals.  Because real residuals are rarely
       white (sensor drift, model mismatch), the larger of this and a
       Newey-West sandwich estimate (Bartlett kernel, bandwidth widened to
       twice the residual correlation length) is reported.  The tests check
       by Monte Carlo that ``std(error / sigma)`` is 1 for white noise
       (measured 1.01 over 800 records of 60 Hz against 1000 and 500 Hz).  Noise of the faster stream enters only
       through the residual (its spline is low-passed); the reported sigma
       does not cover systematic latencies that differ between the two
       sensors' own processing (filters, exposure time).
    4. **Drift.** The overlap is cut into ``K`` segments of equal duration,
       step 2-3 gives each a local offset ``tau_k +- sigma_k`` at its centre
       ``t_k`` (on *b*'s clock); a weighted straight line
       ``tau_k = offset_s + drift * (t_k - t_ref_s)`` with ``t_ref_s`` the
       weighted centroid of the ``t_k`` gives uncorrelated ``offset_s`` and
       ``drift`` with variances ``1 / sum(w)`` and ``1 / sum(w (t - t_ref)**2)``,
       inflated by the Birge ratio ``sqrt(chi2 / (K - 2))`` when it exceeds 1.
       Segments without enough motion are left out (at least 3 must remain).
       They are fitted from the centre outwards, each starting on the line
       through those already fitted, so drifts of 1000 ppm and more (a camera
       stamped at 60 Hz that runs at 59.94 Hz) are followed.  The Birge
       inflation makes the drift's sigma conservative by about 10-20 % for
       white noise (Monte Carlo in the tests).
    5. **Checks.** A peak correlation below 0.5 is refused: two records of
       the same motion correlate by more than 0.9, whereas periodic motion
       locked on a wrong lag (clocks seconds apart) reaches 0.2-0.4.  A
       second, separate correlation peak almost as high (periodic motion
       without a transient) is logged as a warning, as the offset may then
       be off by a period.

    Examples
    --------
    A reference at 1000 Hz and a vision record at 60 Hz whose clock runs
    0.1234 s ahead:

    >>> import numpy as np
    >>> def motion(t):
    ...     return 3 * np.sin(2 * np.pi * 1.3 * t) + np.sin(2 * np.pi * 4.1 * t + 1) + 20 * np.tanh(t - 6)
    >>> t_ref = np.arange(0, 12, 1e-3)
    >>> t_vis = np.arange(0.5, 11.5, 1 / 60)
    >>> off = estimate_offset(t_vis, motion(t_vis - 0.1234), t_ref, motion(t_ref), max_offset_s=1.0)
    >>> round(off.offset_s, 6), off.sigma_offset_s < 1e-6
    (0.1234, True)
    """
    ta, xa = _stream(t_a_s, x_a, "a")
    tb, xb = _stream(t_b_s, x_b, "b")
    try:
        max_offset_s = float(max_offset_s)
    except (TypeError, ValueError):
        raise OptivibError(f"max_offset_s {max_offset_s!r}: expected a positive time in s") from None
    if not (math.isfinite(max_offset_s) and max_offset_s > 0):
        raise OptivibError(f"max_offset_s {max_offset_s!r}: expected a positive time in s")
    dur_min = min(ta[-1] - ta[0], tb[-1] - tb[0])
    if max_offset_s > MAX_OFFSET_FRACTION * dur_min:
        raise OptivibError(f"max_offset_s {max_offset_s:g}: too large for the record; expected at most "
                           f"{MAX_OFFSET_FRACTION:g} of the shorter stream, {MAX_OFFSET_FRACTION * dur_min:.6g} s")
    fa, fb = _rate(ta), _rate(tb)
    band = _band(band_hz, 0.5 * min(fa, fb))
    span = max(ta[-1], tb[-1]) - min(ta[0], tb[0])
    if fs_hz is None:
        fs_hz = min(max(fa, fb), FS_CAP_HZ, MAX_GRID_SAMPLES / (span + 2 * max_offset_s))
    else:
        try:
            fs_hz = float(fs_hz)
        except (TypeError, ValueError):
            raise OptivibError(f"fs_hz {fs_hz!r}: expected a positive rate in Hz") from None
        if not (math.isfinite(fs_hz) and fs_hz > 0):
            raise OptivibError(f"fs_hz {fs_hz!r}: expected a positive rate in Hz")
        if span * fs_hz > MAX_GRID_SAMPLES:
            raise OptivibError(f"fs_hz {fs_hz:g}: the common grid would hold {span * fs_hz:.3g} samples "
                               f"(at most {MAX_GRID_SAMPLES}); choose a lower rate")
    if n_segments is not None and (int(n_segments) != n_segments or n_segments < 3):
        raise OptivibError(f"n_segments {n_segments!r}: expected an integer >= 3")

    tau0, r_peak = _coarse(ta, xa, tb, xb, max_offset_s, fs_hz, band)

    # fine stage: the slower stream's samples against a spline of the faster one
    from scipy.interpolate import CubicSpline

    a_slow = fa <= fb
    (t_s, x_s, f_s), (t_d, x_d, f_d) = ((ta, xa, fa), (tb, xb, fb)) if a_slow else ((tb, xb, fb), (ta, xa, fa))
    sgn = -1.0 if a_slow else 1.0  # a slow: x_a(t) ~ x_b(t - tau); b slow: x_b(t) ~ x_a(t + tau)
    t_d, x_d = _uniform(t_d, x_d)
    if band is not None:
        x_d = _filter(x_d, f_d, *band)
        t_s, x_s = _uniform(t_s, x_s)
        x_s = _filter(x_s, f_s, *band)
    elif ANTI_ALIAS_FRACTION * f_s < 0.45 * f_d:
        x_d = _filter(x_d, f_d, None, ANTI_ALIAS_FRACTION * f_s)
    spline = CubicSpline(t_d, x_d, bc_type="not-a-knot")
    dspline = spline.derivative()
    margin_s = max(5.0 / fs_hz, 5.0 / f_d, 0.02)
    lims = (t_d[0], t_d[-1])

    fit = _lsq(t_s, x_s, spline, dspline, sgn, tau0, margin_s, lims)
    if fit is None:
        raise OptivibError("too little common motion: the least-squares refinement of the offset found no "
                           "well-defined minimum; check the columns and time bases")
    # centre of the overlap on b's clock
    t_centre_b = fit.t_centre_s - fit.tau_s if a_slow else fit.t_centre_s
    if not drift:
        logger.debug("offset %.9g s +- %.3g s (coarse %.9g s, r = %.4f, gain %.4g, n = %d)",
                     fit.tau_s, fit.sigma_tau_s, tau0, r_peak, fit.gain, fit.n)
        return TimeOffset(offset_s=fit.tau_s, sigma_offset_s=fit.sigma_tau_s, drift=0.0, sigma_drift=math.nan,
                          t_ref_s=t_centre_b, correlation=r_peak, n_overlap=fit.n, method="xcorr+lsq")

    # drift: segment offsets regressed on time
    keep = (t_s + sgn * fit.tau_s >= lims[0] + margin_s) & (t_s + sgn * fit.tau_s <= lims[1] - margin_s)
    tk_all = t_s[keep]
    duration = tk_all[-1] - tk_all[0]
    k_seg = int(n_segments) if n_segments is not None else int(np.clip(round(duration / SEGMENT_S),
                                                                         MIN_SEGMENTS, MAX_SEGMENTS))
    edges = np.linspace(tk_all[0], tk_all[-1], k_seg + 1)
    # from the centre outwards, each segment starting from the line through those already fitted, so
    # that a large drift (a camera stamped at 60 Hz that runs at 59.94 Hz drifts 1000 ppm) is followed
    centres = 0.5 * (edges[:-1] + edges[1:])
    done: list[tuple[float, float, float, float]] = []  # (centre on the observations' clock, tau, sigma, t_b)
    for i in np.argsort(np.abs(centres - fit.t_centre_s), kind="stable"):
        if len(done) >= 2:
            cc, tt = np.array([d[0] for d in done]), np.array([d[1] for d in done])
            slope, icpt = np.polyfit(cc, tt, 1)
            start = float(slope * centres[i] + icpt)
        elif done:
            start = done[0][1]
        else:
            start = fit.tau_s
        last = i == k_seg - 1
        sel = (t_s >= edges[i]) & ((t_s <= edges[i + 1]) if last else (t_s < edges[i + 1]))
        seg = _lsq(t_s[sel], x_s[sel], spline, dspline, sgn, start, margin_s, lims)
        if seg is None or seg.sigma_tau_s > 0.25 * margin_s:
            continue
        done.append((seg.t_centre_s, seg.tau_s, seg.sigma_tau_s,
                     seg.t_centre_s - seg.tau_s if a_slow else seg.t_centre_s))
    done.sort(key=lambda d: d[3])
    taus = [d[1] for d in done]
    sigmas = [d[2] for d in done]
    times = [d[3] for d in done]
    if len(taus) < 3:
        raise OptivibError(f"drift: only {len(taus)} of {k_seg} segments hold enough motion for a local offset; "
                           "at least 3 are needed (use a longer record, fewer segments or drift=False)")
    tau_k, sig_k, t_k = np.array(taus), np.array(sigmas), np.array(times)
    w = 1.0 / sig_k**2
    t_ref = float(np.sum(w * t_k) / np.sum(w))
    dtk = t_k - t_ref
    off = float(np.sum(w * tau_k) / np.sum(w))
    sxx = float(np.sum(w * dtk**2))
    d = float(np.sum(w * dtk * tau_k) / sxx)
    chi2 = float(np.sum(w * (tau_k - off - d * dtk) ** 2))
    dof = tau_k.size - 2
    birge = math.sqrt(chi2 / dof) if dof > 0 else 1.0
    inflate = max(1.0, birge)
    sigma_off = inflate / math.sqrt(float(np.sum(w)))
    sigma_d = inflate / math.sqrt(sxx)
    logger.debug("offset %.9g s +- %.3g s at t_ref %.6g s, drift %.4g +- %.2g (%d segments, Birge ratio %.3g)",
                 off, sigma_off, t_ref, d, sigma_d, tau_k.size, birge)
    return TimeOffset(offset_s=off, sigma_offset_s=sigma_off, drift=d, sigma_drift=sigma_d, t_ref_s=t_ref,
                      correlation=r_peak, n_overlap=fit.n, method=f"xcorr+lsq+segments({tau_k.size})")


# ---------------------------------------------------------------------------------------------------------------
# comparison of a vision series with a reference


_REMOVE = ("mean", "first", "none")


@dataclass(frozen=True)
class Comparison:
    """Vision series against a reference on the vision times; result of :func:`compare_series`.

    Arrays are read-only; values are in the unit of the inputs (``unit``).

    Attributes
    ----------
    t_s : (n,) ndarray
        Vision sample times of the compared samples (vision clock), s.
    vision, reference, residual : (n,) ndarray
        Vision value, reference interpolated at ``t_s`` (after alignment) and
        ``vision - reference``, each after ``remove``.
    sigma_vision : (n,) ndarray or None
        Standard uncertainty of each vision value, if given.
    t_reference_s, reference_dense : (m,) ndarray
        The reference samples inside the compared span, their times mapped
        onto the vision clock (for plotting), after ``remove``.
    n : int
        Number of compared samples.
    mean, sigma_mean : float
        Mean residual and its standard uncertainty, ``std / sqrt(n_eff)``
        with ``n_eff = n (1 - rho) / (1 + rho)`` from the lag-1
        autocorrelation ``rho`` of the residual (an AR(1) approximation;
        residuals of a comparison are rarely white).
    rms, std, max_abs : float
        Root mean square, standard deviation (``ddof=1``) and largest
        absolute value of the residual.
    correlation : float
        Pearson correlation coefficient of vision and reference.
    fraction_within_2sigma : float or None
        Fraction of samples with ``|residual| <= 2 sigma_vision`` (0.954 for
        an honest Gaussian sigma and a noise-free reference); None without
        ``sigma_vision``.
    peak_f_vision_hz, peak_amplitude_vision, peak_f_reference_hz, peak_amplitude_reference : (k,) ndarray
        Dominant spectral peaks of both (:func:`optivib.signal.find_peaks`)
        side by side: each row pairs a vision peak with the reference peak
        nearest in frequency (NaN where a peak has no partner).
    fs_vision_hz, fs_reference_hz : float
        Sampling rates used for the spectra, Hz.
    offset : TimeOffset or None
        Alignment applied to the reference times.
    remove : str
        ``"mean"``, ``"first"`` or ``"none"``.
    removed_vision, removed_reference : float
        Constants subtracted from each series.
    unit : str
        Unit of the values (e.g. ``"mm"``).
    """

    t_s: np.ndarray
    vision: np.ndarray
    reference: np.ndarray
    residual: np.ndarray
    sigma_vision: np.ndarray | None
    t_reference_s: np.ndarray
    reference_dense: np.ndarray
    n: int
    mean: float
    sigma_mean: float
    rms: float
    std: float
    max_abs: float
    correlation: float
    fraction_within_2sigma: float | None
    peak_f_vision_hz: np.ndarray = field(default_factory=lambda: np.empty(0))
    peak_amplitude_vision: np.ndarray = field(default_factory=lambda: np.empty(0))
    peak_f_reference_hz: np.ndarray = field(default_factory=lambda: np.empty(0))
    peak_amplitude_reference: np.ndarray = field(default_factory=lambda: np.empty(0))
    fs_vision_hz: float = math.nan
    fs_reference_hz: float = math.nan
    offset: TimeOffset | None = None
    remove: str = "mean"
    removed_vision: float = 0.0
    removed_reference: float = 0.0
    unit: str = ""

    def __post_init__(self):
        for name in ("t_s", "vision", "reference", "residual", "t_reference_s", "reference_dense",
                     "peak_f_vision_hz", "peak_amplitude_vision", "peak_f_reference_hz", "peak_amplitude_reference"):
            arr = np.array(getattr(self, name), dtype=float).reshape(-1)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if self.sigma_vision is not None:
            arr = np.array(self.sigma_vision, dtype=float).reshape(-1)
            arr.setflags(write=False)
            object.__setattr__(self, "sigma_vision", arr)

    def statistics(self) -> dict:
        """The scalar statistics as a plain dict (NaN -> None)."""
        def num(v):
            return None if v is None or not math.isfinite(v) else float(v)

        return {"n": self.n, "mean": num(self.mean), "sigma_mean": num(self.sigma_mean), "rms": num(self.rms),
                "std": num(self.std), "max_abs": num(self.max_abs), "correlation": num(self.correlation),
                "fraction_within_2sigma": num(self.fraction_within_2sigma)}


def compare_series(t_vis_s, x_vis, t_ref_s, x_ref, *, sigma_vis=None, offset=None, remove: str = "mean",
                   f_max_hz: float | None = None, n_peaks: int = 5, unit: str = "") -> Comparison:
    """Compare a vision series with a reference: reference on the vision times, residual statistics, peaks.

    Parameters
    ----------
    t_vis_s, x_vis : (n,) array_like
        Vision times (s) and values; non-finite samples are dropped.
    t_ref_s, x_ref : (m,) array_like
        Reference times (s, on its own clock) and values, same unit.
    sigma_vis : float or (n,) array_like, optional
        Standard uncertainty of the vision values; gives
        ``fraction_within_2sigma``.
    offset : TimeOffset or float, optional
        Alignment of the reference clock onto the vision clock (as returned by
        ``estimate_offset(t_vis, x_vis, t_ref, x_ref, ...)``); None: none.
    remove : {"mean", "first", "none"}, default "mean"
        Constant removed from each series before differencing: its mean over
        the compared samples, its first compared sample, or nothing.
    f_max_hz : float, optional
        Highest peak frequency reported for both (default and upper limit:
        the vision Nyquist frequency, so both lists cover the same band).
    n_peaks : int, default 5
        Peaks per series.
    unit : str, default ""
        Unit of the values, carried into the result.

    Returns
    -------
    Comparison

    Raises
    ------
    OptivibError
        Arrays of different lengths, fewer than 8 finite samples, a bad
        ``sigma_vis`` or ``remove``, or fewer than 8 vision samples inside the
        (aligned) reference record.

    Notes
    -----
    The reference is interpolated linearly.  For a tone of amplitude ``A``
    and frequency ``f`` sampled at ``fs`` this is off by at most
    ``A (pi f / fs)**2 / 2`` (1e-3 A for 7 Hz at 500 Hz); vision samples
    that fall in a gap of the reference longer than 5 median intervals are
    not compared.  ``fraction_within_2sigma`` ignores the reference's own
    noise, so it checks the vision sigma only where the reference is much
    better.  Peaks come from :func:`optivib.signal.amplitude_spectrum` and
    :func:`optivib.signal.find_peaks` over the compared span, the vision on
    a uniform grid at its median rate (gaps filled linearly), the reference
    at its own rate.

    Examples
    --------
    >>> import numpy as np
    >>> t_ref = np.arange(0, 10, 1e-3)
    >>> t_vis = np.arange(1, 9, 1 / 60)
    >>> c = compare_series(t_vis, 2 * np.sin(2 * np.pi * 3 * t_vis) + 0.01, t_ref, 2 * np.sin(2 * np.pi * 3 * t_ref))
    >>> c.n, c.rms < 1e-4, round(float(c.peak_f_vision_hz[0]), 3), round(float(c.peak_f_reference_hz[0]), 3)
    (480, True, 3.0, 3.0)
    """
    from ..signal import amplitude_spectrum, find_peaks

    if remove not in _REMOVE:
        raise OptivibError(f"remove {remove!r}: expected 'mean', 'first' or 'none'")
    tv = np.asarray(t_vis_s, dtype=float)
    xv = np.asarray(x_vis, dtype=float)
    if tv.ndim != 1 or xv.shape != tv.shape:
        raise OptivibError(f"t_vis_s, x_vis: expected two 1-D arrays of equal length, got shapes {tv.shape} "
                           f"and {xv.shape}")
    if sigma_vis is not None:
        sv = np.asarray(sigma_vis, dtype=float)
        if sv.ndim == 0:
            sv = np.full(tv.shape, float(sv))
        if sv.shape != tv.shape:
            raise OptivibError(f"sigma_vis: expected a number or an array of shape {tv.shape}, got {sv.shape}")
        if np.any(sv[np.isfinite(sv)] < 0):
            raise OptivibError("sigma_vis: expected standard uncertainties >= 0")
    else:
        sv = None
    ok = np.isfinite(tv) & np.isfinite(xv)
    tv, xv = tv[ok], xv[ok]
    sv = None if sv is None else sv[ok]
    order = np.argsort(tv, kind="stable")
    tv, xv = tv[order], xv[order]
    sv = None if sv is None else sv[order]
    tr, xr = _stream(t_ref_s, x_ref, "ref", min_samples=8)
    if tv.size < 8:
        raise OptivibError(f"x_vis: only {tv.size} finite samples, at least 8 are needed")
    if np.any(np.diff(tv) <= 0):
        raise OptivibError("t_vis_s: duplicate timestamps")
    if isinstance(offset, TimeOffset) and not offset.drift > -1.0:
        raise OptivibError(f"offset: drift {offset.drift:g} would reverse the reference time axis")
    tra = apply_offset(tr, offset)

    inside = (tv >= tra[0]) & (tv <= tra[-1])
    # vision samples in a gap of the reference are not compared
    j = np.clip(np.searchsorted(tra, tv), 1, tra.size - 1)
    gap = tra[j] - tra[j - 1]
    inside &= gap <= 5.0 * float(np.median(np.diff(tra)))
    if np.count_nonzero(inside) < 8:
        raise OptivibError(f"no overlap: only {int(np.count_nonzero(inside))} vision samples (of {tv.size}, "
                           f"{tv[0]:.6g} to {tv[-1]:.6g} s) fall inside the aligned reference record "
                           f"({tra[0]:.6g} to {tra[-1]:.6g} s); at least 8 are needed")
    t_c, v_c = tv[inside], xv[inside]
    s_c = None if sv is None else sv[inside]
    r_c = np.interp(t_c, tra, xr)
    dense = (tra >= t_c[0]) & (tra <= t_c[-1])
    t_dense, x_dense = tra[dense], xr[dense]

    if remove == "mean":
        cv, cr = float(np.mean(v_c)), float(np.mean(r_c))
    elif remove == "first":
        cv, cr = float(v_c[0]), float(r_c[0])
    else:
        cv = cr = 0.0
    v_c, r_c, x_dense = v_c - cv, r_c - cr, x_dense - cr
    res = v_c - r_c
    n = int(res.size)
    mean = float(np.mean(res))
    std = float(np.std(res, ddof=1))
    rms = float(np.sqrt(np.mean(res**2)))
    max_abs = float(np.max(np.abs(res)))
    dres = res - mean
    den = float(np.dot(dres, dres))
    rho = float(np.dot(dres[1:], dres[:-1]) / den) if den > 0 else 0.0
    rho = min(max(rho, 0.0), 0.999)
    n_eff = max(n * (1.0 - rho) / (1.0 + rho), 1.0)
    sigma_mean = std / math.sqrt(n_eff)
    sd_v, sd_r = float(np.std(v_c)), float(np.std(r_c))
    corr = float(np.mean((v_c - v_c.mean()) * (r_c - r_c.mean())) / (sd_v * sd_r)) if sd_v > 0 and sd_r > 0 \
        else math.nan
    frac = None
    if s_c is not None:
        fin = np.isfinite(s_c)
        frac = float(np.mean(np.abs(res[fin]) <= 2.0 * s_c[fin])) if np.any(fin) else None

    # spectra over the compared span: vision on a uniform grid at its median rate, reference at its own
    dt_v = float(np.median(np.diff(t_c)))
    fs_v = 1.0 / dt_v
    nv = int(np.floor((t_c[-1] - t_c[0]) / dt_v + 1e-9)) + 1
    ug = t_c[0] + np.arange(nv) * dt_v
    vu = np.interp(ug, t_c, v_c)
    fs_r = math.nan
    f_lim = 0.5 * fs_v if f_max_hz is None else min(float(f_max_hz), 0.5 * fs_v)
    pv = pr = None
    if nv >= 8:
        pv = find_peaks(amplitude_spectrum(vu, fs_v, unit=unit), n_peaks=n_peaks, f_max_hz=f_lim)
    if t_dense.size >= 8:
        tdu, xdu = _uniform(t_dense, x_dense)
        fs_r = _rate(tdu)
        pr = find_peaks(amplitude_spectrum(xdu, fs_r, unit=unit), n_peaks=n_peaks, f_max_hz=f_lim)
    fv, av, fr, ar = _pair_peaks(pv, pr, df_hz=fs_v / max(nv, 1))

    return Comparison(t_s=t_c, vision=v_c, reference=r_c, residual=res, sigma_vision=s_c,
                      t_reference_s=t_dense, reference_dense=x_dense, n=n, mean=mean, sigma_mean=sigma_mean,
                      rms=rms, std=std, max_abs=max_abs, correlation=corr, fraction_within_2sigma=frac,
                      peak_f_vision_hz=fv, peak_amplitude_vision=av, peak_f_reference_hz=fr,
                      peak_amplitude_reference=ar, fs_vision_hz=fs_v, fs_reference_hz=fs_r,
                      offset=offset if isinstance(offset, TimeOffset) or offset is None
                      else TimeOffset(float(offset), math.nan),
                      remove=remove, removed_vision=cv, removed_reference=cr, unit=str(unit))


def _pair_peaks(pv, pr, df_hz: float):
    """Vision peaks (amplitude order) with the nearest reference peak within ``max(2 df, 5 %)``; then the rest."""
    fv = [] if pv is None else [float(f) for f in pv.f_hz]
    av = [] if pv is None else [float(a) for a in pv.amplitude]
    fr = [] if pr is None else [float(f) for f in pr.f_hz]
    ar = [] if pr is None else [float(a) for a in pr.amplitude]
    cand = sorted((abs(f1 - f2), i, j) for i, f1 in enumerate(fv) for j, f2 in enumerate(fr)
                  if abs(f1 - f2) <= max(2.0 * df_hz, 0.05 * max(f1, f2)))
    match: dict[int, int] = {}
    used: set[int] = set()
    for _, i, j in cand:
        if i not in match and j not in used:
            match[i] = j
            used.add(j)
    rows = []
    for i in range(len(fv)):
        j = match.get(i)
        rows.append((fv[i], av[i], fr[j] if j is not None else math.nan, ar[j] if j is not None else math.nan))
    for j in range(len(fr)):
        if j not in used:
            rows.append((math.nan, math.nan, fr[j], ar[j]))
    if not rows:
        return (np.empty(0),) * 4
    cols = np.array(rows, dtype=float).T
    return cols[0], cols[1], cols[2], cols[3]
