"""Frame calibration between pose sources: similarity fits, trajectory alignment, ICP and lever arms.

Makinen et al. (redundant TCP pose, Section IV-A) bring the SLAM and the motion-capture trajectories
into the frame of the kinematic reference by ICP point-cloud matching of whole trajectories and report
the ICP RMS error (their Table II: 0.0371 m SLAM, 0.0253 m marker).  This module provides

* :func:`fit_similarity` -- weighted Kabsch / Umeyama fit of ``dst = s R src + t`` on known
  correspondences (the rotation from :meth:`scipy.spatial.transform.Rotation.align_vectors`, which
  accepts weights, on the centred point sets);
* :func:`align_trajectories` -- the same with correspondences by time (``dst`` interpolated at the
  times of ``src``);
* :func:`icp` -- point-to-point, trimmed ICP without correspondences (:class:`scipy.spatial.cKDTree`
  nearest neighbours), initialised from the principal axes when no start is given;
* :func:`lever_arm` / :func:`apply_lever_arm` -- the constant body-frame offset from a tracked
  marker to the tool point.

Parameter uncertainties (``sigma_*``, ``cov``) are the Gauss-Newton approximation at the solution:
``cov = s0^2 (J^T W J)^-1`` with the a-posteriori unit variance ``s0^2 = sum w |r|^2 / (3 m - p)``
from the residuals (``m`` points used, ``p`` parameters), i.e. isotropic, independent point errors
and exact correspondences are assumed.  For ICP the correspondences are themselves estimated, so the
sigmas are optimistic (a lower bound: about half the repeated-draw spread in the Fig. 5-like test
scene with 10 % outliers); a partial overlap or a systematic shape difference is not in them.
The rotation perturbation is a small rotation ``dtheta`` applied in the destination frame
(``R = exp([dtheta]x) R_hat``); the translation sigma refers to the destination frame's origin and so
grows with the distance of the point cloud from that origin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._errors import OptivibError
from ._trajectory import Trajectory

__all__ = ["FrameFit", "LeverArm", "fit_similarity", "align_trajectories", "icp", "lever_arm",
           "apply_lever_arm"]

#: a point set whose second principal variance is below this fraction of the first is collinear
COLLINEAR_TOL = 1e-12
#: two ICP candidates whose rotations differ by more than this (rad) ...
AMBIGUOUS_ANGLE_RAD = math.radians(2.0)
#: ... and whose trimmed RMS is within this factor of the best make the alignment ambiguous
AMBIGUOUS_RMS_FACTOR = 1.5


def _ro(a):
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _skew(v):
    v = np.asarray(v, float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _points(a, name: str) -> np.ndarray:
    try:
        x = np.asarray(a, dtype=float)
    except (TypeError, ValueError):
        raise OptivibError(f"{name}: expected an (n, 3) array of numbers") from None
    if x.ndim != 2 or x.shape[1] != 3:
        raise OptivibError(f"{name}: expected an (n, 3) array of points, got shape {x.shape}")
    return x


def _principal(x: np.ndarray, w: np.ndarray | None = None):
    """Weighted centroid, principal variances (ascending) and axes (columns, right-handed)."""
    w = np.ones(len(x)) if w is None else w
    mu = (w @ x) / w.sum()
    xc = x - mu
    C = (xc * w[:, None]).T @ xc / w.sum()
    lam, E = np.linalg.eigh(C)
    if np.linalg.det(E) < 0:
        E[:, 0] = -E[:, 0]
    return mu, np.clip(lam, 0.0, None), E


def _check_not_collinear(x, w, name: str):
    _, lam, _ = _principal(x, w)
    if lam[2] <= 0.0:
        raise OptivibError(f"{name}: all points coincide; the rotation is not determined")
    if lam[1] <= COLLINEAR_TOL * lam[2]:
        raise OptivibError(f"{name}: the points are collinear; the rotation about their line is not determined")


@dataclass(frozen=True)
class FrameFit:
    """A similarity transform ``x_dst = scale * R @ x_src + t_m`` and the quality of its fit.

    Attributes
    ----------
    R : (3, 3) ndarray
        Rotation matrix (proper, ``det = +1``).
    t_m : (3,) ndarray
        Translation, m.
    scale : float
        Scale factor (1 unless fitted; a monocular SLAM map's scale).
    rms_m : float
        RMS of the residual distances used in the fit (weighted; for ICP those of the kept, i.e.
        trimmed, pairs -- the "ICP RMS error" of Makinen et al., Table II), m.
    max_m : float
        Largest residual distance used in the fit, m.
    n : int
        Number of point pairs used in the fit (ICP: kept source-to-destination pairs).
    residuals_m : (N,) ndarray
        Residual distance of every input source point (for ICP: to its nearest destination point,
        including the trimmed ones; NaN for non-finite input points), m.
    sigma_rot_rad : (3,) ndarray
        1-sigma of the small rotation ``dtheta`` (destination frame), rad (module docstring).
    sigma_t_m : (3,) ndarray
        1-sigma of the translation, m.
    sigma_scale : float
        1-sigma of the scale (0 when the scale is fixed).
    cov : (7, 7) ndarray
        Covariance of ``(dtheta, dt, ds)`` (scale row/column zero when fixed).
    method : str
        ``"rigid"``, ``"similarity+scale"``, ``"trajectory-time"``, ``"icp"``, ``"icp-symmetric"``
        (``"+scale"`` when the scale is fitted, ``"+inverse"`` after :meth:`inverse`).
    converged : bool
        False when an iterative fit (ICP) did not converge; ``reason`` says why.
    reason : str
        ``"ok"`` or why the fit is not to be trusted.
    n_iter : int
        Iterations used (ICP), else 0.
    inliers : (N,) bool ndarray or None
        The source points whose pairs were kept (ICP), else None.
    """

    R: np.ndarray
    t_m: np.ndarray
    scale: float
    rms_m: float
    max_m: float
    n: int
    residuals_m: np.ndarray
    sigma_rot_rad: np.ndarray
    sigma_t_m: np.ndarray
    sigma_scale: float
    cov: np.ndarray
    method: str
    converged: bool = True
    reason: str = "ok"
    n_iter: int = 0
    inliers: np.ndarray | None = None

    def __post_init__(self):
        for k in ("R", "t_m", "residuals_m", "sigma_rot_rad", "sigma_t_m", "cov"):
            object.__setattr__(self, k, _ro(getattr(self, k)))
        if self.inliers is not None:
            m = np.array(self.inliers, bool)
            m.setflags(write=False)
            object.__setattr__(self, "inliers", m)

    @property
    def rotation(self):
        """:class:`scipy.spatial.transform.Rotation` of ``R``."""
        from scipy.spatial.transform import Rotation

        return Rotation.from_matrix(self.R)

    @property
    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous matrix ``[[s R, t], [0, 1]]``."""
        M = np.eye(4)
        M[:3, :3] = self.scale * self.R
        M[:3, 3] = self.t_m
        return M

    def apply(self, xyz) -> np.ndarray:
        """Points ``(n, 3)`` (or one ``(3,)``) mapped into the destination frame: ``s R x + t``."""
        x = np.asarray(xyz, float)
        return self.scale * x @ self.R.T + self.t_m

    def apply_trajectory(self, traj: Trajectory, *, frame: str | None = None) -> Trajectory:
        """``traj`` mapped into the destination frame (:meth:`Trajectory.transformed`)."""
        return traj.transformed(self.R, self.t_m, self.scale, frame=frame)

    def inverse(self) -> "FrameFit":
        """The inverse transform (destination to source), with its covariance propagated to first order;
        residual distances are expressed in the source frame (divided by the scale)."""
        R, t, s = self.R, self.t_m, float(self.scale)
        Ri = R.T
        ti = -Ri @ t / s
        # first order: R' = R^T exp(-[dtheta]x) = exp(-[R^T dtheta]x) R^T  ->  dtheta' = -R^T dtheta;
        # t' = -R^T t / s  ->  dt' = -(1/s) R^T [t]x dtheta - (1/s) R^T dt + (ds / s^2) R^T t;  ds' = -ds / s^2
        J = np.zeros((7, 7))
        J[:3, :3] = -Ri
        J[3:6, :3] = -(1.0 / s) * (Ri @ _skew(t))
        J[3:6, 3:6] = -(1.0 / s) * Ri
        J[3:6, 6] = (1.0 / s ** 2) * (Ri @ t)
        J[6, 6] = -1.0 / s ** 2
        cov = J @ self.cov @ J.T
        sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        return FrameFit(R=Ri, t_m=ti, scale=1.0 / s, rms_m=self.rms_m / s, max_m=self.max_m / s, n=self.n,
                        residuals_m=self.residuals_m / s, sigma_rot_rad=sd[:3], sigma_t_m=sd[3:6],
                        sigma_scale=float(sd[6]), cov=cov, method=self.method + "+inverse",
                        converged=self.converged, reason=self.reason, n_iter=self.n_iter, inliers=None)


def _similarity_core(src, dst, w, scale: bool):
    """R, t, s of the weighted fit (w > 0 everywhere, at least 3 non-collinear points)."""
    from scipy.spatial.transform import Rotation

    ws = w.sum()
    mu_s = (w @ src) / ws
    mu_d = (w @ dst) / ws
    sc = src - mu_s
    dc = dst - mu_d
    # align_vectors minimises 1/2 sum w |a - C b|^2: a = centred dst, b = centred src
    rot, _ = Rotation.align_vectors(dc, sc, weights=w)
    R = rot.as_matrix()
    s = 1.0
    if scale:
        s = float(np.sum(w * np.einsum("ij,ij->i", dc, sc @ R.T)) / np.sum(w * np.einsum("ij,ij->i", sc, sc)))
        if not (math.isfinite(s) and s > 0.0):
            raise OptivibError(f"fit_similarity: the fitted scale {s:.6g} is not positive; the point sets do not "
                               f"correspond")
    t = mu_d - s * R @ mu_s
    return R, t, s


def _covariance(src, dst, w, R, t, s, scale: bool):
    """Gauss-Newton covariance of (dtheta, dt, ds) from the residuals (module docstring)."""
    y = s * src @ R.T  # s R x (about the destination origin)
    r = dst - (y + t)
    m = len(src)
    p = 7 if scale else 6
    J = np.zeros((m, 3, p))
    J[:, :, :3] = -_skew(y)
    J[:, :, 3:6] = np.eye(3)
    if scale:
        J[:, :, 6] = src @ R.T
    Jf = J.reshape(3 * m, p)
    wf = np.repeat(w, 3)
    N = Jf.T @ (Jf * wf[:, None])
    dof = 3 * m - p
    cov = np.full((7, 7), np.nan)
    if dof > 0:
        s0 = float(np.sum(w * np.einsum("ij,ij->i", r, r)) / dof)
        try:
            c = s0 * np.linalg.inv(N)
        except np.linalg.LinAlgError:
            c = np.full((p, p), np.nan)
        cov[:p, :p] = c
    if not scale:
        cov[6, :] = 0.0
        cov[:, 6] = 0.0
    return cov


def _make_fit(src, dst, w, R, t, s, scale, method, residuals_all, **kw):
    r = np.linalg.norm(dst - (s * src @ R.T + t), axis=1)
    cov = _covariance(src, dst, w, R, t, s, scale)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    sd[~np.isfinite(np.diag(cov))] = np.nan
    rms = float(math.sqrt(np.sum(w * r ** 2) / np.sum(w)))
    return FrameFit(R=R, t_m=t, scale=float(s), rms_m=rms, max_m=float(np.max(r)), n=int(len(src)),
                    residuals_m=residuals_all, sigma_rot_rad=sd[:3], sigma_t_m=sd[3:6],
                    sigma_scale=float(sd[6]), cov=cov, method=method + ("+scale" if scale else ""), **kw)


def fit_similarity(src_xyz, dst_xyz, *, scale: bool = False, weights=None) -> FrameFit:
    """Rigid (Kabsch) or similarity (Umeyama) transform between corresponding point sets.

    Minimises ``sum_i w_i |dst_i - (s R src_i + t)|^2`` over the rotation ``R``, the translation ``t``
    and, with ``scale=True`` (a monocular SLAM map), the scale ``s``.

    Parameters
    ----------
    src_xyz, dst_xyz : (n, 3) array_like
        Corresponding points, m (row ``i`` of one is row ``i`` of the other).
    scale : bool
        Fit the scale too (else ``s = 1``).
    weights : (n,) array_like, optional
        Non-negative relative weights (e.g. ``1 / sigma_i^2``); zero drops a point from the fit.

    Returns
    -------
    FrameFit
        ``residuals_m`` has the distance of every pair; ``rms_m`` is the weighted RMS.

    Raises
    ------
    OptivibError
        Shapes differ, non-finite values, fewer than 3 (positively weighted) points, or the points
        are collinear or coincide (the rotation is then not determined).
    """
    src = _points(src_xyz, "fit_similarity: src_xyz")
    dst = _points(dst_xyz, "fit_similarity: dst_xyz")
    if src.shape != dst.shape:
        raise OptivibError(f"fit_similarity: src_xyz has {len(src)} points but dst_xyz {len(dst)}")
    if not (np.all(np.isfinite(src)) and np.all(np.isfinite(dst))):
        raise OptivibError("fit_similarity: non-finite coordinates; drop invalid samples first")
    n = len(src)
    if weights is None:
        w = np.ones(n)
    else:
        w = np.asarray(weights, float).reshape(-1)
        if w.size != n:
            raise OptivibError(f"fit_similarity: weights has {w.size} values for {n} points")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise OptivibError("fit_similarity: weights must be finite and >= 0")
    use = w > 0
    if use.sum() < 3:
        raise OptivibError(f"fit_similarity: {int(use.sum())} (positively weighted) point pairs; need at least 3")
    _check_not_collinear(src[use], w[use], "fit_similarity: src_xyz")
    _check_not_collinear(dst[use], w[use], "fit_similarity: dst_xyz")
    R, t, s = _similarity_core(src[use], dst[use], w[use], scale)
    resid = np.linalg.norm(dst - (s * src @ R.T + t), axis=1)
    return _make_fit(src[use], dst[use], w[use], R, t, s, scale, "similarity" if scale else "rigid", resid)


def align_trajectories(src: Trajectory, dst: Trajectory, *, scale: bool = False,
                       max_dt_s: float | None = None) -> FrameFit:
    """Transform mapping the positions of ``src`` onto those of ``dst``, with correspondences by time.

    ``dst`` positions are interpolated linearly (between its valid samples) at the times of the valid
    ``src`` samples inside the overlap of the two valid time spans; the pairs go to
    :func:`fit_similarity`.  Clocks must already agree (see the time-offset estimation elsewhere).

    Parameters
    ----------
    src, dst : Trajectory
    scale : bool
        Fit a scale (monocular SLAM).
    max_dt_s : float, optional
        Skip ``src`` samples whose two bracketing valid ``dst`` samples are more than this apart
        (a gap in ``dst``), s.

    Returns
    -------
    FrameFit
        ``method`` ``"trajectory-time"``; ``residuals_m`` is NaN for ``src`` samples not used.

    Raises
    ------
    OptivibError
        No time overlap, fewer than 3 pairs, or collinear positions.
    """
    if not isinstance(src, Trajectory) or not isinstance(dst, Trajectory):
        raise OptivibError("align_trajectories: src and dst must be Trajectory objects")
    sv = src.valid & np.all(np.isfinite(src.position_m), axis=1)
    dv = dst.valid & np.all(np.isfinite(dst.position_m), axis=1)
    if sv.sum() < 3 or dv.sum() < 2:
        raise OptivibError(f"align_trajectories: {src.name or 'src'} has {int(sv.sum())} and "
                           f"{dst.name or 'dst'} {int(dv.sum())} valid samples; need at least 3 and 2")
    td, pd = dst.t_s[dv], dst.position_m[dv]
    ts = src.t_s
    inside = sv & (ts >= td[0]) & (ts <= td[-1])
    if not inside.any():
        raise OptivibError(f"align_trajectories: {src.name or 'src'} ({src.t_s[sv][0]:.6g}..{src.t_s[sv][-1]:.6g} s) "
                           f"and {dst.name or 'dst'} ({td[0]:.6g}..{td[-1]:.6g} s) do not overlap in time")
    if max_dt_s is not None:
        if not (math.isfinite(float(max_dt_s)) and float(max_dt_s) > 0):
            raise OptivibError(f"align_trajectories: max_dt_s {max_dt_s!r}: expected a positive number of s")
        k = np.clip(np.searchsorted(td, ts, side="right"), 1, len(td) - 1)
        gap = td[k] - td[k - 1]
        inside &= gap <= float(max_dt_s)
    idx = np.flatnonzero(inside)
    if idx.size < 3:
        raise OptivibError(f"align_trajectories: {idx.size} time-matched samples; need at least 3")
    q = np.column_stack([np.interp(ts[idx], td, pd[:, j]) for j in range(3)])
    fit = fit_similarity(src.position_m[idx], q, scale=scale)
    resid = np.full(src.n, np.nan)
    resid[idx] = fit.residuals_m
    import dataclasses

    return dataclasses.replace(fit, residuals_m=resid, method="trajectory-time" + ("+scale" if scale else ""))


def _init_candidates(src, dst, scale: bool):
    """Coarse starts from centroids and principal axes, one per proper sign choice of the axes."""
    mu_s, lam_s, E_s = _principal(src)
    mu_d, lam_d, E_d = _principal(dst)
    s0 = math.sqrt(lam_d.sum() / lam_s.sum()) if scale else 1.0
    out = []
    for sg in ((1, 1, 1), (-1, -1, 1), (-1, 1, -1), (1, -1, -1)):
        R = E_d @ np.diag(sg) @ E_s.T
        out.append((R, mu_d - s0 * R @ mu_s, s0))
    return out


def _parse_init(init, scale: bool):
    if isinstance(init, FrameFit):
        return init.R, init.t_m, (init.scale if scale else 1.0)
    if isinstance(init, np.ndarray) and init.shape == (4, 4):
        M = np.asarray(init, float)
        sR = M[:3, :3]
        s = float(np.cbrt(np.linalg.det(sR)))
        if not s > 0:
            raise OptivibError("icp: init matrix has a non-positive determinant")
        return sR / s, M[:3, 3], (s if scale else 1.0)
    try:
        parts = list(init)
        R = np.asarray(parts[0], float).reshape(3, 3)
        t = np.asarray(parts[1], float).reshape(3)
        s = float(parts[2]) if len(parts) > 2 else 1.0
    except (TypeError, ValueError, IndexError):
        raise OptivibError("icp: init must be a FrameFit, a 4x4 matrix or a tuple (R, t[, scale])") from None
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
        raise OptivibError("icp: init rotation is not a proper rotation matrix")
    return R, t, (s if scale else 1.0)


def _trimmed(d, n_keep, max_distance_m):
    """Indices of the (at most) ``n_keep`` smallest finite distances within ``max_distance_m``."""
    ok = np.isfinite(d)
    if max_distance_m is not None:
        ok &= d <= max_distance_m
    cand = np.flatnonzero(ok)
    if cand.size > n_keep:
        cand = cand[np.argpartition(d[cand], n_keep - 1)[:n_keep]]
    return cand


def _icp_run(src, dst, tree, R, t, s, *, scale, symmetric, max_iter, tol, trim, max_distance_m, extent):
    """One ICP descent from (R, t, s); a dict with the state after the last iteration."""
    from scipy.spatial import cKDTree
    from scipy.spatial.transform import Rotation

    n = len(src)
    n_keep = max(3, int(math.ceil(trim * n)))
    n_keep_d = max(3, int(math.ceil(trim * len(dst))))
    step = math.inf
    it = 0
    out = dict(mask=None, j=None, pairs=None)
    for it in range(1, max_iter + 1):
        y = s * src @ R.T + t
        d, j = tree.query(y)
        cand = _trimmed(d, n_keep, max_distance_m)
        if cand.size < 3:
            return dict(out, R=R, t=t, s=s, it=it, converged=False,
                        reason=f"fewer than 3 pairs within max_distance_m after {it} iterations")
        mask = np.zeros(n, bool)
        mask[cand] = True
        P, Q, W = src[mask], dst[j[mask]], np.ones(int(mask.sum()))
        if symmetric:
            # the reverse pairs (every destination point to its nearest mapped source point) keep a fitted
            # scale from shrinking the source cloud onto part of the destination
            dr, jr = cKDTree(y).query(dst)
            cr = _trimmed(dr, n_keep_d, max_distance_m)
            if cr.size:
                P = np.vstack([P, src[jr[cr]]])
                Q = np.vstack([Q, dst[cr]])
                W = np.r_[W, np.full(cr.size, mask.sum() / cr.size)]
        out = dict(mask=mask, j=j, pairs=(P, Q, W))
        try:
            _check_not_collinear(P, W, "icp: paired source points")
            _check_not_collinear(Q, W, "icp: paired destination points")
            R1, t1, s1 = _similarity_core(P, Q, W, scale)
        except OptivibError as e:
            return dict(out, R=R, t=t, s=s, it=it, converged=False, reason=str(e))
        dang = float(np.linalg.norm(Rotation.from_matrix(R1 @ R.T).as_rotvec()))
        # change of the mapped cloud, relative to its size: rotation, translation at the centroid, scale
        c = P.mean(axis=0)
        dmove = np.linalg.norm((s1 * R1 @ c + t1) - (s * R @ c + t)) / extent
        step = dang + dmove + abs(s1 - s) / s
        R, t, s = R1, t1, s1
        if step <= tol:
            return dict(out, R=R, t=t, s=s, it=it, converged=True, reason="ok")
    return dict(out, R=R, t=t, s=s, it=it, converged=False,
                reason=f"icp did not converge in {max_iter} iterations (last step {step:.3g}, tol {tol:.3g})")


def icp(src_xyz, dst_xyz, *, scale: bool = False, init=None, max_iter: int = 100, tol: float = 1e-9,
        trim: float = 0.9, max_distance_m: float | None = None, symmetric: bool | None = None) -> FrameFit:
    """Point-to-point ICP: the transform ``dst ~ s R src + t`` between two point clouds without
    known correspondences (e.g. whole trajectories, Makinen et al. Section IV-A).

    Each iteration pairs every transformed source point with its nearest destination point
    (:class:`scipy.spatial.cKDTree`), keeps the ``trim`` fraction of pairs with the smallest distances
    (and only those within ``max_distance_m``), and refits with :func:`fit_similarity`'s solver.  It stops
    when the step -- rotation change (rad) + move of the kept points' centroid relative to the cloud's
    RMS radius + relative scale change -- is at most ``tol``.

    Parameters
    ----------
    src_xyz, dst_xyz : (n, 3), (m, 3) array_like
        Point clouds, m.  Non-finite rows (invalid samples) are ignored.
    scale : bool
        Fit a scale too (monocular SLAM).
    init : FrameFit, (4, 4) array or tuple (R, t[, scale]), optional
        Starting transform.  When None, the clouds' centroids and principal axes give four starts (the
        proper sign choices of the axes); each is refined and the one with the smallest trimmed RMS
        kept.  If another start reaches a clearly different rotation with a comparable RMS the cloud
        is symmetric and an error is raised.
    max_iter : int
    tol : float
        Convergence threshold on the step (dimensionless, see above).
    trim : float
        Fraction (0, 1] of the best pairs kept each iteration; set it below the fraction of source
        points that have a counterpart in ``dst`` (outliers, partial overlap).
    max_distance_m : float, optional
        Pairs farther apart than this are never used, m.
    symmetric : bool, optional
        Also pair every destination point with its nearest mapped source point (trimmed the same way,
        the two directions weighted equally).  Default: True when ``scale`` is fitted -- one-way
        trimmed ICP with a free scale can shrink the source onto a small part of the destination --
        else False.  Then ``trim`` must also be below the fraction of ``dst`` that ``src`` covers.

    Returns
    -------
    FrameFit
        ``rms_m`` / ``max_m`` over the kept pairs (the ICP RMS error of Table II), ``residuals_m`` the
        nearest-neighbour distance of every source point, ``inliers`` the kept ones, ``converged`` /
        ``reason`` / ``n_iter`` the iteration's outcome (a fit that did not converge is returned with
        ``converged=False``).  Sigmas: see the module docstring (optimistic for ICP).

    Raises
    ------
    OptivibError
        Bad shapes or options, fewer than 3 points, collinear clouds, or a symmetric (ambiguous)
        cloud when ``init`` is None.
    """
    from scipy.spatial import cKDTree
    from scipy.spatial.transform import Rotation

    src0 = _points(src_xyz, "icp: src_xyz")
    dst = _points(dst_xyz, "icp: dst_xyz")
    fs = np.all(np.isfinite(src0), axis=1)
    dst = dst[np.all(np.isfinite(dst), axis=1)]
    src = src0[fs]
    if len(src) < 3 or len(dst) < 3:
        raise OptivibError(f"icp: {len(src)} source and {len(dst)} destination points (finite); need at least 3 each")
    if not (0.0 < float(trim) <= 1.0):
        raise OptivibError(f"icp: trim {trim!r}: expected a fraction in (0, 1]")
    if int(max_iter) < 1:
        raise OptivibError(f"icp: max_iter {max_iter!r}: expected a positive integer")
    if not (float(tol) >= 0.0):
        raise OptivibError(f"icp: tol {tol!r}: expected a number >= 0")
    if max_distance_m is not None and not (float(max_distance_m) > 0.0):
        raise OptivibError(f"icp: max_distance_m {max_distance_m!r}: expected a positive distance in m")
    _check_not_collinear(src, None, "icp: src_xyz")
    _check_not_collinear(dst, None, "icp: dst_xyz")
    tree = cKDTree(dst)
    _, lam_d, _ = _principal(dst)
    extent = math.sqrt(lam_d.sum())
    starts = _init_candidates(src, dst, scale) if init is None else [_parse_init(init, scale)]
    symmetric = bool(scale) if symmetric is None else bool(symmetric)
    kw = dict(scale=scale, symmetric=symmetric, max_iter=int(max_iter), tol=float(tol), trim=float(trim),
              max_distance_m=None if max_distance_m is None else float(max_distance_m), extent=extent)
    runs = []
    for R0, t0, s0 in starts:
        res = _icp_run(src, dst, tree, R0, t0, s0, **kw)
        if res["mask"] is not None:
            m = res["mask"]
            y = res["s"] * src[m] @ res["R"].T + res["t"]
            res["rms"] = float(np.sqrt(np.mean(np.sum((dst[res["j"][m]] - y) ** 2, axis=1))))
        else:
            res["rms"] = math.inf
        runs.append(res)
    order = sorted(range(len(runs)), key=lambda k: (not runs[k]["converged"], runs[k]["rms"]))
    best = runs[order[0]]
    if best["mask"] is None:
        raise OptivibError(f"icp: no usable alignment ({best['reason']})")
    if init is None:
        for k in order[1:]:
            o = runs[k]
            if not o["converged"] or not math.isfinite(o["rms"]):
                continue
            ang = float(np.linalg.norm(Rotation.from_matrix(o["R"] @ best["R"].T).as_rotvec()))
            if ang > AMBIGUOUS_ANGLE_RAD and o["rms"] <= AMBIGUOUS_RMS_FACTOR * best["rms"] + 1e-9 * extent:
                raise OptivibError(f"icp: ambiguous alignment: starts {math.degrees(ang):.1f} deg apart fit "
                                   f"equally well (RMS {best['rms']:.3g} m vs {o['rms']:.3g} m); the cloud is symmetric, "
                                   f"give init")
    R, t, s, m = best["R"], best["t"], best["s"], best["mask"]
    P, Q, W = best["pairs"]
    # final nearest-neighbour distances of all source points under the final transform
    d_all, _ = tree.query(s * src @ R.T + t)
    resid = np.full(len(src0), np.nan)
    resid[fs] = d_all
    inl = np.zeros(len(src0), bool)
    inl[np.flatnonzero(fs)[m]] = True
    fit = _make_fit(P, Q, W, R, t, s, scale, "icp" + ("-symmetric" if symmetric else ""), resid,
                    converged=bool(best["converged"]), reason=best["reason"], n_iter=int(best["it"]), inliers=inl)
    # the reported RMS / max / n are those of the kept source-to-destination pairs (Table II)
    import dataclasses

    return dataclasses.replace(fit, rms_m=float(np.sqrt(np.mean(d_all[m] ** 2))), max_m=float(np.max(d_all[m])),
                               n=int(m.sum()))


@dataclass(frozen=True)
class LeverArm:
    """Constant offset of a tool point in a tracked body's frame: ``p_tool = p_body + R_body l (+ c)``.

    Attributes
    ----------
    l_m : (3,) ndarray
        Lever arm in the body (marker) frame, m.
    sigma_l_m : (3,) ndarray
        Its 1-sigma (from the residuals, as in the module docstring), m.
    offset_m : (3,) ndarray
        The constant world offset ``c`` when estimated (``offset=True``), else zeros, m.
    sigma_offset_m : (3,) ndarray
    rms_m, max_m : float
        RMS and largest residual distance, m.
    n : int
        Samples used.
    residuals_m : (N,) ndarray
        Residual distance per sample (NaN where not used), m.
    rotation_span_rad : float
        Smallest RMS spread of the orientations about any axis (``sqrt`` of the smallest eigenvalue of
        ``I - Rbar^T Rbar``, ``Rbar`` the mean rotation matrix), rad: what makes ``l`` separable from ``c``.
    cov : (3, 3) ndarray
        Covariance of ``l``, m^2.
    method : str
    """

    l_m: np.ndarray
    sigma_l_m: np.ndarray
    offset_m: np.ndarray
    sigma_offset_m: np.ndarray
    rms_m: float
    max_m: float
    n: int
    residuals_m: np.ndarray
    rotation_span_rad: float
    cov: np.ndarray
    method: str

    def __post_init__(self):
        for k in ("l_m", "sigma_l_m", "offset_m", "sigma_offset_m", "residuals_m", "cov"):
            object.__setattr__(self, k, _ro(getattr(self, k)))


def lever_arm(traj_marker: Trajectory, tool_xyz_m, *, offset: bool = False,
              min_rotation_rad: float = 0.02) -> LeverArm:
    """Lever arm ``l`` (body frame) from a tracked body's poses and the tool point's positions.

    Linear least squares of ``p_tool_i - p_i = R_i l (+ c)`` over the valid samples with finite tool
    positions.

    With ``offset=False`` (the model ``p_tool = p_marker + R_marker l``) both are in the same frame and
    ``l`` is determined even without rotation.  With ``offset=True`` a constant world offset ``c`` is
    estimated too -- e.g. a residual translation of the frame calibration between the marker's and the
    tool's frames, or a pivot calibration with the tool tip held fixed; then ``l`` is only observable
    through orientation changes about at least two axes (the component of ``l`` along a single
    rotation axis is indistinguishable from ``c``).

    Parameters
    ----------
    traj_marker : Trajectory
        Poses of the tracked body (marker), in the frame of ``tool_xyz_m``.
    tool_xyz_m : (n, 3) array_like
        Tool-point positions at the same ``n`` samples, m (NaN: not measured).
    offset : bool
        Estimate the constant world offset ``c`` too.
    min_rotation_rad : float
        With ``offset=True``: smallest acceptable rotation spread (``LeverArm.rotation_span_rad``).

    Raises
    ------
    OptivibError
        Length mismatch, fewer than 2 usable samples (3 with ``offset``), or (``offset=True``) a rotation
        spread below ``min_rotation_rad`` (the lever arm is not observable).
    """
    if not isinstance(traj_marker, Trajectory):
        raise OptivibError("lever_arm: traj_marker must be a Trajectory")
    tool = _points(tool_xyz_m, "lever_arm: tool_xyz_m")
    if len(tool) != traj_marker.n:
        raise OptivibError(f"lever_arm: tool_xyz_m has {len(tool)} samples but the trajectory {traj_marker.n}")
    use = traj_marker.valid & np.all(np.isfinite(tool), axis=1) & np.all(np.isfinite(traj_marker.position_m), axis=1)
    m = int(use.sum())
    need = 3 if offset else 2
    if m < need:
        raise OptivibError(f"lever_arm: {m} usable samples (valid pose and finite tool position); need {need}")
    from scipy.spatial.transform import Rotation

    Rm = Rotation.from_quat(traj_marker.quat_xyzw[use]).as_matrix()  # (m, 3, 3)
    b = (tool[use] - traj_marker.position_m[use]).reshape(-1)
    Rbar = Rm.mean(axis=0)
    span = float(math.sqrt(max(0.0, np.linalg.eigvalsh(np.eye(3) - Rbar.T @ Rbar)[0])))
    if offset and span < min_rotation_rad:
        raise OptivibError(f"lever_arm: orientations span {span:.3g} rad about their least-rotated axis, below "
                           f"{min_rotation_rad:.3g} rad; the lever arm is not separable from the offset")
    p = 6 if offset else 3
    A = np.zeros((m, 3, p))
    A[:, :, :3] = Rm
    if offset:
        A[:, :, 3:] = np.eye(3)
    A = A.reshape(3 * m, p)
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    r = (b - A @ x).reshape(m, 3)
    rd = np.linalg.norm(r, axis=1)
    dof = 3 * m - p
    s0 = float(np.sum(r ** 2) / dof) if dof > 0 else math.nan
    cov = s0 * np.linalg.pinv(A.T @ A)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    resid = np.full(traj_marker.n, np.nan)
    resid[use] = rd
    return LeverArm(l_m=x[:3], sigma_l_m=sd[:3], offset_m=x[3:] if offset else np.zeros(3),
                    sigma_offset_m=sd[3:] if offset else np.zeros(3), rms_m=float(math.sqrt(np.mean(rd ** 2))),
                    max_m=float(rd.max()), n=m, residuals_m=resid, rotation_span_rad=span, cov=cov[:3, :3],
                    method="lever-arm+offset" if offset else "lever-arm")


def apply_lever_arm(traj: Trajectory, l) -> Trajectory:
    """The tool-point trajectory ``p + R l`` (same orientations, times and validity).

    ``l`` is a :class:`LeverArm` (its ``l_m`` and ``offset_m`` are applied) or a body-frame vector, m.
    A pose covariance is propagated (``dp' = dp - [R l]x dr``; the lever arm's own uncertainty is not
    added).
    """
    import dataclasses

    from scipy.spatial.transform import Rotation

    if not isinstance(traj, Trajectory):
        raise OptivibError("apply_lever_arm: traj must be a Trajectory")
    c = np.zeros(3)
    if isinstance(l, LeverArm):
        c = np.asarray(l.offset_m, float)
        l = l.l_m
    lv = np.array(l, dtype=float).reshape(-1)
    if lv.size != 3 or not np.all(np.isfinite(lv)):
        raise OptivibError("apply_lever_arm: l: expected a finite 3-vector in m")
    p = np.full_like(traj.position_m, np.nan)
    rl = np.zeros((traj.n, 3))
    if traj.valid.any():
        rl[traj.valid] = Rotation.from_quat(traj.quat_xyzw[traj.valid]).apply(lv)
        p[traj.valid] = traj.position_m[traj.valid] + rl[traj.valid] + c
    cov = None
    if traj.cov is not None:
        J = np.tile(np.eye(6), (traj.n, 1, 1))
        J[:, :3, 3:] = -_skew(rl)
        cov = J @ traj.cov @ np.transpose(J, (0, 2, 1))
    return dataclasses.replace(traj, position_m=p, cov=cov)
