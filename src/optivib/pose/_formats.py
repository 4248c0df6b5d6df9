"""Pose-trajectory file formats: TUM, KITTI, OptiTrack Motive CSV, EuRoC/ASL CSV and a generic CSV.

Every reader returns a :class:`~optivib.pose.Trajectory` (SI units, quaternions
**scalar-last** ``(qx, qy, qz, qw)``); every writer writes atomically
(:func:`optivib.io.atomic_write`).

Bad input raises :class:`~optivib._errors.OptivibError` with a one-line message
naming the file, the line (1-based) and, where it applies, the column::

    poses.txt: line 7: expected 8 fields (t tx ty tz qx qy qz qw), got 7

* malformed lines (wrong number of fields, non-numeric fields), an empty file,
  times out of order, and a repeated time with other values are errors naming both lines;
  a line repeating the previous one exactly (time and pose: what some published ground-truth
  files have, TUM RGB-D fr2/desk among them) is dropped with a warning naming it;
* a quaternion whose norm is off by more than
  :data:`optivib.pose._trajectory.QUAT_NORM_TOL` is not an error: that sample is
  flagged ``valid=False`` with reason ``"non_unit_quaternion"``; non-finite
  values (``nan``) give ``"not_finite"``.

The reader records where each sample came from in ``traj.meta["line"]`` (the
1-based line number of each sample) together with ``meta["path"]`` and
``meta["format"]``.
"""

from __future__ import annotations

import csv
import dataclasses
import logging
from pathlib import Path

import numpy as np

from .._errors import OptivibError
from ..io._csvfile import csv_records, first_failure, mask_of, read_csv_columns
from ..io._stamps import ns_stamps_s
from ._trajectory import Trajectory

log = logging.getLogger(__name__)

__all__ = ["read_tum", "write_tum", "read_kitti", "write_kitti", "read_motive_csv", "write_motive_csv",
           "read_pose_csv", "write_pose_csv", "read_euroc", "read_trajectory", "ROT_ORTHO_TOL"]

#: a KITTI rotation block ``R`` is accepted when ``max|R^T R - I| <= ROT_ORTHO_TOL`` and ``det R > 0``.
#: KITTI files print 6-7 significant digits (orthonormality error ~1e-6), so 1e-3 only rejects
#: matrices that are not rotations at all (matching the quaternion-norm tolerance).
ROT_ORTHO_TOL = 1e-3

_TUM_FIELDS = "t tx ty tz qx qy qz qw"


# ----------------------------------------------------------------------------- helpers
def _read_text(path) -> str:
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise OptivibError(f"{p}: cannot read ({exc.strerror or exc})") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise OptivibError(f"{p}: expected a UTF-8 text file") from None


def _num(cell: str, path, line: int, col: int, what: str) -> float:
    try:
        return float(cell)
    except ValueError:
        raise OptivibError(f"{path}: line {line}, column {col} ({what}): expected a number, got {cell.strip()!r}") \
            from None


def _build(path, fmt: str, t, p, q, lines, *, valid=None, reasons=None, name=None, frame="world",
           default_name="", meta=None) -> Trajectory:
    """Check times (error naming the line) and build via :meth:`Trajectory.from_arrays`.

    ``reasons`` (str per sample) replaces the generic ``"invalid"`` reason of samples given as
    invalid in ``valid``.
    """
    t = np.asarray(t, float).reshape(-1)
    lines = np.asarray(lines, int).reshape(-1)
    if t.size == 0:
        raise OptivibError(f"{path}: no poses found (empty file?)")
    if not np.all(np.isfinite(t)):
        k = int(np.flatnonzero(~np.isfinite(t))[0])
        raise OptivibError(f"{path}: line {lines[k]}: expected a finite time, got {t[k]!r}")
    p = np.asarray(p, float).reshape(t.size, -1)
    q = np.asarray(q, float).reshape(t.size, -1)
    d = np.diff(t)
    same = (d == 0) & np.all((p[1:] == p[:-1]) | (np.isnan(p[1:]) & np.isnan(p[:-1])), axis=1) \
        & np.all((q[1:] == q[:-1]) | (np.isnan(q[1:]) & np.isnan(q[:-1])), axis=1)
    if same.any():
        drop = np.flatnonzero(same) + 1
        log.warning("%s: %d line%s repeating the previous one exactly (time and pose) dropped: line%s %s", path,
                    drop.size, "s" if drop.size > 1 else "", "s" if drop.size > 1 else "",
                    ", ".join(str(lines[k]) for k in drop[:5]) + (", ..." if drop.size > 5 else ""))
        keep = np.ones(t.size, bool)
        keep[drop] = False
        t, p, q, lines = t[keep], p[keep], q[keep], lines[keep]
        if valid is not None:
            valid = np.asarray(valid, bool)[keep]
        if reasons is not None:
            reasons = np.asarray(reasons, dtype=object)[keep]
        d = np.diff(t)
    if np.any(d <= 0):
        k = int(np.flatnonzero(d <= 0)[0])
        how = "repeated with another pose" if d[k] == 0 else "out of order"
        raise OptivibError(f"{path}: line {lines[k + 1]}: time {t[k + 1]:.9g} s {how} (previous sample, line "
                           f"{lines[k]}: {t[k]:.9g} s); expected strictly increasing times")
    tr = Trajectory.from_arrays(t, p, q, valid=valid, frame=frame, name=default_name if name is None else name)
    if reasons is not None and valid is not None:
        r = np.array(tr.reason, dtype=object)
        given = ~np.asarray(valid, bool)
        r[given] = np.asarray(reasons, dtype=object)[given]
        tr = dataclasses.replace(tr, reason=r)
    m = {"path": str(path), "format": fmt, "line": lines}
    m.update(meta or {})
    return dataclasses.replace(tr, meta=m)


def _f(v: float, spec: str) -> str:
    return "nan" if not np.isfinite(v) else format(v, spec)


def _rows_to_write(traj: Trajectory, invalid: str):
    if invalid not in ("skip", "nan"):
        raise OptivibError(f"invalid={invalid!r}: expected 'skip' or 'nan'")
    return np.flatnonzero(traj.valid) if invalid == "skip" else np.arange(traj.n)


# ----------------------------------------------------------------------------- TUM
def read_tum(path, *, name: str | None = None, frame: str = "slam") -> Trajectory:
    """Read a TUM RGB-D trajectory (what ORB-SLAM2/3 write with ``SaveTrajectoryTUM``).

    One pose per line, whitespace separated: ``t tx ty tz qx qy qz qw`` — time in s, position in m,
    quaternion **scalar-last** ``(qx, qy, qz, qw)``.  Blank lines and lines starting with ``#`` are
    skipped.

    Parameters
    ----------
    path : path-like
    name : str, optional
        Trajectory name (default: the file stem).
    frame : str
        Frame the poses are in (default ``"slam"``).

    Returns
    -------
    Trajectory
        Samples with non-unit quaternions are flagged ``"non_unit_quaternion"``, ``nan`` rows
        ``"not_finite"``.

    Raises
    ------
    OptivibError
        Wrong number of fields or a non-numeric field (naming line and column), times not strictly
        increasing, empty file.
    """
    a, lines = _numeric_lines(path, 8, _TUM_FIELDS, lambda j: _TUM_FIELDS.split()[j])
    return _build(path, "tum", a[:, 0], a[:, 1:4], a[:, 4:8], lines, name=name, frame=frame,
                  default_name=Path(path).stem)


def write_tum(path, traj: Trajectory, *, invalid: str = "skip") -> None:
    """Write ``traj`` as a TUM trajectory: ``t tx ty tz qx qy qz qw`` per line (s, m, quaternion
    **scalar-last**), 9 decimals.

    Parameters
    ----------
    invalid : {"skip", "nan"}
        Invalid samples are left out (default; what SLAM evaluation tools expect) or written as ``nan``
        (read back as invalid, reason ``"not_finite"``; the original reason is lost).
    """
    from ..io import atomic_write

    idx = _rows_to_write(traj, invalid)
    with atomic_write(path) as fh:
        fh.write(f"# {_TUM_FIELDS}  (s, m, quaternion scalar-last) - {traj.name or 'trajectory'}, "
                 f"frame {traj.frame}\n")
        for k in idx:
            vals = [*traj.position_m[k], *traj.quat_xyzw[k]]
            fh.write(f"{traj.t_s[k]:.9f} " + " ".join(_f(v, ".9f") for v in vals) + "\n")


def _numeric_lines(path, n_fields: int, what: str, names):
    """``(rows (k, n_fields) float array, file line numbers)`` of a whitespace-separated numeric text file.

    Blank lines and ``#`` comments are skipped; a line with another number of fields, or a field that is
    not a number, is an error naming the line (and the column, ``names(j)``).
    """
    text = _read_text(path)
    rows, lines = [], []
    for i, raw in enumerate(text.splitlines(), 1):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        f = s.split()
        if len(f) != n_fields:
            raise OptivibError(f"{path}: line {i}: expected {n_fields} field{'s' if n_fields > 1 else ''} "
                               f"({what}), got {len(f)}")
        rows.append([_num(c, path, i, j + 1, names(j)) for j, c in enumerate(f)])
        lines.append(i)
    return np.array(rows, float).reshape(-1, n_fields), lines


# ----------------------------------------------------------------------------- KITTI
def _read_times(times_path) -> tuple[np.ndarray, list[int]]:
    a, lines = _numeric_lines(times_path, 1, "time, s", lambda j: "time")
    if not lines:
        raise OptivibError(f"{times_path}: no times found (empty file?)")
    return a[:, 0], lines


def read_kitti(path, times_path=None, *, name: str | None = None, frame: str = "slam",
               ortho_tol: float = ROT_ORTHO_TOL) -> Trajectory:
    """Read a KITTI odometry trajectory and its times file.

    ``path`` holds 12 whitespace-separated numbers per line: the row-major 3x4 matrix ``[R | t]``
    (``r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz``, t in m); ``times_path`` one time (s) per line
    (KITTI's ``times.txt``), as many as poses; ``None``: the pose number is the time
    (``meta["time_from"] = "index"``), so that two such files pair by index, as KITTI's own evaluation
    pairs them.  The returned quaternions are **scalar-last** ``(qx, qy, qz, qw)`` (SciPy
    ``Rotation.from_matrix``).

    Parameters
    ----------
    ortho_tol : float
        A rotation block with ``max|R^T R - I| > ortho_tol`` or ``det R <= 0`` is an error naming its
        line.  A line with a non-finite value (``nan``) is an invalid sample (``"not_finite"``).

    Raises
    ------
    OptivibError
        Wrong field count, non-numeric field, non-orthonormal rotation, pose/time count mismatch, times
        not strictly increasing (naming the times-file line), empty file.
    """
    from scipy.spatial.transform import Rotation

    a, all_lines = _numeric_lines(path, 12, "row-major 3x4 [R|t]", lambda j: f"[R|t] element {j + 1}")
    rows, lines = [], []
    for i, flat in zip(all_lines, a):
        v = flat.reshape(3, 4)
        if np.all(np.isfinite(v)):
            R = v[:, :3]
            err = float(np.max(np.abs(R.T @ R - np.eye(3))))
            det = float(np.linalg.det(R))
            if err > ortho_tol or det <= 0:
                raise OptivibError(f"{path}: line {i}: expected an orthonormal rotation matrix "
                                   f"(max|R^T R - I| = {err:.2g} > {ortho_tol:g} or det = {det:.3g})")
        rows.append(v)
        lines.append(i)
    if not rows:
        raise OptivibError(f"{path}: no poses found (empty file?)")
    T = np.array(rows)
    if times_path is None:
        t, tlines = np.arange(T.shape[0], dtype=float), lines
    else:
        t, tlines = _read_times(times_path)
    if t.size != T.shape[0]:
        raise OptivibError(f"{times_path}: expected {T.shape[0]} times (one per pose in {path}), got {t.size}")
    d = np.diff(t)
    if np.any(d <= 0):
        k = int(np.flatnonzero(d <= 0)[0])
        how = "duplicated" if d[k] == 0 else "out of order"
        raise OptivibError(f"{times_path}: line {tlines[k + 1]}: time {t[k + 1]:.9g} s {how}; expected strictly "
                           f"increasing times")
    n = T.shape[0]
    p = T[:, :, 3].copy()
    q = np.full((n, 4), np.nan)
    fin = np.all(np.isfinite(T.reshape(n, -1)), axis=1)
    if fin.any():
        q[fin] = Rotation.from_matrix(T[fin, :, :3]).as_quat()
    meta = {"times_path": str(times_path)} if times_path is not None else {"time_from": "index"}
    return _build(path, "kitti", t, p, q, lines, name=name, frame=frame, default_name=Path(path).stem, meta=meta)


def write_kitti(path, traj: Trajectory, times_path, *, invalid: str = "skip") -> None:
    """Write ``traj`` as KITTI poses (row-major 3x4 ``[R|t]``, m, ``%.9e``) plus a times file (s, 9 decimals).

    The trajectory's quaternions are **scalar-last** ``(qx, qy, qz, qw)``; they are converted with SciPy
    ``Rotation.as_matrix``.  ``invalid``: ``"skip"`` (default) leaves invalid samples out of both files,
    ``"nan"`` writes them as 12 ``nan`` (read back as invalid, ``"not_finite"``).
    """
    from scipy.spatial.transform import Rotation

    from ..io import atomic_write

    idx = _rows_to_write(traj, invalid)
    Rm = np.full((traj.n, 3, 3), np.nan)
    if traj.valid.any():
        Rm[traj.valid] = Rotation.from_quat(traj.quat_xyzw[traj.valid]).as_matrix()
    T = np.concatenate([Rm, traj.position_m[:, :, None]], axis=2)
    with atomic_write(path) as fh:
        for k in idx:
            fh.write(" ".join(_f(v, ".9e") for v in T[k].reshape(-1)) + "\n")
    with atomic_write(times_path) as fh:
        for k in idx:
            fh.write(f"{traj.t_s[k]:.9f}\n")


# ----------------------------------------------------------------------------- Motive CSV
_MOTIVE_UNITS = {"millimeters": 1e-3, "centimeters": 1e-2, "meters": 1.0}


def read_motive_csv(path, *, body: str | None = None, name: str | None = None, frame: str = "motive",
                    length_unit: str | None = None) -> Trajectory:
    """Read one rigid body from an OptiTrack Motive CSV export.

    Assumed layout (Motive 2.x/3.x "Export Tracking Data" as CSV, rigid bodies exported with the
    quaternion rotation type)::

        Format Version,1.23,Take Name,...,Rotation Type,Quaternion,Length Units,Millimeters,...
        <blank>
        ,Type,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,...
        ,Name,Tool,Tool,Tool,Tool,Tool,Tool,Tool,...
        ,ID,1,1,1,1,1,1,1,...
        ,,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,...
        Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,...
        0,0.000000,0.01,0.02,0.03,0.99,12.3,45.6,78.9,...

    Row 1 is key/value pairs (``Length Units``: ``Millimeters``/``Centimeters``/``Meters``; a
    ``Rotation Type`` other than ``Quaternion`` is an error).  The rows labelled ``Type``, ``Name`` and
    ``ID`` (label in column 1 or 2) and the row just above ``Frame,Time (Seconds),...`` (``Rotation`` /
    ``Position``) locate the columns; other columns (markers, ``Mean Marker Error``, other bodies) are
    ignored.  Rotation columns are ``X,Y,Z,W`` — the quaternion, **scalar-last** ``(qx, qy, qz, qw)``.

    Parameters
    ----------
    body : str, optional
        Rigid-body name (the ``Name`` row).  Default: the first rigid body.
    name : str, optional
        Trajectory name (default: the body name).
    frame : str
        Frame name (default ``"motive"``, the Motive world frame).
    length_unit : str, optional
        Overrides/supplies ``Length Units`` when the metadata lacks it.

    Returns
    -------
    Trajectory
        Positions in m.  Frames with empty body cells (rigid body not tracked) are invalid samples with
        reason ``"dropout"``.  ``meta["bodies"]`` lists the rigid bodies in the file.

    Raises
    ------
    OptivibError
        Missing header rows, unknown body, unknown length unit, a non-numeric cell (naming line and
        column), a short data row, times not strictly increasing, no data rows.
    """
    records = list(csv_records(path, _read_text(path)))
    if not records:
        raise OptivibError(f"{path}: empty file; expected an OptiTrack Motive CSV export")
    lines = [n for n, _ in records]
    rows = [r for _, r in records]
    meta_row = rows[0]
    if meta_row[0].strip() != "Format Version":
        raise OptivibError(f"{path}: line {lines[0]}: expected Motive metadata starting 'Format Version,...'")
    md = {meta_row[i].strip(): (meta_row[i + 1].strip() if i + 1 < len(meta_row) else "")
          for i in range(0, len(meta_row) - 1, 2) if meta_row[i].strip()}

    def find(label):
        for i, r in enumerate(rows):
            if any(c.strip() == label for c in r[:2]):
                return i
        raise OptivibError(f"{path}: expected a header row labelled {label!r} (Motive CSV export)")

    i_type, i_name = find("Type"), find("Name")
    i_hdr = next((i for i, r in enumerate(rows) if r and r[0].strip() == "Frame"), None)
    if i_hdr is None or len(rows[i_hdr]) < 2 or not rows[i_hdr][1].strip().startswith("Time"):
        raise OptivibError(f"{path}: expected a header row 'Frame,Time (Seconds),...' (Motive CSV export)")
    r_type, r_name, r_kind, r_axis = rows[i_type], rows[i_name], rows[i_hdr - 1], rows[i_hdr]

    def cell(r, c):
        return r[c].strip() if c < len(r) else ""

    ncol = max(len(r_type), len(r_name), len(r_kind), len(r_axis))
    bodies = []
    for c in range(2, ncol):
        if cell(r_type, c) == "Rigid Body" and cell(r_name, c) and cell(r_name, c) not in bodies:
            bodies.append(cell(r_name, c))
    if not bodies:
        raise OptivibError(f"{path}: line {lines[i_type]}: expected at least one 'Rigid Body' column")
    if body is None:
        body = bodies[0]
    elif body not in bodies:
        raise OptivibError(f"{path}: no rigid body named {body!r}; expected one of {', '.join(bodies)}")
    rt = md.get("Rotation Type", "Quaternion")
    if rt.lower() != "quaternion":
        raise OptivibError(f"{path}: line {lines[0]}: Rotation Type {rt!r}; expected 'Quaternion' (re-export from "
                           f"Motive with quaternion rotations)")
    unit = length_unit if length_unit is not None else md.get("Length Units")
    if unit is None:
        raise OptivibError(f"{path}: line {lines[0]}: no 'Length Units' in the metadata; expected Millimeters or "
                           f"Meters (pass length_unit=)")
    if unit.lower() not in _MOTIVE_UNITS:
        raise OptivibError(f"{path}: line {lines[0]}: Length Units {unit!r}; expected Millimeters, Centimeters "
                           "or Meters")
    scale = _MOTIVE_UNITS[unit.lower()]

    cols = {}
    for c in range(2, ncol):
        if cell(r_type, c) == "Rigid Body" and cell(r_name, c) == body:
            kind, ax = cell(r_kind, c), cell(r_axis, c)
            if kind in ("Rotation", "Position") and ax in "XYZW" and ax:
                cols.setdefault((kind, ax), c)
    need = [("Rotation", a) for a in "XYZW"] + [("Position", a) for a in "XYZ"]
    missing = [f"{k} {a}" for k, a in need if (k, a) not in cols]
    if missing:
        raise OptivibError(f"{path}: rigid body {body!r}: expected columns {', '.join(missing)} "
                           f"(lines {lines[i_hdr - 1]}-{lines[i_hdr]})")
    cq = [cols[("Rotation", a)] for a in "XYZW"]
    cp = [cols[("Position", a)] for a in "XYZ"]
    cmax = max(cq + cp)

    t, P, Q, ok, data_lines = [], [], [], [], []
    for line, r in records[i_hdr + 1:]:
        if len(r) <= cmax:
            raise OptivibError(f"{path}: line {line}: expected at least {cmax + 1} fields, got {len(r)}")
        t.append(_num(r[1], path, line, 2, "Time (Seconds)"))
        vals = [r[c].strip() for c in cq + cp]
        if any(v == "" for v in vals):
            Q.append([np.nan] * 4)
            P.append([np.nan] * 3)
            ok.append(False)
        else:
            what = [f"{body} Rotation {a}" for a in "XYZW"] + [f"{body} Position {a}" for a in "XYZ"]
            num = [_num(v, path, line, c + 1, w) for v, c, w in zip(vals, cq + cp, what)]
            Q.append(num[:4])
            P.append([x * scale for x in num[4:]])
            ok.append(True)
        data_lines.append(line)
    if not t:
        raise OptivibError(f"{path}: no data rows after the 'Frame,Time (Seconds),...' header")
    ok = np.array(ok, bool)
    return _build(path, "motive", t, P, Q, data_lines, valid=ok, reasons=np.where(ok, "ok", "dropout"),
                  name=body if name is None else name, frame=frame,
                  meta={"body": body, "bodies": bodies, "length_unit": unit, "motive": md})


def write_motive_csv(path, traj: Trajectory, *, body: str = "RigidBody", length_unit: str = "Millimeters",
                     take_name: str = "optivib") -> None:
    """Write a minimal Motive-like CSV (layout of :func:`read_motive_csv`) with one rigid body.

    Columns: ``Frame, Time (Seconds)``, rotation ``X,Y,Z,W`` (quaternion **scalar-last**
    ``(qx, qy, qz, qw)``, 9 decimals), position ``X,Y,Z`` in ``length_unit`` (to 1e-9 m: 6 decimals in mm).
    Invalid samples are written with empty body cells, as Motive writes untracked frames (read back as
    ``"dropout"``).
    Not written: markers, ``Mean Marker Error``, the remaining Motive metadata.
    """
    from ..io import atomic_write

    if length_unit.lower() not in _MOTIVE_UNITS:
        raise OptivibError(f"length_unit {length_unit!r}: expected Millimeters, Centimeters or Meters")
    scale = _MOTIVE_UNITS[length_unit.lower()]
    pdig = {"millimeters": 6, "centimeters": 7, "meters": 9}[length_unit.lower()]  # always 1e-9 m
    n = traj.n
    dt = np.diff(traj.t_s)
    rate = 1.0 / float(np.median(dt)) if n > 1 else 0.0
    with atomic_write(path) as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["Format Version", "1.23", "Take Name", take_name, "Capture Frame Rate", f"{rate:.6f}",
                    "Export Frame Rate", f"{rate:.6f}", "Total Frames in Take", str(n),
                    "Total Exported Frames", str(n), "Rotation Type", "Quaternion", "Length Units", length_unit,
                    "Coordinate Space", "Global"])
        w.writerow([])
        w.writerow(["", "Type"] + ["Rigid Body"] * 7)
        w.writerow(["", "Name"] + [body] * 7)
        w.writerow(["", "ID"] + ["1"] * 7)
        w.writerow(["", ""] + ["Rotation"] * 4 + ["Position"] * 3)
        w.writerow(["Frame", "Time (Seconds)", "X", "Y", "Z", "W", "X", "Y", "Z"])
        for k in range(n):
            if traj.valid[k]:
                cells = [f"{v:.9f}" for v in traj.quat_xyzw[k]] + [f"{v / scale:.{pdig}f}" for v in traj.position_m[k]]
            else:
                cells = [""] * 7
            w.writerow([str(k), f"{traj.t_s[k]:.9f}", *cells])


# ----------------------------------------------------------------------------- generic CSV
_POS_UNITS = {"m": 1.0, "mm": 1e-3}


def _check_euler(euler: str) -> str:
    if not (isinstance(euler, str) and len(euler) == 3 and (set(euler) <= set("xyz") or set(euler) <= set("XYZ"))
            and euler[0] != euler[1] and euler[1] != euler[2]):
        raise OptivibError(f"euler={euler!r}: expected a SciPy Euler sequence such as 'xyz' (extrinsic) or 'ZYX' "
                           f"(intrinsic)")
    return euler


def _euler_order(euler: str) -> list[int]:
    """Column (0: rx, 1: ry, 2: rz) holding each angle of the sequence ``euler``: by axis letter for a
    Tait-Bryan sequence, positional for a proper Euler one."""
    if len(set(euler.lower())) == 3:
        return ["xyz".index(a) for a in euler.lower()]
    return [0, 1, 2]


def read_pose_csv(path, *, euler: str | None = None, name: str | None = None, frame: str = "world") -> Trajectory:
    """Read a generic pose CSV (comma separated, one header row; ``#`` comment lines skipped).

    Recognised columns (case-insensitive; others are ignored):

    * time ``t_s``;
    * position ``x_m, y_m, z_m`` or ``x_mm, y_mm, z_mm`` (converted to m) — so ``optivib kinematics``'
      output ``t_s,X_mm,Y_mm,Z_mm,qx,qy,qz,qw,within_limits,...`` is read directly (``within_limits`` is
      kept in ``meta["within_limits"]``; it does not invalidate samples);
    * orientation ``qx, qy, qz, qw`` (quaternion **scalar-last**), or Euler angles ``rx_deg, ry_deg, rz_deg``
      (or ``rx_rad, ...``) — then ``euler`` must give their SciPy sequence: lower case extrinsic
      (``"xyz"``: rotate about fixed x, then y, then z), upper case intrinsic (``"ZYX"``: yaw-pitch-roll);
      for a Tait-Bryan sequence (three different axes) ``rx`` is the angle about x, ``ry`` about y, ``rz``
      about z, whatever the order; for a proper Euler sequence (``"zxz"``) they are the 1st, 2nd and 3rd
      angle of the sequence (:func:`_euler_order`).  The returned quaternions are scalar-last
      ``(qx, qy, qz, qw)``;
    * optional ``valid`` (0/1) and ``reason`` (as :func:`write_pose_csv` writes).

    Empty pose cells make a sample invalid (reason from the ``reason`` column, else ``"missing"``).

    Raises
    ------
    OptivibError
        Missing columns, a row with the wrong number of fields or a non-numeric cell (naming line and
        column), Euler columns without ``euler``, times not strictly increasing, empty file.
    """
    from scipy.spatial.transform import Rotation

    text = _read_text(path)
    if next(csv_records(path, text, comment="#"), None) is None:
        raise OptivibError(f"{path}: empty file; expected a header row t_s,x_m,y_m,z_m,qx,qy,qz,qw")
    tab = read_csv_columns(path, text=text, comment="#", ragged="fit")
    hline, header = tab.header_line, tab.header
    cols = {c.strip().lower(): j for j, c in reversed(list(enumerate(header)))}

    def col(names, what):
        for nm in names:
            if nm in cols:
                return cols[nm]
        got = ", ".join(h.strip() for h in header)
        raise OptivibError(f"{path}: line {hline}: expected a column {what} (got {got})")

    ct = col(["t_s"], "t_s")
    pos_unit = next((u for u in _POS_UNITS if all(f"{a}_{u}" in cols for a in "xyz")), None)
    if pos_unit is None:
        raise OptivibError(f"{path}: line {hline}: expected position columns x_m,y_m,z_m or x_mm,y_mm,z_mm")
    cp = [cols[f"{a}_{pos_unit}"] for a in "xyz"]
    if all(f"q{a}" in cols for a in "xyzw"):
        cr, rot = [cols[f"q{a}"] for a in "xyzw"], "quat"
    else:
        ang_unit = next((u for u in ("deg", "rad") if all(f"r{a}_{u}" in cols for a in "xyz")), None)
        if ang_unit is None:
            raise OptivibError(f"{path}: line {hline}: expected orientation columns qx,qy,qz,qw or "
                               f"rx_deg,ry_deg,rz_deg")
        if euler is None:
            raise OptivibError(f"{path}: line {hline}: Euler-angle columns r*_{ang_unit} need the convention "
                               f"(euler='xyz' extrinsic or 'XYZ' intrinsic, SciPy sequence)")
        _check_euler(euler)
        cr, rot = [cols[f"r{a}_{ang_unit}"] for a in "xyz"], ang_unit
    cv, creason, cwl = cols.get("valid"), cols.get("reason"), cols.get("within_limits")
    names = header
    nf = len(header)
    tab.parse([names[j] for j in [ct, *([cv] if cv is not None else []), *cp, *cr]])
    n = len(tab)

    def is_bad(j):
        return mask_of(tab.bad(names[j]), n)

    # a sample with an empty pose cell is missing (its other pose cells are not read)
    empty = np.zeros(n, bool)
    for j in cp + cr:
        empty |= tab.blank(names[j])
    # the first bad row, and in it the first bad cell in reading order: width, time, valid, pose cells
    checks = [(tab.n_fields != nf, None), (tab.blank(names[ct]) | is_bad(ct), ct)]
    if cv is not None:
        checks.append((is_bad(cv), cv))
    checks += [(is_bad(j) & ~empty, j) for j in cp + cr]
    first = first_failure([m for m, _ in checks])
    if first is not None:
        i, j = first[0], checks[first[1]][1]
        line = int(tab.line[i])
        if j is None:
            raise OptivibError(f"{path}: line {line}: expected {nf} fields (as the header), got {tab.n_fields[i]}")
        _num(tab.cell(names[j], i), path, line, j + 1, "valid" if j == cv else names[j])

    t = tab.floats(names[ct])
    flagged = tab.floats(names[cv]) == 0 if cv is not None else np.zeros(n, bool)
    given = np.array([c.strip() for c in tab.text(names[creason])], dtype=object) if creason is not None \
        else np.full(n, "", dtype=object)
    reasons = np.full(n, "ok", dtype=object)
    reasons[flagged] = [g or "invalid" for g in given[flagged]]
    missing = empty & ~flagged
    reasons[missing] = [g if g not in ("", "ok") else "missing" for g in given[missing]]
    ok = ~(flagged | empty)
    P = np.column_stack([tab.floats(names[j]) for j in cp]) * _POS_UNITS[pos_unit]
    R = np.column_stack([tab.floats(names[j]) for j in cr])
    P[empty] = np.nan
    R[empty] = np.nan
    lines = tab.line
    wl = [c.strip() not in ("0", "false", "False") for c in tab.text(names[cwl])] if cwl is not None else []
    if rot == "quat":
        Q = R
    else:
        Q = np.full((len(ok), 4), np.nan)
        fin = ok & np.all(np.isfinite(R), axis=1)
        if fin.any():
            Q[fin] = Rotation.from_euler(euler, R[fin][:, _euler_order(euler)], degrees=(rot == "deg")).as_quat()
    meta = {"euler": euler} if rot != "quat" else {}
    if cwl is not None:
        meta["within_limits"] = np.array(wl, bool)
    return _build(path, "csv", t, P, Q, lines, valid=ok, reasons=reasons, name=name, frame=frame,
                  default_name=Path(path).stem, meta=meta)


def write_pose_csv(path, traj: Trajectory, *, euler: str | None = None) -> None:
    """Write ``traj`` as a generic pose CSV.

    Columns ``t_s,x_m,y_m,z_m,qx,qy,qz,qw,valid,reason`` (quaternion **scalar-last**, 9 decimals; t and
    positions 9 decimals), or with ``euler`` (SciPy sequence, lower case extrinsic / upper case intrinsic)
    ``t_s,x_m,y_m,z_m,rx_deg,ry_deg,rz_deg,valid,reason`` (deg, 9 decimals; ``rx`` about x etc., see
    :func:`read_pose_csv`).
    Invalid samples have empty pose cells, ``valid`` 0 and their reason, so they read back unchanged.
    """
    from ..io import atomic_write

    if euler is not None:
        _check_euler(euler)
        rot = np.empty((traj.n, 3))
        rot[:, _euler_order(euler)] = traj.euler_deg(euler)
        rcols = ["rx_deg", "ry_deg", "rz_deg"]
    else:
        rot = traj.quat_xyzw
        rcols = ["qx", "qy", "qz", "qw"]
    with atomic_write(path) as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["t_s", "x_m", "y_m", "z_m", *rcols, "valid", "reason"])
        for k in range(traj.n):
            if traj.valid[k]:
                cells = [f"{v:.9f}" for v in traj.position_m[k]] + [f"{v:.9f}" for v in rot[k]]
            else:
                cells = [""] * (3 + len(rcols))
            w.writerow([f"{traj.t_s[k]:.9f}", *cells, int(bool(traj.valid[k])), traj.reason[k]])


# ----------------------------------------------------------------------------- EuRoC / ASL
def read_euroc(path, *, name: str | None = None, frame: str = "world") -> Trajectory:
    """Read an EuRoC / ASL pose CSV (``state_groundtruth_estimate0/data.csv``, ``vicon0/data.csv``,
    ``leica0/data.csv``, and estimates written in that layout).

    The first line is the header, starting with ``#``: ``#timestamp [ns], p_RS_R_x [m], p_RS_R_y [m],
    p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], ...``.  The time is in **nanoseconds**;
    the position columns are the first three named ``p_*_x``, ``p_*_y``, ``p_*_z`` (m), the quaternion
    the ``q_*_w``, ``q_*_x``, ``q_*_y``, ``q_*_z`` ones, **scalar first** in the file (returned
    scalar-last, as everywhere in optivib).  Other columns (velocity, biases) are ignored; a leica0 file
    (position only) gives identity orientations flagged ``valid=False`` with reason ``"no_orientation"``.

    Raises
    ------
    OptivibError
        No ``#timestamp`` header or no position columns (naming what was found), a row with another
        number of fields than the header, a non-numeric field (line and column), times out of order.
    """
    text = _read_text(path)
    lines_all = text.splitlines()
    head_i = next((i for i, ln in enumerate(lines_all) if ln.strip()), None)
    if head_i is None:
        raise OptivibError(f"{path}: empty file; expected an EuRoC CSV")
    head = [c.strip().lstrip("#").split("[")[0].strip() for c in lines_all[head_i].split(",")]
    if not lines_all[head_i].lstrip().startswith("#") or not head[0].startswith("timestamp"):
        raise OptivibError(f"{path}: line {head_i + 1}: expected an EuRoC header '#timestamp [ns], p_..._x [m], "
                           f"...', got {lines_all[head_i].strip()[:60]!r}")

    def col(prefix, axis):
        return next((j for j, h in enumerate(head) if h.startswith(prefix) and h.endswith("_" + axis)), None)

    pc = [col("p_", a) for a in "xyz"]
    qc = [col("q_", a) for a in "xyzw"]
    if None in pc:
        raise OptivibError(f"{path}: line {head_i + 1}: expected position columns p_*_x, p_*_y, p_*_z; the header "
                           f"has {', '.join(head)}")
    has_q = None not in qc
    fields, lines = [], []
    for i, raw in enumerate(lines_all[head_i + 1:], head_i + 2):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        f = s.split(",")
        if len(f) != len(head):
            raise OptivibError(f"{path}: line {i}: expected {len(head)} fields (as the header), got {len(f)}")
        fields.append(f)
        lines.append(i)
    if not lines:
        raise OptivibError(f"{path}: no poses found (a header only?)")
    # ns since the epoch, exactly; as float64 s: ~0.2 us steps, far below any pose rate
    _, t = ns_stamps_s([f[0] for f in fields], lambda k, c: f"{path}: line {lines[k]}, column 1 (timestamp [ns])")
    cols = (*pc, *(qc if has_q else ()))
    rows = [[_num(f[j], path, i, j + 1, head[j]) for j in cols] for f, i in zip(fields, lines)]
    a = np.array(rows, float)
    q = a[:, 3:7] if has_q else np.tile([0.0, 0.0, 0.0, 1.0], (a.shape[0], 1))
    valid = None if has_q else np.zeros(a.shape[0], bool)
    reasons = None if has_q else np.full(a.shape[0], "no_orientation", dtype=object)
    return _build(path, "euroc", t, a[:, 0:3], q, lines, valid=valid, reasons=reasons, name=name, frame=frame,
                  default_name=Path(path).parent.name or Path(path).stem, meta={"time_unit_in_file": "ns"})


# ----------------------------------------------------------------------------- dispatcher
FORMATS = ("auto", "tum", "kitti", "motive", "csv", "euroc")


def _sniff(path) -> str:
    text = _read_text(path)
    for raw in text.splitlines():
        s = raw.strip()
        if s.startswith("#timestamp") and "," in s:
            return "euroc"
        if not s or s.startswith("#"):
            continue
        if s.startswith("Format Version"):
            return "motive"
        if "," in s:
            return "csv"
        nf = len(s.split())
        if nf == 8:
            return "tum"
        if nf == 12:
            return "kitti"
        raise OptivibError(f"{path}: cannot tell the format from its first line ({nf} fields); expected TUM (8), "
                           f"KITTI (12), Motive CSV or a pose CSV (pass format=)")
    raise OptivibError(f"{path}: empty file; expected a pose trajectory")


def read_trajectory(path, *, format: str = "auto", times_path=None, **kwargs) -> Trajectory:
    """Read a pose trajectory in any supported format (quaternions **scalar-last** ``(qx, qy, qz, qw)``).

    Parameters
    ----------
    format : {"auto", "tum", "kitti", "motive", "csv", "euroc"}
        ``"auto"`` looks at the content: a header ``#timestamp,...`` is EuRoC/ASL, a first line
        ``Format Version,...`` Motive, a comma-separated one a pose CSV, 8 whitespace-separated fields
        TUM, 12 KITTI.
    times_path : path-like, optional
        KITTI times file (default: ``times.txt`` next to ``path`` if it exists; without one, the pose
        number is the time, ``meta["time_from"] == "index"``: such files pair by index).
    **kwargs
        Passed to the reader (``name``, ``frame``, ``body``, ``euler``, ...).

    Notes
    -----
    ``path`` may also be ``BAG#TOPIC`` (ROS1 ``.bag``, ROS2 folder, ``.db3``, ``.mcap``; TF topics as
    ``BAG#/tf:PARENT->CHILD``): :func:`optivib.pose._ros.read_ros_trajectory`.
    """
    from ..io._rosbag import split_ros_spec
    from ._ros import read_ros_trajectory

    ros = split_ros_spec(path)
    if ros is not None:
        return read_ros_trajectory(ros[0], ros[1], chain=ros[2], **kwargs)
    if format not in FORMATS:
        raise OptivibError(f"format={format!r}: expected one of {', '.join(FORMATS)}")
    fmt = _sniff(path) if format == "auto" else format
    if fmt == "tum":
        return read_tum(path, **kwargs)
    if fmt == "kitti":
        if times_path is None and Path(path).with_name("times.txt").is_file():
            times_path = Path(path).with_name("times.txt")
        return read_kitti(path, times_path, **kwargs)
    if fmt == "motive":
        return read_motive_csv(path, **kwargs)
    if fmt == "euroc":
        return read_euroc(path, **kwargs)
    return read_pose_csv(path, **kwargs)

