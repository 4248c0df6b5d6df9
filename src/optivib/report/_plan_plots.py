"""The accuracy planner's figure: predicted precision against distance per target size (paper Fig. 7)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["plot_plan"]


def plot_plan(plans, curves, path=None, title: str = ""):
    """Single-frame and averaged precision (mm) against distance, one line per target diameter.

    ``curves`` maps a diameter (mm) to ``(distances_m, single_mm, averaged_mm)``; ``plans``
    are marked as points.
    """
    from ._figure import new_figure, save_figure

    fig, fmt = new_figure((10.0, 4.2), path)
    axes = fig.subplots(1, 2, sharex=True)
    for dias, (dist, single, avg) in _distinct(curves):
        label = "\u2300 " + ", ".join(f"{d:g}" for d in dias) + " mm"
        if len(dias) > 1:
            label += " (the same: turbulence-limited)"
        axes[0].plot(dist, avg, label=label)
        axes[1].plot(dist, single, label=label)
    for p in plans:
        axes[0].plot([p.distance_m], [p.averaged_mm], "ko")
        axes[1].plot([p.distance_m], [p.single_mm], "ko")
    n = plans[0].n_frames if plans else 0
    axes[0].set_title(f"mean of {n} frames")
    axes[1].set_title("single frame")
    for ax in axes:
        ax.set_xlabel("distance (m)")
        ax.set_ylabel("predicted std (mm)")
        ax.grid(True, alpha=0.3)
    axes[1].legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    if path is not None:
        save_figure(fig, path, fmt)
    return fig


def _distinct(curves: dict, rtol: float = 0.01) -> list:
    """``[(diameters, curve)]`` with the diameters whose curves agree within ``rtol`` everywhere drawn as
    one line (when turbulence dominates, every target size gives the same precision: six lines on top of
    each other would hide that)."""
    groups: list = []
    for dia, c in sorted(curves.items()):
        for g in groups:
            ref = g[1][1]
            both = np.isfinite(ref) & np.isfinite(c[1])
            if (np.array_equal(np.isfinite(ref), np.isfinite(c[1]))
                    and np.all(np.abs(c[1][both] - ref[both]) <= rtol * np.abs(ref[both]))):
                g[0].append(dia)
                break
        else:
            groups.append(([dia], c))
    return groups


def precision_curves(diameters_mm, distances_m, arcsec_per_px: float, **model) -> dict:
    """Predicted precision over distance for each diameter (the bound interpolated over image diameter).

    The bound depends on the image diameter only (for a fixed noise and blur
    model), so it is computed on a logarithmic grid of image diameters and
    interpolated (log-log) - a few dozen exact renders instead of one per point.
    """
    from ..evaluate._plan import ARCSEC, MIN_DIAMETER_PX, _crlb_px, diameter_px

    keys = ("noise_sigma", "contrast", "blur_sigma_px")
    m = {k: model[k] for k in keys if k in model}
    turb = float(model.get("turbulence_arcsec", 0.0))
    n = int(model.get("n_frames", 100))
    dpx = np.array([[diameter_px(d, D, arcsec_per_px) for d in distances_m] for D in diameters_mm])
    lo, hi = max(MIN_DIAMETER_PX, float(dpx.min())), max(MIN_DIAMETER_PX * 1.01, float(dpx.max()))
    grid = np.geomspace(lo, hi, max(3, int(math.ceil(math.log(hi / lo) / math.log(1.4))) + 1))
    crlb = np.array([_crlb_px(g, m.get("contrast", 150.0), m.get("noise_sigma", 2.0), m.get("blur_sigma_px", 0.8))
                     for g in grid])
    out = {}
    for D, row in zip(diameters_mm, dpx):
        ok = row >= MIN_DIAMETER_PX
        c = np.exp(np.interp(np.log(row), np.log(grid), np.log(crlb)))
        single_arcsec = np.hypot(c * arcsec_per_px, turb)
        dist = np.asarray(distances_m, float)
        single = np.where(ok, dist * np.tan(single_arcsec * ARCSEC) * 1000.0, np.nan)
        out[float(D)] = (dist, single, single / math.sqrt(n))
    return out
