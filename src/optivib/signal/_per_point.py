"""Spectra of every point of a ``points.csv``, their common peaks and the operating deflection shape.

``optivib track`` writes one row per frame and tracked point.  A structure
vibrating in a mode moves all its points at the same frequency, with
amplitudes and phases that make up the *operating deflection shape* (ODS)
at that frequency.  This module reads each point's series (gaps filled as
:func:`optivib.signal.load_series` does), computes its amplitude spectrum and
peaks, finds the peaks common to the points and, at a chosen frequency,
each point's complex amplitude relative to a reference point.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._errors import OptivibError
from ._peaks import Peaks, find_peaks
from ._series import _FALSE, _TRUE, Series, _uniform, unit_from_column
from ._spectrum import Spectrum, amplitude_spectrum, get_window_checked

__all__ = ["OperatingShape", "PerPointSpectra", "PointSpectrum", "operating_deflection_shape",
           "per_point_spectra"]

logger = logging.getLogger(__name__)

#: spectra whose sampling rates differ by less than this fraction share a frequency grid
_SAME_FS_RTOL = 1e-6
#: half-width (bins) of the band whose mean ASD**2 estimates the noise at the ODS frequency,
#: and the half-width excluded around the frequency itself (the tone's main lobe)
_NOISE_HALF_BAND_BINS = 24
_NOISE_EXCLUDE_BINS = 4


@dataclass(frozen=True)
class PointSpectrum:
    """One tracked point: its series, spectrum and peaks.

    Attributes
    ----------
    target : str or None
        Target name (``target`` column), None if the file has none.
    point : str
        Point label (``point`` column).
    x_px, y_px : float
        Median position of the point over its valid samples, px.
    series : Series
        Uniform, gap-free series of the column.
    spectrum : Spectrum
        Its amplitude spectrum.
    peaks : Peaks
        Its strongest peaks.
    """

    target: str | None
    point: str
    x_px: float
    y_px: float
    series: Series
    spectrum: Spectrum
    peaks: Peaks


@dataclass(frozen=True)
class PerPointSpectra:
    """Result of :func:`per_point_spectra`.

    Attributes
    ----------
    points : tuple of PointSpectrum
        In file order (by target, then point).
    common_f_hz : (n,) ndarray
        Frequencies of the peaks common to the points, strongest first, Hz.
    common_relative_amplitude : (n,) ndarray
        Their height in the mean of the spectra normalised each to its
        maximum (``method="mean"``), or the median over the points of the
        peak amplitude over the point's strongest peak (``method="vote"``);
        dimensionless, at most 1.
    common_n_points : (n,) ndarray of int
        Number of points whose own peaks include the frequency (within
        1.5 bins of the coarsest point spectrum).
    method : str
        ``"mean"``: peaks of the mean normalised spectrum (all points share
        one frequency grid); ``"vote"``: frequencies found in the peaks of at
        least half the points (grids differ).
    column, unit : str
        Column analysed and its unit.
    window : str or tuple
        Window of the spectra (and of :func:`operating_deflection_shape`).
    source : str
        Path of the CSV file.
    """

    points: tuple
    common_f_hz: np.ndarray
    common_relative_amplitude: np.ndarray
    common_n_points: np.ndarray
    method: str
    column: str
    unit: str
    window: str | tuple
    source: str

    def __post_init__(self):
        object.__setattr__(self, "points", tuple(self.points))
        for name, dtype in (("common_f_hz", float), ("common_relative_amplitude", float),
                            ("common_n_points", np.intp)):
            arr = np.array(getattr(self, name), dtype=dtype).reshape(-1)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return len(self.points)

    @property
    def fs_hz(self) -> float:
        """Lowest sampling rate of the points, Hz (their rates normally agree)."""
        return min(p.series.fs_hz for p in self.points)

    @property
    def nyquist_hz(self) -> float:
        """Half the lowest sampling rate, Hz."""
        return self.fs_hz / 2.0


@dataclass(frozen=True)
class OperatingShape:
    """Result of :func:`operating_deflection_shape`: every point's motion at one frequency.

    Point ``i`` moves as ``amplitude[i] * cos(2 pi f_hz t + phase)`` with
    ``phase = phase_deg[i] + phase of the reference``.

    Attributes
    ----------
    f_hz : float
        Frequency, Hz.
    target : tuple of (str or None)
    point : tuple of str
    x_px, y_px : (n,) ndarray
        Point positions, px.
    amplitude : (n,) ndarray
        Peak amplitude at ``f_hz``, in ``unit``.
    phase_deg : (n,) ndarray
        Phase relative to the reference point, degrees in (-180, 180].
    sigma_amplitude : (n,) ndarray
        1-sigma noise error of ``amplitude`` from the local noise floor of
        the point's spectrum, in ``unit``.
    sigma_phase_deg : (n,) ndarray
        1-sigma noise error of ``phase_deg`` (point and reference combined), degrees.
    complex_amplitude : (n,) ndarray of complex
        ``amplitude * exp(1j * phase)`` relative to the reference phase.
    reference : int
        Index of the reference point.
    unit : str
    """

    f_hz: float
    target: tuple
    point: tuple
    x_px: np.ndarray
    y_px: np.ndarray
    amplitude: np.ndarray
    phase_deg: np.ndarray
    sigma_amplitude: np.ndarray
    sigma_phase_deg: np.ndarray
    complex_amplitude: np.ndarray
    reference: int
    unit: str

    def __post_init__(self):
        object.__setattr__(self, "target", tuple(self.target))
        object.__setattr__(self, "point", tuple(self.point))
        for name in ("x_px", "y_px", "amplitude", "phase_deg", "sigma_amplitude", "sigma_phase_deg",
                     "complex_amplitude"):
            dtype = complex if name == "complex_amplitude" else float
            arr = np.array(getattr(self, name), dtype=dtype).reshape(-1)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return len(self.point)


def per_point_spectra(points_csv: str | os.PathLike, *, column: str = "dy_px", target: str | None = None,
                      window="hann", nperseg: int | None = None, n_peaks: int = 3,
                      f_min_hz: float | None = None, f_max_hz: float | None = None,
                      min_prominence: float = 5.0, n_common: int = 5, resample: str = "linear",
                      fs_hz: float | None = None) -> PerPointSpectra:
    """Spectrum and peaks of every point of a ``points.csv``, and the peaks common to them.

    Parameters
    ----------
    points_csv : path
        ``points.csv`` written by ``optivib track`` (columns ``frame, t_s,
        target, point, x_px, y_px, dx_px, dy_px, sigma_px, valid, reason``;
        only ``t_s``, ``point`` and ``column`` are required).
    column : str, default "dy_px"
        Column to analyse; its unit comes from the suffix.
    target : str, optional
        Keep the points of this target only (default: all points of all targets).
    window, nperseg
        As for :func:`optivib.signal.amplitude_spectrum`.
    n_peaks : int, default 3
        Peaks kept per point.
    f_min_hz, f_max_hz, min_prominence
        As for :func:`optivib.signal.find_peaks`, for the points and the common peaks.
    n_common : int, default 5
        Common peaks kept at most.
    resample : {"linear", "cubic"}
        As for :func:`optivib.signal.load_series`.
    fs_hz : float, optional
        Frame-rate override, Hz: times become ``frame / fs_hz`` (needs a
        ``frame`` column), for clips tracked with a wrong nominal rate.

    Returns
    -------
    PerPointSpectra

    Raises
    ------
    OptivibError
        One line: file unreadable, column ``t_s``/``point``/``column``
        missing (lists the columns), unknown target, a point with too few
        valid samples or more than 20 % invalid (names the point), no point.

    Notes
    -----
    Each point's series is prepared exactly as by ``load_series`` (invalid
    end samples dropped, interior gaps of at most 20 % linearly filled,
    irregular times resampled).  When all points share one frequency grid
    (same length and rate, the normal case) the common peaks are those of the
    mean of the amplitude spectra each normalised to its maximum, so a weak
    mode seen in every point stands out of the noise more than in any single
    one; otherwise a frequency is common when at least half the points list
    it among their peaks.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> import numpy as np
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "points.csv"
    >>> t = np.arange(500) / 50.0
    >>> e = np.random.default_rng(0).normal(0.0, 0.01, (500, 2))
    >>> rows = ["frame,t_s,target,point,x_px,y_px,dy_px,valid"]
    >>> rows += [f"{k},{t[k]:.4f},T,{i},{10 * i},0,{(1 - 2 * i) * np.cos(2 * np.pi * 4 * t[k]) + e[k, i]:.6f},1"
    ...          for k in range(500) for i in range(2)]
    >>> _ = p.write_text("\\n".join(rows) + "\\n")
    >>> pps = per_point_spectra(p)
    >>> [round(float(f), 3) for f in pps.common_f_hz], pps.method
    ([4.0], 'mean')
    >>> ods = operating_deflection_shape(pps, 4.0)
    >>> np.round(ods.amplitude, 3).tolist(), np.round(ods.phase_deg, 1).tolist()
    ([1.0, 1.0], [0.0, 180.0])
    """
    from ..io._csvfile import read_csv_columns

    path = Path(points_csv)
    tab = read_csv_columns(path)
    header = tab.header
    need = ["point", column] + (["frame"] if fs_hz is not None else ["t_s"])
    missing = [c for c in dict.fromkeys(need) if c not in header]
    if missing:
        what = " and ".join(repr(c) for c in missing)
        raise OptivibError(f"{path}: no column {what}; available: {', '.join(header)}")
    if fs_hz is not None and not (math.isfinite(fs_hz) and fs_hz > 0):
        raise OptivibError(f"fs_hz {fs_hz!r}: expected a positive frame rate in Hz")
    time_col = "frame" if fs_hz is not None else "t_s"
    has_target = "target" in header
    flags = [("valid", (_TRUE, _FALSE))] if "valid" in header else []

    rows = np.arange(len(tab))
    if target is not None:
        if not has_target:
            raise OptivibError(f"{path}: no 'target' column, so target {target!r} cannot be selected")
        by_target = tab.groups("target")
        if str(target) not in by_target:
            raise OptivibError(f"{path}: no target {target!r}; targets in the file: {', '.join(by_target)}")
        rows = by_target[str(target)]

    tg_of = np.asarray(tab.text("target") if has_target else [None] * len(tab), dtype=object)[rows]
    pt_of = np.asarray([c.strip() for c in tab.text("point")], dtype=object)[rows]
    groups = {key: rows[(tg_of == key[0]) & (pt_of == key[1])] for key in dict.fromkeys(zip(tg_of, pt_of))}
    if not groups:
        raise OptivibError(f"{path}: no rows" + (f" for target {target!r}" if target is not None else ""))

    points = []
    for (tg, pt), grows in groups.items():
        t, v, *valid = tab.checked([(time_col, None), (column, None), *flags], grows)
        ok = (valid[0] if valid else np.ones(grows.size, bool)) & np.isfinite(v) & np.isfinite(t)
        if fs_hz is not None:
            t = t / fs_hz
        where = f"{path}" + (f" target {tg!r}" if tg is not None else "") + f" point {pt!r}"
        x_px = _median_position(tab, "x_px", grows, ok)
        y_px = _median_position(tab, "y_px", grows, ok)
        tu, vu, oku, fs, n_filled, resampled = _uniform(t, v, ok, where=where, column=column, resample=resample)
        series = Series(t_s=tu, values=vu, valid=oku, fs_hz=fs, column=column, unit=unit_from_column(column),
                        target=tg, source=str(path), n_interpolated=n_filled, resampled=resampled)
        spec = amplitude_spectrum(series.values, series.fs_hz, window=window, nperseg=nperseg, unit=series.unit)
        peaks = find_peaks(spec, n_peaks=n_peaks, f_min_hz=f_min_hz, f_max_hz=f_max_hz,
                           min_prominence=min_prominence)
        points.append(PointSpectrum(target=tg, point=pt, x_px=x_px, y_px=y_px, series=series, spectrum=spec,
                                    peaks=peaks))

    f_c, a_c, method = _common_peaks(points, n_common=n_common, f_min_hz=f_min_hz, f_max_hz=f_max_hz,
                                     min_prominence=min_prominence)
    tol = 1.5 * max(p.spectrum.df_hz for p in points)
    n_c = [sum(bool(np.any(np.abs(p.peaks.f_hz - f) <= tol)) for p in points) for f in f_c]
    logger.info("%s: %d points, common peaks %s Hz (%s)", path, len(points),
                ", ".join(f"{f:.4g}" for f in f_c) or "none", method)
    return PerPointSpectra(points=points, common_f_hz=f_c, common_relative_amplitude=a_c, common_n_points=n_c,
                           method=method, column=column, unit=unit_from_column(column), window=window,
                           source=str(path))


def _median_position(tab, name: str, rows: np.ndarray, ok: np.ndarray) -> float:
    """Median of column ``name`` (an image coordinate) over the valid ``rows``; NaN without the column."""
    if name not in tab.header:
        return float("nan")
    vals = tab.floats(name)[rows]
    sel = vals[ok & np.isfinite(vals)]
    return float(np.median(sel)) if sel.size else float("nan")


def _common_peaks(points, *, n_common, f_min_hz, f_max_hz, min_prominence):
    """Common peak frequencies, relative amplitudes and the method used (see :class:`PerPointSpectra`)."""
    s0 = points[0].spectrum
    same_grid = all(p.spectrum.n_samples == s0.n_samples
                    and abs(p.spectrum.fs_hz - s0.fs_hz) <= _SAME_FS_RTOL * s0.fs_hz for p in points)
    if same_grid:
        norm = []
        for p in points:
            a = np.array(p.spectrum.amplitude_fft)
            a[:2] = 0.0  # DC and first bin: offset/drift leakage, never a peak
            top = float(np.max(a))
            norm.append(a / top if top > 0 else a)
        mean = np.mean(norm, axis=0)
        spec = Spectrum(f_hz=s0.f_hz, asd_fft=s0.asd_fft, amplitude_fft=mean, f_welch_hz=s0.f_welch_hz,
                        asd_welch=s0.asd_welch, fs_hz=s0.fs_hz, n_samples=s0.n_samples, nperseg=s0.nperseg,
                        window=s0.window, unit="", detrend=s0.detrend)
        pk = find_peaks(spec, n_peaks=n_common, f_min_hz=f_min_hz, f_max_hz=f_max_hz,
                        min_prominence=min_prominence)
        return np.array(pk.f_hz), np.minimum(np.array(pk.amplitude), 1.0), "mean"

    # grids differ: cluster the points' own peaks, keep those found in at least half the points
    tol = 1.5 * max(p.spectrum.df_hz for p in points)
    cand = sorted((float(f), float(a) / float(p.peaks.amplitude[0]))
                  for p in points if len(p.peaks) for f, a in zip(p.peaks.f_hz, p.peaks.amplitude))
    clusters: list[list] = []
    for f, r in cand:
        if clusters and f - clusters[-1][-1][0] <= tol:
            clusters[-1].append((f, r))
        else:
            clusters.append([(f, r)])
    need = math.ceil(len(points) / 2)
    out = [(float(np.median([f for f, _ in c])), float(np.median([r for _, r in c]))) for c in clusters
           if len(c) >= need]
    out.sort(key=lambda fr: -fr[1])
    out = out[:n_common]
    return np.array([f for f, _ in out]), np.array([r for _, r in out]), "vote"


def operating_deflection_shape(spectra: PerPointSpectra, f_hz: float | None = None, *,
                               reference: int | None = None) -> OperatingShape:
    """Every point's amplitude and phase at ``f_hz``: the operating deflection shape.

    Parameters
    ----------
    spectra : PerPointSpectra
        Output of :func:`per_point_spectra`.
    f_hz : float, optional
        Frequency, Hz, in ``(0, fs/2)`` (default: the strongest common peak).
    reference : int, optional
        Index of the reference point (phase 0); default the point of largest amplitude.

    Returns
    -------
    OperatingShape

    Raises
    ------
    OptivibError
        ``f_hz`` not in ``(0, fs/2)``, no common peak when ``f_hz`` is omitted,
        or ``reference`` out of range.

    Notes
    -----
    The complex amplitude is a single-bin DFT of the detrended, windowed
    record at exactly ``f_hz`` (not at the nearest bin), referred to absolute
    time, so points with different record spans still share a phase origin:
    ``Z = 2 / S1 * sum_n w[n] x[n] exp(-2j pi f t_n)``, ``S1 = sum(w)``; a tone
    ``A cos(2 pi f t + phi)`` gives ``Z = A exp(1j phi)`` up to the leakage of
    its own negative-frequency image and of other tones (negligible a few
    bins away for Hann).  The noise error uses the mean ASD**2 of the point's
    spectrum in the band of +-24 bins around ``f_hz`` (its main lobe excluded):
    the DFT noise per quadrature is ``sigma_q = asd * sqrt(fs * S2 / 2) * 2 / S1``,
    so ``sigma_amplitude = sigma_q`` and the phase error is
    ``sigma_q / amplitude`` rad, combined in quadrature with the reference's.
    """
    from scipy.signal import detrend as _detrend

    if not len(spectra):
        raise OptivibError("operating_deflection_shape: no points")
    nyq = spectra.nyquist_hz
    if f_hz is None:
        if not len(spectra.common_f_hz):
            raise OptivibError(f"{spectra.source}: no peak common to the points; give the frequency "
                               "(--at-frequency HZ) or lower --min-prominence")
        f_hz = float(spectra.common_f_hz[0])
    f_hz = float(f_hz)
    if not (math.isfinite(f_hz) and 0 < f_hz < nyq):
        raise OptivibError(f"frequency {f_hz:g} Hz: expected a frequency between 0 and {nyq:.6g} Hz (fs/2)")

    z = np.empty(len(spectra), dtype=complex)
    sig = np.empty(len(spectra))
    for i, p in enumerate(spectra.points):
        s = p.series
        n = len(s)
        w = get_window_checked(spectra.window, n)
        s1, s2 = float(np.sum(w)), float(np.sum(w * w))
        det = p.spectrum.detrend
        xd = _detrend(s.values, type=det) if det else s.values - 0.0
        z[i] = 2.0 / s1 * np.sum(w * xd * np.exp(-2j * np.pi * f_hz * s.t_s))
        k = f_hz / p.spectrum.df_hz
        kk = np.arange(p.spectrum.f_hz.shape[0])
        band = (np.abs(kk - k) <= _NOISE_HALF_BAND_BINS) & (np.abs(kk - k) > _NOISE_EXCLUDE_BINS) & (kk >= 2)
        asd2 = float(np.mean(p.spectrum.asd_fft[band] ** 2)) if np.any(band) else float("nan")
        sig[i] = math.sqrt(asd2 * s.fs_hz * s2 / 2.0) * 2.0 / s1

    amp = np.abs(z)
    if reference is None:
        reference = int(np.argmax(amp))
    if not (0 <= int(reference) < len(spectra)):
        raise OptivibError(f"reference {reference}: expected a point index in [0, {len(spectra) - 1}]")
    reference = int(reference)
    rel = z * np.exp(-1j * np.angle(z[reference]))
    phase = np.degrees(np.angle(rel))
    phase = np.where(phase <= -180.0 + 1e-9, phase + 360.0, phase)
    phase[reference] = 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        sp = sig / amp
        sp_ref = sp[reference]
        sigma_phase = np.degrees(np.sqrt(sp**2 + sp_ref**2))
    sigma_phase[reference] = 0.0
    return OperatingShape(f_hz=f_hz, target=[p.target for p in spectra.points],
                          point=[p.point for p in spectra.points],
                          x_px=[p.x_px for p in spectra.points], y_px=[p.y_px for p in spectra.points],
                          amplitude=amp, phase_deg=phase, sigma_amplitude=sig, sigma_phase_deg=sigma_phase,
                          complex_amplitude=rel, reference=reference, unit=spectra.unit)
