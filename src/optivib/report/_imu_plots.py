"""The figure of ``optivib imu``: the integrated vibration."""

from __future__ import annotations

__all__ = ["plot_imu_vibration"]


def plot_imu_vibration(vib, title: str):
    """Acceleration, velocity and displacement of an :class:`~optivib.sensors.ImuVibration` over time; the
    tapered ends shaded, filled (invalid) input samples marked.  Returns the figure."""
    import numpy as np

    from ._figure import new_figure

    fig, _ = new_figure((9.0, 7.0))
    axs = fig.subplots(3, 1, sharex=True)
    t = vib.t_s
    series = ((vib.acc_m_s2, "acceleration, m/s²"), (vib.vel_m_s * 1e3, "velocity, mm/s"),
              (vib.disp_mm, "displacement, mm"))
    edge = vib.reason == "edge"
    for ax, (y, ylabel) in zip(axs, series):
        ax.plot(t, y, lw=0.6, color="C0")
        bad = ~vib.valid & ~edge
        if bad.any():
            ax.plot(t[bad], y[bad], ".", ms=2, color="C3", label="filled (invalid input)")
            ax.legend(loc="upper right", fontsize=8)
        lead = int(np.argmax(~edge)) if edge[0] else 0      # tapered samples at the start
        trail = int(np.argmax(~edge[::-1])) if edge[-1] else 0  # ... and at the end
        if lead:
            ax.axvspan(t[0], t[lead - 1], color="0.85", zorder=0)
        if trail:
            ax.axvspan(t[-trail], t[-1], color="0.85", zorder=0)
        ax.set_ylabel(ylabel)
        ax.grid(True, lw=0.3)
    axs[-1].set_xlabel("t, s")
    axs[0].set_title(title + ("  (grey: tapered ends)" if edge.any() else ""), fontsize=10)
    return fig
