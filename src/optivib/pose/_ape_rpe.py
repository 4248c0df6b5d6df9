"""Trajectory evaluation as the SLAM/VIO field computes it: association, APE and RPE.

Association pairs the poses of an estimate ``P`` with those of a reference ``Q``:

* ``"interpolate"`` (optivib's default): the reference interpolated (linearly, slerp) at each valid
  estimate time inside its span - no time-quantisation error, but not what published tables used;
* ``"nearest"``: the convention of the common evaluator (evo's ``associate_trajectories``, after TUM's
  ``associate.py``): starting from the trajectory with fewer valid poses, each of its stamps is paired
  with the nearest valid stamp of the other when ``|dt| <= max_diff_s`` (default 0.01 s; on a tie the
  earlier one).  With it, published APE numbers reproduce.

On the pairs ``(P_i, Q_i)`` (in the same frame: align first, :func:`align_trajectories`):

* **APE** (absolute pose error) ``E_i = Q_i^-1 P_i``: translation part ``|p_i - q_i|`` (m), rotation
  part the angle of ``R_Q,i^T R_P,i`` (deg);
* **RPE** (relative pose error) over pairs ``(i, j)`` a delta apart, ``E_ij = (Q_i^-1 Q_j)^-1
  (P_i^-1 P_j)``: translation ``|t(E_ij)|`` (m), rotation the angle of ``E_ij`` (deg).  The delta is in
  ``frames`` (``j = i + delta``, pairs starting every ``delta`` frames: evo's default, not all pairs),
  ``s`` (``j`` the first pair with ``t_j - t_i >= delta``) or ``m`` (the first with the reference's path
  length from ``i`` ``>= delta``); for s and m the next pair starts at ``j``.

Each statistic set: ``n`` (pairs), ``rmse``, ``mean``, ``median``, ``std``, ``min``, ``max``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .._errors import OptivibError
from ._trajectory import Trajectory

__all__ = ["PosePairs", "associate", "ape", "rpe", "ASSOCIATIONS", "DELTA_UNITS"]

ASSOCIATIONS = ("interpolate", "nearest")
DELTA_UNITS = ("frames", "s", "m")


@dataclass(frozen=True)
class PosePairs:
    """Associated poses: estimate ``p_m, R_p`` and reference ``q_m, R_q`` at ``t_s`` (the estimate's time)."""

    t_s: np.ndarray
    p_m: np.ndarray
    R_p: Rotation
    q_m: np.ndarray
    R_q: Rotation
    association: str
    max_diff_s: float | None = None

    @property
    def n(self) -> int:
        return int(self.t_s.size)


def associate(est: Trajectory, ref: Trajectory, *, method: str = "interpolate",
              max_diff_s: float = 0.01) -> PosePairs:
    """Pair the valid poses of ``est`` with ``ref`` (see the module docstring)."""
    if method not in ASSOCIATIONS:
        raise OptivibError(f"association {method!r}: expected one of {', '.join(ASSOCIATIONS)}")
    ve, vr = np.flatnonzero(est.valid), np.flatnonzero(ref.valid)
    if method == "interpolate":
        from ._fusion import interpolated_pairs

        ie, rq, rR = interpolated_pairs(est, ref, ve)
        pairs = (est.t_s[ie], est.position_m[ie], est.quat_xyzw[ie], rq, rR)
        md = None
    else:
        if not (max_diff_s >= 0):
            raise OptivibError(f"max_diff_s {max_diff_s!r}: expected a time >= 0 in s")
        short_is_est = ve.size <= vr.size
        a, b = (ve, vr) if short_is_est else (vr, ve)
        ta, tb = (est.t_s if short_is_est else ref.t_s)[a], (ref.t_s if short_is_est else est.t_s)[b]
        if tb.size:
            hi = np.minimum(np.searchsorted(tb, ta, side="left"), tb.size - 1)
            lo = np.maximum(hi - 1, 0)
            j = np.where(np.abs(tb[hi] - ta) < np.abs(ta - tb[lo]), hi, lo)  # a tie: the earlier
            ok = np.abs(tb[j] - ta) <= max_diff_s
        else:
            j, ok = np.zeros(ta.size, int), np.zeros(ta.size, bool)
        ia, ib = a[ok], b[j[ok]]
        ie, ir = (ia, ib) if short_is_est else (ib, ia)
        pairs = (est.t_s[ie], est.position_m[ie], est.quat_xyzw[ie], ref.position_m[ir], ref.quat_xyzw[ir])
        md = float(max_diff_s)
    t, p, qp, q, qq = pairs
    if t.size == 0:
        raise OptivibError(f"{est.name or 'estimate'}: no pose pairs with the reference {ref.name or ''} "
                           f"({method}{'' if md is None else f', max diff {md:g} s'})")
    return PosePairs(t, p, Rotation.from_quat(qp), q, Rotation.from_quat(qq), method, md)


def _stats(e: np.ndarray) -> dict:
    return {"n": int(e.size), "rmse": float(np.sqrt(np.mean(e ** 2))), "mean": float(np.mean(e)),
            "median": float(np.median(e)), "std": float(np.std(e)), "min": float(np.min(e)),
            "max": float(np.max(e))}


def ape(pairs: PosePairs) -> dict:
    """Absolute pose error: ``{"translation_m": stats, "rotation_deg": stats}``."""
    dt = np.linalg.norm(pairs.p_m - pairs.q_m, axis=1)
    dr = np.degrees((pairs.R_q.inv() * pairs.R_p).magnitude())
    return {"translation_m": _stats(dt), "rotation_deg": _stats(dr)}


def _delta_pairs(pairs: PosePairs, delta: float, unit: str) -> tuple[np.ndarray, np.ndarray]:
    n = pairs.n
    if unit == "frames":
        d = int(delta)
        if d != delta or d < 1:
            raise OptivibError(f"RPE delta {delta:g} frames: expected a whole number >= 1")
        i = np.arange(0, n - d, d)
        return i, i + d
    if unit == "s":
        x = pairs.t_s - pairs.t_s[0]
    else:
        x = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pairs.q_m, axis=0), axis=1))]
    I, J = [], []
    i = 0
    while i < n:
        j = int(np.searchsorted(x, x[i] + delta, side="left"))
        if j >= n:
            break
        j = max(j, i + 1)
        I.append(i)
        J.append(j)
        i = j
    return np.array(I, int), np.array(J, int)


def rpe(pairs: PosePairs, delta: float = 1.0, unit: str = "frames") -> dict:
    """Relative pose error over ``delta`` ``unit`` (see the module docstring):
    ``{"translation_m": stats, "rotation_deg": stats, "delta": delta, "unit": unit}``."""
    if unit not in DELTA_UNITS:
        raise OptivibError(f"RPE delta unit {unit!r}: expected one of {', '.join(DELTA_UNITS)}")
    if not (delta > 0):
        raise OptivibError(f"RPE delta {delta!r}: expected > 0")
    i, j = _delta_pairs(pairs, delta, unit)
    if i.size == 0:
        raise OptivibError(f"RPE over {delta:g} {unit}: no pose pair that far apart among {pairs.n} pairs")
    Rp_i, Rp_j, Rq_i, Rq_j = pairs.R_p[i], pairs.R_p[j], pairs.R_q[i], pairs.R_q[j]
    # relative motions in the first pose's frame: R_i^T R_j, R_i^T (t_j - t_i)
    dRp, dRq = Rp_i.inv() * Rp_j, Rq_i.inv() * Rq_j
    dtp = Rp_i.inv().apply(pairs.p_m[j] - pairs.p_m[i])
    dtq = Rq_i.inv().apply(pairs.q_m[j] - pairs.q_m[i])
    # E = dQ^-1 dP: rotation dRq^T dRp, translation dRq^T (dtp - dtq)
    E_R = dRq.inv() * dRp
    E_t = dRq.inv().apply(dtp - dtq)
    return {"translation_m": _stats(np.linalg.norm(E_t, axis=1)),
            "rotation_deg": _stats(np.degrees(E_R.magnitude())), "delta": float(delta), "unit": unit}
