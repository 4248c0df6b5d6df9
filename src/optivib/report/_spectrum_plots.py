"""Spectrum figure (single-FFT and Welch ASDs with the peaks marked) and free-decay figure (damping fits)."""

from __future__ import annotations

import os

import numpy as np


__all__ = ["plot_decay", "plot_spectrum"]


def plot_spectrum(spectrum, peaks=None, path: str | os.PathLike | None = None, *, title: str | None = None,
                  dpi: int = 120):
    """Log-scale ASD of a record, single FFT and Welch, with the spectral peaks marked.

    Parameters
    ----------
    spectrum : Spectrum
        Output of :func:`optivib.signal.amplitude_spectrum`.
    peaks : Peaks, optional
        Output of :func:`optivib.signal.find_peaks`; each peak is marked on
        the single-FFT ASD at its bin and labelled with its interpolated
        frequency.
    path : path, optional
        If given, the figure is also written there, atomically; the format
        follows the suffix (``.png`` if none).
    title : str, optional
        Figure title.
    dpi : int, default 120
        Resolution of raster output.

    Returns
    -------
    matplotlib.figure.Figure
        The figure (Agg canvas, not registered with pyplot, so it needs no
        closing).  ``fig.axes[0].lines`` holds the FFT curve, the Welch curve
        and, with peaks, their markers, in that order.

    Raises
    ------
    OptivibError
        An unsupported figure suffix or a missing output folder.

    Notes
    -----
    The two curves agree for broadband noise; a tone stands higher in the
    single-FFT curve because its resolution bandwidth is narrower
    (``N / nperseg`` times), so read tone amplitudes from the peak table, not
    from this ASD plot.  The DC bin is not drawn.

    Examples
    --------
    >>> import numpy as np
    >>> from optivib.signal import amplitude_spectrum, find_peaks
    >>> t_s = np.arange(1000) / 100.0
    >>> s = amplitude_spectrum(np.sin(2 * np.pi * 7.25 * t_s), 100.0)
    >>> fig = plot_spectrum(s, find_peaks(s))
    >>> [t.get_text() for t in fig.axes[0].texts]
    ['7.250 Hz']
    """
    from ._figure import new_figure, save_figure

    fig, fmt = new_figure((8.0, 4.5), path)

    unit = spectrum.unit or "unit"
    ax = fig.add_subplot()
    f, asd = spectrum.f_hz[1:], _positive(spectrum.asd_fft[1:])
    fw, asdw = spectrum.f_welch_hz[1:], _positive(spectrum.asd_welch[1:])
    ax.semilogy(f, asd, color="#8c8c8c", linewidth=0.8,
                label=f"single FFT, {_window_name(spectrum.window)} window (df = {spectrum.df_hz:.3g} Hz)")
    ax.semilogy(fw, asdw, color="#1f4e99", linewidth=1.6,
                label=f"Welch, nperseg = {spectrum.nperseg} (df = {spectrum.fs_hz / spectrum.nperseg:.3g} Hz)")
    if peaks is not None and len(peaks):
        y = _positive(spectrum.asd_fft[peaks.bin])
        ax.plot(peaks.f_hz, y, linestyle="none", marker="v", markersize=7, color="#c44e52",
                label=f"peaks ({len(peaks)})")
        for fk, yk in zip(peaks.f_hz, y):
            ax.annotate(f"{fk:.3f} Hz", (fk, yk), xytext=(0, 8), textcoords="offset points",
                        ha="center", va="bottom", fontsize=8, color="#c44e52")
        ymax = np.nanmax(np.concatenate([asd, y]))
    else:
        ymax = np.nanmax(asd) if np.any(np.isfinite(asd)) else 1.0
    finite = asd[np.isfinite(asd)]
    if finite.size:
        ymin = max(float(np.percentile(finite, 1)) / 3.0, float(ymax) * 1e-9)
        ax.set_ylim(ymin, float(ymax) * 4.0)  # headroom for the labels
    ax.set_xlim(0.0, spectrum.fs_hz / 2.0)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel(f"ASD ({unit}/\u221aHz)")
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(True, which="major", alpha=0.3)
    ax.grid(True, which="minor", alpha=0.1)
    ax.legend(loc="upper right", fontsize=8)
    if path is not None:
        save_figure(fig, path, fmt, dpi)
    return fig


def plot_decay(t_s, x, dampings, path: str | os.PathLike | None = None, *, unit: str | None = None,
               title: str | None = None, dpi: int = 120):
    """Free decays and their damping fits: one row per :class:`optivib.signal.Damping`.

    Parameters
    ----------
    t_s, x : (n_samples,) array_like
        The series the estimates were made from (times in s, values in ``unit``).
    dampings : sequence of Damping
        Output of :func:`optivib.signal.estimate_damping`, one per mode.
    path : path, optional
        If given, the figure is also written there, atomically (format from the suffix).
    unit : str, optional
        Unit for the axis labels (default: the first estimate's ``unit``).
    title : str, optional
        Figure title.
    dpi : int, default 120
        Resolution of raster output.

    Returns
    -------
    matplotlib.figure.Figure
        Agg figure with two axes per mode.  Left (linear): the fitted signal
        (raw less its mean, or band-passed; grey), the fitted decay over the
        window (red) and the fitted envelope +- (dashed); the window is shaded.
        Right (log): the Hilbert envelope of the band-passed signal (grey), the
        fitted envelope (red) and the peaks used for the logarithmic decrement
        (dots).  Lines in each left axis: signal, fit, +envelope, -envelope;
        in each right axis: Hilbert envelope, fitted envelope, peaks.

    Raises
    ------
    OptivibError
        No estimates, an unsupported figure suffix or a missing output folder.

    Examples
    --------
    >>> import numpy as np
    >>> from optivib.signal import estimate_damping
    >>> t_s = np.arange(1200) / 20.0
    >>> x = np.exp(-0.02 * 2 * np.pi * 1.8 * t_s) * np.cos(2 * np.pi * 1.8 * t_s)
    >>> x += np.random.default_rng(0).normal(0.0, 0.002, t_s.size)
    >>> fig = plot_decay(t_s, x, [estimate_damping(t_s, x, f_hz=1.8, unit="mm")])
    >>> len(fig.axes), fig.axes[1].get_yscale()
    (2, 'log')
    """
    from .._errors import OptivibError
    from ..signal._damping import decay_signals
    from ._figure import new_figure, save_figure

    dampings = list(dampings)
    if not dampings:
        raise OptivibError("plot_decay: no damping estimates to plot")
    fig, fmt = new_figure((11.0, 3.0 * len(dampings) + 0.6), path)
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(x, dtype=float)
    unit = (dampings[0].unit if unit is None else unit) or "unit"
    axes = fig.subplots(len(dampings), 2, squeeze=False)
    for (ax, axl), d in zip(axes, dampings):
        y, env = decay_signals(t, x, d)
        span = d.t_stop_s - d.t_start_s
        view = (t >= max(t[0], d.t_start_s - 0.2 * span)) & (t <= min(t[-1], d.t_stop_s + 0.1 * span))
        win = (t >= d.t_start_s) & (t <= d.t_stop_s)
        sig = y if d.fit_signal == "bandpassed" else x - np.mean(x)
        ax.plot(t[view], sig[view], color="#8c8c8c", linewidth=0.7,
                label="band-passed signal" if d.fit_signal == "bandpassed" else "signal (less its mean)")
        ax.plot(t[win], d.model(t[win]), color="#c44e52", linewidth=1.0, label="fitted decay")
        e = d.envelope(t[win])
        ax.plot(t[win], d.offset + e, color="#c44e52", linewidth=0.9, linestyle="--", label="fitted envelope")
        ax.plot(t[win], d.offset - e, color="#c44e52", linewidth=0.9, linestyle="--")
        ax.axvspan(d.t_start_s, d.t_stop_s, color="#1f4e99", alpha=0.06, linewidth=0)
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"displacement ({unit})")
        ax.set_title(f"f_n = {d.f_hz:.4f} \u00b1 {d.sigma_f_hz:.1g} Hz, \u03b6 = {d.zeta:.4f} \u00b1 "
                     f"{d.sigma_zeta:.1g} (fit, {d.n_cycles:.0f} cycles)", fontsize=9)
        ax.legend(loc="upper right", fontsize=7)
        ax.grid(True, alpha=0.3)

        axl.semilogy(t[view], _positive(env[view]), color="#8c8c8c", linewidth=0.8,
                     label="Hilbert envelope, band-passed")
        axl.semilogy(t[win], _positive(e), color="#c44e52", linewidth=1.2, label="fitted envelope")
        axl.plot(d.peak_t_s, _positive(d.peak_amplitude), linestyle="none", marker=".", markersize=3,
                 color="#1f4e99", label=f"peaks for log decrement ({d.peak_t_s.size})")
        axl.axvspan(d.t_start_s, d.t_stop_s, color="#1f4e99", alpha=0.06, linewidth=0)
        finite = env[view][env[view] > 0]
        if finite.size:
            axl.set_ylim(max(float(np.min(finite)), float(np.max(finite)) * 1e-4) / 2, float(np.max(finite)) * 2)
        axl.set_xlabel("time (s)")
        axl.set_ylabel(f"amplitude ({unit})")
        axl.set_title(f"log decrement \u03b6 = {d.zeta_log_decrement:.4f}, half-power \u03b6 = "
                      f"{d.zeta_half_power:.4f}" + ("" if d.consistent else "  (methods disagree)"), fontsize=9)
        axl.legend(loc="upper right", fontsize=7)
        axl.grid(True, which="major", alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    if path is not None:
        save_figure(fig, path, fmt, dpi)
    return fig


def _positive(a) -> np.ndarray:
    """Values for a log axis: non-positive ones become NaN (not drawn)."""
    a = np.asarray(a, dtype=float)
    return np.where(a > 0, a, np.nan)


def _window_name(window) -> str:
    if isinstance(window, (tuple, list)):
        return f"{window[0]}({', '.join(str(v) for v in window[1:])})"
    return str(window)
