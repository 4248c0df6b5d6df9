"""Errors of a measured target trajectory against ground truth.

:func:`compare_to_truth` lines a measurement (``targets.csv``, a
:class:`~optivib.track.Tracks` or a :class:`~optivib.measure.MeasureResult`)
up with the truth (the CSV of :func:`optivib.synth.write_ground_truth`, or
the :class:`~optivib.synth.Scene` itself) frame by frame and summarises the
error per axis: bias, RMS, RMS about the mean, maximum, and whether the
reported sigma describes the error (the standard deviation of ``error/sigma``,
1 for an honest sigma).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._errors import OptivibError

__all__ = ["Comparison", "compare_to_truth"]

_QUANTITIES = ("displacement", "position")
_UNITS = ("px", "mm")


@dataclass(frozen=True)
class Comparison:
    """Result of :func:`compare_to_truth`: errors of a measured target trajectory, per axis ``(x, y)``.

    All per-axis statistics use only the valid frames (``valid``).  Arrays
    are read-only.

    Attributes
    ----------
    quantity : {"displacement", "position"}
        What was compared.
    unit : {"px", "mm"}
        Unit of ``error``, ``sigma`` and the statistics.
    target : str
        Target name.
    reference_frame : int
        Frame the displacements are relative to (the first measured frame;
        the truth is re-referenced to it).
    frame : (n_frames,) int ndarray
        Measured frames, ascending.
    t_s : (n_frames,) ndarray
        Their times, s (from the measurement).
    error : (n_frames, 2) ndarray
        ``measured - truth``, NaN where not valid.
    sigma : (n_frames,) ndarray
        Reported standard deviation per coordinate, NaN where not valid.
    valid : (n_frames,) bool ndarray
        Measured valid, with finite value and sigma.
    n_valid : int
    fraction_valid : float
        ``n_valid / n_frames`` (of the measured frames).
    bias : (2,) ndarray
        Mean error.  For displacements it is the error of the reference
        frame itself (the datum), common to all frames.
    rms : (2,) ndarray
        Root-mean-square error, ``sqrt(bias**2 + rms_about_mean**2)``.
    rms_about_mean : (2,) ndarray
        Standard deviation of the error (population, ``ddof=0``): the
        frame-to-frame scatter without the datum offset.
    max_abs : (2,) ndarray
        Largest absolute error.
    sigma_honesty : (2,) ndarray
        Standard deviation of ``error / sigma`` over frames with ``sigma > 0``
        (``ddof=0``): 1 when the reported sigma matches the scatter, above 1
        when it is optimistic.  NaN when no sigma is positive (e.g. truth
        compared with itself).
    median_sigma : float
        Median reported sigma.
    """

    quantity: str
    unit: str
    target: str
    reference_frame: int
    frame: np.ndarray
    t_s: np.ndarray
    error: np.ndarray
    sigma: np.ndarray
    valid: np.ndarray
    n_valid: int
    fraction_valid: float
    bias: np.ndarray
    rms: np.ndarray
    rms_about_mean: np.ndarray
    max_abs: np.ndarray
    sigma_honesty: np.ndarray
    median_sigma: float

    def __post_init__(self):
        for name in ("frame", "t_s", "error", "sigma", "valid", "bias", "rms", "rms_about_mean", "max_abs",
                     "sigma_honesty"):
            arr = np.array(getattr(self, name))
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def n_frames(self) -> int:
        return int(self.frame.shape[0])

    def to_markdown(self, digits: int = 4) -> str:
        """A Markdown table of the statistics, one row per axis (numbers to ``digits`` significant digits).

        Examples
        --------
        >>> import numpy as np
        >>> from optivib.synth import CheckerboardTarget, Scene
        >>> sc = Scene((60, 80), (CheckerboardTarget((40.0, 30.0)),), n_frames=3)
        >>> print(compare_to_truth(sc, sc).to_markdown())  # doctest: +NORMALIZE_WHITESPACE
        | axis | bias (px) | RMS error (px) | RMS about mean (px) | max abs error (px) | median σ (px) | σ-honesty std(e/σ) | fraction valid |
        |---|---|---|---|---|---|---|---|
        | x | 0 | 0 | 0 | 0 | 0 | nan | 1 (3/3) |
        | y | 0 | 0 | 0 | 0 | 0 | nan | 1 (3/3) |
        """
        u = self.unit

        def g(v) -> str:
            v = float(v)
            return "nan" if not math.isfinite(v) else f"{v:.{digits}g}"

        head = (f"| axis | bias ({u}) | RMS error ({u}) | RMS about mean ({u}) | max abs error ({u}) "
                f"| median σ ({u}) | σ-honesty std(e/σ) | fraction valid |")
        lines = [head, "|" + "---|" * 8]
        for a, name in enumerate("xy"):
            lines.append(f"| {name} | {g(self.bias[a])} | {g(self.rms[a])} | {g(self.rms_about_mean[a])} "
                         f"| {g(self.max_abs[a])} | {g(self.median_sigma)} | {g(self.sigma_honesty[a])} "
                         f"| {g(self.fraction_valid)} ({self.n_valid}/{self.n_frames}) |")
        return "\n".join(lines)


@dataclass(frozen=True)
class _Track:
    """One target's rows, sorted by frame (internal)."""

    target: str
    frame: np.ndarray
    t_s: np.ndarray
    xy_px: np.ndarray
    dxy_px: np.ndarray
    sigma_px: np.ndarray
    valid: np.ndarray
    dxy_mm: np.ndarray | None = None
    sigma_mm: np.ndarray | None = None


def compare_to_truth(measured, truth, *, unit: str = "px", quantity: str = "displacement",
                     target: str | None = None, mm_per_px: float | None = None) -> Comparison:
    """Compare a measured target trajectory with the ground truth, frame by frame.

    Parameters
    ----------
    measured : path, Tracks or MeasureResult
        A ``targets.csv`` written by ``optivib track`` / :func:`optivib.measure.measure_video`,
        the :class:`~optivib.track.Tracks`, or the :class:`~optivib.measure.MeasureResult`
        (which adds the mm columns).
    truth : path or Scene
        The CSV of :func:`optivib.synth.write_ground_truth` (same schema), or
        the :class:`~optivib.synth.Scene` itself.
    unit : {"px", "mm"}, default "px"
        Compare the pixel columns or the mm columns (``dx_mm, dy_mm,
        sigma_mm``).  For mm, both sides need them (a Scene truth needs
        ``mm_per_px``).
    quantity : {"displacement", "position"}, default "displacement"
        ``dx, dy`` (relative to the first measured frame) or the absolute
        position ``x_px, y_px`` (px only).
    target : str, optional
        Target name; needed when a CSV holds several.  For a Scene truth the
        target of that name (default: its only target, or the first).
    mm_per_px : float, optional
        Scale for a Scene truth in mm.

    Returns
    -------
    Comparison

    Raises
    ------
    OptivibError
        A file missing or without the needed columns, an unknown target,
        measured frames that are not in the truth, or bad ``unit``/``quantity``.

    Notes
    -----
    *Datum.*  The tracker's displacements are relative to its reference
    (the first frame it reads), whose own position error is therefore
    common to every frame: it appears as ``bias``.  The truth is
    re-referenced to the same frame, so ``rms_about_mean`` is the
    frame-to-frame error and ``rms`` includes the datum offset.

    *Honesty.*  ``sigma_honesty = std(error / sigma)``.  An honest sigma
    gives 1 (within ``1/sqrt(2 n)`` for ``n`` independent frames); a value
    of 3 means the errors are three times larger than reported.

    Examples
    --------
    A measurement with a constant 0.1 px offset and alternating +-0.02 px
    errors, reported with sigma 0.02 px:

    >>> import numpy as np
    >>> from optivib.synth import CheckerboardTarget, Scene
    >>> from optivib.track import Tracks
    >>> sc = Scene((60, 80), (CheckerboardTarget((40.0, 30.0)),), n_frames=4)
    >>> e = 0.1 + 0.02 * np.array([1, -1, 1, -1.0])
    >>> tr = Tracks("marker", np.arange(4), sc.t_s, np.zeros((1, 2)), np.zeros((4, 1, 2)),
    ...             np.zeros((4, 1)), np.ones((4, 1), bool), np.zeros((4, 1), int),
    ...             np.array([40.0, 30.0]), np.c_[e, np.zeros(4)], np.tile(np.eye(2) * 0.02**2, (4, 1, 1)),
    ...             np.ones(4, bool), np.zeros(4, int), (3, 3), 20.0)
    >>> c = compare_to_truth(tr, sc, quantity="position")
    >>> np.round(c.bias, 6).tolist(), np.round(c.rms_about_mean, 6).tolist(), np.round(c.sigma_honesty, 6).tolist()
    ([0.1, 0.0], [0.02, 0.0], [1.0, 0.0])
    """
    if unit not in _UNITS:
        raise OptivibError(f"unit {unit!r}: expected 'px' or 'mm'")
    if quantity not in _QUANTITIES:
        raise OptivibError(f"quantity {quantity!r}: expected 'displacement' or 'position'")
    if quantity == "position" and unit == "mm":
        raise OptivibError("quantity 'position' is compared in px only (the mm columns are displacements)")
    m = _as_track(measured, target, mm_per_px=None, what="measured")
    t = _as_track(truth, target if target is not None else m.target, mm_per_px=mm_per_px, what="truth")
    if m.frame.size == 0:
        raise OptivibError("measured: no frames to compare")
    pos = {int(f): i for i, f in enumerate(t.frame)}
    missing = [int(f) for f in m.frame if int(f) not in pos]
    if missing:
        raise OptivibError(f"truth: has no row for measured frame(s) {_ranges(missing)}; "
                           f"truth covers frames {int(t.frame.min())}..{int(t.frame.max())}")
    idx = np.array([pos[int(f)] for f in m.frame])
    ref = int(m.frame[0])
    if unit == "mm":
        for side, tr in (("measured", m), ("truth", t)):
            if tr.dxy_mm is None:
                raise OptivibError(f"{side}: no mm columns (dx_mm, dy_mm, sigma_mm); compare in px, or "
                                   "measure with a scale" + (" / pass mm_per_px" if side == "truth" else ""))
        val, sig = m.dxy_mm, m.sigma_mm
        tv = t.dxy_mm[idx] - t.dxy_mm[idx[0]]
    elif quantity == "displacement":
        val, sig = m.dxy_px, m.sigma_px
        tv = t.dxy_px[idx] - t.dxy_px[idx[0]]
    else:
        val, sig = m.xy_px, m.sigma_px
        tv = t.xy_px[idx]
    err = val - tv
    valid = m.valid & np.all(np.isfinite(err), axis=1) & np.isfinite(sig)
    err = np.where(valid[:, None], err, np.nan)
    sig = np.where(valid, sig, np.nan)
    n_valid = int(valid.sum())
    e = err[valid]
    s = sig[valid]
    if n_valid:
        bias = e.mean(axis=0)
        rms = np.sqrt(np.mean(e ** 2, axis=0))
        about = e.std(axis=0)
        mx = np.abs(e).max(axis=0)
        pos_sig = s > 0
        honesty = (np.std(e[pos_sig] / s[pos_sig, None], axis=0) if pos_sig.any() else np.full(2, np.nan))
        med = float(np.median(s))
    else:
        bias = rms = about = mx = honesty = np.full(2, np.nan)
        med = float("nan")
    return Comparison(quantity=quantity, unit=unit, target=m.target, reference_frame=ref, frame=m.frame,
                      t_s=m.t_s, error=err, sigma=sig, valid=valid, n_valid=n_valid,
                      fraction_valid=n_valid / m.frame.size, bias=bias, rms=rms, rms_about_mean=about,
                      max_abs=mx, sigma_honesty=honesty, median_sigma=med)


def _ranges(frames: list[int]) -> str:
    """``[3, 4, 5, 9]`` -> ``"3-5, 9"`` (at most 4 ranges shown)."""
    out = []
    start = prev = frames[0]
    for f in frames[1:] + [None]:
        if f is not None and f == prev + 1:
            prev = f
            continue
        out.append(f"{start}" if start == prev else f"{start}-{prev}")
        if f is not None:
            start = prev = f
    return ", ".join(out[:4]) + (", ..." if len(out) > 4 else "")


def _sorted(tr: _Track) -> _Track:
    order = np.argsort(tr.frame, kind="stable")
    if np.any(np.diff(tr.frame[order]) == 0):
        raise OptivibError(f"target {tr.target!r}: duplicate frame numbers")
    fields = {k: (v[order] if isinstance(v, np.ndarray) else v) for k, v in tr.__dict__.items()}
    return _Track(**fields)


def _as_track(obj, target: str | None, *, mm_per_px: float | None, what: str) -> _Track:
    from ..synth import Scene
    from ..track import Tracks

    if isinstance(obj, (str, os.PathLike)):
        return _sorted(_read_csv(Path(obj), target))
    if isinstance(obj, Scene):
        names = [tg.name for tg in obj.targets]
        i = names.index(target) if target in names else 0
        xy = obj.target_xy_px(i)
        n = obj.n_frames
        d = xy - xy[0]
        mm = None if mm_per_px is None else d * float(mm_per_px)
        return _Track(names[i], np.arange(n), obj.t_s, xy, d, np.zeros(n), np.ones(n, bool),
                      mm, None if mm is None else np.zeros(n))
    tracks, disp = obj, None
    if not isinstance(obj, Tracks) and hasattr(obj, "tracks"):  # MeasureResult: one entry per target
        names = [t.target for t in obj.tracks]
        i = names.index(target) if target in names else 0
        tracks, disp = obj.tracks[i], obj.displacement[i]
    if not isinstance(tracks, Tracks):
        raise OptivibError(f"{what}: expected a targets.csv path, Tracks, MeasureResult or Scene, "
                           f"got {type(obj).__name__}")
    valid = np.asarray(tracks.target_valid, bool)
    dmm = smm = None
    if disp is not None:
        dmm = np.asarray(disp.target_dxy_mm, float)
        smm = np.asarray(disp.target_sigma_mm, float)
        valid = valid & np.asarray(disp.target_valid, bool)
    return _sorted(_Track(tracks.target, np.asarray(tracks.frame, np.int64), np.asarray(tracks.t_s, float),
                          np.asarray(tracks.target_xy_px, float), np.asarray(tracks.target_dxy_px, float),
                          np.asarray(tracks.target_sigma_px, float), valid, dmm, smm))


_NEEDED = ("frame", "t_s", "x_px", "y_px", "dx_px", "dy_px", "sigma_px", "valid")


def _read_csv(path: Path, target: str | None) -> _Track:
    """The rows of one target of a ``targets.csv``-like file."""
    from ..io._csvfile import read_csv_columns

    if not path.is_file():
        raise OptivibError(f"{path}: file not found" if not path.exists() else f"{path}: not a file")
    tab = read_csv_columns(path)
    header = tab.header
    missing = [c for c in _NEEDED if c not in header]
    if missing:
        raise OptivibError(f"{path}: no column {', '.join(missing)}; available: {', '.join(header) or 'none'}")
    has_mm = all(c in header for c in ("dx_mm", "dy_mm", "sigma_mm"))
    numeric = [c for c in _NEEDED if c != "valid"] + (["dx_mm", "dy_mm", "sigma_mm"] if has_mm else [])
    tab.parse(numeric)
    rows = np.arange(len(tab))
    if "target" in header:
        groups = tab.groups("target")
        names = list(groups)
        if target is None:
            if len(names) > 1:
                raise OptivibError(f"{path}: holds targets {', '.join(names)}; choose one (target=)")
            chosen = names[0] if names else "marker"
        else:
            if target not in names:
                raise OptivibError(f"{path}: no target {target!r}; targets in the file: {', '.join(names)}")
            chosen = target
        rows = groups[chosen] if names else rows
    else:
        chosen = target or "marker"

    def num(name):
        bad = rows[tab.blank(name)[rows]]  # an empty cell is not a number here
        bad = np.union1d(bad, np.intersect1d(tab.bad(name), rows))
        if bad.size:
            i = int(bad[0])
            raise OptivibError(f"{path} line {tab.line[i]}: column {name!r} is {tab.cell(name, i)!r}, "
                               "expected a number")
        return tab.floats(name)[rows]

    frame = num("frame")
    if not np.all(np.isfinite(frame) & (frame == np.round(frame))):
        raise OptivibError(f"{path}: column 'frame' must hold integers")
    valid_cells = tab.text("valid")
    valid_text = [valid_cells[i].strip().lower() for i in rows]
    bad = sorted(set(valid_text) - {"0", "1", "true", "false"})
    if bad:
        raise OptivibError(f"{path}: column 'valid' is {bad[0]!r}; expected 1 or 0")
    valid = np.array([v in ("1", "true") for v in valid_text], dtype=bool)
    return _Track(chosen, frame.astype(np.int64), num("t_s"), np.c_[num("x_px"), num("y_px")],
                  np.c_[num("dx_px"), num("dy_px")], num("sigma_px"), valid,
                  np.c_[num("dx_mm"), num("dy_mm")] if has_mm else None, num("sigma_mm") if has_mm else None)
