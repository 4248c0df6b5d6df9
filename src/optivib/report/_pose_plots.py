"""Pose-fusion figures: 3-D trajectories after alignment (paper Fig. 5) and the 6 DOF over time (Figs. 6-8)
with HALT and fallback spans shaded."""

from __future__ import annotations

import os

import numpy as np

from ._figure import new_figure, save_figure

__all__ = ["plot_pose_dof", "plot_pose_trajectories"]

_REF_COLOR = "black"
_FUSED_COLOR = "magenta"
_SOURCE_COLORS = ("tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:brown")


def plot_pose_trajectories(sources, reference=None, *, fused=None, path: str | os.PathLike | None = None,
                           title: str | None = None, dpi: int = 120):
    """3-D positions of the sources, the reference and (optionally) the fused pose, in mm.

    Parameters
    ----------
    sources : list of Trajectory
        Already in the reference frame (after alignment).
    reference : Trajectory, optional
    fused : Trajectory, optional
    path : path, optional
        Also written there, atomically (format from the suffix).

    Returns
    -------
    matplotlib.figure.Figure
        One 3-D axes; lines in the order reference, sources, fused.
    """
    fig, fmt = new_figure((7.0, 6.0), path)
    ax = fig.add_subplot(projection="3d")
    if reference is not None:
        p = reference.position_m[reference.valid] * 1e3
        ax.plot(p[:, 0], p[:, 1], p[:, 2], ".", ms=1.5, color=_REF_COLOR, label=reference.name or "reference")
    for k, s in enumerate(sources):
        p = s.position_m[s.valid] * 1e3
        ax.plot(p[:, 0], p[:, 1], p[:, 2], ".", ms=1.5, color=_SOURCE_COLORS[k % len(_SOURCE_COLORS)],
                label=s.name or f"source {k + 1}")
    if fused is not None:
        p = fused.position_m[fused.valid] * 1e3
        ax.plot(p[:, 0], p[:, 1], p[:, 2], "-", lw=0.8, color=_FUSED_COLOR, label=fused.name or "fused")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    ax.legend(loc="upper left", fontsize="small", markerscale=5)
    frame = reference.frame if reference is not None else (sources[0].frame if sources else "")
    ax.set_title(title or f"Trajectories in frame {frame}")
    if path is not None:
        save_figure(fig, path, fmt, dpi)
    return fig


def _spans(mask, t):
    """(t_start, t_stop) of the runs of True in ``mask`` (half a sample beyond each end)."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    half = np.median(np.diff(t)) / 2 if t.size > 1 else 0.5
    return [(t[a] - half, t[b] + half) for a, b in zip(starts, stops)]


def _angles_deg(traj):
    """Extrinsic xyz angles of the valid samples, unwrapped along time (display only, never fused)."""
    e = traj.euler_deg("xyz")
    v = traj.valid
    if v.sum() > 1:
        e[v] = np.degrees(np.unwrap(np.radians(e[v]), axis=0))
    return e


def plot_pose_dof(fused, sources=(), reference=None, *, path: str | os.PathLike | None = None,
                  title: str | None = None, dpi: int = 120):
    """The 6 DOF over time: x, y, z in mm and orientation angles in deg, with the fusion state shaded.

    Spans where the fused pose is HALT are shaded red, fallback spans (a
    single source or a subset) orange.  Angles are extrinsic x-y-z Euler
    angles unwrapped along time -- for display only.

    Parameters
    ----------
    fused : FusedPose
    sources : list of Trajectory
    reference : Trajectory, optional
    path : path, optional

    Returns
    -------
    matplotlib.figure.Figure
        Six axes (x, y, z and the extrinsic x-y-z Euler angles).
    """
    fig, fmt = new_figure((10.0, 9.0), path)
    axes = fig.subplots(6, 1, sharex=True)
    t = fused.traj.t_s
    halt = fused.state == "HALT"
    fallback = ~halt & (fused.state != "FUSED")
    if len(fused.names) == 1:
        fallback[:] = False
    series = []
    if reference is not None:
        series.append((reference, _REF_COLOR, "-", 1.2))
    for k, s in enumerate(sources):
        series.append((s, _SOURCE_COLORS[k % len(_SOURCE_COLORS)], "-", 0.6))
    series.append((fused.traj, _FUSED_COLOR, "-", 0.9))
    labels = ["x [mm]", "y [mm]", "z [mm]", "Euler x [deg]", "Euler y [deg]", "Euler z [deg]"]
    values = [(s, np.hstack([s.position_m * 1e3, _angles_deg(s)]), c, ls, lw) for s, c, ls, lw in series]
    for d, ax in enumerate(axes):
        for a, b in _spans(halt, t):
            ax.axvspan(a, b, color="tab:red", alpha=0.2, lw=0)
        for a, b in _spans(fallback, t):
            ax.axvspan(a, b, color="tab:orange", alpha=0.15, lw=0)
        for s, v, c, ls, lw in values:
            ax.plot(s.t_s, v[:, d], ls, color=c, lw=lw, label=s.name or "")
        ax.set_ylabel(labels[d])
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    handles, names = axes[0].get_legend_handles_labels()
    from matplotlib.patches import Patch

    if halt.any():
        handles.append(Patch(color="tab:red", alpha=0.2))
        names.append("HALT")
    if fallback.any():
        handles.append(Patch(color="tab:orange", alpha=0.15))
        names.append("fallback")
    axes[0].legend(handles, names, loc="upper right", fontsize="small", ncol=min(len(names), 6))
    axes[0].set_title(title or "6-DOF pose: " + ", ".join(f"{k} {100 * v:.1f} %"
                                                        for k, v in fused.state_fraction().items()))
    if path is not None:
        save_figure(fig, path, fmt, dpi)
    return fig
