"""The tracker's output files: ``points.csv``, ``targets.csv`` and ``run.json`` (schema in
``docs/reference/output-schema.md``)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from ._atomic import atomic_write
from ._csvfile import write_csv_table

__all__ = ["POINTS_COLUMNS", "TARGETS_COLUMNS", "write_points_csv", "write_targets_csv", "targets_table",
           "write_run_json", "versions", "to_jsonable", "reason_name", "package_versions"]

POINTS_COLUMNS = ("frame", "t_s", "target", "point", "x_px", "y_px", "dx_px", "dy_px", "sigma_px", "valid",
                  "reason")
TARGETS_COLUMNS = ("frame", "t_s", "target", "x_px", "y_px", "dx_px", "dy_px", "sigma_px", "valid", "reason")


def _reasons():
    from .._reason import Reason

    return sorted(Reason)


def reason_name(code: int) -> str:
    from .._reason import Reason

    return Reason(int(code)).name.lower()


def write_points_csv(path: str | os.PathLike, tracks_list, displacements=None) -> None:
    """One row per frame and point.  ``displacements`` (same order as ``tracks_list``) adds mm columns."""
    displacements = displacements or [None] * len(tracks_list)
    with_mm = any(d is not None for d in displacements)
    header = list(POINTS_COLUMNS) + (["dx_mm", "dy_mm", "sigma_mm"] if with_mm else [])
    names = np.array([r.name.lower() for r in _reasons()], dtype=object)
    parts = []
    for tr, disp in zip(tracks_list, displacements):
        nf, npt = tr.n_frames, tr.n_points
        xy = tr.point_xy_px.reshape(-1, 2)
        d = tr.point_dxy_px.reshape(-1, 2)
        cols = [np.repeat(tr.frame, npt), np.repeat(tr.t_s, npt), [tr.target] * (nf * npt), np.tile(np.arange(npt), nf),
                xy[:, 0], xy[:, 1], d[:, 0], d[:, 1], tr.point_sigma_px.ravel(), tr.point_valid.ravel(),
                names[tr.point_reason.ravel().astype(np.int64)]]
        if with_mm:
            if disp is None:
                cols += [np.full(nf * npt, np.nan)] * 3
            else:
                dm = disp.point_dxy_mm.reshape(-1, 2)
                cols += [dm[:, 0], dm[:, 1], disp.point_sigma_mm.ravel()]
        parts.append(cols)
    formats = ["%d", "%.9g", "%s", "%d", "%.6f", "%.6f", "%.6f", "%.6f", "%.6g", "%d", "%s"] + \
        (["%.6f", "%.6f", "%.6g"] if with_mm else [])
    with atomic_write(path) as f:
        write_csv_table(f, header, _concat(parts, len(header)), formats)


def _concat(parts: list, n_columns: int) -> list:
    """Column ``j`` of every part, one after the other (the rows of several tracks in one table)."""
    return [np.concatenate([np.asarray(p[j]) for p in parts]) if parts else np.zeros(0) for j in range(n_columns)]


def _world_columns(disp) -> list[tuple[str, np.ndarray, str]]:
    cols = []
    if disp is None:
        return cols
    if disp.dxyz_cam_mm is not None:
        for j, a in enumerate("xyz"):
            cols.append((f"d{a}_cam_mm", disp.dxyz_cam_mm[:, j], "f"))
        for j, a in enumerate("xyz"):
            cols.append((f"sigma_d{a}_cam_mm", disp.sigma_dxyz_cam_mm[:, j], "g"))
    if disp.xyz_world_mm is not None:
        for j, a in enumerate("XYZ"):
            cols.append((f"{a}_mm", disp.xyz_world_mm[:, j], "f"))
        for j, a in enumerate("XYZ"):
            cols.append((f"sigma_{a}_mm", disp.sigma_xyz_world_mm[:, j], "g"))
    if disp.dxyz_world_mm is not None:
        for j, a in enumerate("XYZ"):
            cols.append((f"d{a}_mm", disp.dxyz_world_mm[:, j], "f"))
        for j, a in enumerate("XYZ"):
            cols.append((f"sigma_d{a}_mm", disp.sigma_dxyz_world_mm[:, j], "g"))
    return cols


def _track_columns(tr) -> list[tuple[str, np.ndarray, str]]:
    """Per-axis sigmas of every target, and a circle's adjusted ellipse."""
    cols = [("sigma_x_px", np.sqrt(tr.target_cov_px2[:, 0, 0]), "g"),
            ("sigma_y_px", np.sqrt(tr.target_cov_px2[:, 1, 1]), "g")]
    if getattr(tr, "ellipse_px", None) is not None:
        e, s = tr.ellipse_px, tr.ellipse_sigma
        cols += [("a_px", e[:, 2], "f"), ("b_px", e[:, 3], "f"), ("phi_rad", e[:, 4], "f"),
                 ("sigma_a_px", s[:, 2], "g"), ("sigma_b_px", s[:, 3], "g")]
    return cols


def write_targets_csv(path: str | os.PathLike, tracks_list, displacements=None) -> None:
    """One row per frame and target."""
    header, columns, formats = targets_table(tracks_list, displacements)
    with atomic_write(path) as f:
        write_csv_table(f, header, columns, formats)


def targets_table(tracks_list, displacements=None) -> tuple[list[str], list[np.ndarray], list[str]]:
    """The columns of ``targets.csv``: ``(header, columns, printf formats)``, one row per frame and target
    (the live store, :mod:`optivib.monitor`, keeps the same columns)."""
    displacements = displacements or [None] * len(tracks_list)
    with_mm = any(d is not None for d in displacements)
    extra_names: list[str] = []
    for tr, d in zip(tracks_list, displacements):
        for name, _, _ in _track_columns(tr) + _world_columns(d):
            if name not in extra_names:
                extra_names.append(name)
    header = list(TARGETS_COLUMNS) + (["dx_mm", "dy_mm", "sigma_mm"] if with_mm else []) + extra_names
    names = np.array([r.name.lower() for r in _reasons()], dtype=object)
    kinds: dict[str, str] = {}
    parts = []
    for tr, disp in zip(tracks_list, displacements):
        nf = tr.n_frames
        xy = tr.target_xy_px
        valid = tr.target_valid & (True if disp is None else disp.target_valid)
        cols = [tr.frame, tr.t_s, [tr.target] * nf, xy[:, 0], xy[:, 1], tr.target_dxy_px[:, 0],
                tr.target_dxy_px[:, 1], tr.target_sigma_px, valid, names[tr.target_reason.astype(np.int64)]]
        if with_mm:
            if disp is None:
                cols += [np.full(nf, np.nan)] * 3
            else:
                cols += [disp.target_dxy_mm[:, 0], disp.target_dxy_mm[:, 1], disp.target_sigma_mm]
        wc = {name: (arr, kind) for name, arr, kind in _track_columns(tr) + _world_columns(disp)}
        for name in extra_names:
            if name in wc:
                cols.append(wc[name][0])
                kinds[name] = wc[name][1]
            else:
                cols.append(np.full(nf, np.nan))
        parts.append(cols)
    formats = ["%d", "%.9g", "%s", "%.6f", "%.6f", "%.6f", "%.6f", "%.6g", "%d", "%s"] + \
        (["%.6f", "%.6f", "%.6g"] if with_mm else []) + \
        ["%.6f" if kinds.get(name, "f") == "f" else "%.6g" for name in extra_names]
    return header, _concat(parts, len(header)), formats


def to_jsonable(v):
    """Plain JSON types for nested dicts/lists of NumPy values (NaN and inf become null)."""
    if isinstance(v, dict):
        return {str(k): to_jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [to_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return to_jsonable(v.tolist())
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating, float)):
        return None if not math.isfinite(float(v)) else float(v)
    if isinstance(v, Path):
        return str(v)
    return v


def write_run_json(path: str | os.PathLike, info: dict) -> None:
    """Write ``run.json`` (NaN becomes null), atomically."""
    with atomic_write(path) as f:
        json.dump(to_jsonable(info), f, indent=2, sort_keys=False)
        f.write("\n")


def package_versions(names) -> dict:
    """Installed version of each named distribution (None when it is not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in names:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def versions() -> dict:
    """Versions of optivib and the libraries that shaped the numbers."""
    import platform
    import sys

    import cv2
    import scipy

    from .. import __version__

    out = {"optivib": __version__, "python": sys.version.split()[0], "numpy": np.__version__,
           "scipy": scipy.__version__, "opencv": cv2.__version__, "platform": platform.platform()}
    try:
        import av

        out["pyav"] = av.__version__
    except ImportError:  # pragma: no cover
        pass
    return out
