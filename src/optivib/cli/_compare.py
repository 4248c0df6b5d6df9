"""``optivib compare``: a vision measurement against a reference (encoders, IMU, total station):
time alignment from the motion, residual statistics, peak frequencies side by side and the two
figures of a vision-versus-contact comparison (thin wrapper over :func:`optivib.align.estimate_offset`
and :func:`optivib.align.compare_series`)."""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import logging
import math
from pathlib import Path

import click

from .._errors import OptivibError

logger = logging.getLogger(__name__)

_TRUE = {"1", "true", "yes"}
_FALSE = {"0", "false", "no"}


def _finite_time(ctx, param, value):
    if value is not None and not math.isfinite(value):
        raise OptivibError(f"{param.opts[0]} {value:g}: expected a time in s")
    return value


def _positive_time(ctx, param, value):
    if value is not None and not (math.isfinite(value) and value > 0):
        raise OptivibError(f"{param.opts[0]} {value:g}: expected a positive time in s")
    return value


def _frequency(ctx, param, value):
    if value is not None and not (math.isfinite(value) and value > 0):
        raise OptivibError(f"{param.opts[0]} {value:g}: expected a frequency > 0 in Hz")
    return value


def _band(ctx, param, value):
    if value is None:
        return None
    lo, hi = value
    for v in value:
        if not (math.isfinite(v) and v >= 0):
            raise OptivibError(f"{param.opts[0]} {lo:g} {hi:g}: expected two frequencies >= 0 in Hz "
                               "(0 = no edge)")
    if lo > 0 and hi > 0 and lo >= hi:
        raise OptivibError(f"{param.opts[0]} {lo:g} {hi:g}: expected LO < HI")
    if lo == 0 and hi == 0:
        return None
    return (lo or None, hi or None)


def _g(v) -> str:
    return "nan" if v is None or not math.isfinite(v) else f"{float(v):.10g}"


def _name(quantity: str, unit: str) -> str:
    return f"{quantity}_{unit}" if unit else quantity


def _sigma_column(header, column: str) -> str | None:
    """The uncertainty column that belongs to ``column`` in a ``targets.csv``, if any."""
    candidates = [f"sigma_{column}"]
    if column in ("dx_mm", "dy_mm"):
        candidates.append("sigma_mm")
    if column in ("x_px", "y_px", "dx_px", "dy_px"):
        candidates += [f"sigma_{column[-4]}_px", "sigma_px"]
    return next((c for c in candidates if c in header), None)


def read_stream(path, column: str, *, target: str | None = None, sigma_column: str | None = "auto",
                option: str = "--column", what: str = "vision"):
    """Valid, finite rows of ``column`` of a CSV with ``t_s``: ``(t_s, values, sigma or None, info)``.

    Rows with ``valid`` 0 (if the column exists) or a non-finite time or
    value are dropped.  ``target`` picks one target of a file with a
    ``target`` column (required when it holds several).  ``sigma_column``:
    ``"auto"`` finds ``sigma_<column>`` (or ``sigma_mm`` for ``dx_mm`` /
    ``dy_mm``, ``sigma_x_px`` / ``sigma_px`` for pixel columns), None or
    ``"none"`` reads none, another name must exist.
    """
    import numpy as np

    from ..io._csvfile import read_csv_columns

    path = Path(path)
    tab = read_csv_columns(path, what=what)
    header = tab.header
    missing = [c for c in ("t_s", column) if c not in header]
    if missing:
        opt = f" ({option})" if column in missing else ""
        raise OptivibError(f"{path}: no column {' and '.join(repr(c) for c in missing)}{opt}; "
                           f"available: {', '.join(header)}")
    chosen = None
    rows = np.arange(len(tab))
    if "target" in header:
        groups = tab.groups("target")
        names = list(groups)
        if target is None:
            if len(names) > 1:
                raise OptivibError(f"{path}: holds {len(names)} targets ({', '.join(names)}); choose one with --target")
            chosen = names[0] if names else None
        else:
            if target not in names:
                raise OptivibError(f"{path}: no target {target!r} (--target); targets in the file: {', '.join(names)}")
            chosen = target
            rows = groups[chosen]
    elif target is not None:
        raise OptivibError(f"{path}: no 'target' column, so --target {target!r} cannot be selected")
    if sigma_column == "auto":
        sig_col = _sigma_column(header, column)
    elif sigma_column in (None, "none"):
        sig_col = None
    else:
        if sigma_column not in header:
            raise OptivibError(f"{path}: no column {sigma_column!r} (--sigma-column); available: {', '.join(header)}")
        sig_col = sigma_column
    n = rows.size
    flags = [("valid", (_TRUE, _FALSE))] if "valid" in header else []
    cells = tab.checked(flags + [("t_s", None), (column, None)] + ([(sig_col, None)] if sig_col else []), rows)
    ok = cells.pop(0) if flags else np.ones(n, dtype=bool)
    t, v = cells[0], cells[1]
    s = cells[2] if sig_col else np.full(n, np.nan)
    ok &= np.isfinite(t) & np.isfinite(v)
    where = f"{path}" + (f" target {chosen!r}" if chosen is not None else "")
    if np.count_nonzero(ok) < 8:
        raise OptivibError(f"{where}: only {int(np.count_nonzero(ok))} valid samples in {column!r}; "
                           "at least 8 are needed")
    if n - np.count_nonzero(ok):
        logger.info("%s: %d of %d rows invalid or missing, not compared", where, n - int(np.count_nonzero(ok)), n)
    t, v, s = t[ok], v[ok], s[ok]
    order = np.argsort(t, kind="stable")
    t, v, s = t[order], v[order], s[order]
    dup = np.flatnonzero(np.diff(t) <= 0)
    if dup.size:
        raise OptivibError(f"{where}: {dup.size} duplicate timestamps in 't_s' (first at t_s = {t[dup[0]]:.9g})")
    info = {"path": str(path), "column": column, "target": chosen, "sigma_column": sig_col,
            "n_rows": n, "n_valid": int(t.size)}
    return t, v, (s if sig_col else None), info


@click.command("compare", context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("vision_csv", metavar="VISION.csv")
@click.argument("reference_csv", metavar="REFERENCE.csv")
@click.option("--column", default=None, metavar="NAME",
              help="Column compared in both files (unit from the suffix, e.g. Z_mm).")
@click.option("--vision-column", default=None, metavar="NAME", help="Column of VISION.csv [default: --column].")
@click.option("--reference-column", default=None, metavar="NAME",
              help="Column of REFERENCE.csv [default: --column].")
@click.option("--target", default=None, metavar="NAME",
              help="Target of VISION.csv (required if it holds several).")
@click.option("--sigma-column", default="auto", show_default=True, metavar="NAME",
              help="Uncertainty column of the vision values: 'auto' (sigma_<column>, or sigma_mm for dx_mm/dy_mm), "
                   "a name, or 'none'.")
@click.option("--vision-sign", type=click.Choice(["+1", "-1"]), default="+1", show_default=True,
              help="-1 flips the vision values (image dy points down, a vertical Z up).")
@click.option("--align/--no-align", default=True, show_default=True,
              help="Estimate the clock offset of the reference from the motion.")
@click.option("--offset", "offset_s", type=float, default=None, metavar="S", callback=_finite_time,
              help="Known offset of the reference clock, s (t_ref + S = vision time); with --align the search "
                   "is centred on it.")
@click.option("--max-offset", "max_offset_s", type=float, default=1.0, show_default=True, metavar="S",
              callback=_positive_time, help="Largest offset searched around --offset, s.")
@click.option("--drift", is_flag=True, help="Also estimate a linear clock drift (needs --align).")
@click.option("--band", "band_hz", type=(float, float), default=None, metavar="LO HI", callback=_band,
              help="Band-pass both series for the alignment only, Hz (0 = no edge), e.g. to drop an IMU's drift.")
@click.option("--remove", type=click.Choice(("mean", "first", "none")), default="mean", show_default=True,
              help="Constant removed from each series before differencing.")
@click.option("--fmax", "fmax_hz", type=float, default=None, metavar="HZ", callback=_frequency,
              help="Highest peak frequency reported [default: the vision Nyquist frequency].")
@click.option("-o", "--output", "output", required=True, metavar="OUTDIR", help="Output folder (created if needed).")
def compare(vision_csv, reference_csv, column, vision_column, reference_column, target, sigma_column, vision_sign,
            align, offset_s, max_offset_s, drift, band_hz, remove, fmax_hz, output):
    """Compare a vision measurement with a reference measurement of the same motion.

    VISION.csv is typically the targets.csv of 'optivib track' (t_s, target,
    valid, dx_mm / dy_mm / dZ_mm ..., sigma columns); REFERENCE.csv any CSV
    with t_s and the reference column (e.g. t_s, X_mm, Y_mm, Z_mm from the
    machine's encoders or an IMU).  Only valid vision rows are used.  The two
    may be sampled at different rates (60 Hz camera, 1000 Hz encoders, 500 Hz
    IMU).  The reference clock is aligned to the vision clock from the motion
    (cross-correlation, then least squares: t_vision = t_ref + offset [+ drift
    (t_ref - t_ref_s)]), the reference is interpolated at the vision times and
    residual = vision - reference.

    Writes to OUTDIR: stats.json (statistics, offset with its sigma, peak
    frequencies side by side, settings, versions), aligned.csv (t_s on the
    vision clock, vision_<unit>, reference_<unit>, residual_<unit>[,
    sigma_vision_<unit>]), overlay.png and difference.png.  Prints a summary.

    \b
    Examples:
      optivib compare run/targets.csv encoders.csv --vision-column dZ_mm --reference-column Z_mm -o run/cmp
      optivib compare run/targets.csv imu.csv --column Z_vib_mm --target tcp --drift --band 0.5 20 -o run/imu
    """
    from ..align import TimeOffset, compare_series, estimate_offset
    from ..io import atomic_path, atomic_write, ensure_output_dir
    from ..report._compare_plots import plot_difference, plot_overlay
    from ..signal import unit_from_column

    v_col = vision_column or column
    r_col = reference_column or column
    if v_col is None or r_col is None:
        raise OptivibError("--column: required unless both --vision-column and --reference-column are given")
    if drift and not align:
        raise OptivibError("--drift: needs --align (the drift is estimated from the motion)")
    if band_hz is not None and not align:
        raise OptivibError("--band: only used with --align")
    v_unit, r_unit = unit_from_column(v_col), unit_from_column(r_col)
    if v_unit and r_unit and v_unit != r_unit:
        raise OptivibError(f"--vision-column {v_col} and --reference-column {r_col}: units differ "
                           f"({v_unit} and {r_unit}); expected the same unit")
    unit = v_unit or r_unit

    # all computation first: a bad input leaves no output behind
    tv, xv, sv, vinfo = read_stream(vision_csv, v_col, target=target, sigma_column=sigma_column,
                                    option="--vision-column" if vision_column else "--column", what="vision")
    if vision_sign == "-1":
        xv = -xv
    if isinstance(vinfo, dict):
        vinfo["sign"] = int(vision_sign)
    tr, xr, _, rinfo = read_stream(reference_csv, r_col, sigma_column=None,
                                   option="--reference-column" if reference_column else "--column", what="reference")
    prior = 0.0 if offset_s is None else float(offset_s)
    if align:
        try:
            est = estimate_offset(tv, xv, tr + prior, xr, max_offset_s=max_offset_s, drift=drift, band_hz=band_hz)
        except OptivibError as exc:  # name the command-line options and files, not the library's arguments
            raise OptivibError(_cli_names(str(exc), vinfo, rinfo)) from None
        offset = dataclasses.replace(est, offset_s=prior + est.offset_s, t_ref_s=est.t_ref_s - prior)
        source = "estimated"
    elif offset_s is not None:
        offset = TimeOffset(offset_s=prior, sigma_offset_s=math.nan, method="given")
        source = "given"
    else:
        offset, source = None, "none"
    comp = compare_series(tv, xv, tr, xr, sigma_vis=sv, offset=offset, remove=remove, f_max_hz=fmax_hz, unit=unit)

    label_v = f"vision {v_col}" + (f" ({vinfo['target']})" if vinfo["target"] else "")
    label_r = f"reference {r_col}"
    title = f"{Path(vision_csv).name}: {v_col} vs {Path(reference_csv).name}: {r_col}"
    fig_overlay = plot_overlay(comp, labels=(label_v, label_r), ylabel=f"{v_col} / {r_col} ({unit or 'unit'})",
                               title=title)
    fig_diff = plot_difference(comp, title=title)
    record = _record(vinfo, rinfo, comp, offset, source, prior, align, max_offset_s, drift, band_hz, remove,
                     fmax_hz, unit)

    out = ensure_output_dir(output)
    with contextlib.ExitStack() as stack:
        f = stack.enter_context(atomic_write(out / "aligned.csv"))
        w = csv.writer(f, lineterminator="\n")
        cols = ["t_s", _name("vision", unit), _name("reference", unit), _name("residual", unit)]
        has_sigma = comp.sigma_vision is not None
        if has_sigma:
            cols.append(_name("sigma_vision", unit))
        w.writerow(cols)
        arrays = [comp.t_s, comp.vision, comp.reference, comp.residual] + ([comp.sigma_vision] if has_sigma else [])
        for row in zip(*arrays):
            w.writerow([_g(v) for v in row])

        f = stack.enter_context(atomic_write(out / "stats.json"))
        json.dump(record, f, indent=2, allow_nan=False)
        f.write("\n")

        png = stack.enter_context(atomic_path(out / "overlay.png"))
        fig_overlay.savefig(png, format="png", dpi=120)
        png = stack.enter_context(atomic_path(out / "difference.png"))
        fig_diff.savefig(png, format="png", dpi=120)

    _print_summary(comp, offset, source, unit)
    logger.info("wrote stats.json, aligned.csv, overlay.png, difference.png to %s", out)


def _cli_names(message: str, vinfo: dict, rinfo: dict) -> str:
    """An :func:`estimate_offset` message with the CLI's names for its arguments."""
    vision = f"{vinfo['path']} {vinfo['column']}"
    reference = f"{rinfo['path']} {rinfo['column']}"
    for lib, cli in (("max_offset_s", "--max-offset"), ("band_hz", "--band"), ("x_a", vision), ("x_b", reference),
                     ("stream a", "the vision"), ("stream b", "the reference"), ("drift=False", "no --drift")):
        message = message.replace(lib, cli)
    return message


def _num(v):
    return None if v is None or not math.isfinite(float(v)) else float(v)


def _record(vinfo, rinfo, comp, offset, source, prior, align, max_offset_s, drift, band_hz, remove, fmax_hz,
            unit) -> dict:
    """stats.json: statistics, offset, peaks side by side, settings, versions."""
    from ..io._tables import package_versions


    stats = {"n": comp.n}
    for key in ("mean", "sigma_mean", "rms", "std", "max_abs"):
        stats[_name(key, unit)] = _num(getattr(comp, key))
    stats["correlation"] = _num(comp.correlation)
    stats["fraction_within_2sigma"] = _num(comp.fraction_within_2sigma)
    off = {"source": source, "prior_offset_s": prior}
    if offset is not None:
        off.update(offset.to_dict())
    peaks = []
    for i, (fv, av, fr, ar) in enumerate(zip(comp.peak_f_vision_hz, comp.peak_amplitude_vision,
                                            comp.peak_f_reference_hz, comp.peak_amplitude_reference)):
        peaks.append({"rank": i + 1, "f_vision_hz": _num(fv), _name("amplitude_vision", unit): _num(av),
                      "f_reference_hz": _num(fr), _name("amplitude_reference", unit): _num(ar)})
    return {
        "command": "compare",
        "vision": vinfo,
        "reference": rinfo,
        "unit": unit,
        "statistics": stats,
        "offset": off,
        "peaks": peaks,
        "settings": {
            "align": align, "max_offset_s": max_offset_s if align else None, "drift": drift,
            "band_hz": list(band_hz) if band_hz else None, "remove": remove, "f_max_hz": fmax_hz,
            "removed_vision": _num(comp.removed_vision), "removed_reference": _num(comp.removed_reference),
            "fs_vision_hz": _num(comp.fs_vision_hz), "fs_reference_hz": _num(comp.fs_reference_hz),
            "residual": "vision - reference, reference linearly interpolated at the vision times",
            "clock": "t_vision = t_ref + offset_s + drift * (t_ref - t_ref_s)",
        },
        "versions": package_versions(("optivib", "numpy", "scipy", "matplotlib")),
    }


def _print_summary(comp, offset, source, unit) -> None:
    if offset is None:
        click.echo(f"{'offset_s':<24}none")
    else:
        s = f"{offset.offset_s:.6f}"
        if math.isfinite(offset.sigma_offset_s):
            s += f" +- {offset.sigma_offset_s:.2g}"
        how = f"estimated, r = {offset.correlation:.4f}" if source == "estimated" else source
        click.echo(f"{'offset_s':<24}{s}  ({how})")
        if math.isfinite(offset.sigma_drift):
            click.echo(f"{'drift_ppm':<24}{offset.drift * 1e6:.3f} +- {offset.sigma_drift * 1e6:.2g}  "
                       f"(t_ref_s = {offset.t_ref_s:.6g})")
    click.echo(f"{'n':<24}{comp.n}")
    for key in ("mean", "rms", "std", "max_abs"):
        extra = f" +- {comp.sigma_mean:.2g}" if key == "mean" else ""
        click.echo(f"{_name(key, unit):<24}{getattr(comp, key):.6g}{extra}")
    click.echo(f"{'correlation':<24}{comp.correlation:.6f}")
    if comp.fraction_within_2sigma is not None:
        click.echo(f"{'within_2sigma':<24}{100 * comp.fraction_within_2sigma:.1f} %")
    if comp.peak_f_vision_hz.size:
        click.echo("")
        amp_v, amp_r = _name("amp_vision", unit), _name("amp_reference", unit)
        click.echo(f"{'rank':>4}  {'f_vision_hz':>12}  {amp_v:>16}  {'f_reference_hz':>14}  {amp_r:>18}")
        for i, row in enumerate(zip(comp.peak_f_vision_hz, comp.peak_amplitude_vision, comp.peak_f_reference_hz,
                                    comp.peak_amplitude_reference)):
            fv, av, fr, ar = (f"{x:.6g}" if math.isfinite(x) else "-" for x in row)
            click.echo(f"{i + 1:>4}  {fv:>12}  {av:>16}  {fr:>14}  {ar:>18}")
