"""Vision-versus-reference figures: the two displacement curves overlaid, and their difference.

The pair follows the comparisons of Yang et al. (Figs. 9 and 14): the vision
measurement drawn over the contact reference after time alignment, and the
residual ``vision - reference`` over time.
"""

from __future__ import annotations

import math
import os

import numpy as np

__all__ = ["plot_difference", "plot_overlay"]

_VISION = "#c44e52"
_REFERENCE = "#1f4e99"


def _offset_text(offset) -> str:
    if offset is None:
        return "no alignment"
    s = f"offset {offset.offset_s:.6g} s"
    if math.isfinite(offset.sigma_offset_s):
        s += f" \u00b1 {offset.sigma_offset_s:.2g} s"
    if offset.drift != 0.0 or math.isfinite(offset.sigma_drift):
        s += f", drift {offset.drift * 1e6:.3g}"
        if math.isfinite(offset.sigma_drift):
            s += f" \u00b1 {offset.sigma_drift * 1e6:.2g}"
        s += " ppm"
    return s


def plot_overlay(comparison, path: str | os.PathLike | None = None, *, labels=("vision", "reference"),
                 ylabel: str | None = None, title: str | None = None, dpi: int = 120):
    """Vision and reference displacement over time, after alignment, on one axis.

    Parameters
    ----------
    comparison : Comparison
        Output of :func:`optivib.align.compare_series`.
    path : path, optional
        If given, the figure is also written there, atomically; the format
        follows the suffix (``.png`` if none).
    labels : (str, str), default ("vision", "reference")
        Legend names of the two series.
    ylabel : str, optional
        Axis label (default ``"displacement (<unit>)"``).
    title : str, optional
        Figure title; the alignment applied is added below it.
    dpi : int, default 120

    Returns
    -------
    matplotlib.figure.Figure
        Agg canvas, not registered with pyplot.  ``fig.axes[0].lines`` holds
        the reference (all its samples in the compared span, on the vision
        clock) and then the vision series.

    Raises
    ------
    OptivibError
        An unsupported figure suffix or a missing output folder.

    Examples
    --------
    >>> import numpy as np
    >>> from optivib.align import compare_series
    >>> t_ref = np.arange(0, 10, 1e-3)
    >>> t_vis = np.arange(1, 9, 1 / 60)
    >>> c = compare_series(t_vis, np.sin(t_vis), t_ref, np.sin(t_ref), unit="mm")
    >>> fig = plot_overlay(c)
    >>> [line.get_label() for line in fig.axes[0].lines]
    ['reference', 'vision']
    """
    from ._figure import new_figure, save_figure

    fig, fmt = new_figure((10.0, 4.2), path)
    c = comparison
    unit = c.unit or "unit"
    ax = fig.add_subplot()
    # the reference wide and light underneath, the vision samples thin on top: both stay visible
    ax.plot(c.t_reference_s, c.reference_dense, color=_REFERENCE, linewidth=2.4, alpha=0.45, label=labels[1])
    ax.plot(c.t_s, c.vision, color=_VISION, linewidth=0.7, marker=".", markersize=2.0 if c.n < 2000 else 0.8,
            label=labels[0])
    ax.set_xlabel("time (s, vision clock)")
    ax.set_ylabel(ylabel or f"displacement ({unit})")
    removed = {"mean": ", means removed", "first": ", first samples removed", "none": ""}.get(c.remove, "")
    sub = f"{_offset_text(c.offset)}; r = {c.correlation:.4f}, n = {c.n}{removed}"
    ax.set_title(f"{title}\n{sub}" if title else sub, fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if path is not None:
        save_figure(fig, path, fmt, dpi)
    return fig


def plot_difference(comparison, path: str | os.PathLike | None = None, *, ylabel: str | None = None,
                    title: str | None = None, n_sigma: float = 2.0, dpi: int = 120):
    """Residual ``vision - reference`` over time, with its mean, and a histogram.

    Parameters
    ----------
    comparison : Comparison
        Output of :func:`optivib.align.compare_series`.
    path : path, optional
        If given, the figure is also written there, atomically (format from the suffix).
    ylabel : str, optional
        Axis label (default ``"vision - reference (<unit>)"``).
    title : str, optional
        Figure title; the statistics are added below it.
    n_sigma : float, default 2.0
        Half-width, in vision standard uncertainties, of the band drawn
        around zero when the comparison has ``sigma_vision``.
    dpi : int, default 120

    Returns
    -------
    matplotlib.figure.Figure
        Agg canvas with two axes: ``fig.axes[0]`` the residual over time
        (lines: residual, mean; with sigmas ``collections[0]`` is the band),
        ``fig.axes[1]`` its histogram (horizontal, same y axis).

    Raises
    ------
    OptivibError
        An unsupported figure suffix or a missing output folder.

    Examples
    --------
    >>> import numpy as np
    >>> from optivib.align import compare_series
    >>> t_ref = np.arange(0, 10, 1e-3)
    >>> t_vis = np.arange(1, 9, 1 / 60)
    >>> c = compare_series(t_vis, np.sin(t_vis) + 0.01 * np.cos(40 * t_vis), t_ref, np.sin(t_ref),
    ...                    sigma_vis=0.01, unit="mm")
    >>> fig = plot_difference(c)
    >>> len(fig.axes), len(fig.axes[0].collections)
    (2, 1)
    """
    from ._figure import new_figure, save_figure

    fig, fmt = new_figure((10.0, 4.2), path)
    c = comparison
    unit = c.unit or "unit"
    ax, axh = fig.subplots(1, 2, sharey=True, gridspec_kw={"width_ratios": [4, 1]})
    if c.sigma_vision is not None and np.any(np.isfinite(c.sigma_vision)):
        band = n_sigma * c.sigma_vision
        # the band holds the vision's sigma only: the reference's own error is in the difference too, so
        # a small fraction inside says the reference is the noisier side, not that sigma fails
        within = "" if c.fraction_within_2sigma is None or n_sigma != 2.0 else \
            f" ({100 * c.fraction_within_2sigma:.1f} % of the difference inside; the reference's error is not in it)"
        ax.fill_between(c.t_s, -band, band, color=_VISION, alpha=0.15, linewidth=0,
                        label=f"\u00b1{n_sigma:g} \u03c3 vision{within}")
        spread = float(np.nanmax(np.abs(c.residual))) if np.any(np.isfinite(c.residual)) else 0.0
        half = float(np.nanmax(band))
        if 0 < half < 0.02 * spread:  # thinner than a line at this scale: say how wide it is
            ax.text(0.01, 0.02, f"\u00b1{n_sigma:g} \u03c3 band up to {half:.2g} {unit}: too narrow to see here",
                    transform=ax.transAxes, fontsize=8, color=_VISION)
    ax.plot(c.t_s, c.residual, color="#333333", linewidth=0.7, label="vision \u2212 reference")
    ax.axhline(c.mean, color=_REFERENCE, linewidth=1.0, linestyle="--", label=f"mean {c.mean:.3g} {unit}")
    ax.axhline(0.0, color="#999999", linewidth=0.6)
    ax.set_xlabel("time (s, vision clock)")
    ax.set_ylabel(ylabel or f"vision \u2212 reference ({unit})")
    sub = (f"RMS {c.rms:.3g} {unit}, std {c.std:.3g} {unit}, max |d| {c.max_abs:.3g} {unit}, "
           f"n = {c.n}; {_offset_text(c.offset)}")
    ax.set_title(f"{title}\n{sub}" if title else sub, fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)

    res = c.residual[np.isfinite(c.residual)]
    bins = int(np.clip(np.sqrt(res.size), 10, 60))
    axh.hist(res, bins=bins, orientation="horizontal", color="#8c8c8c")
    axh.axhline(c.mean, color=_REFERENCE, linewidth=1.0, linestyle="--")
    axh.set_xlabel("samples")
    axh.grid(True, alpha=0.3)
    if path is not None:
        save_figure(fig, path, fmt, dpi)
    return fig
