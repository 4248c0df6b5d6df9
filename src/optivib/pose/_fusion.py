"""Redundant 6-DOF pose fusion with fallback (Mäkinen et al., Section III-F / Fig. 4, Eq. 3-4).

Several pose sources (e.g. SLAM and marker tracking) are brought onto one time
base (:func:`resample`), their error variances are estimated per DOF against
a reference over a calibration window (:func:`weights_from_reference`, as the
paper does) or taken from each source's own covariance
(:func:`weights_from_covariance`), and :func:`fuse` combines, per sample, the
sources that are available:

* all available -> confidence-weighted averaging (state ``"FUSED"``);
* a subset of two or more -> the same with the weights renormalised over the
  subset (state ``"A+B"``, upper-case source names joined by ``+``);
* exactly one -> that source alone (state ``"<NAME>_ONLY"``);
* none -> ``"HALT"`` (NaN pose; the manipulator would be stopped).

Confidence-weighted averaging (Eq. 3-4).  Per DOF ``d`` with source variances
``s_i^2``, the weights are

    w_i = (1 / s_i^2) / sum_j (1 / s_j^2)

and the fused variance is ``1 / sum_j (1 / s_j^2)`` (minimal for independent,
zero-mean errors).  Eq. 4 of the paper prints ``W_i = (1/s_i^2) sum_j
(1/s_j^2)`` -- a product -- which is a misprint: the sum must divide, or the
weights would not add up to one (the paper's own Table III weights do sum to
one per DOF).

Orientation errors use the rotation-vector convention of
:class:`~optivib.pose.Trajectory` covariances: the error of ``R`` against
``R_ref`` is ``e = log(R R_ref^T)`` (a small rotation applied in the frame,
``R = exp([e]x) R_ref``), which equals ``R_ref log(R_ref^T R)``, i.e. the
body-frame error ``log(R_ref^T R)`` expressed in the reference frame.  Euler
angles are never averaged.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from .._errors import OptivibError
from ._trajectory import Trajectory

logger = logging.getLogger(__name__)

__all__ = ["FusedPose", "Weights", "cov_trace_below", "fuse", "resample", "rotation_error",
           "weights_from_covariance", "weights_from_reference", "DOF_NAMES"]

#: the 6-DOF order used by variances and weights
DOF_NAMES = ("x", "y", "z", "rx", "ry", "rz")

#: relative tolerance on time comparisons (a target time equal to a source sample up to rounding)
_T_EPS = 1e-9


def _ro(a, dtype=float):
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


def _rot(q):
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(q, float).reshape(-1, 4))


def rotation_error(quat_xyzw, quat_ref_xyzw) -> np.ndarray:
    """Rotation-vector error ``log(R R_ref^T)`` (rad, ``(n, 3)``) of orientations against a reference.

    This is the body-frame error ``log(R_ref^T R)`` expressed in the reference
    frame (module docstring); its components are the small rotations about
    the frame's x, y, z axes (the paper's ``gamma_x, gamma_y, gamma_z``).
    """
    r = _rot(quat_xyzw)
    r_ref = _rot(quat_ref_xyzw)
    return (r * r_ref.inv()).as_rotvec().reshape(-1, 3)


# --------------------------------------------------------------------------- resampling


def resample(traj: Trajectory, t_s, *, max_age_s: float | None = None,
             max_gap_s: float | None = None) -> Trajectory:
    """Poses of ``traj`` at the times ``t_s``.

    Positions are interpolated linearly and orientations by slerp between the
    two bracketing *valid* source samples; a covariance is interpolated
    linearly element by element.

    Parameters
    ----------
    traj : Trajectory
    t_s : (m,) array_like
        New times, s, strictly increasing.
    max_age_s : float, optional
        A new sample whose nearest valid source sample is more than this far
        away in time is invalid with reason ``"stale"``.
    max_gap_s : float, optional
        A new sample inside a gap between consecutive valid source samples
        longer than this is invalid with reason ``"dropout"`` (a time equal to
        a source sample is never inside a gap).

    Returns
    -------
    Trajectory
        Same name, frame and meta; reason ``"outside"`` before the first or
        after the last valid source sample.  Precedence: outside, dropout,
        stale.

    Raises
    ------
    OptivibError
        Non-increasing ``t_s`` or a negative ``max_age_s`` / ``max_gap_s``.
    """
    t = np.asarray(t_s, float).reshape(-1)
    m = t.size
    if m and (np.any(np.diff(t) <= 0) or not np.all(np.isfinite(t))):
        raise OptivibError(f"resample {traj.name or '?'}: new times must be finite and strictly increasing")
    for name, v in (("max_age_s", max_age_s), ("max_gap_s", max_gap_s)):
        if v is not None and not (np.isfinite(v) and v >= 0):
            raise OptivibError(f"resample: {name} {v!r}: expected a time >= 0 in s")
    pos = np.full((m, 3), np.nan)
    quat = np.full((m, 4), np.nan)
    valid = np.zeros(m, bool)
    reason = np.full(m, "outside", dtype=object)
    cov = None if traj.cov is None else np.full((m, 6, 6), np.nan)
    src = np.flatnonzero(traj.valid)
    if src.size == 0 or m == 0:
        if src.size == 0:
            reason[:] = "no_valid_source_sample"
        return Trajectory(t_s=t, position_m=pos, quat_xyzw=quat, valid=valid, reason=reason, frame=traj.frame,
                          name=traj.name, cov=cov, meta=dict(traj.meta))
    ts = traj.t_s[src]
    scale = max(1.0, float(np.max(np.abs(ts))))
    eps = _T_EPS * scale
    inside = (t >= ts[0] - eps) & (t <= ts[-1] + eps)
    # bracketing interval [ts[i], ts[i+1]] (i = n-1 only for a single sample)
    i = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, max(ts.size - 2, 0))
    j = np.minimum(i + 1, ts.size - 1)
    dt = ts[j] - ts[i]
    alpha = np.where(dt > 0, (t - ts[i]) / np.where(dt > 0, dt, 1.0), 0.0)
    alpha = np.clip(alpha, 0.0, 1.0)
    on_sample = (np.abs(t - ts[i]) <= eps) | (np.abs(t - ts[j]) <= eps)
    age = np.minimum(np.abs(t - ts[i]), np.abs(t - ts[j]))
    ok = inside.copy()
    if max_gap_s is not None:
        gap = inside & ~on_sample & (dt > max_gap_s)
        reason[gap] = "dropout"
        ok &= ~gap
    if max_age_s is not None:
        stale = ok & (age > max_age_s + eps)
        reason[stale] = "stale"
        ok &= ~stale
    reason[ok] = "ok"
    valid[:] = ok
    if ok.any():
        ii, jj, a = src[i[ok]], src[j[ok]], alpha[ok]
        p0, p1 = traj.position_m[ii], traj.position_m[jj]
        pos[ok] = p0 + a[:, None] * (p1 - p0)
        r0, r1 = _rot(traj.quat_xyzw[ii]), _rot(traj.quat_xyzw[jj])
        from scipy.spatial.transform import Rotation

        dr = (r0.inv() * r1).as_rotvec()
        quat[ok] = (r0 * Rotation.from_rotvec(a[:, None] * dr)).as_quat()
        if cov is not None:
            c0, c1 = traj.cov[ii], traj.cov[jj]
            cov[ok] = c0 + a[:, None, None] * (c1 - c0)
    return Trajectory(t_s=t, position_m=pos, quat_xyzw=quat, valid=valid, reason=reason, frame=traj.frame,
                      name=traj.name, cov=cov, meta=dict(traj.meta))


# --------------------------------------------------------------------------- weights


def _source_names(sources: Sequence[Trajectory]) -> tuple[str, ...]:
    names = tuple(s.name or f"source{k + 1}" for k, s in enumerate(sources))
    if len(set(n.upper() for n in names)) != len(names):
        raise OptivibError(f"source names must be unique (case-insensitive), got {', '.join(names)}")
    return names


@dataclass(frozen=True)
class Weights:
    """Per-source, per-DOF error variances and the confidence weights they give (Eq. 4, corrected).

    Attributes
    ----------
    names : tuple of str
        Source names, in the order of the rows.
    variance : (n_sources, 6) ndarray
        Error variance per DOF (order :data:`DOF_NAMES`), m^2 and rad^2.
    method : str
        ``"reference"``, ``"covariance"`` or ``"given"``.
    n_samples : (n_sources,) ndarray of int
        Samples each variance was estimated from (0 for given variances).
    window_s : (t0, t1) or None
        Calibration window of :func:`weights_from_reference`.
    """

    names: tuple
    variance: np.ndarray
    method: str = "given"
    n_samples: np.ndarray | None = None
    window_s: tuple | None = None

    def __post_init__(self):
        names = tuple(str(n) for n in self.names)
        v = np.asarray(self.variance, float).reshape(len(names), 6)
        if not np.all(np.isfinite(v)) or np.any(v <= 0):
            k = int(np.flatnonzero(~(np.isfinite(v) & (v > 0)).all(axis=1))[0])
            raise OptivibError(f"weights: source {names[k]}: variances must be finite and > 0, got "
                               f"{', '.join(f'{x:.3g}' for x in v[k])}")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "variance", _ro(v))
        ns = np.zeros(len(names), int) if self.n_samples is None else np.asarray(self.n_samples, int)
        object.__setattr__(self, "n_samples", _ro(ns.reshape(len(names)), int))

    @classmethod
    def from_variances(cls, names, variance) -> "Weights":
        """Weights from given per-source, per-DOF variances (m^2, rad^2)."""
        return cls(names=tuple(names), variance=variance, method="given")

    @classmethod
    def from_sigmas(cls, names, sigma) -> "Weights":
        """Weights from given per-source, per-DOF standard deviations (m, rad)."""
        return cls(names=tuple(names), variance=np.asarray(sigma, float) ** 2, method="given")

    @property
    def weights(self) -> np.ndarray:
        """``(n_sources, 6)``: ``w_i = (1/s_i^2) / sum_j (1/s_j^2)`` per DOF (columns sum to one)."""
        inv = 1.0 / self.variance
        return inv / inv.sum(axis=0)

    @property
    def fused_variance(self) -> np.ndarray:
        """``(6,)``: ``1 / sum_j (1/s_j^2)``, the variance of the fusion of all sources."""
        return 1.0 / (1.0 / self.variance).sum(axis=0)

    def index(self, name: str) -> int:
        for k, n in enumerate(self.names):
            if n == name:
                return k
        raise OptivibError(f"weights: no source named {name!r} (have {', '.join(self.names)})")

    def to_markdown(self) -> str:
        """Weight table like the paper's Table III (rows: sources; columns: x, y, z, gamma_x, gamma_y, gamma_z)."""
        cols = ["x", "y", "z", "gamma_x", "gamma_y", "gamma_z"]
        lines = ["| W_i | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
        for n, w in zip(self.names, self.weights):
            lines.append(f"| {n} | " + " | ".join(f"{x:.4f}" for x in w) + " |")
        return "\n".join(lines) + "\n"

    def to_dict(self) -> dict:
        return {"method": self.method, "names": list(self.names),
                "window_s": None if self.window_s is None else [float(x) for x in self.window_s],
                "n_samples": [int(x) for x in self.n_samples],
                "sigma": {n: dict(zip(("x_m", "y_m", "z_m", "rx_rad", "ry_rad", "rz_rad"),
                                      map(float, np.sqrt(v)))) for n, v in zip(self.names, self.variance)},
                "weights": {n: dict(zip(DOF_NAMES, map(float, w))) for n, w in zip(self.names, self.weights)}}


def pose_error_samples(traj: Trajectory, reference: Trajectory, *, window=None):
    """Errors of ``traj`` against ``reference`` (interpolated) at ``traj``'s valid times.

    Returns
    -------
    t_s : (k,) ndarray
    err : (k, 6) ndarray
        Position error ``p - p_ref`` (m) and rotation-vector error
        :func:`rotation_error` (rad).
    """
    m = traj.valid.copy()
    if window is not None:
        t0, t1 = window
        m &= (traj.t_s >= t0) & (traj.t_s <= t1)
    i, p_ref, q_ref = interpolated_pairs(traj, reference, np.flatnonzero(m))
    err = np.empty((i.size, 6))
    err[:, :3] = traj.position_m[i] - p_ref
    if i.size:
        err[:, 3:] = rotation_error(traj.quat_xyzw[i], q_ref)
    return traj.t_s[i], err


def interpolated_pairs(traj: Trajectory, reference: Trajectory, index: np.ndarray):
    """The samples ``index`` of ``traj`` at whose times the reference interpolates to a valid pose
    (:func:`resample`), and those reference poses: ``(index_kept, position_m, quat_xyzw)``."""
    ref = resample(reference, traj.t_s[index])
    ok = ref.valid
    return index[ok], ref.position_m[ok], ref.quat_xyzw[ok]


def _check_window(window):
    if window is None:
        return None
    try:
        t0, t1 = (float(x) for x in window)
    except (TypeError, ValueError):
        raise OptivibError(f"calibration window {window!r}: expected (t0, t1) in s") from None
    if not (np.isfinite(t0) and np.isfinite(t1) and t0 < t1):
        raise OptivibError(f"calibration window {t0:g} to {t1:g} s: expected finite t0 < t1")
    return t0, t1


def weights_from_reference(sources: Sequence[Trajectory], reference: Trajectory, window=None) -> Weights:
    """Per-source, per-DOF error variances against a reference over a calibration window (as the paper).

    For each source, at its valid sample times inside ``window`` (and inside
    the reference's span; the reference is interpolated there), the errors
    ``p - p_ref`` per axis and the rotation-vector error ``log(R R_ref^T)``
    per axis (the body-frame error ``log(R_ref^T R)`` expressed in the
    reference frame) are formed; their sample variances (mean removed, as a
    variance, so a constant bias is not penalised -- remove biases by frame
    alignment first) are the ``s_i^2`` of Eq. 4.

    Parameters
    ----------
    sources : list of Trajectory
        In a common frame with the reference.
    reference : Trajectory
    window : (t0, t1), optional
        Calibration window, s [default: everything].

    Raises
    ------
    OptivibError
        A source with fewer than 3 valid samples overlapping the reference in
        the window, or a zero error variance.
    """
    if not sources:
        raise OptivibError("weights_from_reference: no sources")
    names = _source_names(sources)
    window = _check_window(window)
    var = np.empty((len(sources), 6))
    ns = np.empty(len(sources), int)
    for k, s in enumerate(sources):
        _, err = pose_error_samples(s, reference, window=window)
        if err.shape[0] < 3:
            where = "" if window is None else f" in the calibration window {window[0]:g} to {window[1]:g} s"
            raise OptivibError(f"source {names[k]}: {err.shape[0]} valid samples overlap the reference "
                               f"{reference.name or ''} in time{where}; expected at least 3".replace("  ", " "))
        var[k] = np.var(err, axis=0, ddof=1)
        ns[k] = err.shape[0]
        if np.any(var[k] <= 0):
            d = DOF_NAMES[int(np.flatnonzero(var[k] <= 0)[0])]
            raise OptivibError(f"source {names[k]}: zero error variance in {d} against the reference "
                               "(identical to it?); cannot weight it")
    return Weights(names=names, variance=var, method="reference", n_samples=ns, window_s=window)


def weights_from_covariance(sources: Sequence[Trajectory]) -> Weights:
    """Per-source, per-DOF variances from each source's own covariance (no reference needed).

    The variance of a DOF is the mean of the covariance diagonal element over
    the source's valid samples with a finite covariance.

    Raises
    ------
    OptivibError
        A source without a covariance or without a valid sample with a finite, positive one.
    """
    if not sources:
        raise OptivibError("weights_from_covariance: no sources")
    names = _source_names(sources)
    var = np.empty((len(sources), 6))
    ns = np.empty(len(sources), int)
    for k, s in enumerate(sources):
        if s.cov is None:
            raise OptivibError(f"source {names[k]}: has no covariance; use weights from a reference instead")
        d = np.diagonal(s.cov, axis1=1, axis2=2)[s.valid]
        d = d[np.all(np.isfinite(d) & (d > 0), axis=1)]
        if d.shape[0] == 0:
            raise OptivibError(f"source {names[k]}: no valid sample with a finite, positive covariance diagonal")
        var[k] = d.mean(axis=0)
        ns[k] = d.shape[0]
    return Weights(names=names, variance=var, method="covariance", n_samples=ns)


# --------------------------------------------------------------------------- quality


def cov_trace_below(max_position_m2: float | None = None, max_rotation_rad2: float | None = None
                    ) -> Callable[[Trajectory], np.ndarray]:
    """A ``quality`` test for :func:`fuse`: a sample is usable while the trace of its position
    (m^2) and/or rotation (rad^2) covariance block stays at or below the limits.  A source
    without a covariance passes."""

    def test(traj: Trajectory) -> np.ndarray:
        if traj.cov is None:
            return np.ones(traj.n, bool)
        ok = np.ones(traj.n, bool)
        with np.errstate(invalid="ignore"):
            if max_position_m2 is not None:
                ok &= np.trace(traj.cov[:, :3, :3], axis1=1, axis2=2) <= max_position_m2
            if max_rotation_rad2 is not None:
                ok &= np.trace(traj.cov[:, 3:, 3:], axis1=1, axis2=2) <= max_rotation_rad2
        return ok

    return test


# --------------------------------------------------------------------------- fusion


@dataclass(frozen=True)
class FusedPose:
    """Output of :func:`fuse`.

    Attributes
    ----------
    traj : Trajectory
        Fused poses (name ``"fused"``; NaN and reason ``"halt"`` where no source
        is available); ``cov`` is diagonal with :attr:`variance`.
    state : (n,) ndarray of str
        ``"FUSED"`` (all sources), ``"A+B"`` (a subset of two or more),
        ``"<NAME>_ONLY"`` (one source) or ``"HALT"`` (none).
    sources_used : (n, n_sources) bool ndarray
        Which sources went into each sample (columns in :attr:`names` order).
    variance : (n, 6) ndarray
        Predicted variance per DOF ``1 / sum_used (1/s_i^2)`` (m^2, rad^2; NaN at HALT).
    transitions : list of (t_s, from_state, to_state)
        Each change of state, at the time of the first sample in the new state.
    names : tuple of str
        Source names.
    weights : Weights
        The weights used.
    """

    traj: Trajectory
    state: np.ndarray
    sources_used: np.ndarray
    variance: np.ndarray
    transitions: list = field(default_factory=list)
    names: tuple = ()
    weights: Weights | None = None

    @property
    def t_s(self) -> np.ndarray:
        return self.traj.t_s

    @property
    def sigma(self) -> np.ndarray:
        """Predicted standard deviation per DOF, ``(n, 6)`` (m, rad)."""
        return np.sqrt(self.variance)

    def state_fraction(self) -> dict:
        """Fraction of samples in each state."""
        u, c = np.unique(self.state, return_counts=True)
        return {str(k): float(v) / max(self.state.size, 1) for k, v in zip(u, c)}


def _state_label(used_row, names) -> str:
    k = int(used_row.sum())
    if k == 0:
        return "HALT"
    if k == len(names) and k > 1:
        return "FUSED"
    if k == 1:
        return f"{names[int(np.flatnonzero(used_row)[0])].upper()}_ONLY"
    return "+".join(n.upper() for n, u in zip(names, used_row) if u)


def _weighted_rotation_mean(quats, w, init, iterations: int = 20, tol: float = 1e-12) -> np.ndarray:
    """Per-axis weighted mean of rotations on SO(3), vectorised over samples.

    ``quats`` (n, k, 4), ``w`` (n, k, 3) with rows summing to one per axis
    over the used sources (0 for unused), ``init`` (n, 4).  Gauss-Newton in
    the tangent space: ``R <- exp(sum_i w_i * log(R_i R^T)) R`` until the
    step is below ``tol`` rad.  With equal per-axis weights this is the
    weighted Karcher mean.
    """
    from scipy.spatial.transform import Rotation

    n, k, _ = quats.shape
    est = Rotation.from_quat(init)
    finite = np.all(np.isfinite(quats), axis=2)
    qs = np.where(finite[..., None], quats, np.array([0.0, 0.0, 0.0, 1.0]))
    rs = [Rotation.from_quat(qs[:, i]) for i in range(k)]
    for _ in range(iterations):
        step = np.zeros((n, 3))
        for i in range(k):
            e = (rs[i] * est.inv()).as_rotvec()
            step += w[:, i] * e
        est = Rotation.from_rotvec(step) * est
        if np.max(np.linalg.norm(step, axis=1), initial=0.0) < tol:
            break
    return est.as_quat()


def _time_base(sources, t_s):
    if t_s is None or (isinstance(t_s, str) and t_s == "union"):
        ts = [s.t_s for s in sources if s.n]
        if not ts:
            raise OptivibError("fuse: the sources have no samples")
        t = np.unique(np.concatenate(ts))
        return t
    if isinstance(t_s, str):
        if t_s == "first":
            return np.asarray(sources[0].t_s, float)
        raise OptivibError(f"fuse: t_s {t_s!r}: expected 'union', 'first' or an array of times in s")
    return np.asarray(t_s, float).reshape(-1)


def fuse(sources: Sequence[Trajectory], *, weights: Weights, t_s=None, max_age_s: float | None = None,
         max_gap_s: float | None = None, quality: Callable[[Trajectory], np.ndarray] | None = None,
         name: str = "fused") -> FusedPose:
    """Fuse N pose sources with confidence-weighted averaging and the Fig. 4 fallback logic.

    Parameters
    ----------
    sources : list of Trajectory
        In one common frame (align them to the reference first).
    weights : Weights
        From :func:`weights_from_reference`, :func:`weights_from_covariance`
        or :meth:`Weights.from_sigmas`; matched to the sources by name.
    t_s : (n,) array_like, ``"union"`` or ``"first"``, optional
        Output time base [default ``"union"``: every time of every source].
    max_age_s, max_gap_s : float, optional
        Passed to :func:`resample`: a source whose nearest sample is older than
        ``max_age_s`` (``"stale"``), or that is inside a gap longer than
        ``max_gap_s`` (``"dropout"``), is unavailable at that time.
    quality : callable, optional
        ``quality(resampled_source) -> (n,) bool``: extra availability test,
        e.g. :func:`cov_trace_below`.
    name : str, default "fused"

    Returns
    -------
    FusedPose

    Notes
    -----
    Positions: per-DOF weighted mean with the weights renormalised over the
    available sources.  Orientation: a per-axis weighted mean on SO(3) -- the
    tangent-space iteration ``R <- exp(sum_i w_i (.) log(R_i R^T)) R``, with
    ``w_i`` the three orientation weights of source ``i`` (per axis of the
    frame, the same axes as the rotation-vector errors the weights were
    estimated from), started from the source with the largest mean orientation
    weight.  This keeps the paper's per-DOF weighting for orientations too;
    for small spreads its error is ``sum_i w_i (.) e_i``, so the fused
    variance ``1 / sum (1/s_i^2)`` holds per axis.  With equal weights on the
    three axes it reduces to the weighted Karcher mean
    (:meth:`scipy.spatial.transform.Rotation.mean` gives the chordal L2 mean,
    equal to first order).  Euler angles are never averaged, so yaw across
    +-180 deg is fused correctly.

    Raises
    ------
    OptivibError
        No sources, or a source without weights.
    """
    if not sources:
        raise OptivibError("fuse: no sources")
    names = _source_names(sources)
    idx = []
    for n in names:
        if n not in weights.names:
            raise OptivibError(f"fuse: no weights for source {n!r} (weights are for {', '.join(weights.names)})")
        idx.append(weights.index(n))
    var = weights.variance[idx]  # (k, 6)
    frames = {s.frame for s in sources}
    if len(frames) > 1:
        logger.warning("fusing sources in different frames (%s); align them to one frame first",
                       ", ".join(f"{n}: {s.frame}" for n, s in zip(names, sources)))
    t = _time_base(sources, t_s)
    n, k = t.size, len(sources)
    res = [resample(s, t, max_age_s=max_age_s, max_gap_s=max_gap_s) for s in sources]
    used = np.stack([r.valid for r in res], axis=1) if k else np.zeros((n, 0), bool)
    if quality is not None:
        for i, r in enumerate(res):
            q = np.asarray(quality(r), bool).reshape(n)
            used[:, i] &= q
    inv = np.where(used[:, :, None], 1.0 / var[None, :, :], 0.0)  # (n, k, 6)
    tot = inv.sum(axis=1)  # (n, 6)
    any_used = used.any(axis=1)
    w = np.zeros_like(inv)
    w[any_used] = inv[any_used] / tot[any_used][:, None, :]
    variance = np.full((n, 6), np.nan)
    variance[any_used] = 1.0 / tot[any_used]

    P = np.stack([r.position_m for r in res], axis=1)  # (n, k, 3)
    Q = np.stack([r.quat_xyzw for r in res], axis=1)  # (n, k, 4)
    pos = np.full((n, 3), np.nan)
    quat = np.full((n, 4), np.nan)
    if any_used.any():
        Pu = np.where(used[:, :, None], P, 0.0)
        pos[any_used] = np.sum(w[any_used, :, :3] * Pu[any_used], axis=1)
        score = np.where(used, w[:, :, 3:].mean(axis=2), -1.0)
        best = np.argmax(score, axis=1)
        init = Q[np.arange(n), best]
        sel = any_used
        quat[sel] = _weighted_rotation_mean(Q[sel], w[sel, :, 3:], init[sel])
    state = np.array([_state_label(u, names) for u in used], dtype=object)
    transitions = [(float(t[i]), str(state[i - 1]), str(state[i])) for i in range(1, n) if state[i] != state[i - 1]]
    reason = np.where(any_used, "ok", "halt").astype(object)
    cov = np.zeros((n, 6, 6))
    cov[:, np.arange(6), np.arange(6)] = variance
    fused = Trajectory(t_s=t, position_m=pos, quat_xyzw=quat, valid=any_used, reason=reason,
                       frame=sources[0].frame, name=name, cov=cov,
                       meta={"sources": list(names), "weights": weights.method})
    state = _ro(state, object)
    return FusedPose(traj=fused, state=state, sources_used=_ro(used, bool), variance=_ro(variance),
                     transitions=transitions, names=names, weights=weights)
