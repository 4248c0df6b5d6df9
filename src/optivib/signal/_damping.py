"""Natural frequency and damping ratio of one mode from a free (post-impulse) decay.

A lightly damped mode released from an impulse, or from a forced response,
rings down as ``A exp(-zeta 2 pi f_n t) cos(2 pi f_d t + phi)`` with
``f_d = f_n sqrt(1 - zeta**2)``.  :func:`estimate_damping` isolates the mode
with a zero-phase band-pass, finds the decay window on the band-passed
Hilbert envelope and estimates ``zeta`` three ways:

* **least-squares fit** of the damped sinusoid (primary estimate, with sigmas
  from the fit covariance);
* **logarithmic decrement** from the successive peaks of the band-passed signal;
* **half-power bandwidth** of the spectrum of the decay segment.

The three use different parts of the information (the whole waveform, its
peaks, its spectral width), so their agreement within their uncertainties is
a check of the model (one mode, viscous damping, no beating, no forcing in
the window); :attr:`Damping.consistent` reports it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from .._errors import OptivibError, positive_float

__all__ = ["Damping", "estimate_damping"]

logger = logging.getLogger(__name__)

#: Butterworth order of the band-pass (per pass; sosfiltfilt doubles the attenuation in dB)
BUTTER_ORDER = 2
#: filter transients are skipped until they have decayed to this fraction (ln(100) = 4.6 time constants)
SETTLE_FRACTION = 0.01
#: auto start: the envelope must have fallen below this fraction of its maximum (end of a plateau)
START_DROP = 0.9
#: auto start of a raw fit: this many 1/bandwidth after the envelope maximum (the release is at most
#: 0.93/B later than the maximum, for a resonant build-up; measured)
RELEASE_MARGIN = 1.5
#: auto stop: the envelope rises this factor above its running minimum (noise floor or new excitation)
STOP_RISE = 1.5
#: fewer cycles in the window are an error; fewer than WARN_CYCLES a warning
MIN_CYCLES = 1.5
WARN_CYCLES = 3.0
#: log decrement: only peaks at least this many times the band-passed noise rms are used
LOGDEC_MIN_SNR = 5.0
#: "no decay found" when the fitted amplitude at the window start is below this multiple of the noise rms
MIN_SNR = 5.0
#: "no decay found" when zeta is not this many sigmas above zero
MIN_ZETA_SIGMAS = 2.0
#: auto fit signal: a raw fit whose residual PSD has a bin this many medians high is redone band-passed
RESIDUAL_PSD_RATIO = 5.0
#: draws of the parametric bootstrap that gives the half-power sigma
N_BOOTSTRAP = 16
LOGDEC_SIGMA = "resid"
#: agreement criterion of the cross-checks, in combined sigmas, plus their systematic errors as
#: fractions of zeta (band-pass transients: up to 0.2 % measured; half-power grid and bias model: 0.5 %)
CONSISTENCY_SIGMAS = 3.0
SYSTEMATIC_LOG_DECREMENT = 0.005
SYSTEMATIC_HALF_POWER = 0.01
#: the default band is narrowed until other peaks pass with at most this fraction of the mode's amplitude
MAX_NEIGHBOUR_GAIN = 0.05
#: highest band-pass edge, as a fraction of Nyquist
MAX_EDGE_FRACTION = 0.95

_FIT_SIGNALS = ("auto", "raw", "bandpassed")


@dataclass(frozen=True)
class Damping:
    """Result of :func:`estimate_damping` for one mode.

    Attributes
    ----------
    f_hz, sigma_f_hz : float
        Undamped natural frequency ``f_n`` and its standard deviation, Hz
        (least-squares fit).  The ringing frequency is ``f_d_hz``.
    zeta, sigma_zeta : float
        Damping ratio (fraction of critical) and its standard deviation from
        the fit covariance scaled by the residual variance (see Notes of
        :func:`estimate_damping`).
    zeta_log_decrement, sigma_zeta_log_decrement : float
        Damping ratio from the logarithmic decrement of the band-passed
        peaks, and its standard deviation; NaN if fewer than 4 usable peaks.
    zeta_half_power, sigma_zeta_half_power : float
        Damping ratio from the -3 dB bandwidth of the decay segment's power
        spectrum, and its standard deviation (parametric bootstrap); NaN if the
        -3 dB points cannot be found.
    bias_zeta_half_power : float
        What the half-power method gives on the *fitted, noise-free* decay
        minus ``zeta``: its bias from truncation of the decay and from the
        window (positive: reads high).
    amplitude, sigma_amplitude : float
        Amplitude of the mode at ``t_start_s``, in ``unit`` (a band-passed fit's
        divided by the filter gain at ``f_d``).
    unit : str
        Unit of the input series.
    phase_rad : float
        Phase ``phi`` of the cosine at ``t_start_s``, rad.
    offset : float
        Constant ``c`` of the fit, in ``unit`` (about 0 for a band-passed fit).
    t_start_s, t_stop_s : float
        Fit window, s (same time base as the input ``t_s``).
    n_cycles : float
        Number of cycles in the window, ``(t_stop_s - t_start_s) * f_d_hz``.
    rms_residual : float
        RMS of the fit residual, in ``unit`` (of the fitted signal: raw or band-passed).
    f_low_hz, f_high_hz : float
        Pass band of the band-pass, Hz (``bandwidth_hz`` is their difference).
    settle_s : float
        Settling time of the band-pass (its transients fall to 1 %), s; that
        much is skipped after a record edge and after a given decay start.
    fit_signal : str
        ``"raw"`` (the input less its mean) or ``"bandpassed"``: what was fitted.
    consistent : bool
        True if the log-decrement and half-power estimates agree with the fit
        within 3 combined sigmas plus a small systematic allowance (the
        half-power one after its ``bias_zeta_half_power``) and the window
        holds at least 3 cycles.
    notes : tuple of str
        Human-readable remarks: choices made, warnings.
    peak_t_s, peak_amplitude : ndarray
        Times (s) and absolute values (``unit``, band-passed scale) of the peaks
        used for the logarithmic decrement.
    """

    f_hz: float
    sigma_f_hz: float
    zeta: float
    sigma_zeta: float
    zeta_log_decrement: float
    sigma_zeta_log_decrement: float
    zeta_half_power: float
    sigma_zeta_half_power: float
    bias_zeta_half_power: float
    amplitude: float
    sigma_amplitude: float
    unit: str
    phase_rad: float
    offset: float
    t_start_s: float
    t_stop_s: float
    n_cycles: float
    rms_residual: float
    f_low_hz: float
    f_high_hz: float
    settle_s: float
    fit_signal: str
    consistent: bool
    notes: tuple = ()
    peak_t_s: np.ndarray = ()
    peak_amplitude: np.ndarray = ()

    def __post_init__(self):
        for name in ("f_hz", "sigma_f_hz", "zeta", "sigma_zeta", "zeta_log_decrement",
                     "sigma_zeta_log_decrement", "zeta_half_power", "sigma_zeta_half_power",
                     "bias_zeta_half_power", "amplitude", "sigma_amplitude", "phase_rad", "offset",
                     "t_start_s", "t_stop_s", "n_cycles", "rms_residual", "f_low_hz", "f_high_hz", "settle_s"):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "consistent", bool(self.consistent))
        object.__setattr__(self, "notes", tuple(str(n) for n in self.notes))
        for name in ("peak_t_s", "peak_amplitude"):
            arr = np.array(getattr(self, name), dtype=float).reshape(-1)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def bandwidth_hz(self) -> float:
        """Width of the band-pass, ``f_high_hz - f_low_hz``, Hz."""
        return self.f_high_hz - self.f_low_hz

    @property
    def f_d_hz(self) -> float:
        """Damped (ringing) frequency ``f_n sqrt(1 - zeta**2)``, Hz."""
        return self.f_hz * math.sqrt(max(1.0 - self.zeta**2, 0.0))

    @property
    def decay_rate_per_s(self) -> float:
        """Envelope decay rate ``zeta 2 pi f_n``, 1/s."""
        return self.zeta * 2.0 * math.pi * self.f_hz

    def envelope(self, t_s) -> np.ndarray:
        """Fitted envelope ``amplitude exp(-zeta 2 pi f_n (t - t_start_s))`` at ``t_s``, in ``unit``."""
        tau = np.asarray(t_s, dtype=float) - self.t_start_s
        return self.amplitude * np.exp(-self.decay_rate_per_s * tau)

    def model(self, t_s) -> np.ndarray:
        """Fitted decay ``envelope(t) cos(2 pi f_d (t - t_start_s) + phase_rad) + offset`` at ``t_s``."""
        tau = np.asarray(t_s, dtype=float) - self.t_start_s
        return self.envelope(t_s) * np.cos(2.0 * math.pi * self.f_d_hz * tau + self.phase_rad) + self.offset


def estimate_damping(t_s, x, *, f_hz: float, t_start_s: float | None = None, t_stop_s: float | None = None,
                     bandwidth_hz: float | None = None, unit: str = "", fit_signal: str = "auto") -> Damping:
    """Natural frequency and damping ratio of the mode near ``f_hz`` from a free decay in ``x``.

    Parameters
    ----------
    t_s : (n_samples,) array_like
        Uniform sample times, s (e.g. :attr:`Series.t_s`).
    x : (n_samples,) array_like
        The displacement series, in ``unit`` (any unit: pixel coordinates need no calibration).
    f_hz : float
        Approximate frequency of the mode, Hz, in ``(0, fs/2)`` (e.g. a peak
        of :func:`find_peaks`); refined by the fit.
    t_start_s : float, optional
        Start of the free decay, s.  Default: the envelope maximum (see Notes).
    t_stop_s : float, optional
        End of the decay window, s.  Default: where the envelope reaches the
        noise floor (or new excitation), else the end of the record.
    bandwidth_hz : float, optional
        Width of a band-pass ``f_hz +- bandwidth_hz / 2``.  Default: from the
        spacing of the record's spectral peaks (see Notes).
    unit : str, default ""
        Unit of ``x``, carried into the result.
    fit_signal : {"auto", "raw", "bandpassed"}, default "auto"
        Signal the damped sinusoid is fitted to (see Notes).

    Returns
    -------
    Damping
        Frequency, damping ratio (three estimates), amplitude, window and notes.

    Raises
    ------
    OptivibError
        One line: bad input (shapes, fewer than 32 samples, non-finite values,
        irregular sampling), ``f_hz`` outside ``(0, fs/2)``, a band that does
        not fit in ``(0, fs/2)``, a decay start not before its stop or outside
        the record, a record too short for the band-pass, a window of fewer
        than 1.5 cycles or 16 samples ("decay too short"), or no decay found
        (the fitted amplitude is not 5 times the band-passed noise rms, or
        ``zeta`` is not 2 sigma above 0).

    Notes
    -----
    **Band-pass.**  Butterworth of order 2, applied forward and backward
    (:func:`scipy.signal.sosfiltfilt`: zero phase, gain ``G = |H|**2``).
    Default pass band: an octave either side, ``[f/2, 2 f]``, when the
    record's spectrum (:func:`find_peaks`, whole record) shows no other peak;
    else ``f +- d/2`` with ``d`` the distance to the nearest other peak (at most
    the octave), where a neighbour is attenuated to ``1/(1 + 2**4) = 6 %``,
    then narrowed (up to 6 times by 10 %) until every other peak passes with
    at most 5 % of this mode's spectral amplitude (a warning is logged above
    10 %); the upper edge at most ``0.95 fs/2``.  A filter does not change the decay
    rate of an exponentially decaying sinusoid: once its own transients have
    died out, the output is the input times the gain at the mode's complex
    frequency.  The transients (from the record edges and from the release of
    the mode) decay at the rate ``r`` of the filter's slowest pole, which is
    set by the *lower* edge: ``r = 1.6 f`` for the octave band, ``r = 1.8-2.0
    B`` for a band ``B`` of 20-40 % of ``f`` (2.9 /s and 1.0 /s at 1.8 Hz with
    ``B = 2.7`` and ``0.5`` Hz).  Relative to a mode decaying at ``sigma =
    zeta 2 pi f_n`` they fall at ``r - sigma``, so ``settle_s = ln(100) / (r -
    sigma)`` is skipped after each record edge, after the release and before
    the end (transients below 1 %; ``sigma`` from a first pass).  The mode must
    decay well slower than the filter: a warning is logged for ``r < 4
    sigma``, i.e. ``zeta > 0.065`` in the octave band.  The residual
    transients bias the band-passed estimates (fit and log decrement) by up to
    0.2 % of ``zeta`` (measured without noise at zeta 0.005-0.05).

    **Window.**  The Hilbert envelope of the band-passed signal (ends faded
    out, zero-padded) finds it.  Default start, from the envelope maximum:
    for the band-passed estimates the later of the maximum plus ``settle_s``
    and the first time after the maximum that the envelope falls below 90 %
    of it (the end of a steady-state plateau, so that a forced response at the
    mode frequency is not mistaken for the decay); for a raw fit the maximum
    plus ``min(settle_s, 1.5/B)`` instead of ``settle_s``, because the raw
    signal is clean right after the release, which lies between 0.93/B after
    (resonant build-up) and 1.2/B before (impulse) the envelope maximum
    (measured).  If the envelope is already within 90 % of its maximum at the
    first settled sample (the decay under way when the record starts), the
    90 % point alone.  With several excitations the largest wins: give
    ``t_start_s``; the raw fit then starts there, the band-passed estimates
    ``settle_s`` later.  Default stop: where the envelope first rises 1.5
    times above its running minimum (taken at that minimum) -- noise
    fluctuations of about 50 % of the decaying amplitude (the noise floor), or
    new excitation -- else the end of the record less ``settle_s``.

    **Fit** (primary estimate).  ``A exp(-zeta 2 pi f_n tau) cos(2 pi f_d tau
    + phi) + c``, ``tau = t - t_start_s``, by :func:`scipy.optimize.least_squares`
    (analytic Jacobian, the amplitude as linear ``a cos + b sin``; starting
    values: ``f_d`` from the peak of the segment's spectrum, ``zeta`` from the
    slope of the log envelope).  Which signal: the raw record less its mean
    is the right one when it holds one mode in white noise -- the fit is then
    the maximum-likelihood estimate and ``s**2 (J^T J)^-1``, with the
    residual variance ``s**2``, an honest covariance.  Other modes (or drift)
    would be absorbed by the raw fit and bias it, so ``"auto"`` fits the
    band-passed signal when the record's spectrum shows another peak, or
    when the residual of a first raw fit is not white (its periodogram,
    averaged over 16 bins, has a local maximum 5 times above its median
    outside the mode: a strongly damped second mode hardly stands out in the
    spectrum of a long record).  The band-passed noise is coloured: ``s**2``
    (noise confined to the pass band) understates the noise that matters, at
    ``f_d``, by the factor ``kappa = G(f_d)**2 (fs/2) / int_0^{fs/2} G**2 df``
    (4.5-72 for the bands above), by which the covariance is scaled; this
    assumes noise white *within the pass band* and a mode narrow compared with
    it.  Measured on 150 Monte Carlo records per case (1.8 Hz, zeta 0.005-0.05,
    noise 1 and 5 % of the amplitude, raw and band-passed fits): ``std(error)
    / sigma`` = 0.88-1.17 for zeta and 0.95-1.17 for ``f_n``.

    **Logarithmic decrement.**  Maxima and minima of the band-passed signal
    (amplitude and time of the sinusoid through 3 samples), where the fitted
    envelope stands at least 5 times above the band-passed noise rms;
    weighted regression of ``ln|peak|`` on the half-cycle number (weights:
    the fitted envelope squared, as the variance of ``ln|peak|`` is
    ``(sigma_noise/peak)**2``; weights from the peaks themselves would bias
    ``zeta`` low by half a sigma): slope ``-delta`` per cycle, ``zeta = delta /
    sqrt(4 pi**2 + delta**2)``.  Neighbouring peaks share band-passed noise,
    so the slope's variance is computed with the peaks' full covariance,
    ``sigma_bp**2 s_k s_l c(t_k - t_l) / (A_k A_l)`` (``c`` the autocorrelation
    of white noise through ``G``, ``s`` the peak signs, ``A`` the fitted
    envelope), or, if larger, from the weighted residuals inflated by
    ``sqrt((1 + rho)/(1 - rho))`` for their lag-1 correlation ``rho`` (which
    also catches model errors); measured ``std(error) / sigma`` = 0.87-1.21.

    **Half-power bandwidth.**  ``|X(f)|**2`` of the decay segment (raw less
    ``c``, or band-passed divided by ``G(f)**2`` inside the pass band;
    rectangular window): the zero-padded DTFT, evaluated on a grid of at least
    200 points across the -3 dB width by a zoom FFT
    (:func:`scipy.signal.zoom_fft`), the -3 dB points ``f1, f2`` interpolated
    linearly: ``zeta = (f2 - f1) / (2 f_n)``, exact for a complete, noise-free
    decay (the free-decay spectrum is Lorentzian, -3 dB at ``f_d +- zeta
    f_n``).  It is biased **high** when the window truncates the decay: the
    segment's spectrum is the Lorentzian times ``|1 - exp(-(sigma + i 2 pi
    df) T)|**2`` (``sigma T``: the decay over the window in nepers), broadened
    towards the rectangular window's resolution ``~ 0.9 / T``.  Measured
    bias: +190 % at ``sigma T = 1`` (amplitude down to 37 %), +57 % at 2,
    +19 % at 3, +5.5 % at 4, +1 % at 5, < 0.2 % from 6 on (amplitude 0.25 %),
    independent of zeta.  A coarse grid (an unpadded FFT with a few bins
    across the peak) would add up to a bin of error in ``f2 - f1``; the fine
    grid removes it.  ``bias_zeta_half_power`` is the bias for this record
    (the method applied to the noise-free fitted decay) and
    ``sigma_zeta_half_power`` the scatter from noise (16 draws of white noise
    of the equivalent level added to the fitted decay).  ``zeta_half_power``
    itself is not corrected.

    **Agreement.**  ``consistent`` requires ``|zeta_ld - zeta| <= 3
    hypot(sigma, sigma_ld) + 0.005 zeta``, ``|zeta_hp - bias_hp - zeta| <= 3
    hypot(sigma, sigma_hp) + 0.01 zeta`` (the terms in ``zeta`` allow for the
    methods' systematic errors, which dominate on nearly noise-free data) and
    at least 3 cycles; otherwise a warning is logged.  The estimates share
    the data, so the combined sigmas are conservative.

    Examples
    --------
    A 2 mm, 1.8 Hz mode with 2 % damping ringing down for 30 s, sampled at 20 Hz:

    >>> import numpy as np
    >>> t_s = np.arange(600) / 20.0
    >>> wn = 2 * np.pi * 1.8
    >>> x = 2.0 * np.exp(-0.02 * wn * t_s) * np.cos(wn * np.sqrt(1 - 0.02**2) * t_s)
    >>> x += np.random.default_rng(1).normal(0.0, 0.01, t_s.size)
    >>> d = estimate_damping(t_s, x, f_hz=1.8, unit="mm")
    >>> round(d.f_hz, 3), round(d.zeta, 4), d.fit_signal, d.consistent
    (1.8, 0.02, 'raw', True)
    """
    t, x, fs_hz = _check_series(t_s, x)
    f_hz = _check_frequency(f_hz, fs_hz)
    if fit_signal not in _FIT_SIGNALS:
        raise OptivibError(f"fit_signal {fit_signal!r}: expected 'auto', 'raw' or 'bandpassed'")
    for name, v in (("t_start_s", t_start_s), ("t_stop_s", t_stop_s)):
        if v is not None and not (isinstance(v, (int, float, np.number)) and t[0] <= v <= t[-1]):
            raise OptivibError(f"{name} {v!r}: expected a time inside the record "
                               f"[{t[0]:.6g}, {t[-1]:.6g}] s")
    t_start_s = None if t_start_s is None else float(t_start_s)
    t_stop_s = None if t_stop_s is None else float(t_stop_s)
    if t_start_s is not None and t_stop_s is not None and not t_start_s < t_stop_s:
        raise OptivibError(f"decay window: t_start_s ({t_start_s:g}) must be before t_stop_s ({t_stop_s:g})")

    if bandwidth_hz is not None:
        bandwidth_hz = positive_float(bandwidth_hz, "bandwidth_hz", "a positive band-pass width in Hz")
        lo, hi = f_hz - bandwidth_hz / 2, f_hz + bandwidth_hz / 2
        if not (lo > 0 and hi < fs_hz / 2):
            raise OptivibError(f"bandwidth_hz {bandwidth_hz:g}: the band {lo:.4g}-{hi:.4g} Hz around "
                               f"{f_hz:.4g} Hz must lie inside (0, {fs_hz / 2:.6g}) Hz (fs/2)")

    xd = _detrend(x)
    others, rel = _other_peaks(xd, fs_hz, f_hz, unit)
    args = (t, xd, fs_hz, f_hz, t_start_s, t_stop_s, bandwidth_hz, unit)
    if fit_signal != "auto":
        d, warnings = _estimate(*args, others, rel, fit_signal, [])
    elif others.size:
        d, warnings = _estimate(*args, others, rel, "bandpassed",
                                ["fitted the band-passed signal (other peaks in the record: "
                                 + ", ".join(f"{v:.4g}" for v in others[:5]) + " Hz)"])
    else:
        d, warnings = _estimate(*args, others, rel, "raw", ["fitted the raw signal (no other peak in the record)"])
        # a strongly damped mode may not stand out in the spectrum of the whole record, but shows in
        # the residual of the fit: then the raw fit is not a single mode plus noise
        more = _residual_peaks(t, xd, d)
        if more.size:
            others, rel = np.concatenate([others, more]), np.concatenate([rel, np.ones(more.size)])
            order = np.argsort(np.abs(others - f_hz))
            d, warnings = _estimate(*args, others[order], rel[order], "bandpassed",
                                    ["fitted the band-passed signal (other peaks in the residual of a raw "
                                     "fit: " + ", ".join(f"{v:.4g}" for v in more[:5]) + " Hz)"])
    for w in warnings:
        logger.warning("damping at %.4g Hz: %s", f_hz, w)
    logger.debug("damping at %.4g Hz: %s", f_hz, "; ".join(d.notes))
    return d


def _estimate(t, xd, fs_hz, f_hz, t_start_s, t_stop_s, bandwidth_hz, unit, others, rel, fit_signal, notes):
    """The body of :func:`estimate_damping` with the fit signal chosen (``"raw"`` or ``"bandpassed"``).

    Returns the result and the notes to log as warnings.
    """
    from scipy.signal import sosfiltfilt

    notes = list(notes)
    warnings = []
    if bandwidth_hz is None:
        lo, hi = _default_band(f_hz, fs_hz, others, rel)
        notes.append(f"band-pass {lo:.4g}-{hi:.4g} Hz (default: " + (
            "half-way to the neighbouring peaks " + ", ".join(f"{v:.4g}" for v in sorted(others[:2])) + " Hz)"
            if others.size else "no other peak)"))
    else:
        lo, hi = f_hz - bandwidth_hz / 2, f_hz + bandwidth_hz / 2
        notes.append(f"band-pass {lo:.4g}-{hi:.4g} Hz (given)")
    filt = _BandPass(fs_hz, lo, hi)
    y = sosfiltfilt(filt.sos, xd)
    if others.size:
        leak = filt.gain(others) * np.maximum(rel, 1.0)
        if np.any(leak > 2 * MAX_NEIGHBOUR_GAIN):
            notes.append("the peaks at " + ", ".join(f"{v:.4g}" for v, g in zip(others, leak)
                                                      if g > 2 * MAX_NEIGHBOUR_GAIN)
                         + " Hz leak through the band-pass with more than "
                         f"{100 * 2 * MAX_NEIGHBOUR_GAIN:.0f} % of this mode's spectral amplitude")
            warnings.append(notes[-1] + "; give a narrower bandwidth")

    # ---- decay window: twice, the second time with the settling time relative to the decaying mode
    sigma0 = 0.0
    for _ in range(2):
        settle_s = math.log(1.0 / SETTLE_FRACTION) / max(filt.rate - sigma0, 0.25 * filt.rate)
        win = _find_window(t, y, f_hz, hi - lo, settle_s, t_start_s, t_stop_s)
        te, ee = t[win.i_bp0:win.i_stop + 1], win.env[win.i_bp0:win.i_stop + 1]
        slope = np.polyfit(te - te[0], np.log(np.maximum(ee, 1e-300)), 1, w=ee)[0] if te.size >= 4 else 0.0
        sigma0 = max(-float(slope), 0.0)
    notes.extend(win.notes)
    i_bp0 = win.i_bp0
    t_stop = float(t[win.i_stop])
    t_fit0 = win.t_fit0
    t_bp0 = float(t[i_bp0])

    # ---- fit window
    t_fit0 = t_bp0 if fit_signal == "bandpassed" else t_fit0
    i0, i1 = _index(t, t_fit0), _index(t, t_stop, up=False)
    n_cycles_est = (t[i1] - t[i0]) * f_hz
    if i1 - i0 + 1 < 16 or n_cycles_est < MIN_CYCLES:
        what = (f"decay at {f_hz:.4g} Hz: the window {t[i0]:.4g}-{t[i1]:.4g} s holds"
                if t_start_s is not None and t_stop_s is not None else
                f"no decay found at {f_hz:.4g} Hz: from the decay start to the noise floor or the end of the "
                f"record ({t[i0]:.4g}-{t[i1]:.4g} s) there are")
        raise OptivibError(f"{what} {max(n_cycles_est, 0.0):.2f} cycles ({max(i1 - i0 + 1, 0)} samples); at "
                           f"least {MIN_CYCLES:g} cycles and 16 samples are needed (decay too short; check the "
                           "decay start/stop)")
    sl = slice(i0, i1 + 1)
    tw = t[sl]
    sig = (y if fit_signal == "bandpassed" else xd)[sl]

    # ---- starting values: ringing frequency from the segment's spectrum, decay rate from the envelope
    ib0 = max(i_bp0, i0)
    f_peak = _spectrum_peak(y[ib0:i1 + 1] if i1 - ib0 >= 16 else y[sl], fs_hz, lo, hi)
    zeta0 = float(np.clip(sigma0 / (2 * np.pi * f_peak), 1e-4, 0.5))

    fit = _fit_damped_sine(tw - t_fit0, sig, f_peak / math.sqrt(1 - zeta0**2), zeta0, fs_hz)
    kappa = 1.0
    if fit_signal == "bandpassed":
        kappa = filt.kappa(fit.f_d)
    cov = fit.cov * kappa
    f_n, zeta = fit.p[0], fit.p[1]
    sigma_f, sigma_zeta = math.sqrt(cov[0, 0]), math.sqrt(cov[1, 1])
    g_fd = filt.gain(fit.f_d) if fit_signal == "bandpassed" else 1.0
    a, b = fit.p[2], fit.p[3]
    amp = math.hypot(a, b)
    ja = np.array([a, b]) / max(amp, np.finfo(float).tiny)
    sigma_amp = math.sqrt(max(float(ja @ cov[2:4, 2:4] @ ja), 0.0))
    phase = math.atan2(-b, a)

    # band-passed noise rms in the window (fit residual seen through the filter)
    model_osc = fit.osc
    g_bp = g_fd if fit_signal == "bandpassed" else filt.gain(fit.f_d)
    m_bp = model_osc if fit_signal == "bandpassed" else g_bp * model_osc
    r_bp = (y[sl] - m_bp)[ib0 - i0:]
    if r_bp.shape[0] >= 16:
        sigma_bp = float(np.sqrt(np.mean(r_bp**2)))
    else:  # no settled band-passed samples in a short given window: white noise through the filter
        sigma_bp = fit.s * math.sqrt(filt.int_g2 / (fs_hz / 2) * (kappa if fit_signal == "bandpassed" else 1.0))
    if not amp * (g_bp if fit_signal == "raw" else 1.0) > MIN_SNR * sigma_bp:
        raise OptivibError(f"no decay found at {f_hz:.4g} Hz: the fitted amplitude ({amp:.3g}) does not stand "
                           f"{MIN_SNR:g} times above the band-passed noise ({sigma_bp:.3g}); is there a mode?")
    if not zeta > MIN_ZETA_SIGMAS * sigma_zeta:
        raise OptivibError(f"no decay found at {f_hz:.4g} Hz: the amplitude does not decrease significantly "
                           f"in {t[i0]:.4g}-{t[i1]:.4g} s (zeta = {zeta:.3g} +- {sigma_zeta:.2g}); "
                           "check the decay start/stop")
    f_d = fit.f_d
    sigma_mode = zeta * 2 * np.pi * f_n
    if filt.rate < 4.0 * sigma_mode:
        notes.append(f"band-pass too narrow for this damping (filter decay rate {filt.rate:.3g}/s vs the "
                     f"mode's {sigma_mode:.3g}/s): give a wider bandwidth")
        warnings.append(notes[-1])

    # ---- cross-check 1: logarithmic decrement ---------------------------------------------------
    amp_bp = amp * (g_bp if fit_signal == "raw" else 1.0)

    def envelope_bp(tt):
        return amp_bp * np.exp(-sigma_mode * (tt - t_fit0))

    zeta_ld, sigma_ld, pk_t, pk_a = _log_decrement(t, y, ib0, i1, f_d, envelope_bp, sigma_bp, filt)
    if not np.isfinite(zeta_ld):
        notes.append(f"log decrement: fewer than 4 peaks above {LOGDEC_MIN_SNR:g} x noise")

    # ---- cross-check 2: half-power bandwidth ----------------------------------------------------
    seg_data = sig - (fit.p[4] if fit_signal == "raw" else 0.0)
    div = filt if fit_signal == "bandpassed" else None
    zeta_hp = _half_power(seg_data, fs_hz, f_d, zeta, f_n, div)
    zeta_hp_model = _half_power(model_osc, fs_hz, f_d, zeta, f_n, div)
    rng = np.random.default_rng(20240611)
    sigma_w = fit.s * math.sqrt(kappa)
    boots = [_half_power(model_osc + rng.normal(0.0, sigma_w, model_osc.size), fs_hz, f_d, zeta, f_n, div)
             for _ in range(N_BOOTSTRAP)]
    boots = np.array([v for v in boots if np.isfinite(v)])
    sigma_hp = float(np.std(boots, ddof=1)) if boots.size >= 4 else math.nan
    bias_hp = zeta_hp_model - zeta
    if np.isfinite(bias_hp) and abs(bias_hp) > 0.2 * zeta:
        notes.append(f"half-power biased by {100 * bias_hp / zeta:+.0f} % (decay truncated by the window: "
                     f"amplitude falls only to {math.exp(-sigma_mode * (tw[-1] - tw[0])):.2g} of its start)")

    # ---- agreement ----------------------------------------------------------------------------
    n_cycles = float((tw[-1] - tw[0]) * f_d)
    ok_ld = bool(np.isfinite(zeta_ld) and abs(zeta_ld - zeta) <= CONSISTENCY_SIGMAS * math.hypot(sigma_zeta, sigma_ld)
                 + SYSTEMATIC_LOG_DECREMENT * zeta)
    ok_hp = bool(np.isfinite(zeta_hp) and np.isfinite(sigma_hp) and np.isfinite(bias_hp)
                 and abs(zeta_hp - bias_hp - zeta) <= CONSISTENCY_SIGMAS * math.hypot(sigma_zeta, sigma_hp)
                 + SYSTEMATIC_HALF_POWER * zeta)
    consistent = ok_ld and ok_hp and n_cycles >= WARN_CYCLES
    if n_cycles < WARN_CYCLES:
        notes.append(f"only {n_cycles:.1f} cycles in the window (fewer than {WARN_CYCLES:g}): "
                     "estimates unreliable")
        warnings.append(notes[-1])
    if not (ok_ld and ok_hp):
        parts = [f"fit {zeta:.4g} +- {sigma_zeta:.2g}"]
        parts.append(f"log decrement {zeta_ld:.4g} +- {sigma_ld:.2g}" + ("" if ok_ld else " (disagrees)")
                     if np.isfinite(zeta_ld) else "log decrement not available")
        parts.append(f"half-power {zeta_hp:.4g} +- {sigma_hp:.2g} (bias {bias_hp:+.2g})"
                     + ("" if ok_hp else " (disagrees)")
                     if np.isfinite(zeta_hp) and np.isfinite(sigma_hp) else "half-power not available")
        notes.append("cross-checks fail: " + ", ".join(parts))
        warnings.append(f"{notes[-1]}; check the window ({tw[0]:.4g}-{tw[-1]:.4g} s) and for beating or forcing")

    return Damping(f_hz=f_n, sigma_f_hz=sigma_f, zeta=zeta, sigma_zeta=sigma_zeta,
                   zeta_log_decrement=zeta_ld, sigma_zeta_log_decrement=sigma_ld,
                   zeta_half_power=zeta_hp, sigma_zeta_half_power=sigma_hp, bias_zeta_half_power=bias_hp,
                   amplitude=amp / g_fd, sigma_amplitude=sigma_amp / g_fd, unit=str(unit), phase_rad=phase,
                   offset=fit.p[4], t_start_s=t_fit0, t_stop_s=float(tw[-1]), n_cycles=n_cycles,
                   rms_residual=fit.rms, f_low_hz=lo, f_high_hz=hi, settle_s=settle_s, fit_signal=fit_signal,
                   consistent=consistent, notes=tuple(notes), peak_t_s=pk_t, peak_amplitude=pk_a), warnings


def decay_signals(t_s, x, damping: Damping) -> tuple[np.ndarray, np.ndarray]:
    """Band-passed signal and its Hilbert envelope as :func:`estimate_damping` used them (for plots).

    Returns ``(y, envelope)``, both ``(n_samples,)`` in the unit of ``x``.
    """
    from scipy.signal import sosfiltfilt

    t, x, fs_hz = _check_series(t_s, x)
    y = sosfiltfilt(_BandPass(fs_hz, damping.f_low_hz, damping.f_high_hz).sos, _detrend(x))
    i_lo, i_hi = _index(t, t[0] + damping.settle_s), _index(t, t[-1] - damping.settle_s, up=False)
    return y, _envelope(y, i_lo, max(i_hi, i_lo))


# ------------------------------------------------------------------------------------------------
def _check_series(t_s, x):
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(x, dtype=float)
    if t.ndim != 1 or x.ndim != 1 or t.shape != x.shape:
        raise OptivibError(f"t_s, x: expected two 1-D arrays of the same length, got shapes {t.shape} and {x.shape}")
    if t.shape[0] < 32:
        raise OptivibError(f"x: expected at least 32 samples for a damping estimate, got {t.shape[0]}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x))):
        raise OptivibError("t_s, x: non-finite values; interpolate or drop them first (see load_series)")
    dt = np.diff(t)
    dt_med = float(np.median(dt))
    if not dt_med > 0 or np.max(np.abs(dt - dt_med)) > 0.01 * dt_med:
        raise OptivibError("t_s: expected increasing, uniformly spaced times (within 1 %); "
                           "resample first (load_series does)")
    fs_hz = (t.shape[0] - 1) / (t[-1] - t[0])
    return t, x, float(fs_hz)


def _check_frequency(f_hz, fs_hz):
    try:
        f = float(f_hz)
    except (TypeError, ValueError):
        raise OptivibError(f"f_hz {f_hz!r}: expected a frequency in Hz") from None
    if not (math.isfinite(f) and 0.0 < f < fs_hz / 2):
        raise OptivibError(f"f_hz {f_hz!r}: expected a frequency between 0 and {fs_hz / 2:.6g} Hz (fs/2)")
    return f


def _index(t, v, up=True) -> int:
    """First index with ``t >= v`` (``up``), or last with ``t <= v``."""
    if up:
        return int(min(np.searchsorted(t, v - 1e-9 * (t[1] - t[0]), side="left"), t.shape[0] - 1))
    return int(max(np.searchsorted(t, v + 1e-9 * (t[1] - t[0]), side="right") - 1, 0))


def _other_peaks(xd, fs_hz, f_hz, unit) -> tuple[np.ndarray, np.ndarray]:
    """The record's spectral peaks other than the mode near ``f_hz``, nearest first: frequencies and
    amplitudes relative to the spectrum's largest value near ``f_hz``."""
    from ._peaks import find_peaks
    from ._spectrum import amplitude_spectrum

    spec = amplitude_spectrum(xd, fs_hz, unit=unit)
    p = find_peaks(spec, n_peaks=None)
    own = max(3.0 * spec.df_hz, 0.05 * f_hz)
    near = np.abs(spec.f_hz - f_hz) <= own
    a_own = float(np.max(spec.amplitude_fft[near])) if np.any(near) else 0.0
    sel = np.abs(p.f_hz - f_hz) > own
    order = np.argsort(np.abs(p.f_hz[sel] - f_hz))
    rel = p.amplitude[sel][order] / max(a_own, np.finfo(float).tiny)
    return p.f_hz[sel][order], rel


def _residual_peaks(t, xd, d: Damping) -> np.ndarray:
    """Frequencies where the residual of a raw fit is not white.

    Periodogram of the residual over the window (rectangular: a strongly damped second mode lives in
    the first seconds, which a tapered window would suppress), averaged over 16 neighbouring bins
    (Daniell; 32 degrees of freedom); local maxima more than RESIDUAL_PSD_RATIO times the median,
    outside the DC lobe and the mode's own neighbourhood, count.  For white noise such a bin has a
    probability below 1e-15; a second mode that hardly stands out in the spectrum of a long record
    (a 0.2 mm, 3 % damped 5.3 Hz mode in 0.02 mm noise over 27 s) reads some 40 medians.
    """
    from scipy.ndimage import uniform_filter1d

    sel = (t >= d.t_start_s) & (t <= d.t_stop_s)
    r = xd[sel] - d.model(t[sel])
    if r.shape[0] < 256:
        return np.empty(0)
    p = uniform_filter1d(np.abs(np.fft.rfft(r - np.mean(r))) ** 2, size=16, mode="mirror")
    f = np.fft.rfftfreq(r.shape[0], d=t[1] - t[0])
    df = f[1] - f[0]
    ok = (f > 16 * df) & (np.abs(f - d.f_hz) > max(16 * df, 0.05 * d.f_hz))
    if np.count_nonzero(ok) < 64:
        return np.empty(0)
    med = float(np.median(p[ok]))
    hot = ok & (p > RESIDUAL_PSD_RATIO * med)
    hot &= np.concatenate([[True], p[1:] >= p[:-1]]) & np.concatenate([p[:-1] >= p[1:], [True]])
    return f[hot]


def _detrend(x):
    """The 'raw detrended' record: the mean removed (the fit's constant takes any remaining offset)."""
    return x - np.mean(x)


def _default_band(f_hz, fs_hz, others, rel) -> tuple[float, float]:
    """Default band edges (see :func:`estimate_damping`, Notes)."""
    from scipy.signal import butter, sosfreqz

    lo, hi = 0.5 * f_hz, 2.0 * f_hz
    if others.size:
        half = 0.5 * float(np.min(np.abs(others - f_hz)))
        lo, hi = max(lo, f_hz - half), min(hi, f_hz + half)
    hi = min(hi, MAX_EDGE_FRACTION * fs_hz / 2)
    if not hi > f_hz:  # f in the top 5 % below Nyquist
        hi = 0.5 * (f_hz + fs_hz / 2)
    if others.size:
        for _ in range(6):  # at most to 53 % of the width
            sos = butter(BUTTER_ORDER, [lo, hi], btype="bandpass", fs=fs_hz, output="sos")
            g = np.abs(sosfreqz(sos, worN=others, fs=fs_hz)[1]) ** 2
            if not np.any(g * np.maximum(rel, 1.0) > MAX_NEIGHBOUR_GAIN):
                break
            lo, hi = f_hz - 0.9 * (f_hz - lo), f_hz + 0.9 * (hi - f_hz)
    return float(lo), float(hi)


class _BandPass:
    """Butterworth band-pass applied forward and backward: ``sos``, gain ``G = |H|**2``, slowest pole rate."""

    def __init__(self, fs_hz, lo, hi):
        from scipy.signal import butter, sos2zpk, sosfreqz

        self.fs_hz, self.lo, self.hi = fs_hz, lo, hi
        self.sos = butter(BUTTER_ORDER, [lo, hi], btype="bandpass", fs=fs_hz, output="sos")
        _, p, _ = sos2zpk(self.sos)
        #: decay rate of the slowest transient, 1/s
        self.rate = -math.log(float(np.max(np.abs(p)))) * fs_hz
        f = np.linspace(0.0, fs_hz / 2, 16385)
        _, h = sosfreqz(self.sos, worN=f, fs=fs_hz)
        g2 = np.abs(h) ** 4
        self.int_g2 = float(np.sum((g2[1:] + g2[:-1]) / 2) * (f[1] - f[0]))

    def gain(self, f):
        """Magnitude response of the forward-backward filter at ``f`` (Hz), ``|H(f)|**2``."""
        from scipy.signal import sosfreqz

        f_arr = np.atleast_1d(np.asarray(f, dtype=float))
        _, h = sosfreqz(self.sos, worN=f_arr, fs=self.fs_hz)
        g = np.abs(h) ** 2
        return float(g[0]) if np.ndim(f) == 0 else g

    def noise_correlation(self, lag_s):
        """Autocorrelation coefficient of band-passed white noise at ``lag_s`` (s): the normalised
        cosine transform of ``G**2``."""
        if not hasattr(self, "_corr"):
            n = 2**16
            f = np.fft.rfftfreq(n, d=1.0 / self.fs_hz)
            r = np.fft.irfft(self.gain(f) ** 2, n)[: n // 2]
            self._corr = r / r[0]
        lag = np.abs(np.asarray(lag_s, dtype=float)) * self.fs_hz
        return np.interp(lag, np.arange(self._corr.shape[0]), self._corr, right=0.0)

    def kappa(self, f_d) -> float:
        """Covariance scale for a fit to the band-passed signal (see estimate_damping, Notes)."""
        return self.gain(f_d) ** 2 * (self.fs_hz / 2) / self.int_g2


@dataclass
class _Window:
    env: np.ndarray   # band-passed Hilbert envelope
    t_fit0: float     # start for a raw fit
    i_bp0: int        # first sample for the band-passed estimates
    i_stop: int       # last sample of the window
    notes: list


def _envelope(y, i_lo, i_hi):
    """Hilbert envelope of ``y``; the unsettled ends are faded out (Hann ramps) and the FFT zero-padded,
    so that the envelope inside ``[i_lo, i_hi]`` is not corrupted by the jumps at the record edges,
    whose Hilbert transform falls off only as 1/t."""
    from scipy.fft import next_fast_len
    from scipy.signal import hilbert

    n = y.shape[0]
    w = np.ones(n)
    if i_lo > 0:
        w[:i_lo] = 0.5 - 0.5 * np.cos(np.pi * np.arange(i_lo) / i_lo)
    m = n - 1 - i_hi
    if m > 0:
        w[i_hi + 1:] = 0.5 + 0.5 * np.cos(np.pi * np.arange(1, m + 1) / m)
    return np.abs(hilbert(y * w, N=next_fast_len(2 * n)))[:n]


def _find_window(t, y, f_hz, bandwidth_hz, settle_s, t_start_s, t_stop_s) -> _Window:
    notes = []
    t_lo, t_hi = t[0] + settle_s, t[-1] - settle_s  # band-passed signal free of edge transients
    if t_hi - t_lo < MIN_CYCLES / f_hz:
        raise OptivibError(f"decay at {f_hz:.4g} Hz: the record ({t[-1] - t[0]:.4g} s) is too short for the "
                           f"band-pass around it (settling time {settle_s:.3g} s at each end); "
                           "record longer or give a wider bandwidth")
    i_lo, i_hi = _index(t, t_lo), _index(t, t_hi, up=False)
    env = _envelope(y, i_lo, i_hi)
    if t_start_s is None:
        i_max = i_lo + int(np.argmax(env[i_lo:i_hi + 1]))
        below = np.flatnonzero(env[i_max:i_hi + 1] < START_DROP * env[i_max])
        i_drop = i_max + int(below[0]) if below.size else i_hi
        # the decay was under way before the first settled sample (the maximum sits within a
        # settling time of it, without rising 1/START_DROP above it): no release to let settle
        at_edge = t[i_max] - t_lo < settle_s and env[i_lo] >= START_DROP * env[i_max]
        margin_bp = 0.0 if at_edge else settle_s
        margin_raw = 0.0 if at_edge else min(settle_s, RELEASE_MARGIN / bandwidth_hz)
        t_fit0 = float(max(t[i_drop], t[i_max] + margin_raw))
        i_bp0 = _index(t, max(t[i_drop], t[i_max] + margin_bp))
        notes.append(f"decay start {t_fit0:.4g} s (envelope maximum at {t[i_max]:.4g} s"
                     + (", decay under way at the record start)" if at_edge else ")"))
    else:
        t_fit0 = float(t_start_s)
        i_bp0 = _index(t, max(t_fit0 + settle_s, t_lo))
    if t[i_bp0] >= t_hi:
        if t_start_s is None:
            raise OptivibError(f"no decay found at {f_hz:.4g} Hz: the band-passed envelope is largest at "
                               f"{t_fit0:.4g} s, too close to the end of the record ({t[-1]:.4g} s; band-pass "
                               f"settling time {settle_s:.3g} s); give the decay start")
        raise OptivibError(f"decay at {f_hz:.4g} Hz: the decay start {t_fit0:.4g} s is too close to the end of "
                           f"the record ({t[-1]:.4g} s; band-pass settling time {settle_s:.3g} s)")
    if t_stop_s is None:
        seg = env[i_bp0:i_hi + 1]
        runmin = np.minimum.accumulate(seg)
        rise = np.flatnonzero(seg > STOP_RISE * runmin)
        if rise.size:
            i_stop = i_bp0 + int(np.argmin(seg[:rise[0] + 1]))
            notes.append(f"decay stop {t[i_stop]:.4g} s (envelope at the noise floor or rising again)")
        else:
            i_stop = i_hi
            notes.append(f"decay stop {t[i_stop]:.4g} s (end of the record less the filter settling time)")
    else:
        i_stop = _index(t, min(t_stop_s, t_hi), up=False)
        if t_stop_s > t_hi:
            notes.append(f"decay stop moved from {t_stop_s:.4g} to {t[i_stop]:.4g} s (filter settling at the end)")
    return _Window(env=env, t_fit0=t_fit0, i_bp0=i_bp0, i_stop=i_stop, notes=notes)


@dataclass
class _Fit:
    p: np.ndarray
    cov: np.ndarray  # unscaled by kappa
    osc: np.ndarray  # fitted oscillation without the offset
    s: float         # residual std (dof-corrected)
    rms: float
    f_d: float


def _fit_damped_sine(tau, y, f_n0, zeta0, fs_hz) -> _Fit:
    from scipy.optimize import least_squares

    def parts(p):
        f_n, zeta = p[0], p[1]
        wn = 2 * np.pi * f_n
        sq = math.sqrt(max(1.0 - zeta * zeta, 1e-12))
        e = np.exp(-zeta * wn * tau)
        c, s = np.cos(wn * sq * tau), np.sin(wn * sq * tau)
        return wn, sq, e, c, s

    def model(p):
        _, _, e, c, s = parts(p)
        return e * (p[2] * c + p[3] * s) + p[4]

    def resid(p):
        return model(p) - y

    def jac(p):
        wn, sq, e, c, s = parts(p)
        g = p[2] * c + p[3] * s
        dg = -p[2] * s + p[3] * c  # d g / d(phase)
        zeta = p[1]
        d_f = e * (-zeta * 2 * np.pi * tau * g + 2 * np.pi * sq * tau * dg)
        d_z = e * (-wn * tau * g - wn * tau * (zeta / sq) * dg)
        return np.column_stack([d_f, d_z, e * c, e * s, np.ones_like(tau)])

    def linear(f_n, zeta):
        _, _, e, c, s = parts([f_n, zeta])
        a = np.column_stack([e * c, e * s, np.ones_like(tau)])
        return np.linalg.lstsq(a, y, rcond=None)[0]

    p0 = np.concatenate([[f_n0, zeta0], linear(f_n0, zeta0)])
    lb = [max(f_n0 * 0.5, 1e-9), -0.5, -np.inf, -np.inf, -np.inf]
    ub = [min(f_n0 * 1.5, fs_hz / 2), 0.95, np.inf, np.inf, np.inf]
    p0[0] = np.clip(p0[0], lb[0] * 1.0001, ub[0] * 0.9999)
    res = least_squares(resid, p0, jac=jac, bounds=(lb, ub), method="trf", x_scale="jac",
                        xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=200)
    p = res.x
    r = res.fun
    dof = max(r.size - p.size, 1)
    s2 = float(r @ r) / dof
    _, sv, vt = np.linalg.svd(jac(p), full_matrices=False)
    thr = np.finfo(float).eps * max(r.size, p.size) * sv[0]
    sv_inv = np.where(sv > thr, 1.0 / sv, 0.0)
    cov = (vt.T * sv_inv**2) @ vt * s2
    osc = model(p) - p[4]
    f_d = p[0] * math.sqrt(max(1.0 - p[1] ** 2, 0.0))
    return _Fit(p=p, cov=cov, osc=osc, s=math.sqrt(s2), rms=float(np.sqrt(np.mean(r * r))), f_d=f_d)


def _spectrum_peak(seg, fs_hz, lo, hi) -> float:
    """Frequency of the largest value of the segment's DTFT within the pass band (zoom FFT, parabola)."""
    from scipy.signal import zoom_fft

    t_seg = seg.shape[0] / fs_hz
    m = int(min(max(256, math.ceil(16 * (hi - lo) * t_seg)), 65536))
    f = np.linspace(lo, hi, m)
    p = np.abs(zoom_fft(seg, [lo, hi], m=m, fs=fs_hz, endpoint=True)) ** 2
    k = int(np.argmax(p))
    if 0 < k < m - 1:
        den = p[k - 1] - 2 * p[k] + p[k + 1]
        if den < 0:
            return float(f[k] + 0.5 * (p[k - 1] - p[k + 1]) / den * (f[1] - f[0]))
    return float(f[k])


def _half_power(seg, fs_hz, f_d, zeta, f_n, band=None) -> float:
    """``(f2 - f1) / (2 f_n)`` from the -3 dB points of ``|DTFT(seg)|**2`` around ``f_d``; NaN if not found.

    ``band``: the :class:`_BandPass` the segment went through; the power is divided by its gain
    ``G**2`` and the search is confined to its pass band (``G >= 1/2``), outside which the division
    would amplify noise.
    """
    from scipy.signal import zoom_fft

    t_seg = seg.shape[0] / fs_hz
    f_min, f_max = (band.lo, band.hi) if band is not None else (1e-6, fs_hz / 2)
    half = max(abs(zeta) * f_n, 1.0 / t_seg)  # the -3 dB half-width, or the resolution
    span = 4.0 * half
    for _ in range(6):
        lo, hi = max(f_d - span, f_min), min(f_d + span, f_max)
        m = int(min(max(400, math.ceil(200 * (hi - lo) / half)), 20000))
        f = np.linspace(lo, hi, m)
        p = np.abs(zoom_fft(seg, [lo, hi], m=m, fs=fs_hz, endpoint=True)) ** 2
        if band is not None:
            p = p / band.gain(f) ** 2
        k = int(np.argmax(p))
        level = p[k] / 2
        left = np.flatnonzero(p[:k] < level)
        right = np.flatnonzero(p[k:] < level)
        if left.size and right.size:
            j = int(left[-1])
            f1 = f[j] + (level - p[j]) / (p[j + 1] - p[j]) * (f[j + 1] - f[j])
            j = k + int(right[0])
            f2 = f[j - 1] + (p[j - 1] - level) / (p[j - 1] - p[j]) * (f[j] - f[j - 1])
            return float((f2 - f1) / (2.0 * f_n))
        if lo <= f_min and hi >= f_max:
            break
        span *= 2.0
    return math.nan


def _log_decrement(t, y, i0, i1, f_d, envelope_bp, sigma_bp, filt):
    """Zeta, sigma from the regression of ln|peak| on the half-cycle number; also the peaks used.

    Peaks are kept where the fitted envelope ``envelope_bp(t)`` (not the peak itself, which would
    select noise that adds to it) is at least LOGDEC_MIN_SNR times the band-passed noise rms.
    """
    from scipy.signal import find_peaks as _fp

    seg = y[i0:i1 + 1]
    fs_hz = 1.0 / (t[1] - t[0])
    dist = max(1, int(0.6 * fs_hz / f_d))
    idx = np.sort(np.concatenate([_fp(seg, distance=dist)[0], _fp(-seg, distance=dist)[0]]))
    idx = idx[(idx > 0) & (idx < seg.shape[0] - 1)]
    # amplitude and time of the extremum of the sinusoid through 3 samples (exact for an undamped
    # sinusoid of known frequency; a parabola would be off by up to 0.5 % at 11 samples per cycle)
    a, b, c = seg[idx - 1], seg[idx], seg[idx + 1]
    dphi = 2 * np.pi * f_d / fs_hz
    q = (c - a) / (2 * math.sin(dphi))  # -A sin(theta) of y_k = A cos(theta + k dphi)
    val = np.hypot(b, q)
    off = np.clip(np.arctan2(q, np.abs(b)) * np.sign(b) / dphi, -1.0, 1.0)
    tp = t[i0 + idx] + off * (t[1] - t[0])
    keep = envelope_bp(tp) >= LOGDEC_MIN_SNR * sigma_bp
    tp, val, sgn = tp[keep], val[keep], np.sign(b[keep])
    if tp.size < 4:
        return math.nan, math.nan, tp, val
    n = np.round((tp - tp[0]) * 2 * f_d) / 2  # cycle number, half-integers
    # weights from the fitted envelope: weights from the peaks themselves favour the peaks that noise
    # raised, and flatten the slope (measured: zeta low by 0.5 sigma)
    w = envelope_bp(tp) ** 2
    ln = np.log(val)
    sw = np.sum(w)
    nm, lm = np.sum(w * n) / sw, np.sum(w * ln) / sw
    sxx = np.sum(w * (n - nm) ** 2)
    if not sxx > 0:
        return math.nan, math.nan, tp, val
    slope = np.sum(w * (n - nm) * (ln - lm)) / sxx
    r = ln - lm - slope * (n - nm)
    # slope variance u' S u / sxx**2 (u = w (n - mean)) with the covariance S of ln|peak|: the noise
    # of peak k is sign_k n(t_k) / A_k, n the band-passed noise of autocorrelation c(tau)
    v = w * (n - nm) * sgn / np.sqrt(w)
    cov = filt.noise_correlation(tp[:, None] - tp[None, :])
    var_model = sigma_bp**2 * float(v @ cov @ v) / sxx**2
    # and from the weighted residuals, inflated for their lag-1 correlation rho
    s2 = np.sum(w * r * r) / (tp.size - 2)
    wr = np.sqrt(w) * r
    rho = float(np.sum(wr[1:] * wr[:-1]) / np.sum(wr * wr)) if np.sum(wr * wr) > 0 else 0.0
    rho = min(max(rho, 0.0), 0.9)
    var_resid = s2 / sxx * (1 + rho) / (1 - rho)
    var = max(var_model, var_resid)  # the residuals also catch what the noise model misses
    delta = -slope
    zeta = delta / math.sqrt(4 * math.pi**2 + delta**2)
    dz = 4 * math.pi**2 / (4 * math.pi**2 + delta**2) ** 1.5
    return float(zeta), float(dz * math.sqrt(var)), tp, val
