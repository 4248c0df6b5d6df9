"""Vibration displacement from an accelerometer (Yang et al., Section 4: band-pass, frequency-domain integration).

The IMU near the tool centre point (TCP) measures specific force: gravity,
the slow rigid motion of the boom, vibration and noise.  The vibration
displacement is extracted in four steps:

1. **Orientation** (:func:`rotate_to_world`, :func:`mount_rotation`,
   :func:`orientation_from_quaternions`): the IMU rotates with the boom, so
   the measured axes are rotated into the world frame before the vertical
   component is taken.
2. **Static initialisation** (:func:`static_interval`): the mean while the
   machine stands still (gravity + sensor bias) is subtracted (paper,
   Section 5: the IMU is initialised while stationary).
3. **Band-pass** (paper 4.1): zero-phase Butterworth, :func:`scipy.signal.sosfiltfilt`.
4. **Double integration in the frequency domain** (paper 4.2, Eq. 7-8):
   ``V(f) = A(f) / (i 2 pi f)``, ``D(f) = A(f) / (i 2 pi f)^2`` inside the
   band, zero outside, inverse FFT (:func:`integrate_displacement`).

:func:`integrate_time_domain` integrates the same band-passed signal by the
cumulative trapezoidal rule, for comparison (it drifts; see
``benchmarks/bench_imu_integration.py``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from .._errors import OptivibError

__all__ = ["ImuVibration", "StaticInit", "integrate_displacement", "integrate_time_domain", "mount_rotation",
           "orientation_from_quaternions", "rotate_to_world", "static_interval"]

logger = logging.getLogger(__name__)

#: at least this many valid samples
MIN_SAMPLES = 8
#: sampling counts as uniform when max |dt - median| <= this fraction of the median (else it is resampled)
UNIFORM_JITTER = 0.01
#: lowest sensor-noise estimate, m/s^2 (a perfectly constant window would otherwise make every other one "moving")
NOISE_FLOOR_M_S2 = 1e-4
#: zero padding after the record, in periods of the band's low edge (room for the filter responses to decay)
PAD_PERIODS = 4.0


# ---------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class StaticInit:
    """Static initialisation: mean specific force while the sensor stood still (:func:`static_interval`).

    Attributes
    ----------
    t0_s, t1_s : float
        The stationary interval, s.
    mean_m_s2 : float or (k,) ndarray
        Mean acceleration over the interval per axis (gravity + bias), m/s^2;
        a float for a single axis.
    std_m_s2 : float or (k,) ndarray
        Standard deviation over the interval per axis, m/s^2.
    detected : bool
        True when the interval was found automatically, False when it was given.
    n_samples : int
        Valid samples in the interval.
    noise_m_s2 : float
        Sensor noise estimate: RMS deviation (over the axes) of the quietest
        ``window_s`` window of the record, m/s^2.
    drift_m_s2 : float or (k,) ndarray
        Change of the least-squares line through the interval, per axis,
        from ``t0_s`` to ``t1_s``, m/s^2 (a trend: the sensor was moving or tilting).
    std_ratio : float
        RMS deviation over the interval (over the axes) / ``noise_m_s2``.
    """

    t0_s: float
    t1_s: float
    mean_m_s2: float | np.ndarray
    std_m_s2: float | np.ndarray
    detected: bool
    n_samples: int = 0
    noise_m_s2: float = math.nan
    drift_m_s2: float | np.ndarray = math.nan
    std_ratio: float = math.nan

    @property
    def sigma_mean_m_s2(self) -> float | np.ndarray:
        """Standard error of ``mean_m_s2`` (white-noise assumption), m/s^2."""
        return self.std_m_s2 / math.sqrt(max(self.n_samples, 1))


@dataclass(frozen=True)
class ImuVibration:
    """Band-passed acceleration, velocity and displacement (:func:`integrate_displacement`).

    Attributes
    ----------
    t_s : (n,) ndarray
        Uniform sample times, s (the input times, or a uniform grid when the
        input was resampled).
    acc_m_s2 : (n,) or (n, k) ndarray
        Band-passed acceleration, m/s^2 (the static mean removed).
    vel_m_s : (n,) or (n, k) ndarray
        Velocity, m/s.
    disp_m : (n,) or (n, k) ndarray
        Vibration displacement, m.
    band_hz : (float, float)
        Pass band (low, high), Hz.
    order : int
        Butterworth order (of the low-pass prototype; the band-pass has twice
        as many poles and sosfiltfilt squares the magnitude response).
    static : StaticInit or None
        Static initialisation used, if given as one.
    static_mean_m_s2 : float or (k,) ndarray
        Mean subtracted before filtering, m/s^2.
    fs_hz : float
        Sampling rate, Hz.
    method : str
        ``"frequency"`` (:func:`integrate_displacement`) or ``"time"``
        (:func:`integrate_time_domain`).
    pad : str
        End treatment: ``"zero"``, ``"reflect"`` (frequency domain) or ``"odd"``
        (the sosfiltfilt padding of the time-domain integration).
    taper_s : float
        Length of the cosine taper at each end, s.
    valid : (n,) ndarray of bool
        True where the sample is a measurement (not filled) and outside the
        tapered ends.
    reason : (n,) ndarray of str
        ``"ok"``, ``"interpolated"`` (invalid input sample, filled by linear
        interpolation) or ``"edge"`` (within ``taper_s`` of an end, where the
        taper attenuates the result).
    resampled : bool
        True when irregular time stamps were resampled onto a uniform grid.
    n_interpolated : int
        Invalid input samples filled by interpolation.
    """

    t_s: np.ndarray
    acc_m_s2: np.ndarray
    vel_m_s: np.ndarray
    disp_m: np.ndarray
    band_hz: tuple
    order: int
    static: StaticInit | None
    static_mean_m_s2: float | np.ndarray
    fs_hz: float
    method: str
    pad: str
    taper_s: float
    valid: np.ndarray
    reason: np.ndarray
    resampled: bool = False
    n_interpolated: int = 0

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def disp_mm(self) -> np.ndarray:
        """Displacement, mm."""
        return self.disp_m * 1e3

    def passband_gain(self, f_hz) -> np.ndarray:
        """Amplitude gain of the processing at ``f_hz``: ``|H(f)|^2`` of the zero-phase Butterworth
        (0 outside the band for the frequency-domain method).

        An in-band tone of frequency ``f`` comes out scaled by this factor (phase unchanged), so
        ``1 - passband_gain(f)`` is the amplitude error due to the filter alone.
        """
        from scipy.signal import butter, sosfreqz

        f = np.atleast_1d(np.asarray(f_hz, dtype=float))
        sos = butter(self.order, self.band_hz, btype="bandpass", fs=self.fs_hz, output="sos")
        _, h = sosfreqz(sos, worN=f, fs=self.fs_hz)
        g = np.abs(h) ** 2
        if self.method == "frequency":
            g = np.where((f >= self.band_hz[0]) & (f <= self.band_hz[1]), g, 0.0)
        return g if np.ndim(f_hz) else g[0]


# ---------------------------------------------------------------------------
# static initialisation
# ---------------------------------------------------------------------------

def _as_2d(acc, n: int, name: str) -> tuple[np.ndarray, bool]:
    a = np.asarray(acc, dtype=float)
    if a.ndim == 1:
        a2, scalar = a[:, None], True
    elif a.ndim == 2:
        a2, scalar = a, False
    else:
        raise OptivibError(f"{name}: expected shape (n,) or (n, k), got {a.shape}")
    if a2.shape[0] != n:
        raise OptivibError(f"{name}: {a2.shape[0]} samples but t_s has {n}")
    return a2, scalar


def _check_time(t_s) -> np.ndarray:
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1:
        raise OptivibError(f"t_s: expected a 1-D array of times, got shape {t.shape}")
    if t.size < MIN_SAMPLES:
        raise OptivibError(f"t_s: {t.size} samples; at least {MIN_SAMPLES} are needed")
    if not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise OptivibError(f"t_s[{i}] is {t[i]}; expected finite times")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise OptivibError(f"t_s[{i}] = {t[i]:.9g} s does not follow t_s[{i - 1}] = {t[i - 1]:.9g} s; "
                           "expected strictly increasing times")
    return t


class _Sums:
    """Sums over samples for the mean, deviation and linear trend of a stretch, per axis."""

    __slots__ = ("n", "t", "tt", "x", "tx", "xx", "t_first", "t_last")

    def __init__(self, n, t, tt, x, tx, xx, t_first, t_last):
        self.n, self.t, self.tt, self.x, self.tx, self.xx = n, t, tt, x, tx, xx
        self.t_first, self.t_last = t_first, t_last

    @classmethod
    def of(cls, t, x, ok):
        w = ok.astype(float)
        tw = t * w
        xw = x * w[:, None]
        tv = t[ok]
        return cls(float(w.sum()), float(tw.sum()), float((tw * t).sum()), xw.sum(axis=0),
                   (xw * t[:, None]).sum(axis=0), (xw * x).sum(axis=0),
                   float(tv[0]) if tv.size else math.nan, float(tv[-1]) if tv.size else math.nan)

    def __add__(self, o):
        return _Sums(self.n + o.n, self.t + o.t, self.tt + o.tt, self.x + o.x, self.tx + o.tx, self.xx + o.xx,
                     self.t_first, o.t_last)

    def stats(self):
        """``(mean, std, drift)`` per axis: drift is the change of the fitted line over the stretch."""
        n = self.n
        mean = self.x / n
        var = np.maximum(self.xx / n - mean ** 2, 0.0)
        den = n * self.tt - self.t ** 2
        slope = (n * self.tx - self.t * self.x) / den if den > 0 else np.zeros_like(mean)
        return mean, np.sqrt(var), slope * (self.t_last - self.t_first)


def _rms(v) -> float:
    return float(np.sqrt(np.mean(np.square(v))))


def static_interval(t_s, acc, *, interval_s=None, window_s: float = 1.0, valid=None,
                    max_std_ratio: float = 1.5, max_drift_ratio: float = 1.0) -> StaticInit:
    """Mean acceleration while the sensor stood still: a given interval (checked), or one detected.

    Parameters
    ----------
    t_s : (n,) array_like
        Sample times, s, strictly increasing.
    acc : (n,) or (n, k) array_like
        Acceleration, m/s^2 (one axis, or ``k`` axes, e.g. x, y, z).
    interval_s : (t0_s, t1_s), optional
        The stationary interval.  Default: detect it.
    window_s : float, default 1.0
        Length of the windows the record is cut into for the noise estimate
        and the detection, s.
    valid : (n,) array_like of bool, optional
        Samples to use; non-finite samples are never used.
    max_std_ratio : float, default 1.5
        Stationary means an RMS deviation of at most this multiple of the
        sensor noise (the RMS deviation of the quietest window).
    max_drift_ratio : float, default 1.0
        ... and a trend (change of the fitted line over the interval, RMS
        over the axes) of at most this multiple of the sensor noise.

    Returns
    -------
    StaticInit

    Raises
    ------
    OptivibError
        If the given interval is not stationary (its deviation or its trend
        is too large compared with the sensor noise; the message gives the
        numbers), lies outside the record or holds fewer than 8 valid
        samples; if the record is shorter than ``window_s``; if no window is
        stationary.

    Notes
    -----
    The record is cut into consecutive windows of ``window_s``.  The sensor
    noise is the RMS deviation of the quietest window (at least
    1e-4 m/s^2, so that a quantised, constant window does not make every
    other window look like motion).  Detection: windows whose deviation is
    at most ``max_std_ratio`` times the noise are *quiet*; consecutive quiet
    windows are merged while the merged stretch still passes both tests
    (deviation and trend), so a slow tilt, which changes the mean, ends a
    stretch.  The longest stretch wins (the first of equally long ones).
    With white noise of standard deviation ``s`` the estimates scatter by
    about ``s / sqrt(2 N)`` (deviation) and ``s sqrt(12 / N)`` (trend) for
    ``N`` samples, far below the thresholds for ``N >= 100``.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> t = np.arange(5000) / 500.0
    >>> az = 9.81 + 0.02 * rng.standard_normal(t.size) + np.where(t > 6, 0.5 * np.sin(2 * np.pi * 3 * t), 0)
    >>> s = static_interval(t, az)
    >>> s.detected, s.t0_s, round(s.t1_s, 3), round(float(s.mean_m_s2), 2)
    (True, 0.0, 5.998, 9.81)
    """
    t = _check_time(t_s)
    x, scalar = _as_2d(acc, t.size, "acc")
    ok = np.all(np.isfinite(x), axis=1)
    if valid is not None:
        v = np.asarray(valid, dtype=bool)
        if v.shape != t.shape:
            raise OptivibError(f"valid: expected shape ({t.size},), got {v.shape}")
        ok &= v
    x = np.where(ok[:, None], x, 0.0)
    for name, value in (("window_s", window_s), ("max_std_ratio", max_std_ratio),
                        ("max_drift_ratio", max_drift_ratio)):
        if not (math.isfinite(value) and value > 0):
            raise OptivibError(f"{name} {value!r}: expected a positive number")
    # centre times and values: the sums stay well conditioned
    t_ref = float(t[0])
    tc = t - t_ref
    x_ref = np.median(x[ok], axis=0) if ok.any() else np.zeros(x.shape[1])
    xc = np.where(ok[:, None], x - x_ref, 0.0)

    fs_hz = 1.0 / float(np.median(np.diff(t)))
    w = max(2, int(round(window_s * fs_hz)))
    n_win = t.size // w
    blocks = [_Sums.of(tc[b * w:(b + 1) * w], xc[b * w:(b + 1) * w], ok[b * w:(b + 1) * w]) for b in range(n_win)]
    usable = [s.n >= max(MIN_SAMPLES, w // 2) for s in blocks]
    dev = np.array([_rms(s.stats()[1]) if u else np.inf for s, u in zip(blocks, usable)])

    def result(sums, detected, noise):
        mean, std, drift = sums.stats()
        mean = mean + x_ref
        ratio = _rms(std) / noise if noise > 0 else math.nan

        def out(v):
            return float(v[0]) if scalar else np.asarray(v, dtype=float)

        return StaticInit(t0_s=sums.t_first + t_ref, t1_s=sums.t_last + t_ref, mean_m_s2=out(mean),
                          std_m_s2=out(std), detected=detected, n_samples=int(sums.n), noise_m_s2=float(noise),
                          drift_m_s2=out(drift), std_ratio=float(ratio))

    if interval_s is not None:
        try:
            t0, t1 = (float(v) for v in interval_s)
        except (TypeError, ValueError):
            raise OptivibError(f"interval_s {interval_s!r}: expected (t0_s, t1_s)") from None
        if not (math.isfinite(t0) and math.isfinite(t1) and t0 < t1):
            raise OptivibError(f"stationary interval {t0:g} to {t1:g} s: expected finite t0 < t1")
        if t1 < t[0] or t0 > t[-1]:
            raise OptivibError(f"stationary interval {t0:g} to {t1:g} s lies outside the record "
                               f"({t[0]:.6g} to {t[-1]:.6g} s)")
        sel = (t >= t0) & (t <= t1)
        sums = _Sums.of(tc[sel], xc[sel], ok[sel])
        if sums.n < MIN_SAMPLES:
            raise OptivibError(f"stationary interval {t0:g} to {t1:g} s holds {int(sums.n)} valid samples; "
                               f"at least {MIN_SAMPLES} are needed")
        _, std, drift = sums.stats()
        finite = dev[np.isfinite(dev)]
        if finite.size:
            k = int(np.argmin(dev))
            noise = max(float(finite.min()), NOISE_FLOOR_M_S2)
            where = f"the quietest {window_s:g} s window, at {t[k * w]:.6g} s"
        else:  # record shorter than one window: compare the interval with itself (only the trend test bites)
            noise = max(_rms(std), NOISE_FLOOR_M_S2)
            where = "the interval itself (record shorter than one window)"
        if _rms(std) > max_std_ratio * noise:
            raise OptivibError(f"stationary interval {t0:g} to {t1:g} s is not stationary: its RMS deviation "
                               f"{_rms(std):.3g} m/s2 is {_rms(std) / noise:.1f} times the sensor noise "
                               f"{noise:.3g} m/s2 of {where} (at most {max_std_ratio:g} expected)")
        if _rms(drift) > max_drift_ratio * noise:
            raise OptivibError(f"stationary interval {t0:g} to {t1:g} s is not stationary: the acceleration "
                               f"trends by {_rms(drift):.3g} m/s2 over it, {_rms(drift) / noise:.1f} times the "
                               f"sensor noise {noise:.3g} m/s2 (at most {max_drift_ratio:g} expected)")
        return result(sums, False, noise)

    if n_win < 1:
        raise OptivibError(f"record of {t[-1] - t[0]:.6g} s is shorter than window_s = {window_s:g} s; "
                           "cannot detect a stationary interval")
    if not np.isfinite(dev).any():
        raise OptivibError(f"no {window_s:g} s window holds enough valid samples to detect a stationary interval")
    noise = max(float(dev.min()), NOISE_FLOOR_M_S2)
    limit_std, limit_drift = max_std_ratio * noise, max_drift_ratio * noise

    def passes(s):
        _, std, drift = s.stats()
        return _rms(std) <= limit_std and _rms(drift) <= limit_drift

    stretches: list[tuple[int, int, _Sums]] = []  # (first block, number of blocks, sums)
    cur = None
    for b in range(n_win):
        if not (dev[b] <= limit_std and passes(blocks[b])):
            if cur is not None:
                stretches.append(cur)
            cur = None
            continue
        if cur is not None:
            merged = cur[2] + blocks[b]
            if passes(merged):
                cur = (cur[0], cur[1] + 1, merged)
                continue
            stretches.append(cur)
        cur = (b, 1, blocks[b])
    if cur is not None:
        stretches.append(cur)
    if not stretches:
        raise OptivibError(f"no stationary {window_s:g} s window found (each moves or trends by more than "
                           f"{max_drift_ratio:g} x the sensor noise {noise:.3g} m/s2); give the interval")
    best = max(stretches, key=lambda s: (s[1], -s[0]))
    logger.info("stationary interval detected: %.6g to %.6g s (%d windows of %g s; noise %.3g m/s2)",
                best[2].t_first + t_ref, best[2].t_last + t_ref, best[1], window_s, noise)
    return result(best[2], True, noise)


# ---------------------------------------------------------------------------
# integration
# ---------------------------------------------------------------------------

@dataclass
class _Prepared:
    t: np.ndarray
    x: np.ndarray            # (n, k), static mean removed, invalid samples filled
    scalar: bool
    fs_hz: float
    valid: np.ndarray        # measured (not filled)
    resampled: bool
    n_interpolated: int
    static: StaticInit | None
    static_mean: float | np.ndarray
    band: tuple[float, float]
    order: int


def _prepare(t_s, acc_m_s2, band_hz, order, static, valid, max_jitter, max_invalid_fraction) -> _Prepared:
    t = _check_time(t_s)
    x, scalar = _as_2d(acc_m_s2, t.size, "acc_m_s2")
    x = x.copy()
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 1 <= order <= 10:
        raise OptivibError(f"order {order!r}: expected an integer from 1 to 10")
    try:
        lo, hi = (float(v) for v in band_hz)
    except (TypeError, ValueError):
        raise OptivibError(f"band {band_hz!r}: expected (low_hz, high_hz)") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise OptivibError(f"band {lo:g} to {hi:g} Hz: expected 0 < low < high")

    ok = np.all(np.isfinite(x), axis=1)
    if valid is not None:
        v = np.asarray(valid, dtype=bool)
        if v.shape != t.shape:
            raise OptivibError(f"valid: expected shape ({t.size},), got {v.shape}")
        ok &= v
    n_bad = int(np.count_nonzero(~ok))
    if t.size - n_bad < MIN_SAMPLES:
        raise OptivibError(f"acceleration: {t.size - n_bad} valid samples; at least {MIN_SAMPLES} are needed")
    if n_bad > max_invalid_fraction * t.size:
        raise OptivibError(f"acceleration: {n_bad} of {t.size} samples ({100.0 * n_bad / t.size:.1f} %) are invalid; "
                           f"at most {100.0 * max_invalid_fraction:.0f} % can be filled by interpolation")
    if n_bad:
        for j in range(x.shape[1]):
            x[~ok, j] = np.interp(t[~ok], t[ok], x[ok, j])
        logger.warning("%d of %d invalid acceleration samples filled by linear interpolation", n_bad, t.size)

    dt = np.diff(t)
    med = float(np.median(dt))
    jitter = float(np.max(np.abs(dt - med))) / med
    resampled = False
    if jitter > max_jitter:
        big = int(np.argmax(dt))
        if dt[big] > 5.0 * med:
            raise OptivibError(f"acceleration: gap of {dt[big]:.6g} s in the time stamps at t = {t[big]:.6g} s "
                               f"(median interval {med:.6g} s); integrate the parts on either side separately")
        raise OptivibError(f"acceleration: irregular sampling (time-stamp jitter {100.0 * jitter:.1f} % of the "
                           f"median interval {med:.6g} s, at most {100.0 * max_jitter:.0f} % can be resampled)")
    if jitter > UNIFORM_JITTER:
        from scipy.interpolate import CubicSpline

        n_new = int(np.floor((t[-1] - t[0]) / med + 1e-9)) + 1
        t_new = t[0] + np.arange(n_new) * med
        x = CubicSpline(t, x, axis=0, bc_type="not-a-knot")(t_new)
        ok = np.interp(t_new, t, ok.astype(float)) >= 1.0 - 1e-9
        logger.warning("irregular time stamps (jitter %.1f %% of %.6g s): resampled onto a uniform %.6g Hz grid "
                       "by cubic-spline interpolation", 100.0 * jitter, med, 1.0 / med)
        t, fs_hz, resampled = t_new, 1.0 / med, True
    else:
        fs_hz = (t.size - 1) / (t[-1] - t[0])
    if hi >= fs_hz / 2:
        raise OptivibError(f"band {lo:g} to {hi:g} Hz: the high edge must lie below the Nyquist frequency "
                           f"{fs_hz / 2:.6g} Hz (sampling at {fs_hz:.6g} Hz)")
    duration = t[-1] - t[0]
    if lo * duration < 2.0:
        logger.warning("band low edge %.3g Hz: the record (%.3g s) holds only %.1f periods of it; "
                       "the lowest frequencies are poorly resolved", lo, duration, lo * duration)

    static_init = static if isinstance(static, StaticInit) else None
    if static is None:
        mean = x.mean(axis=0)
    else:
        raw = static.mean_m_s2 if static_init is not None else static
        mean = np.atleast_1d(np.asarray(raw, dtype=float))
        if mean.ndim != 1 or mean.size not in (1, x.shape[1]) or not np.all(np.isfinite(mean)):
            raise OptivibError(f"static mean {raw!r}: expected a finite value per axis ({x.shape[1]})")
        mean = np.broadcast_to(mean, (x.shape[1],)).copy()
    x -= mean
    return _Prepared(t=t, x=x, scalar=scalar, fs_hz=float(fs_hz), valid=ok, resampled=resampled,
                     n_interpolated=n_bad, static=static_init,
                     static_mean=float(mean[0]) if scalar else mean, band=(lo, hi), order=int(order))


def _hann_ramp(n: int) -> np.ndarray:
    """Rising half of a Hann window, ``n`` samples, from just above 0 to just below 1."""
    return 0.5 - 0.5 * np.cos(np.pi * (np.arange(n) + 0.5) / n)


def integrate_displacement(t_s, acc_m_s2, band_hz, *, order: int = 4, static=None, taper_s: float | None = None,
                           pad: str = "zero", valid=None, max_jitter: float = 0.2,
                           max_invalid_fraction: float = 0.2) -> ImuVibration:
    """Vibration displacement: static mean removed, Butterworth band-pass, double integration in the frequency domain.

    Parameters
    ----------
    t_s : (n,) array_like
        Sample times, s, strictly increasing and (nearly) uniform.
    acc_m_s2 : (n,) or (n, k) array_like
        Acceleration along one axis (or ``k`` axes, integrated independently), m/s^2.
    band_hz : (low_hz, high_hz)
        Pass band, ``0 < low < high < fs/2``.  The vibration of interest must
        lie well inside it (see ``ImuVibration.passband_gain``).
    order : int, default 4
        Butterworth order (:func:`scipy.signal.butter`, band-pass, applied
        forward and backward by :func:`scipy.signal.sosfiltfilt`: zero phase,
        magnitude squared, -6 dB at the band edges).
    static : StaticInit or float or (k,) array_like, optional
        Mean to subtract (gravity + bias), e.g. from :func:`static_interval`.
        Default: the record mean.  The band-pass removes any constant anyway;
        subtracting it first keeps the filter from ringing at the record ends.
    taper_s : float, optional
        Length of the cosine (Hann) taper at each end, s.  Default: one period
        of the band's low edge, ``1 / low_hz``.  Must be shorter than half the record.
    pad : {"zero", "reflect"}, default "zero"
        ``"zero"``: taper the record ends to zero and zero-pad.  ``"reflect"``:
        extend the record by its mirror image over ``taper_s`` at each end,
        taper the extension only, then zero-pad.  See Notes: ``"zero"`` is
        far more accurate.
    valid : (n,) array_like of bool, optional
        Samples to use; invalid and non-finite samples are filled by linear
        interpolation (at most ``max_invalid_fraction`` of them) and flagged.
    max_jitter : float, default 0.2
        Time stamps whose ``max |dt - median(dt)|`` exceeds 1 % of the median
        are resampled onto a uniform grid (cubic spline); above
        ``max_jitter`` (or with a gap) it is an error.
    max_invalid_fraction : float, default 0.2
        Largest fraction of invalid samples that is filled.

    Returns
    -------
    ImuVibration
        Band-passed acceleration, velocity and displacement with ``valid``
        False within ``taper_s`` of the ends and at filled samples.

    Raises
    ------
    OptivibError
        One line: band not ``0 < low < high < fs/2``, bad ``order``,
        ``taper_s`` or ``pad``, irregular sampling or a gap, too many
        invalid samples, a record shorter than twice the taper.

    Notes
    -----
    Steps (paper, Section 4): subtract the static mean; taper and pad (below);
    band-pass with ``sosfiltfilt``; FFT (:func:`numpy.fft.rfft`); multiply by
    ``1 / (i 2 pi f)`` (velocity, Eq. 7) and ``1 / (i 2 pi f)^2``
    (displacement, Eq. 8) for ``low <= f <= high`` and by 0 outside
    (the acceleration returned is band-limited in the same way); inverse FFT.

    *Why taper the record, and zero-pad.*  The DFT treats the record as one
    period of a periodic signal, and 1/(2 pi f)^2 amplifies whatever lands
    near the low band edge by ``(f_vib / low)^2`` relative to the vibration:
    at 17 Hz with a 0.5 Hz edge, 1156 times.  So what matters is how little
    of the vibration's acceleration leaks to low frequencies, not how
    "natural" the extension looks.  Measured on pure tones at 500 Hz
    (band 0.5-40 Hz, order 4, 10 and 60 s records; error = max |d - d_true|
    as a fraction of the amplitude):

    * no treatment (sosfiltfilt's own padding, plain FFT): the filter's
      start-up transients and the wrap-around jump ring at the low edge:
      errors of 0.25 (1.3 Hz) to 42 (17 Hz) times the amplitude, 4 s inside
      the record;
    * ``"reflect"`` (mirror extension, tapered): the mirror keeps the value
      continuous but puts a kink in the slope, which leaks in proportion to
      the velocity: 0.05 to 1.3 times the amplitude 4 s inside;
    * odd (point) reflection: worse still (a step in acceleration);
    * ``"zero"`` (cosine taper of the record ends *before* filtering, zero
      padding by ``4 / low`` so that neither the filter nor the circular
      FFT wraps around): the signal starts and ends at zero smoothly, the
      filter starts from rest, and the taper's spectrum falls as ``1/f^3``:
      outside the tapered ends the error is below 2.6 % at 1.3 Hz
      (2.6 x the low edge, much of it the Butterworth roll-off itself),
      below 0.5 % from 3.7 Hz, and within another ``1 / low`` below 0.3 %.

    The price of ``"zero"`` is that the first and last ``taper_s`` are
    attenuated by the taper: they are flagged ``"edge"`` (``valid`` False).

    Examples
    --------
    >>> t = np.arange(10000) / 500.0                       # 20 s at 500 Hz
    >>> d = 1e-3 * np.sin(2 * np.pi * 5.0 * t)             # 1 mm at 5 Hz
    >>> a = 9.81 - (2 * np.pi * 5.0) ** 2 * d              # measured vertical specific force
    >>> vib = integrate_displacement(t, a, (0.5, 40.0))
    >>> err = np.abs(vib.disp_m - d)[vib.valid].max()
    >>> bool(err < 1e-5), vib.taper_s
    (True, 2.0)
    """
    if pad not in ("zero", "reflect"):
        raise OptivibError(f"pad {pad!r}: expected 'zero' or 'reflect'")
    p = _prepare(t_s, acc_m_s2, band_hz, order, static, valid, max_jitter, max_invalid_fraction)
    lo, hi = p.band
    fs = p.fs_hz
    n = p.t.size
    if taper_s is None:
        taper_s = 1.0 / lo
    if not (isinstance(taper_s, (int, float, np.floating)) and math.isfinite(taper_s) and taper_s >= 0):
        raise OptivibError(f"taper_s {taper_s!r}: expected a length >= 0 in s")
    L = int(round(float(taper_s) * fs))
    if 2 * L + MIN_SAMPLES > n:
        raise OptivibError(f"taper_s {taper_s:g} s: the record ({n / fs:.6g} s) must be longer than twice the "
                           f"taper; shorten the taper or raise the band's low edge ({lo:g} Hz)")

    from scipy.fft import next_fast_len
    from scipy.signal import butter, sosfiltfilt

    x = p.x
    if pad == "zero":
        w = np.ones(n)
        if L:
            w[:L] = _hann_ramp(L)
            w[n - L:] = _hann_ramp(L)[::-1]
        core, pre = x * w[:, None], 0
    else:
        if L:
            ramp = _hann_ramp(L)[:, None]
            left = x[L:0:-1] * ramp
            right = x[-2:-L - 2:-1] * ramp[::-1]
            core = np.concatenate([left, x, right])
        else:
            core = x
        pre = L
    m = core.shape[0]
    front = int(math.ceil(PAD_PERIODS / 2 * fs / lo))  # zeros before: room for the backward pass's response
    size = next_fast_len(m + 2 * front, real=True)
    buf = np.zeros((size, x.shape[1]))
    buf[front:front + m] = core
    sos = butter(p.order, [lo, hi], btype="bandpass", fs=fs, output="sos")
    buf = sosfiltfilt(sos, buf, axis=0, padtype=None)

    spec = np.fft.rfft(buf, axis=0)
    f = np.fft.rfftfreq(size, d=1.0 / fs)
    inband = (f >= lo) & (f <= hi)
    iw = np.where(inband, 2j * np.pi * f, 1.0)[:, None]
    mask = inband[:, None]
    acc = np.fft.irfft(np.where(mask, spec, 0), n=size, axis=0)
    vel = np.fft.irfft(np.where(mask, spec / iw, 0), n=size, axis=0)
    disp = np.fft.irfft(np.where(mask, spec / iw ** 2, 0), n=size, axis=0)
    sl = slice(front + pre, front + pre + n)
    acc, vel, disp = acc[sl], vel[sl], disp[sl]

    reason = np.full(n, "ok", dtype=object)
    reason[~p.valid] = "interpolated"
    edge = np.zeros(n, bool)
    if L:
        edge[:L] = edge[n - L:] = True
    reason[edge] = "edge"
    valid_out = p.valid & ~edge
    return _result(p, acc, vel, disp, "frequency", pad, float(taper_s), valid_out, reason)


def _result(p: _Prepared, acc, vel, disp, method, pad, taper_s, valid, reason) -> ImuVibration:
    def shape(v):
        return v[:, 0].copy() if p.scalar else np.ascontiguousarray(v)

    return ImuVibration(t_s=p.t, acc_m_s2=shape(acc), vel_m_s=shape(vel), disp_m=shape(disp), band_hz=p.band,
                        order=p.order, static=p.static, static_mean_m_s2=p.static_mean, fs_hz=p.fs_hz,
                        method=method, pad=pad, taper_s=taper_s, valid=valid, reason=reason.astype(str),
                        resampled=p.resampled, n_interpolated=p.n_interpolated)


def integrate_time_domain(t_s, acc_m_s2, band_hz, *, order: int = 4, static=None, valid=None,
                          max_jitter: float = 0.2, max_invalid_fraction: float = 0.2) -> ImuVibration:
    """Displacement by integrating twice in the time domain (cumulative trapezoid) - for comparison only.

    Same preparation as :func:`integrate_displacement` (static mean removed,
    invalid samples filled, uniform sampling, zero-phase Butterworth band-pass
    by :func:`scipy.signal.sosfiltfilt` with odd padding of three periods of
    the low band edge), then ``v = cumulative_trapezoid(a)``,
    ``d = cumulative_trapezoid(v)``, both starting from 0.

    The integration constants are unknown: a velocity error ``v0`` at the
    start (the true velocity there, or any residual of the filter's start-up)
    becomes a displacement ramp ``v0 t``, and band-passed noise integrated
    from zero wanders.  Over minutes this drift dwarfs millimetre vibrations;
    see ``benchmarks/bench_imu_integration.py``.

    Returns
    -------
    ImuVibration
        With ``method="time"``, ``pad="odd"``, ``taper_s=0``; ``valid`` marks
        the measured (not filled) samples.
    """
    from scipy.integrate import cumulative_trapezoid
    from scipy.signal import butter, sosfiltfilt

    p = _prepare(t_s, acc_m_s2, band_hz, order, static, valid, max_jitter, max_invalid_fraction)
    lo, hi = p.band
    n = p.t.size
    sos = butter(p.order, [lo, hi], btype="bandpass", fs=p.fs_hz, output="sos")
    padlen = min(n - 1, int(math.ceil(3.0 * p.fs_hz / lo)))
    acc = sosfiltfilt(sos, p.x, axis=0, padtype="odd", padlen=padlen)
    dt = 1.0 / p.fs_hz
    vel = cumulative_trapezoid(acc, dx=dt, axis=0, initial=0.0)
    disp = cumulative_trapezoid(vel, dx=dt, axis=0, initial=0.0)
    reason = np.full(n, "ok", dtype=object)
    reason[~p.valid] = "interpolated"
    return _result(p, acc, vel, disp, "time", "odd", 0.0, p.valid.copy(), reason)


# ---------------------------------------------------------------------------
# orientation
# ---------------------------------------------------------------------------

def rotate_to_world(acc_xyz_m_s2, R_world_sensor) -> np.ndarray:
    """Rotate accelerations measured in the sensor frame into the world frame: ``a_world = R_world_sensor @ a_sensor``.

    Parameters
    ----------
    acc_xyz_m_s2 : (n, 3) array_like
        Sensor-frame x, y, z accelerations, m/s^2.
    R_world_sensor : (3, 3) or (n, 3, 3) array_like
        Rotation(s) whose columns are the sensor axes expressed in the world
        frame, one per sample or one for all.

    Returns
    -------
    (n, 3) ndarray

    Examples
    --------
    >>> R = mount_rotation((0.0, 90.0, 0.0))              # sensor x axis points down
    >>> np.round(rotate_to_world([[9.81, 0.0, 0.0]], R), 6)
    array([[ 0.  ,  0.  , -9.81]])
    """
    a = np.asarray(acc_xyz_m_s2, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise OptivibError(f"acc_xyz_m_s2: expected shape (n, 3), got {a.shape}")
    R = np.asarray(R_world_sensor, dtype=float)
    if R.shape == (3, 3):
        return a @ R.T
    if R.shape != (a.shape[0], 3, 3):
        raise OptivibError(f"R_world_sensor: expected shape (3, 3) or ({a.shape[0]}, 3, 3), got {R.shape}")
    return np.einsum("nij,nj->ni", R, a)


def mount_rotation(rpy_deg) -> np.ndarray:
    """Rotation of a sensor mounted at roll, pitch, yaw (degrees) relative to its carrier frame.

    Convention: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``, i.e. roll about the
    carrier's x axis first, then pitch about its y axis, then yaw about its z
    axis (extrinsic x-y-z, ``scipy.spatial.transform.Rotation.from_euler("xyz", rpy, degrees=True)``);
    right-handed: a positive angle turns counter-clockwise seen from the positive end of the axis.
    ``R`` maps sensor-frame vectors into the carrier frame,
    ``v_carrier = R @ v_sensor``: its columns are the sensor's x, y, z axes
    in carrier coordinates.  The carrier is the world when the sensor is
    fixed, or the TCP frame when the orientation of the TCP is known over
    time (then ``R_world_sensor = R_world_tcp @ R``).

    Examples
    --------
    >>> np.round(mount_rotation((0, 0, 90)) @ [1.0, 0.0, 0.0], 12)   # yaw 90: sensor x -> carrier y
    array([0., 1., 0.])
    """
    from scipy.spatial.transform import Rotation

    try:
        rpy = np.asarray(rpy_deg, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise OptivibError(f"mount roll, pitch, yaw {rpy_deg!r}: expected three angles in degrees") from None
    if rpy.size != 3 or not np.all(np.isfinite(rpy)):
        raise OptivibError(f"mount roll, pitch, yaw {rpy_deg!r}: expected three finite angles in degrees")
    return Rotation.from_euler("xyz", rpy, degrees=True).as_matrix()


def orientation_from_quaternions(t_query_s, t_s, q_xyzw) -> np.ndarray:
    """Rotation matrices at ``t_query_s`` interpolated (slerp) between time-stamped unit quaternions.

    Parameters
    ----------
    t_query_s : (n,) array_like
        Times at which the orientation is wanted, s (e.g. the IMU samples);
        must lie within ``t_s[0]`` to ``t_s[-1]``.
    t_s : (m,) array_like
        Times of the quaternions, s, strictly increasing, ``m >= 2``.
    q_xyzw : (m, 4) array_like
        Quaternions ``(qx, qy, qz, qw)`` (scalar last), e.g. the TCP
        orientation ``R_world_tcp`` written by the kinematics; normalised
        here (a norm off by more than 1 % is an error).  ``q`` and ``-q``
        are the same rotation.

    Returns
    -------
    (n, 3, 3) ndarray
        ``R(t)``, interpolated by :class:`scipy.spatial.transform.Slerp`
        (constant angular velocity between samples).

    Examples
    --------
    >>> h = np.sqrt(0.5)
    >>> R = orientation_from_quaternions([0.5], [0.0, 1.0], [[0, 0, 0, 1], [0, 0, h, h]])  # 0 -> 90 deg yaw
    >>> round(float(np.degrees(np.arctan2(R[0, 1, 0], R[0, 0, 0]))), 6)
    45.0
    """
    from scipy.spatial.transform import Rotation, Slerp

    tq = np.asarray(t_query_s, dtype=float).reshape(-1)
    t = np.asarray(t_s, dtype=float)
    q = np.asarray(q_xyzw, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise OptivibError(f"orientation: t_s needs at least 2 times, got shape {t.shape}")
    if q.shape != (t.size, 4):
        raise OptivibError(f"orientation: q_xyzw must have shape ({t.size}, 4), got {q.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise OptivibError("orientation: t_s must be finite and strictly increasing")
    if not np.all(np.isfinite(q)):
        i = int(np.flatnonzero(~np.all(np.isfinite(q), axis=1))[0])
        raise OptivibError(f"orientation: quaternion {i} (t = {t[i]:.6g} s) is not finite")
    norm = np.linalg.norm(q, axis=1)
    off = np.abs(norm - 1.0)
    if np.any(off > 0.01):
        i = int(np.argmax(off))
        raise OptivibError(f"orientation: quaternion {i} (t = {t[i]:.6g} s) has norm {norm[i]:.6g}; "
                           "expected a unit quaternion (qx, qy, qz, qw)")
    if not np.all(np.isfinite(tq)):
        raise OptivibError("orientation: query times must be finite")
    tol = 1e-9 * max(1.0, float(np.max(np.abs(t))))
    if tq.size and (tq.min() < t[0] - tol or tq.max() > t[-1] + tol):
        raise OptivibError(f"orientation: times {tq.min():.6g} to {tq.max():.6g} s reach outside the orientation "
                           f"record ({t[0]:.6g} to {t[-1]:.6g} s)")
    slerp = Slerp(t, Rotation.from_quat(q / norm[:, None]))
    return slerp(np.clip(tq, t[0], t[-1])).as_matrix().reshape(-1, 3, 3)
