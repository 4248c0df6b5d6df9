"""Operating-deflection-shape figure: every point drawn as an arrow on the first video frame."""

from __future__ import annotations

import os

import numpy as np

__all__ = ["plot_ods"]


def plot_ods(ods, background=None, path: str | os.PathLike | None = None, *, direction=(0.0, 1.0),
             title: str | None = None, dpi: int = 120):
    """Operating deflection shape over an image: arrows scaled by amplitude, coloured by phase.

    Parameters
    ----------
    ods : OperatingShape
        Output of :func:`optivib.signal.operating_deflection_shape`.
    background : (height, width) ndarray, optional
        Grey image drawn underneath (e.g. the first video frame); without it a
        blank canvas spanning the points' extent with a margin.
    path : path, optional
        If given, the figure is also written there atomically (format from the suffix).
    direction : (2,) sequence, default (0, 1)
        Image direction ``(x, y)`` of the analysed motion (``dy``: ``(0, 1)``,
        image y pointing down; ``dx``: ``(1, 0)``).
    title : str, optional
    dpi : int, default 120

    Returns
    -------
    matplotlib.figure.Figure
        ``fig.axes[0]`` holds the image (if any), one arrow per point
        (``ax.patches``) and the point markers; ``fig.axes[1]`` is the phase colour bar.

    Notes
    -----
    Each arrow starts at the point and shows its displacement at the instant
    the reference point is at its positive maximum: length proportional to
    ``amplitude * cos(phase)`` along ``direction`` (points in antiphase point
    the opposite way), the longest arrow being 12 % of the image diagonal.
    Its colour is the phase on a cyclic map, so a travelling (non-real) shape
    shows as a colour gradient; the marker size also scales with amplitude.
    """
    import matplotlib
    from matplotlib import cm, colors
    from matplotlib.patches import FancyArrowPatch

    from ._figure import new_figure, save_figure

    x = np.asarray(ods.x_px, dtype=float)
    y = np.asarray(ods.y_px, dtype=float)
    finite = np.isfinite(x) & np.isfinite(y)
    if background is not None:
        h, w = np.asarray(background).shape[:2]
        x0, x1, y0, y1 = -0.5, w - 0.5, -0.5, h - 0.5
    else:
        if np.any(finite):
            x0, x1 = float(np.min(x[finite])), float(np.max(x[finite]))
            y0, y1 = float(np.min(y[finite])), float(np.max(y[finite]))
        else:
            x0 = x1 = y0 = y1 = 0.0
        span = max(x1 - x0, y1 - y0, 10.0)
        x0, x1, y0, y1 = x0 - 0.2 * span, x1 + 0.2 * span, y0 - 0.2 * span, y1 + 0.2 * span
    diag = float(np.hypot(x1 - x0, y1 - y0))
    amp = np.asarray(ods.amplitude, dtype=float)
    a_max = float(np.nanmax(amp)) if amp.size and np.any(np.isfinite(amp)) else 0.0
    scale = 0.12 * diag / a_max if a_max > 0 else 0.0
    d = np.asarray(direction, dtype=float)
    d = d / np.hypot(*d) if np.hypot(*d) > 0 else np.array([0.0, 1.0])

    aspect = (x1 - x0) / max(y1 - y0, 1e-9)
    fig, fmt = new_figure((min(max(4.0 * aspect, 5.0), 12.0) + 1.2, 5.0), path)
    ax = fig.add_subplot()
    if background is not None:
        ax.imshow(background, cmap="gray", origin="upper", extent=(x0, x1, y1, y0), interpolation="nearest")
    else:
        ax.set_facecolor("#f4f4f4")
    norm = colors.Normalize(-180.0, 180.0)
    cmap = matplotlib.colormaps["hsv"]  # cyclic: -180 and 180 deg look the same; 0 cyan, +-180 red
    phase = np.asarray(ods.phase_deg, dtype=float)
    for xi, yi, ai, pi in zip(x, y, amp, phase):
        if not (np.isfinite(xi) and np.isfinite(yi) and np.isfinite(ai)):
            continue
        length = scale * ai * np.cos(np.radians(pi))
        ax.add_patch(FancyArrowPatch((xi, yi), (xi + length * d[0], yi + length * d[1]), arrowstyle="-|>",
                                     mutation_scale=12, linewidth=2.0, color=cmap(norm(pi)), zorder=3))
    sizes = 20.0 + 120.0 * (amp / a_max if a_max > 0 else np.zeros_like(amp))
    ax.scatter(x[finite], y[finite], s=sizes[finite], c=phase[finite], cmap=cmap, norm=norm,
               edgecolors="k", linewidths=0.6, zorder=4)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y1, y0)  # image y down
    ax.set_aspect("equal")
    ax.set_xlabel("x (px)")
    ax.set_ylabel("y (px)")
    sm = cm.ScalarMappable(norm=norm, cmap=cmap)
    cb = fig.colorbar(sm, ax=ax, shrink=0.85)
    cb.set_label("phase (deg, relative to the reference point)")
    cb.set_ticks([-180, -90, 0, 90, 180])
    unit = ods.unit or "unit"
    ax.set_title(title or f"operating deflection shape at {ods.f_hz:.4g} Hz "
                          f"(max amplitude {a_max:.3g} {unit})", fontsize=10)
    if path is not None:
        save_figure(fig, path, fmt, dpi)
    return fig
