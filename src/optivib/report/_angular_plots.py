"""Angular-calibration figure: image coordinate vs reference angle per rotation series (cf. Fig. 4 of
Ehrhart & Lienhart)."""

from __future__ import annotations

import os

import numpy as np

__all__ = ["angular_figure", "plot_angular_calibration"]

_ARCSEC_PER_RAD = 648000.0 / np.pi
_LABEL = {"hz": "Hz", "v": "V"}


def angular_figure(calibration, path: str | os.PathLike | None = None):
    """Draw the calibration figure without saving it.

    Two rows (Hz series, V series), two panels each, as in Fig. 4 of
    Ehrhart & Lienhart [1]_: left all frames, the angle offset and the image
    coordinate centred by their means, with the fitted line; right a detail
    around the central telescope position: its measurement series (every
    frame), the position mean with its standard errors, and the fitted line.

    Parameters
    ----------
    calibration : AngularCalibration
        Output of :func:`optivib.calib.calibrate_angular`.
    path : path, optional
        Output path to check (format from the suffix, folder must exist)
        before drawing; nothing is written.

    Returns
    -------
    fig : matplotlib.figure.Figure
        Agg canvas, not registered with pyplot.  ``fig.axes`` are
        ``[hz all, hz detail, v all, v detail]``.
    fmt : str
        Format to save in.

    Raises
    ------
    OptivibError
        An unsupported suffix or a missing output folder.

    References
    ----------
    .. [1] Ehrhart, M., Lienhart, W. (2015). Image-based dynamic deformation
       monitoring of civil engineering structures from long ranges. Proc.
       SPIE 9405, 94050J, Section 4, Fig. 4.
    """
    from ._figure import new_figure

    fig, fmt = new_figure((11.0, 8.0), path)
    axes = fig.subplots(2, 2)
    for row, fit in zip(axes, (calibration.hz, calibration.v)):
        _draw_series(row[0], row[1], fit)
    combined = calibration.arcsec_per_px
    t = calibration.test
    title = (f"Angular resolution: Hz {calibration.arcsec_per_px_hz:.5f} ± {calibration.sigma_arcsec_per_px_hz:.5f}, "
             f"V {calibration.arcsec_per_px_v:.5f} ± {calibration.sigma_arcsec_per_px_v:.5f} \"/px\n"
             f"difference {'significant' if t.significant else 'not significant'} at {100 * t.confidence:g} % "
             f"(p = {t.p_value:.3g})")
    if combined is not None:
        title += f"; combined {combined:.5f} ± {calibration.sigma_arcsec_per_px:.5f} \"/px"
    fig.suptitle(title, fontsize=10)
    return fig, fmt


def plot_angular_calibration(calibration, path: str | os.PathLike, *, dpi: int = 120):
    """Draw :func:`angular_figure` and write it to ``path`` atomically; returns the figure."""
    from ._figure import save_figure

    fig, fmt = angular_figure(calibration, path)
    save_figure(fig, path, fmt, dpi)
    return fig


def _draw_series(ax_all, ax_det, fit) -> None:
    name = _LABEL[fit.axis]
    xlab = (f"{name}·sin V − mean (″)" if fit.zenith_corrected else f"{name} − mean (″)")
    ylab = f"{fit.image_axis} − mean (px)"
    off_mean = float(np.mean(fit.frame_offset_rad))
    coord_mean = float(np.mean(fit.frame_coord_px))
    fx = (fit.frame_offset_rad - off_mean) * _ARCSEC_PER_RAD
    fy = fit.frame_coord_px - coord_mean
    b = fit.slope_px_per_rad / _ARCSEC_PER_RAD  # px per arcsec
    a = fit.intercept_px + fit.slope_px_per_rad * off_mean - coord_mean  # line at the centred origin

    ax_all.plot(fx, fy, ".", ms=2, color="#4c72b0", alpha=0.5, label=f"{fit.n_frames_total} frames")
    lo, hi = float(fx.min()), float(fx.max())
    pad = 0.05 * (hi - lo)
    xs = np.array([lo - pad, hi + pad])
    ax_all.plot(xs, a + b * xs, "-", color="#c44e52", lw=1.0,
                label=f"fit: {fit.arcsec_per_px:.5f} ± {fit.sigma_arcsec_per_px:.5f} \"/px")
    ax_all.set_xlabel(xlab)
    ax_all.set_ylabel(ylab)
    ax_all.set_title(f"{name} series: {fit.n_positions} positions, residual RMS {fit.residual_rms_px:.3g} px "
                     f"({fit.residual_rms_arcsec:.3g}″)", fontsize=9)
    ax_all.legend(loc="best", fontsize=8)
    ax_all.grid(alpha=0.3)

    # detail: the position nearest the centre of the series
    pm = (fit.offset_rad - off_mean) * _ARCSEC_PER_RAD
    cm = fit.coord_px - coord_mean
    k = int(np.argmin(np.abs(pm)))
    mine = fit.frame_position == k
    sd_a = float(np.std(fx[mine])) if mine.sum() > 1 else 0.0
    sd_c = float(np.std(fy[mine])) if mine.sum() > 1 else 0.0
    half_x = max(5.0 * sd_a, 0.1 * float(np.min(np.diff(np.sort(pm)))) if pm.size > 1 else 1.0, 1e-3)
    half_y = max(5.0 * sd_c, abs(b) * half_x, 1e-3)
    inside = (np.abs(fx - pm[k]) <= half_x) & (np.abs(fy - cm[k]) <= half_y)
    ax_det.plot(fx[inside & mine], fy[inside & mine], ".", ms=3, color="#4c72b0", alpha=0.6,
                label=f"position {fit.positions[k]}: {int(fit.n_frames[k])} frames")
    other = inside & ~mine
    if other.any():
        ax_det.plot(fx[other], fy[other], ".", ms=3, color="#8c8c8c", alpha=0.5, label="other positions")
    sx = float(fit.sigma_offset_rad[k]) * _ARCSEC_PER_RAD
    sy = float(fit.sigma_coord_px[k])
    ax_det.errorbar([pm[k]], [cm[k]], xerr=[sx] if np.isfinite(sx) else None,
                    yerr=[sy] if np.isfinite(sy) else None, fmt="o", ms=5, color="#dd8452", capsize=3,
                    label="mean ± standard error")
    xs = np.array([pm[k] - half_x, pm[k] + half_x])
    ax_det.plot(xs, a + b * xs, "-", color="#c44e52", lw=1.0, label="fitted line")
    ax_det.set_xlim(pm[k] - half_x, pm[k] + half_x)
    ax_det.set_ylim(cm[k] - half_y, cm[k] + half_y)
    ax_det.set_xlabel(xlab)
    ax_det.set_ylabel(ylab)
    ax_det.set_title(f"detail: position {fit.positions[k]} (residual {fit.residual_px[k]:+.3g} px)", fontsize=9)
    ax_det.legend(loc="best", fontsize=8)
    ax_det.grid(alpha=0.3)
