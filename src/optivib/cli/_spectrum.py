"""``optivib spectrum``: amplitude spectrum, ASD and dominant peaks of one column of a
``targets.csv``, optionally damping ratios of free decays (thin wrapper over
:func:`optivib.signal.load_series`, :func:`optivib.signal.amplitude_spectrum`,
:func:`optivib.signal.find_peaks` and :func:`optivib.signal.estimate_damping`)."""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import math
from pathlib import Path

import click

from .._errors import OptivibError

logger = logging.getLogger(__name__)

#: windows offered on the command line (the library accepts any scipy.signal.get_window spec)
WINDOWS = ("hann", "hamming", "blackman", "blackmanharris", "nuttall", "flattop", "boxcar")


def _frequency(ctx, param, value):
    if value is not None and not (math.isfinite(value) and value >= 0):
        raise OptivibError(f"{param.opts[0]} {value:g}: expected a frequency >= 0 in Hz")
    return value


def _time(ctx, param, value):
    if value is not None and not math.isfinite(value):
        raise OptivibError(f"{param.opts[0]} {value:g}: expected a time in s")
    return value


def _frequencies(ctx, param, value):
    for v in value:
        if not (math.isfinite(v) and v > 0):
            raise OptivibError(f"{param.opts[0]} {v:g}: expected a frequency > 0 in Hz")
    return value


def _positive_frequency(ctx, param, value):
    if value is not None and not (math.isfinite(value) and value > 0):
        raise OptivibError(f"{param.opts[0]} {value:g}: expected a bandwidth > 0 in Hz")
    return value


#: columns of damping.csv (then amplitude_<unit> and consistent)
DAMPING_COLUMNS = ("f_hz", "sigma_f_hz", "zeta", "sigma_zeta", "zeta_log_decrement", "sigma_zeta_log_decrement",
                   "zeta_half_power", "t_start_s", "t_stop_s", "n_cycles")


def _int_at_least(lo: int):
    def check(ctx, param, value):
        if value is not None and value < lo:
            raise OptivibError(f"{param.opts[0]} {value}: expected an integer >= {lo}")
        return value
    return check


def _unit_name(quantity: str, unit: str, per_sqrt_hz: bool = False) -> str:
    """Column name with the unit: ``amplitude_mm``, ``asd_fft_mm_per_sqrt_hz`` (no unit: ``amplitude``)."""
    parts = [quantity] + ([unit] if unit else []) + (["per_sqrt_hz"] if per_sqrt_hz else [])
    return "_".join(parts)


def _g(v: float) -> str:
    return f"{float(v):.10g}"


_FEW_PERIODS = 5.0  # a peak with fewer periods in the record is known only to about the resolution 1/T


def _f_decimals(df_hz: float) -> int:
    """Decimals of a peak frequency printed for a spectrum of bin width ``df_hz``: down to a tenth of a
    bin (the interpolated peak of a clear tone is good to that; peaks.csv keeps every digit)."""
    return max(0, int(math.ceil(-math.log10(df_hz / 10.0)))) if df_hz > 0 and math.isfinite(df_hz) else 6

@click.command("spectrum", context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("targets_csv", metavar="TARGETS_CSV")
@click.option("--column", default=None, metavar="NAME",
              help="Column to analyse; its unit comes from the suffix (_mm, _px, _m) "
                   "[default: dy_mm; dy_px with --per-point].")
@click.option("--target", default=None, metavar="NAME", help="Target name (required if the file holds several).")
@click.option("--window", type=click.Choice(WINDOWS), default="hann", show_default=True,
              help="Window of the FFT and the Welch segments.")
@click.option("--nperseg", type=int, default=None, metavar="SAMPLES", callback=_int_at_least(8),
              help="Welch segment length [default: largest power of two <= N/4].")
@click.option("--peaks", "n_peaks", type=int, default=5, show_default=True, metavar="N",
              callback=_int_at_least(1), help="Number of peaks to report.")
@click.option("--fmin", type=float, default=None, metavar="HZ", callback=_frequency,
              help="Lowest peak frequency to report, Hz.")
@click.option("--fmax", type=float, default=None, metavar="HZ", callback=_frequency,
              help="Highest peak frequency to report, Hz.")
@click.option("--resample", type=click.Choice(("linear", "cubic")), default="linear", show_default=True,
              help="Interpolation onto a uniform grid when the timestamps are irregular (cubic attenuates "
                   "high frequencies less).")
@click.option("--min-prominence", type=float, default=5.0, show_default=True, metavar="RATIO",
              help="Peak prominence required, as a multiple of the local noise floor.")
@click.option("--damping", is_flag=True,
              help="Estimate natural frequency and damping ratio of the free decay of each reported peak; "
                   "writes damping.csv and decay.png.")
@click.option("--damping-f", "damping_f", type=float, multiple=True, metavar="HZ", callback=_frequencies,
              help="Estimate damping of the mode near HZ (repeatable; implies --damping, replaces the peaks).")
@click.option("--decay-start", type=float, default=None, metavar="S", callback=_time,
              help="Start of the free decay, s (t_s time base) [default: the band-passed envelope maximum].")
@click.option("--decay-stop", type=float, default=None, metavar="S", callback=_time,
              help="End of the decay window, s [default: where the envelope reaches the noise floor].")
@click.option("--damping-bandwidth", type=float, default=None, metavar="HZ", callback=_positive_frequency,
              help="Width of the band-pass around each mode, Hz [default: from the peak spacing].")
@click.option("--per-point", "per_point", is_flag=True,
              help="TARGETS_CSV is a points.csv: spectrum of every point, the peaks common to the points and "
                   "the operating deflection shape; writes per_point_peaks.csv, common_peaks.csv, ods.csv, "
                   "ods.png, spectrum.json.")
@click.option("--at-frequency", "at_frequency", type=float, default=None, metavar="HZ", callback=_frequency,
              help="With --per-point: frequency of the deflection shape, Hz [default: the strongest common peak].")
@click.option("--video", default=None, metavar="VIDEO",
              help="With --per-point: video (or image sequence) whose first frame is the background of ods.png.")
@click.option("--fps", "fps_hz", type=float, default=None, metavar="HZ", callback=_positive_frequency,
              help="With --per-point: true frame rate, Hz; times become frame / HZ (for high-speed clips "
                   "tracked at a nominal container rate).")
@click.option("-o", "--output", "output", required=True, metavar="OUTDIR",
              help="Output folder (created if needed).")
def spectrum(targets_csv, column, target, window, nperseg, n_peaks, fmin, fmax,
             resample, min_prominence, damping, damping_f, decay_start, decay_stop, damping_bandwidth,
             per_point, at_frequency, video, fps_hz, output):
    """Amplitude spectrum, ASD and dominant peaks of one column of TARGETS_CSV.

    Writes to OUTDIR: spectrum.csv (single FFT: f_hz, amplitude_<unit>,
    asd_fft_<unit>_per_sqrt_hz), spectrum_welch.csv (f_hz,
    asd_welch_<unit>_per_sqrt_hz), peaks.csv (rank, f_hz, amplitude_<unit>),
    spectrum.png and spectrum.json (settings and versions).  Prints the peak
    table to stdout.  Peak frequencies are interpolated between bins and
    amplitudes corrected for the window's scalloping loss.

    With --damping (or --damping-f HZ) also fits the free decay of each mode
    (damped sinusoid; cross-checked by logarithmic decrement and half-power
    bandwidth) and writes damping.csv (f_hz, sigma_f_hz, zeta, sigma_zeta,
    zeta_log_decrement, sigma_zeta_log_decrement, zeta_half_power, t_start_s,
    t_stop_s, n_cycles, amplitude_<unit>, consistent) and decay.png; the
    results also go to spectrum.json and stdout.

    With --per-point, TARGETS_CSV is a points.csv: writes
    per_point_peaks.csv (target, point, x_px, y_px, rank, f_hz,
    amplitude_<unit>), common_peaks.csv (rank, f_hz, relative_amplitude,
    n_points), ods.csv (target, point, x_px, y_px, amplitude_<unit>,
    phase_deg, sigma_amplitude_<unit>, sigma_phase_deg, at the frequency),
    ods.png (arrows on the first frame of --video, or a blank canvas) and
    spectrum.json.

    \b
    Examples:
      optivib spectrum run/targets.csv --column dy_mm --fmax 30 -o run/spectrum
      optivib spectrum run/targets.csv --column dy_px --damping --decay-start 42.5 -o run/spectrum
      optivib spectrum run/points.csv --per-point --video clip.mp4 -o run/ods
    """
    from ..io import atomic_path, atomic_write, ensure_output_dir
    from ..report._spectrum_plots import plot_decay, plot_spectrum
    from ..signal import amplitude_spectrum, find_peaks, load_series

    if not (math.isfinite(min_prominence) and min_prominence > 0):
        raise OptivibError(f"--min-prominence {min_prominence:g}: expected a positive ratio")
    if fmin is not None and fmax is not None and fmin >= fmax:
        raise OptivibError(f"--fmin {fmin:g} --fmax {fmax:g}: expected fmin < fmax")
    if per_point:
        for opt, v in (("--damping", damping), ("--damping-f", damping_f), ("--decay-start", decay_start),
                       ("--decay-stop", decay_stop), ("--damping-bandwidth", damping_bandwidth)):
            if v:
                raise OptivibError(f"{opt}: not available with --per-point")
        _per_point(targets_csv, column or "dy_px", target, window, nperseg, n_peaks, fmin, fmax, resample,
                   min_prominence, at_frequency, video, fps_hz, output)
        return
    for opt, v in (("--at-frequency", at_frequency), ("--video", video), ("--fps", fps_hz)):
        if v is not None:
            raise OptivibError(f"{opt}: only used with --per-point")
    column = column or "dy_mm"
    damping = damping or bool(damping_f)
    if not damping:
        for opt, v in (("--decay-start", decay_start), ("--decay-stop", decay_stop),
                       ("--damping-bandwidth", damping_bandwidth)):
            if v is not None:
                raise OptivibError(f"{opt}: only used with --damping or --damping-f")
    if decay_start is not None and decay_stop is not None and decay_start >= decay_stop:
        raise OptivibError(f"--decay-start {decay_start:g} --decay-stop {decay_stop:g}: expected start < stop")

    # all computation first: a bad input leaves no output folder behind
    series = load_series(targets_csv, column=column, target=target, resample=resample)
    spec = amplitude_spectrum(series.values, series.fs_hz, window=window, nperseg=nperseg, unit=series.unit)
    peaks = find_peaks(spec, n_peaks=n_peaks, f_min_hz=fmin, f_max_hz=fmax, min_prominence=min_prominence)
    label = f"{Path(targets_csv).name}: {column}" + (f" (target {series.target})" if series.target else "")
    fig = plot_spectrum(spec, peaks, title=f"{label}, fs = {spec.fs_hz:.6g} Hz, {spec.n_samples} samples")
    dampings = []
    if damping:
        dampings = _estimate_dampings(series, peaks, damping_f, decay_start, decay_stop, damping_bandwidth)
        fig_decay = plot_decay(series.t_s, series.values, dampings, unit=series.unit,
                               title=f"{label}: free decay")

    unit = series.unit
    amp_col = _unit_name("amplitude", unit)
    out = ensure_output_dir(output)
    # every file goes to a temporary name and is renamed only when all are complete
    with contextlib.ExitStack() as stack:
        f = stack.enter_context(atomic_write(out / "spectrum.csv"))
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["f_hz", amp_col, _unit_name("asd_fft", unit, True)])
        w.writerows([_g(a), _g(b), _g(c)] for a, b, c in zip(spec.f_hz, spec.amplitude_fft, spec.asd_fft))

        f = stack.enter_context(atomic_write(out / "spectrum_welch.csv"))
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["f_hz", _unit_name("asd_welch", unit, True)])
        w.writerows([_g(a), _g(b)] for a, b in zip(spec.f_welch_hz, spec.asd_welch))

        f = stack.enter_context(atomic_write(out / "peaks.csv"))
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["rank", "f_hz", amp_col])
        w.writerows([str(i + 1), _g(fk), _g(ak)] for i, (fk, ak) in enumerate(zip(peaks.f_hz, peaks.amplitude)))

        if damping:
            f = stack.enter_context(atomic_write(out / "damping.csv"))
            w = csv.writer(f, lineterminator="\n")
            w.writerow([*DAMPING_COLUMNS, amp_col, "consistent"])
            w.writerows([*(_g(getattr(d, c)) for c in DAMPING_COLUMNS), _g(d.amplitude), str(int(d.consistent))]
                        for d in dampings)

        f = stack.enter_context(atomic_write(out / "spectrum.json"))
        record = _run_record(targets_csv, series, spec, peaks, n_peaks, fmin, fmax, min_prominence, resample)
        if damping:
            record["damping"] = {
                "f_hz_requested": list(damping_f) or None,
                "decay_start_s": decay_start,
                "decay_stop_s": decay_stop,
                "bandwidth_hz": damping_bandwidth,
                "modes": [_damping_record(d) for d in dampings],
            }
        json.dump(record, f, indent=2, allow_nan=False)
        f.write("\n")

        png = stack.enter_context(atomic_path(out / "spectrum.png"))
        fig.savefig(png, format="png", dpi=120)
        if damping:
            png = stack.enter_context(atomic_path(out / "decay.png"))
            fig_decay.savefig(png, format="png", dpi=120)

    if not len(peaks):
        logger.warning("%s: no peak stands %.3g times above the noise floor%s", label, min_prominence,
                       " in the requested band" if fmin is not None or fmax is not None else "")
    click.echo(f"{'rank':>4}  {'f_hz':>12}  {amp_col:>14}")
    nd = _f_decimals(spec.fs_hz / spec.n_samples)
    for i, (fk, ak) in enumerate(zip(peaks.f_hz, peaks.amplitude)):
        click.echo(f"{i + 1:>4}  {fk:>12.{nd}f}  {ak:>14.6g}")
    record_s = spec.n_samples / spec.fs_hz
    for i, fk in enumerate(peaks.f_hz):
        if fk * record_s < _FEW_PERIODS:
            logger.warning("peak %d at %.3g Hz: the %.4g s record holds only %.1f periods; read it as %.2g +/- "
                           "%.2g Hz (the resolution 1/T), not to the digits printed", i + 1, fk, record_s,
                           fk * record_s, fk, 1.0 / record_s)
    if damping:
        click.echo("")
        click.echo(f"{'f_hz':>10}  {'sigma_f_hz':>10}  {'zeta':>9}  {'sigma_zeta':>10}  {'zeta_logdec':>11}  "
                   f"{'zeta_halfpow':>12}  {'t_start_s':>9}  {'t_stop_s':>9}  {'n_cycles':>8}  consistent")
        for d in dampings:
            click.echo(f"{d.f_hz:>10.5f}  {d.sigma_f_hz:>10.2g}  {d.zeta:>9.5f}  {d.sigma_zeta:>10.2g}  "
                       f"{d.zeta_log_decrement:>11.5f}  {d.zeta_half_power:>12.5f}  {d.t_start_s:>9.3f}  "
                       f"{d.t_stop_s:>9.3f}  {d.n_cycles:>8.1f}  {'yes' if d.consistent else 'NO'}")
    logger.info("wrote spectrum.csv, spectrum_welch.csv, peaks.csv, spectrum.json, spectrum.png%s to %s",
                ", damping.csv, decay.png" if damping else "", out)


def _per_point(points_csv, column, target, window, nperseg, n_peaks, fmin, fmax, resample, min_prominence,
               at_frequency, video, fps_hz, output) -> None:
    """``--per-point``: per-point peaks, common peaks and the operating deflection shape (ods.csv, ods.png)."""
    from ..io import atomic_path, atomic_write, ensure_output_dir
    from ..io._tables import package_versions
    from ..report._ods_plots import plot_ods
    from ..signal import operating_deflection_shape, per_point_spectra

    # all computation first: a bad input leaves no output folder behind
    pps = per_point_spectra(points_csv, column=column, target=target, window=window, nperseg=nperseg,
                            n_peaks=n_peaks, f_min_hz=fmin, f_max_hz=fmax, min_prominence=min_prominence,
                            resample=resample, fs_hz=fps_hz)
    if at_frequency is not None and not 0 < at_frequency < pps.nyquist_hz:
        raise OptivibError(f"--at-frequency {at_frequency:g}: expected a frequency between 0 and "
                           f"{pps.nyquist_hz:.6g} Hz (fs/2)")
    ods = operating_deflection_shape(pps, at_frequency)
    background = None
    if video is not None:
        from ..io import open_video

        with open_video(video, fps_hz=fps_hz) as src:
            background = src.first().image
    base = column.split("_")[0]
    direction = (1.0, 0.0) if base in ("dx", "x") else (0.0, 1.0)
    label = f"{Path(points_csv).name}: {column}" + (f" (target {target})" if target else "")
    ref = pps.points[ods.reference]
    fig = plot_ods(ods, background, direction=direction,
                   title=f"{label}: deflection shape at {ods.f_hz:.5g} Hz, {len(pps)} points, reference point "
                         f"{ref.point}")

    unit = pps.unit
    amp_col = _unit_name("amplitude", unit)
    out = ensure_output_dir(output)
    with contextlib.ExitStack() as stack:
        f = stack.enter_context(atomic_write(out / "per_point_peaks.csv"))
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["target", "point", "x_px", "y_px", "rank", "f_hz", amp_col])
        for p in pps.points:
            for i, (fk, ak) in enumerate(zip(p.peaks.f_hz, p.peaks.amplitude)):
                w.writerow([p.target or "", p.point, _g(p.x_px), _g(p.y_px), str(i + 1), _g(fk), _g(ak)])

        f = stack.enter_context(atomic_write(out / "common_peaks.csv"))
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["rank", "f_hz", "relative_amplitude", "n_points"])
        w.writerows([str(i + 1), _g(fk), _g(ak), str(int(nk))] for i, (fk, ak, nk) in
                    enumerate(zip(pps.common_f_hz, pps.common_relative_amplitude, pps.common_n_points)))

        f = stack.enter_context(atomic_write(out / "ods.csv"))
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["target", "point", "x_px", "y_px", amp_col, "phase_deg", _unit_name("sigma_amplitude", unit),
                    "sigma_phase_deg"])
        for i in range(len(ods)):
            w.writerow([ods.target[i] or "", ods.point[i], _g(ods.x_px[i]), _g(ods.y_px[i]), _g(ods.amplitude[i]),
                        _g(ods.phase_deg[i]), _g(ods.sigma_amplitude[i]), _g(ods.sigma_phase_deg[i])])

        f = stack.enter_context(atomic_write(out / "spectrum.json"))
        record = {
            "command": "spectrum --per-point",
            "input": str(points_csv),
            "column": column,
            "target": target,
            "unit": unit,
            "fs_hz": pps.fs_hz,
            "fps_override_hz": fps_hz,
            "n_points": len(pps),
            "window": pps.window,
            "n_peaks": n_peaks,
            "f_min_hz": fmin,
            "f_max_hz": fmax,
            "min_prominence": min_prominence,
            "resample": resample,
            "common_peak_method": pps.method,
            "common_peaks_hz": [float(v) for v in pps.common_f_hz],
            "ods_f_hz": ods.f_hz,
            "ods_f_hz_requested": at_frequency,
            "reference": {"target": ref.target, "point": ref.point},
            "video": None if video is None else str(video),
            "versions": package_versions(("optivib", "numpy", "scipy", "matplotlib")),
        }
        json.dump(record, f, indent=2, allow_nan=False)
        f.write("\n")

        png = stack.enter_context(atomic_path(out / "ods.png"))
        fig.savefig(png, format="png", dpi=120)

    click.echo(f"common peaks ({pps.method}):")
    click.echo(f"{'rank':>4}  {'f_hz':>12}  {'relative':>9}  {'n_points':>8}")
    for i, (fk, ak, nk) in enumerate(zip(pps.common_f_hz, pps.common_relative_amplitude, pps.common_n_points)):
        click.echo(f"{i + 1:>4}  {fk:>12.6f}  {ak:>9.3f}  {nk:>8d}")
    click.echo("")
    click.echo(f"deflection shape at {ods.f_hz:.6g} Hz (reference point {ref.point}):")
    click.echo(f"{'target':>10}  {'point':>6}  {'x_px':>9}  {'y_px':>9}  {amp_col:>14}  {'phase_deg':>9}  "
               f"{'sigma_deg':>9}")
    for i in range(len(ods)):
        click.echo(f"{(ods.target[i] or ''):>10}  {ods.point[i]:>6}  {ods.x_px[i]:>9.2f}  {ods.y_px[i]:>9.2f}  "
                   f"{ods.amplitude[i]:>14.6g}  {ods.phase_deg[i]:>9.2f}  {ods.sigma_phase_deg[i]:>9.2g}")
    logger.info("wrote per_point_peaks.csv, common_peaks.csv, ods.csv, ods.png, spectrum.json to %s", out)


def _estimate_dampings(series, peaks, damping_f, decay_start, decay_stop, bandwidth_hz) -> list:
    """One :class:`Damping` per requested frequency (all must succeed) or per peak (failures skipped)."""
    from ..signal import estimate_damping

    t = series.t_s
    nyquist = series.fs_hz / 2
    for opt, v in (("--decay-start", decay_start), ("--decay-stop", decay_stop)):
        if v is not None and not t[0] <= v <= t[-1]:
            raise OptivibError(f"{opt} {v:g}: expected a time inside the record, {t[0]:.6g} to {t[-1]:.6g} s")
    for f_hz in damping_f:
        if not f_hz < nyquist:
            raise OptivibError(f"--damping-f {f_hz:g}: expected a frequency between 0 and {nyquist:.6g} Hz (fs/2)")
    kwargs = dict(t_start_s=decay_start, t_stop_s=decay_stop, bandwidth_hz=bandwidth_hz, unit=series.unit)
    if damping_f:
        return [estimate_damping(t, series.values, f_hz=f_hz, **kwargs) for f_hz in damping_f]
    if not len(peaks):
        raise OptivibError("--damping: no spectral peak to estimate damping for; give the frequency with "
                           "--damping-f HZ (or lower --min-prominence)")
    out, errors = [], []
    for f_hz in peaks.f_hz:
        try:
            out.append(estimate_damping(t, series.values, f_hz=float(f_hz), **kwargs))
        except OptivibError as exc:  # e.g. a forced tone without a free decay
            errors.append((f_hz, exc))
    if not out:
        raise errors[0][1]
    for f_hz, exc in errors:
        logger.warning("peak at %.4g Hz skipped: %s", f_hz, exc)
    return out


def _damping_record(d) -> dict:
    """A :class:`Damping` as JSON-safe values (NaN -> null, no arrays)."""
    def num(v):
        return float(v) if math.isfinite(v) else None

    return {
        "f_hz": num(d.f_hz), "sigma_f_hz": num(d.sigma_f_hz), "f_d_hz": num(d.f_d_hz),
        "zeta": num(d.zeta), "sigma_zeta": num(d.sigma_zeta),
        "zeta_log_decrement": num(d.zeta_log_decrement), "sigma_zeta_log_decrement": num(d.sigma_zeta_log_decrement),
        "zeta_half_power": num(d.zeta_half_power), "sigma_zeta_half_power": num(d.sigma_zeta_half_power),
        "bias_zeta_half_power": num(d.bias_zeta_half_power),
        "amplitude": num(d.amplitude), "sigma_amplitude": num(d.sigma_amplitude), "unit": d.unit,
        "t_start_s": num(d.t_start_s), "t_stop_s": num(d.t_stop_s), "n_cycles": num(d.n_cycles),
        "rms_residual": num(d.rms_residual), "f_low_hz": num(d.f_low_hz), "f_high_hz": num(d.f_high_hz),
        "settle_s": num(d.settle_s), "fit_signal": d.fit_signal, "consistent": d.consistent,
        "n_log_decrement_peaks": int(d.peak_t_s.size), "notes": list(d.notes),
    }


def _run_record(targets_csv, series, spec, peaks, n_peaks, fmin, fmax, min_prominence, resample) -> dict:
    """Settings actually used and library versions, written as spectrum.json."""
    from ..io._tables import package_versions


    return {
        "command": "spectrum",
        "input": str(targets_csv),
        "column": series.column,
        "target": series.target,
        "unit": series.unit,
        "fs_hz": spec.fs_hz,
        "n_samples": spec.n_samples,
        "df_hz": spec.df_hz,
        "record_s": spec.n_samples / spec.fs_hz,
        "resolution_hz": spec.fs_hz / spec.n_samples,
        "periods_in_record": [float(f * spec.n_samples / spec.fs_hz) for f in peaks.f_hz],
        "n_interpolated": series.n_interpolated,
        "resampled": series.resampled,
        "resample": resample,
        "window": spec.window,
        "detrend": spec.detrend,
        "nperseg": spec.nperseg,
        "n_peaks": n_peaks,
        "f_min_hz": fmin,
        "f_max_hz": fmax,
        "min_prominence": min_prominence,
        "peak_method": peaks.method,
        "versions": package_versions(("optivib", "numpy", "scipy", "matplotlib")),
    }
