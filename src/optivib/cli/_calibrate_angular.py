"""``optivib calibrate-angular``: angular resolution of a telescope camera from known telescope
rotations (thin wrapper over :func:`optivib.calib.calibrate_angular`)."""

from __future__ import annotations

import contextlib
import math
from pathlib import Path

import click

from .._errors import OptivibError
from .options import check_output_file, make_output_file_folder


def _confidence(ctx, param, value):
    if value is not None and not (math.isfinite(value) and 0.0 < value < 1.0):
        raise OptivibError(f"--confidence {value:g}: expected a probability between 0 and 1, e.g. 0.99")
    return value


def _header_units(path: Path) -> dict[str, str]:
    """Units carried by the angle column names (``hz_deg`` -> {"hz": "deg"}); empty if unreadable."""
    from ..calib._angular import ANGLE_UNITS
    from ..io._csvfile import csv_records

    try:
        _, header = next(csv_records(path), (0, []))
    except OptivibError:
        return {}  # the library reports it properly
    out = {}
    for h in header:
        key = h.strip().lower()
        for base in ("hz", "v"):
            for unit in ANGLE_UNITS:
                if key == f"{base}_{unit}":
                    out[base] = (h.strip(), unit)
    return out


@click.command("calibrate-angular", context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("table", metavar="TABLE.csv")
@click.option("--angle-unit", type=click.Choice(("gon", "deg", "arcsec")), default=None,
              help="Unit of the hz and v columns [default: gon; columns named hz_deg, v_gon, ... carry "
                   "their own unit].")
@click.option("--confidence", type=float, default=0.99, show_default=True, metavar="P", callback=_confidence,
              help="Confidence level of the test whether the horizontal and vertical resolutions differ.")
@click.option("--no-zenith-correction", "no_zenith", is_flag=True,
              help="Fit x_px against Hz itself instead of Hz*sin(V) (V = zenith angle).")
@click.option("-o", "--output", "output", required=True, metavar="ANGULAR.yaml",
              help="Result file to write (YAML).")
@click.option("--plot", "plot", default=None, metavar="PATH",
              help="Figure of the fits (like Fig. 4 of Ehrhart & Lienhart), e.g. angular.png.")
def calibrate_angular(table, angle_unit, confidence, no_zenith, output, plot):
    """Angular resolution ("/px) of a telescope camera from known telescope rotations.

    TABLE.csv has a header row and one row per video frame: position (id of
    the telescope position), hz and v (reference telescope angles; or hz_gon,
    v_deg, ... with the unit in the name), x_px and y_px (image coordinates of
    the fixed target, e.g. from optivib track's targets.csv), optionally
    valid (0 = skip the row) and series (hz or v; inferred from the angles
    when absent).  Per position the frames are averaged; per series the image
    coordinate is fitted against the angle by weighted orthogonal (York)
    regression; a two-sided t test decides whether the horizontal and
    vertical resolutions differ.

    Writes the YAML (-o) and, with --plot, the figure; prints a summary.
    The YAML's arcsec_per_px (the combined value, present when the pixels
    test square) is what optivib track --angular-resolution takes.

    \b
    Example:
      optivib calibrate-angular rotations.csv -o angular.yaml --plot angular.png
      optivib track run.mp4 --board 3x3 --distance 6.339 \\
          --angular-resolution <arcsec_per_px from angular.yaml> -o run
    """
    import yaml

    from ..calib import calibrate_angular as calibrate
    from ..io import atomic_path, atomic_write
    from ..io._tables import to_jsonable, versions
    from ..report._angular_plots import angular_figure

    out = check_output_file(output, "-o")
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise OptivibError(f"-o {out}: expected a .yaml or .yml file name")
    plot_path = None
    if plot is not None:
        plot_path = check_output_file(plot, "--plot")
        if plot_path.resolve() == out.resolve():
            raise OptivibError(f"--plot {plot_path}: same path as -o")
        from ..report._figure import figure_format

        figure_format(plot_path)
    if angle_unit is not None:
        for base, (col, unit) in _header_units(Path(table)).items():
            if unit != angle_unit:
                raise OptivibError(f"{table}: column '{col}' is in {unit} but --angle-unit {angle_unit} was given: "
                                   "drop --angle-unit or rename the column")

    # all computation and drawing first: a bad input leaves no file behind
    cal = calibrate(table, angle_unit=angle_unit or "gon", confidence=confidence, correct_zenith=not no_zenith)
    fig = fmt = None
    if plot_path is not None:
        fig, fmt = angular_figure(cal, plot_path)

    record = cal.to_dict()
    record["settings"] = {
        "command": "calibrate-angular",
        "input": str(table),
        "angle_units": dict(cal.angle_units),
        "confidence": confidence,
        "zenith_correction": not no_zenith,
        "series_source": cal.series_source,
        "n_rows": cal.n_rows,
        "n_rows_invalid": cal.n_invalid,
        "method": "per-position means; weighted orthogonal (York) regression of image coordinate vs angle; "
                  "a-posteriori sigmas; two-sided Welch t test; inverse-variance weighted combination",
    }
    v = versions()
    for name in ("matplotlib", "yaml"):
        with contextlib.suppress(ImportError, AttributeError):
            v[name if name != "yaml" else "pyyaml"] = __import__(name).__version__
    record["versions"] = v
    text = ("# optivib calibrate-angular: angular resolution of the telescope camera, arcsec per pixel.\n"
            "# Use arcsec_per_px with: optivib track --angular-resolution <arcsec_per_px>\n"
            + yaml.safe_dump(to_jsonable(record), sort_keys=False, default_flow_style=False, allow_unicode=True))

    with contextlib.ExitStack() as stack:
        f = stack.enter_context(atomic_write(make_output_file_folder(out)))
        f.write(text)
        if fig is not None:
            png = stack.enter_context(atomic_path(make_output_file_folder(plot_path)))
            fig.savefig(png, format=fmt, dpi=120)

    t = cal.test
    lines = [f"{out}: {cal.hz.n_positions} Hz + {cal.v.n_positions} V positions, "
             f"{cal.hz.n_frames_total + cal.v.n_frames_total} frames used from {table} "
             f"(series {cal.series_source}"
             + (f", {cal.n_invalid} rows with valid = 0 skipped)" if cal.n_invalid else ")")]
    for fit in (cal.hz, cal.v):
        name = "Hz" if fit.axis == "hz" else "V "
        zen = ""
        if fit.axis == "hz":
            zen = (f"; dHz*sin(V), V = {fit.zenith_angle_rad * 200 / math.pi:.4f} gon" if fit.zenith_corrected
                   else "; no zenith correction")
        lines.append(f"{name}: {fit.arcsec_per_px:.5f} +/- {fit.sigma_arcsec_per_px:.5f} \"/px ({fit.direction}; "
                     f"residual RMS {fit.residual_rms_px:.3g} px = {fit.residual_rms_arcsec:.3g}\"; "
                     f"reduced chi2 {fit.reduced_chi2:.3g}{zen})")
    lines.append(f"Hz vs V: difference {t.difference_arcsec_per_px:+.5f} +/- {t.sigma_difference_arcsec_per_px:.5f}"
                 f" \"/px, t = {t.statistic:.3f} (dof {t.dof:.1f}), p = {t.p_value:.3g}: "
                 f"{'significant' if t.significant else 'not significant'} at {100 * t.confidence:g} %")
    if cal.arcsec_per_px is not None:
        lines.append(f"combined: {cal.arcsec_per_px:.5f} +/- {cal.sigma_arcsec_per_px:.5f} \"/px "
                     f"(optivib track --angular-resolution {cal.arcsec_per_px:.5f})")
    else:
        lines.append("pixels not square: no combined value (arcsec_per_px: null); use the per-axis values")
    if plot_path is not None:
        lines.append(f"figure: {plot_path}")
    click.echo("\n".join(lines))
