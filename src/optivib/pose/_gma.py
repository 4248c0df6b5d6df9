"""Geometric moving average (GMA) — the signal conditioning of Mäkinen et al. (Eq. 5).

.. math::  S_j = (1 - \\alpha) S_{j-1} + \\alpha s_j, \\quad j > 0, \\qquad S_0 = s_0

with :math:`\\alpha = 0.02` in the paper.  This is the exponentially weighted moving
average: a first-order (one-pole) IIR low-pass, pole at :math:`1 - \\alpha`, with

* step response :math:`1 - (1 - \\alpha)^k` after ``k`` samples (time constant
  :math:`-1/\\ln(1-\\alpha) \\approx 1/\\alpha` samples, 49.5 for 0.02);
* a lag of :math:`(1 - \\alpha)/\\alpha` samples (49 for 0.02): the DC group delay,
  and the amount a ramp of slope ``r`` per sample trails by in steady state
  (``r (1-alpha)/alpha``);
* -3 dB at :math:`\\cos\\omega = 1 - \\alpha^2 / (2(1-\\alpha))`, i.e.
  ``f_c ≈ alpha / (2 pi sqrt(1-alpha)) * fs`` (0.32 % of the sample rate for 0.02).

Note the lag: comparing a filtered trajectory with an unfiltered one needs the
same filter on both, or a time shift.

Orientations are averaged on SO(3), not component-wise:
:math:`R_j = R_{j-1} \\exp(\\alpha \\log(R_{j-1}^T R_j^{in}))` — each step moves the
state the fraction ``alpha`` of the way along the geodesic (slerp) towards the new
sample.  About a fixed axis this is exactly Eq. 5 on the angle, and for small
rotations it equals Eq. 5 on rotation vectors; unlike filtering Euler angles it
has no wrap-around jump at ±180° and no gimbal-lock artefacts.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._errors import OptivibError
from ._trajectory import Trajectory

__all__ = ["gma", "gma_rotation", "gma_trajectory", "GMA_ALPHA"]

#: the paper's weight coefficient
GMA_ALPHA = 0.02


def _check_alpha(alpha) -> float:
    try:
        a = float(alpha)
    except (TypeError, ValueError):
        raise OptivibError(f"alpha {alpha!r}: expected a number in (0, 1]") from None
    if not (0.0 < a <= 1.0):
        raise OptivibError(f"alpha {alpha!r}: expected a number in (0, 1]")
    return a


def _valid_mask(valid, n, finite):
    if valid is None:
        return finite
    v = np.asarray(valid, bool).reshape(-1)
    if v.size != n:
        raise OptivibError(f"valid: expected {n} flags (one per sample), got {v.size}")
    return v & finite


def _hold(idx_valid: np.ndarray, n: int) -> np.ndarray:
    """For each sample, the index (into the valid samples) of the last valid one at or before it (-1: none)."""
    pos = np.full(n, -1)
    pos[idx_valid] = np.arange(idx_valid.size)
    return np.maximum.accumulate(pos)


def gma(values, alpha: float = GMA_ALPHA, valid=None) -> np.ndarray:
    """Geometric moving average (Eq. 5) along axis 0: ``S_j = (1 - alpha) S_{j-1} + alpha s_j``, ``S_0 = s_0``.

    A first-order low-pass lagging by ``(1 - alpha)/alpha`` samples (module docstring).  Use it for
    positions and other vector quantities; for orientations use :func:`gma_rotation`.

    Parameters
    ----------
    values : (n, ...) array_like
        Samples, equally spaced in time (the filter counts samples, not seconds).
    alpha : float
        Weight of the new sample, ``0 < alpha <= 1`` (1: no filtering).  Default 0.02 (the paper's).
    valid : (n,) bool array_like, optional
        Samples to use.  Invalid samples (and any with a non-finite value) do not update the state: the
        output there is the held state.  ``S_0`` is the first valid sample; outputs before it are NaN.

    Returns
    -------
    (n, ...) ndarray

    Examples
    --------
    >>> gma([0.0, 1.0, 1.0, 1.0], alpha=0.5)          # step response 1 - (1 - alpha)^k
    array([0.   , 0.5  , 0.75 , 0.875])
    """
    from scipy.signal import lfilter

    a = _check_alpha(alpha)
    x = np.asarray(values, float)
    if x.ndim == 0:
        raise OptivibError("values: expected an array of samples (n, ...), got a scalar")
    n = x.shape[0]
    flat = x.reshape(n, -1)
    ok = _valid_mask(valid, n, np.all(np.isfinite(flat), axis=1))
    out = np.full_like(flat, np.nan)
    iv = np.flatnonzero(ok)
    if iv.size:
        xv = flat[iv]
        # y[j] = (1-a) y[j-1] + a x[j] with y[-1] = x[0]  =>  y[0] = x[0] (S_0 = s_0)
        yv, _ = lfilter([a], [1.0, -(1.0 - a)], xv, axis=0, zi=((1.0 - a) * xv[0])[None, :])
        h = _hold(iv, n)
        out[h >= 0] = yv[h[h >= 0]]
    return out.reshape(x.shape)


def gma_rotation(rotations, alpha: float = GMA_ALPHA, valid=None):
    """Geometric moving average of orientations on SO(3).

    ``R_0 = R^in_0``,  ``R_j = R_{j-1} exp(alpha log(R_{j-1}^T R^in_j))``: each new sample pulls the state the
    fraction ``alpha`` of the geodesic towards it (slerp by ``alpha``) — Eq. 5 done on the rotation group,
    never component-wise on Euler angles (which jumps at ±180° yaw).  Same first-order low-pass and lag
    ``(1 - alpha)/alpha`` samples as :func:`gma` (exactly so about a fixed axis).  Computed on unit
    quaternions (the same result as composing :class:`scipy.spatial.transform.Rotation` objects, to
    rounding).

    Parameters
    ----------
    rotations : (n, 4) array_like or Rotation
        Quaternions **scalar-last** ``(qx, qy, qz, qw)`` (normalised here), or a ``Rotation`` of ``n``.
    alpha : float
        ``0 < alpha <= 1``; default 0.02.
    valid : (n,) bool array_like, optional
        Invalid samples (and non-finite quaternions) hold the state; outputs before the first valid
        sample are NaN.

    Returns
    -------
    (n, 4) ndarray
        Filtered quaternions, scalar-last ``(qx, qy, qz, qw)``, sign-continuous (``q_j . q_{j-1} >= 0``).
    """
    from scipy.spatial.transform import Rotation

    a = _check_alpha(alpha)
    if isinstance(rotations, Rotation):
        q = np.atleast_2d(rotations.as_quat())
    else:
        q = np.array(rotations, float)
        if q.ndim != 2 or q.shape[1] != 4:
            raise OptivibError(f"rotations: expected quaternions (n, 4) scalar-last (qx, qy, qz, qw), "
                               f"got shape {q.shape}")
    n = q.shape[0]
    norm = np.linalg.norm(np.where(np.isfinite(q), q, 0.0), axis=1)
    ok = _valid_mask(valid, n, np.all(np.isfinite(q), axis=1) & (norm > 0))
    out = np.full((n, 4), np.nan)
    iv = np.flatnonzero(ok)
    if not iv.size:
        return out
    qv = q[iv] / norm[iv, None]
    h = _hold(iv, n)
    out[h >= 0] = _slerp_recursion(qv, a)[h[h >= 0]]
    return out


def _slerp_recursion(q: np.ndarray, a: float) -> np.ndarray:
    """``S_0 = q_0``, ``S_j = S_{j-1} (S_{j-1}^* q_j)^alpha`` on unit quaternions (m, 4), scalar-last.

    The power takes the shorter of the two quaternions of the step (angle <= pi); the
    outputs are sign-continuous.  A recursion, so a loop over the samples, on Python
    floats (a ``Rotation`` per sample costs ten times as much).
    """
    rows = q.tolist()
    sx, sy, sz, sw = rows[0]
    res = [rows[0]]
    px, py, pz, pw = rows[0]
    sqrt, atan2, sin, cos = math.sqrt, math.atan2, math.sin, math.cos
    for x, y, z, w in rows[1:]:
        # step d = S^* q
        dw = sw * w + sx * x + sy * y + sz * z
        dx = sw * x - w * sx - (sy * z - sz * y)
        dy = sw * y - w * sy - (sz * x - sx * z)
        dz = sw * z - w * sz - (sx * y - sy * x)
        if dw < 0.0:  # the same rotation the short way round
            dx, dy, dz, dw = -dx, -dy, -dz, -dw
        vn = sqrt(dx * dx + dy * dy + dz * dz)
        half = a * atan2(vn, dw)  # alpha times half the step angle
        f = sin(half) / vn if vn > 0.0 else 0.0
        ex, ey, ez, ew = f * dx, f * dy, f * dz, cos(half)
        # S <- S e, renormalised
        nx = sw * ex + ew * sx + (sy * ez - sz * ey)
        ny = sw * ey + ew * sy + (sz * ex - sx * ez)
        nz = sw * ez + ew * sz + (sx * ey - sy * ex)
        nw = sw * ew - (sx * ex + sy * ey + sz * ez)
        r = 1.0 / sqrt(nx * nx + ny * ny + nz * nz + nw * nw)
        sx, sy, sz, sw = nx * r, ny * r, nz * r, nw * r
        if sx * px + sy * py + sz * pz + sw * pw < 0.0:  # continuous sign of the output
            px, py, pz, pw = -sx, -sy, -sz, -sw
        else:
            px, py, pz, pw = sx, sy, sz, sw
        res.append((px, py, pz, pw))
    return np.array(res)


def gma_trajectory(traj: Trajectory, alpha: float = GMA_ALPHA) -> Trajectory:
    """``traj`` conditioned by the GMA: positions with :func:`gma`, orientations with :func:`gma_rotation`.

    The filter runs over the valid samples in order (invalid ones hold the state); the result keeps
    ``traj``'s times, validity and reasons (invalid samples stay NaN).  Quaternions are scalar-last
    ``(qx, qy, qz, qw)``.  The output lags the input by ``(1 - alpha)/alpha`` samples (49 for 0.02).
    The covariance is dropped (``cov=None``): the filtered samples are correlated.  ``meta["gma_alpha"]``
    records ``alpha``.
    """
    a = _check_alpha(alpha)
    p = gma(traj.position_m, a, valid=traj.valid)
    q = gma_rotation(traj.quat_xyzw, a, valid=traj.valid)
    p[~traj.valid] = np.nan
    q[~traj.valid] = np.nan
    meta = dict(traj.meta)
    meta["gma_alpha"] = a
    return dataclasses.replace(traj, position_m=p, quat_xyzw=q, cov=None, meta=meta)
