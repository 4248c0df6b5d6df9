"""Compiled inner loop of :func:`optivib.track._register.register_windows` (Numba).

Per window and iteration: sample the template's quintic B-spline at the current estimate (two
separable 6-tap passes over the window, or over its selected pixels only: see
:func:`~optivib.track._register.select_pixels`), form the residual against the frame, project it on
the window's precomputed Jacobian (:class:`~optivib.track._register.PhaseCache`) and take the
Gauss-Newton step.  A window stops when it has converged, used up its iterations, or needs what
only the caller has: frame pixels at another whole-pixel position, or the Jacobian of another
sub-pixel phase cell.  The caller provides those and calls again.

``tests/track/test_register.py`` checks the result against an independent least-squares fit
(:func:`scipy.optimize.least_squares` on :func:`scipy.ndimage.map_coordinates` of the template).
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: status of a window in :func:`iterate`
RUNNING, CONVERGED, EXHAUSTED, NEED_PIXELS, NEED_CELL = 0, 1, 2, 3, 4
#: a window keeps its whole-pixel position while its exact position stays this close (px); the
#: template is sampled up to this far from its pixel grid (its patches have a margin of 4 px)
HOLD_PX = 0.6
#: a window keeps its Jacobian's phase cell while its offset stays within this many cells of the cell's
#: centre (:meth:`optivib.track._register.PhaseCache.cell` applies the same rule when it picks the cell)
CELL_HOLD = 0.75


@njit(inline="always")
def _weights(t, M, out):
    """``out[m] = sum_j M[j, m] t^j``: the B-spline weights (:func:`optivib.track._spline.bspline_weights`)."""
    taps = M.shape[1]
    for m in range(taps):
        out[m] = 0.0
    tj = 1.0
    for j in range(M.shape[0]):
        for m in range(taps):
            out[m] += M[j, m] * tj
        tj *= t


@njit(inline="always")
def _sample(C, sx, sy, h, w, M, lo, wx, wy, tmp, V):
    """``V[i * w + j]`` = the spline at ``(sx + j, sy + i)`` (template pixel coordinates)."""
    kx = int(np.floor(sx))
    ky = int(np.floor(sy))
    _weights(sx - kx, M, wx)
    _weights(sy - ky, M, wy)
    taps = wx.size
    for r in range(h + taps - 1):
        row = ky - lo + r
        c0 = kx - lo
        for j in range(w):
            s = 0.0
            for m in range(taps):
                s += wx[m] * C[row, c0 + j + m]
            tmp[r, j] = s
    for i in range(h):
        for j in range(w):
            s = 0.0
            for m in range(taps):
                s += wy[m] * tmp[i + m, j]
            V[i * w + j] = s


@njit(inline="always")
def _sample_selected(C, sx, sy, M, lo, wx, wy, tmp, V, ti, tj, nt, si, sj, ns):
    """``V[q]`` = the spline at ``(sx + sj[q], sy + si[q])`` for the ``ns`` selected pixels ``q``; the first
    pass fills only the ``nt`` entries ``(ti, tj)`` of ``tmp`` that the second one reads."""
    kx = int(np.floor(sx))
    ky = int(np.floor(sy))
    _weights(sx - kx, M, wx)
    _weights(sy - ky, M, wy)
    taps = wx.size
    for t in range(nt):
        r = ti[t]
        j = tj[t]
        row = ky - lo + r
        c0 = kx - lo + j
        s = 0.0
        for m in range(taps):
            s += wx[m] * C[row, c0 + m]
        tmp[r, j] = s
    for q in range(ns):
        i = si[q]
        j = sj[q]
        s = 0.0
        for m in range(taps):
            s += wy[m] * tmp[i + m, j]
        V[q] = s


@njit(inline="always")
def _evaluate(k, I, C, sx, sy, h, w, M, lo, ak, bk, J1, ns, si, sj, nt, ti, tj, wx, wy, tmp, V, G, g, rr, sums):
    """Model of window ``k`` at template position ``(sx, sy)``: ``g = J1[k] r``, ``rr[k]``, ``sums[k]``
    (over the whole window when ``ns[k] < 0``, else over its ``ns[k]`` selected pixels, gathered into ``G``)."""
    if ns[k] < 0:
        _sample(C, sx, sy, h, w, M, lo, wx, wy, tmp, V)
        npx = h * w
        X = I[k]
    else:
        _sample_selected(C, sx, sy, M, lo, wx, wy, tmp, V, ti[k], tj[k], nt[k], si[k], sj[k], ns[k])
        npx = ns[k]
        for q in range(npx):
            G[q] = I[k, si[k, q] * w + sj[k, q]]
        X = G
    for c in range(4):
        g[c] = 0.0
    s_r2 = 0.0
    s_i = 0.0
    s_i2 = 0.0
    s_m = 0.0
    s_m2 = 0.0
    s_im = 0.0
    for q in range(npx):
        mj = ak * V[q] + bk
        ij = X[q]
        rj = ij - mj
        for c in range(4):
            g[c] += J1[k, c, q] * rj
        s_r2 += rj * rj
        s_i += ij
        s_i2 += ij * ij
        s_m += mj
        s_m2 += mj * mj
        s_im += ij * mj
    rr[k] = s_r2
    sums[k, 0] = s_i
    sums[k, 1] = s_i2
    sums[k, 2] = s_m
    sums[k, 3] = s_m2
    sums[k, 4] = s_im


@njit(inline="always")
def _position(q, cur, size, w):
    """Whole-pixel frame position of a window whose exact position is ``q``: ``cur`` while ``q`` stays
    within ``HOLD_PX`` of it (so an estimate on a half-pixel boundary does not switch between two pixel
    sets at every step), else the nearest; clipped to the frame, and whether it was inside."""
    k = cur if abs(q - cur) <= HOLD_PX else int(np.rint(q))
    if k < 0:
        return 0, False
    if k + w > size:
        return max(size - w, 0), False
    return k, True


@njit(cache=True, nogil=True)
def iterate(I, C, h, w, ox, oy, x0, y0, fx0, fy0, ix, iy, fw, fh, p, a, b, J1, A1inv, cx, cy, cells, M, lo,
            hi_x, hi_y, tol, max_iter, n_iter, status, inside, rr, sums, ns, si, sj, nt, ti, tj):
    """Gauss-Newton iterations of the windows whose ``status`` is ``RUNNING`` (see the module docstring).

    ``I`` (n, h * w) holds the frame pixels of each window at its whole-pixel position ``ix, iy`` (set
    here to the new position with ``NEED_PIXELS``); ``fx0, fy0`` are the windows' frame positions at
    zero displacement, ``ox, oy`` the frame
    coordinates of template pixel (0, 0), ``x0, y0`` the windows' top-left template pixels.  ``J1``
    and ``A1inv`` are the gain-free Jacobian and inverse Hessian of each window at its phase cell
    ``(cx, cy)`` (``cells`` per pixel).  A window with ``ns[k] >= 0`` uses only its selected pixels
    ``(si[k, q], sj[k, q])`` (row, column in the window) for ``q < ns[k]``, ``J1[k]``'s first ``ns[k]``
    columns, and reads ``(ti, tj)[k, :nt[k]]`` of the first sampling pass.  Updates ``p, a, b, n_iter, status, inside`` in
    place; ``rr[k]`` is the residual sum of squares of the last model evaluated and ``sums[k]`` its
    ``(sum I, sum I^2, sum M, sum M^2, sum I M)`` (for the correlation).
    """
    n = I.shape[0]
    P = h * w
    taps = M.shape[1]
    wx = np.empty(taps)
    wy = np.empty(taps)
    tmp = np.empty((h + taps - 1, w))
    V = np.empty(P)
    G = np.empty(P, I.dtype)
    g = np.empty(4)
    for k in range(n):
        if status[k] != RUNNING:
            continue
        while True:
            if n_iter[k] >= max_iter:
                status[k] = EXHAUSTED
                break
            qx, in_x = _position(fx0[k] + p[k, 0], ix[k], fw, w)
            qy, in_y = _position(fy0[k] + p[k, 1], iy[k], fh, h)
            if qx != ix[k] or qy != iy[k]:
                ix[k] = qx
                iy[k] = qy
                status[k] = NEED_PIXELS
                break
            sx = ix[k] - ox[k] - p[k, 0]
            sy = iy[k] - oy[k] - p[k, 1]
            ok = in_x and in_y and lo <= sx <= hi_x and lo <= sy <= hi_y
            sx = min(max(sx, lo), hi_x)
            sy = min(max(sy, lo), hi_y)
            ux = (sx - x0[k]) * cells
            uy = (sy - y0[k]) * cells
            if abs(ux - cx[k]) > CELL_HOLD or abs(uy - cy[k]) > CELL_HOLD:
                status[k] = NEED_CELL
                break
            inside[k] = ok
            _evaluate(k, I, C, sx, sy, h, w, M, lo, a[k], b[k], J1, ns, si, sj, nt, ti, tj, wx, wy, tmp, V, G,
                      g, rr, sums)
            n_iter[k] += 1
            d = np.empty(4)
            for r_ in range(4):
                s = 0.0
                for c in range(4):
                    s += A1inv[k, r_, c] * g[c]
                d[r_] = s
            # delta = inv(J J^T) J r with J = diag(a, a, 1, 1) J1
            d[0] /= a[k]
            d[1] /= a[k]
            p[k, 0] += d[0]
            p[k, 1] += d[1]
            a[k] += d[2]
            b[k] += d[3]
            if max(abs(d[0]), abs(d[1])) < tol:
                status[k] = CONVERGED
                # the residual was taken before this step: when it still changed the gain or offset
                # noticeably (a poor photometric start), take it again at the solution
                npx = P if ns[k] < 0 else ns[k]
                if abs(d[2]) > 1e-3 * abs(a[k]) or abs(d[3]) > 1e-3 * (abs(sums[k, 0]) / npx + 1.0):
                    sx = min(max(ix[k] - ox[k] - p[k, 0], lo), hi_x)
                    sy = min(max(iy[k] - oy[k] - p[k, 1], lo), hi_y)
                    _evaluate(k, I, C, sx, sy, h, w, M, lo, a[k], b[k], J1, ns, si, sj, nt, ti, tj, wx, wy, tmp,
                              V, G, g, rr, sums)
                break


@njit(cache=True)
def sample_batch(C, kx, ky, lo, wx, dwx, wy, dwy, h, w, V, Vx, Vy):
    """The spline and its derivatives over the windows whose support starts at ``(kx - lo, ky - lo)``, with
    the separable weights ``wx, dwx, wy, dwy`` (n, taps) of each: ``V, Vx, Vy`` (n, h, w), written in
    place.  One fixed order of summation, one thread: a window's values are the same bits whichever
    windows are sampled with it (:func:`optivib.track._spline.sample_windows`, ``batch_invariant``)."""
    taps = wx.shape[1]
    rows = h + taps - 1
    ax = np.empty((rows, w))
    axd = np.empty((rows, w))
    for k in range(kx.size):
        r0 = ky[k] - lo
        c0 = kx[k] - lo
        for r in range(rows):
            for j in range(w):
                s = 0.0
                sd = 0.0
                for m in range(taps):
                    c = C[r0 + r, c0 + j + m]
                    s += wx[k, m] * c
                    sd += dwx[k, m] * c
                ax[r, j] = s
                axd[r, j] = sd
        for i in range(h):
            for j in range(w):
                v = 0.0
                vx = 0.0
                vy = 0.0
                for m in range(taps):
                    v += wy[k, m] * ax[i + m, j]
                    vx += wy[k, m] * axd[i + m, j]
                    vy += dwy[k, m] * ax[i + m, j]
                V[k, i, j] = v
                Vx[k, i, j] = vx
                Vy[k, i, j] = vy
