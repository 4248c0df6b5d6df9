"""Float-precision registration of image windows to a template: translation + gain + offset.

Model (for each window ``w``, pixels ``x`` on the integer grid of the frame)::

    I(x) = a_w * T(x - p_w) + b_w + noise

with the template ``T`` evaluated through its quintic B-spline
(:mod:`optivib.track._spline`).  Interpolating the (nearly noise-free,
averaged) template instead of the noisy frame keeps the frame's noise white
and un-smoothed, so the Gauss-Newton least-squares estimate is the maximum
likelihood estimate for Gaussian noise and reaches the Cramer-Rao bound
(Lucas & Kanade 1981 in the "forwards-additive" form of Baker & Matthews
2004, with the roles of template and image exchanged).

The Jacobian ``J`` of a window depends only on its sub-pixel phase: it is computed once per
window and phase cell of 0.1 px (:class:`PhaseCache`) and reused in every later frame, and the
iterations run compiled (:mod:`optivib.track._gn`).  A window whose information lies on a few of its
pixels (the edges of a checkerboard's squares) is registered on those only
(:func:`select_pixels`, after Dellaert & Collins 1999): its cost grows with the length of its
edges, not its area, and its Cramer-Rao bound stays within 1 % of the whole window's.

The covariance of ``p_w`` is ``s^2 (J^T J)^-1`` (the translation block),
where ``s^2`` is the residual variance estimated from the same window:
``s^2 = sum r^2 / (n_pixels - 4)``.  This is the per-sample uncertainty
reported by the tracker.

References
----------
F. Dellaert, R. Collins (1999). Fast image-based tracking by selective pixel integration. ICCV 99
Workshop on frame-rate vision.
B. D. Lucas, T. Kanade (1981). An iterative image registration technique with
an application to stereo vision. IJCAI'81, 674-679.
S. Baker, I. Matthews (2004). Lucas-Kanade 20 years on: a unifying framework.
IJCV 56(3), 221-255. https://doi.org/10.1023/B:VISI.0000011205.11775.fd
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scipy import ndimage

from ._spline import SUPPORT_HI, SUPPORT_LO, blocks, sample_windows

__all__ = ["WindowSet", "RegistrationResult", "PhaseCache", "register_windows", "select_pixels", "warm_up"]


@dataclass(frozen=True)
class WindowSet:
    """Rectangular windows of the template, all of one size.

    Attributes
    ----------
    C : (H, W) ndarray
        Cubic-spline coefficients of the template image.
    origin_xy_px : (2,) ndarray
        Frame coordinates of the template's pixel ``(0, 0)`` in the reference frame.
    x0, y0 : (n,) int ndarrays
        Template-pixel coordinates of each window's top-left pixel.
    shape : (int, int)
        ``(h, w)`` of each window.
    """

    C: np.ndarray
    origin_xy_px: np.ndarray
    x0: np.ndarray
    y0: np.ndarray
    shape: tuple[int, int]

    @property
    def n(self) -> int:
        return int(self.x0.size)


@dataclass(frozen=True)
class RegistrationResult:
    """Per-window result of :func:`register_windows` (arrays over windows)."""

    p_xy_px: np.ndarray      # (n, 2) translation, frame <- reference
    cov_px2: np.ndarray      # (n, 2, 2)
    gain: np.ndarray         # (n,)
    offset: np.ndarray       # (n,)
    residual_sigma: np.ndarray  # (n,) grey levels
    ncc: np.ndarray          # (n,) correlation of model and image
    converged: np.ndarray    # (n,) bool
    inside: np.ndarray       # (n,) bool: window inside the frame
    n_iter: int
    window_xy_px: np.ndarray | None = None  # (n, 2) int: frame pixel of each window's top-left sample used


def gaussian_radius(sigma_px: float) -> int:
    """Radius, px, of the Gaussian low-pass as ``scipy.ndimage.gaussian_filter(truncate=3)`` samples it (0: none)."""
    return int(3.0 * sigma_px + 0.5) if sigma_px > 0 else 0


def gaussian_kernel(sigma_px: float) -> np.ndarray:
    """Normalised 1-D sampled Gaussian, radius :func:`gaussian_radius`."""
    r = gaussian_radius(sigma_px)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_px) ** 2)
    return k / k.sum()


def _gather(frame: np.ndarray, x: np.ndarray, y: np.ndarray, shape: tuple[int, int], sigma: float = 0.0
            ) -> np.ndarray:
    """The ``shape`` windows at top-left pixels ``(x, y)`` of ``frame``, float32, low-passed with ``sigma``
    (the filter sees the frame around each window; outside the frame the border pixel is repeated)."""
    h, w = shape
    m = gaussian_radius(sigma)
    fh, fw = frame.shape
    H, W = h + 2 * m, w + 2 * m
    if x.min() - m >= 0 and y.min() - m >= 0 and x.max() + w + m <= fw and y.max() + h + m <= fh:
        block = blocks(frame, (H, W))[y - m, x - m].astype(np.float32)
    else:
        rows = np.clip(y[:, None] - m + np.arange(H)[None, :], 0, fh - 1)
        cols = np.clip(x[:, None] - m + np.arange(W)[None, :], 0, fw - 1)
        block = frame[rows[:, :, None], cols[:, None, :]].astype(np.float32)
    if m == 0:
        return block
    block = ndimage.gaussian_filter(block, (0, sigma, sigma), mode="nearest", truncate=3.0)
    return block[:, m:m + h, m:m + w]


#: pixel selection (:func:`select_pixels`): the selected pixels keep the trace of the translation's
#: Cramer-Rao bound within this factor of the whole window's ...
SELECT_MAX_CRB_RATIO = 1.01
#: ... and are used only when they are at most this fraction of the window (the whole window's
#: contiguous loops are faster than indexed ones)
SELECT_MAX_FRACTION = 0.6
#: fractions of the gradient energy (along x and along y) left out, tried in turn
_SELECT_DROP = (0.02, 0.005, 0.001)


def select_pixels(V: np.ndarray, Vx: np.ndarray, Vy: np.ndarray, *, max_crb_ratio: float = SELECT_MAX_CRB_RATIO,
                  max_fraction: float = SELECT_MAX_FRACTION) -> np.ndarray | None:
    """The informative pixels of one template window, or None for the whole window.

    Pixels are ranked by their gradient energy ``Vx^2 + Vy^2``; the fewest that hold all but a
    fraction (2 %, then 0.5 %, 0.1 %) of the energy along x and along y are kept and grown by one pixel
    in every direction, so that they still hold the edges when the template is sampled up to
    ``HOLD_PX`` (0.6 px) off its grid.  The first such set whose Cramer-Rao bound (trace of the
    translation block of ``inv(J J^T)``, ``J = [Vx, Vy, V, 1]``: translation, gain and offset) is within
    ``max_crb_ratio`` of the whole window's is returned, as sorted flat indices into the ``(h, w)``
    window, if it is at most ``max_fraction`` of the window (a texture that is informative everywhere
    keeps its whole window).

    Parameters
    ----------
    V, Vx, Vy : (h, w) ndarray
        The template window and its derivatives at its own pixel grid.

    Returns
    -------
    (m,) int64 ndarray or None
    """
    h, w = V.shape
    gx2, gy2 = Vx.ravel() ** 2, Vy.ravel() ** 2
    J = np.stack([Vx.ravel(), Vy.ravel(), V.ravel(), np.ones(h * w)])

    def crb(cols):
        try:
            return float(np.trace(np.linalg.inv(J[:, cols] @ J[:, cols].T)[:2, :2]))
        except np.linalg.LinAlgError:
            return np.inf

    full = crb(slice(None))
    tx, ty = gx2.sum(), gy2.sum()
    if not (np.isfinite(full) and tx > 0 and ty > 0):
        return None
    order = np.argsort(-(gx2 + gy2), kind="stable")
    cx, cy = np.cumsum(gx2[order]) / tx, np.cumsum(gy2[order]) / ty
    for drop in _SELECT_DROP:
        keep = max(int(np.searchsorted(cx, 1.0 - drop)), int(np.searchsorted(cy, 1.0 - drop))) + 1
        if keep > max_fraction * h * w:  # (growing the set only adds pixels)
            return None
        mask = np.zeros(h * w, bool)
        mask[order[:keep]] = True
        mask = ndimage.binary_dilation(mask.reshape(h, w), np.ones((3, 3), bool)).ravel()
        if mask.mean() > max_fraction:
            return None
        idx = np.flatnonzero(mask)
        if crb(idx) <= max_crb_ratio * full:
            return idx
    return None


def _selection_arrays(idx: np.ndarray, shape: tuple[int, int], taps: int):
    """``(si, sj, ti, tj)`` int64 of a selection: rows and columns of its pixels, and of the entries of
    the first (horizontal) sampling pass that the second reads (``taps`` rows from each pixel's)."""
    h, w = shape
    si, sj = np.divmod(idx, w)
    need = np.zeros((h + taps - 1, w), bool)
    for m in range(taps):
        need[si + m, sj] = True
    ti, tj = np.nonzero(need)
    return si, sj, ti, tj


class PhaseCache:
    """Steepest-descent images and inverse Hessian of a template's windows, per sub-pixel phase cell.

    The template is sampled at ``x0 + u`` with ``|u| <= HOLD_PX`` (0.6 px: the window's whole-pixel
    position follows the frame, :mod:`optivib.track._gn`), so every registration of a window against
    the same template needs the Jacobian at one of few phases.  They are computed once per window
    and cell of ``1 / cells`` px and reused in every later iteration and frame (the precomputed-Jacobian
    counterpart of the
    inverse-compositional algorithm of Baker & Matthews 2004 for a translation, with the template
    still interpolated so that the frame's noise stays white).  The Jacobian is taken at the cell's
    centre, at most ``CELL_HOLD / cells`` (0.075) px from the estimate (:meth:`cell`): the solution satisfies the
    normal equations with template gradients within that distance of it (a chord iteration).

    Gain-free, as ``J1 = [-dT/dx, -dT/dy, T, 1]`` and ``inv(J1 J1^T)``; the gain ``a`` enters as
    ``J = diag(a, a, 1, 1) J1``.  With a prefilter, also the filtered-noise term ``(K J1)(K J1)^T``
    of the covariance.

    With ``select`` (the default), each window's informative pixels are chosen once
    (:func:`select_pixels`, on the template at the window's own grid) and its ``J1`` holds only their
    columns; :meth:`selection` gives them.

    An entry is the same bits whenever and with whichever other windows it was computed
    (``sample_windows(batch_invariant=True)``): a registration's result does not depend on what the
    cache held before, so a copy of a tracker started with an empty cache (on a Dask worker,
    :mod:`optivib.scaleout`) gives the results of the original.

    One cache belongs to one template (its spline coefficients) and one window shape: clear it when
    the template changes, or :meth:`forget` the windows whose content changed.
    """

    def __init__(self, cells: int = 10, max_bytes: int = 256 << 20, select: bool = True):
        self.cells = int(cells)
        self.max_bytes = int(max_bytes)
        self.select = bool(select)
        self._w: dict = {}  # (x0, y0) of a window -> {(cx, cy): [J1, A1inv, B1 or None]}
        self._sel: dict = {}  # (x0, y0) of a window -> its selected flat pixel indices, or None (all)
        self._bytes = 0
        self._last = None  # (keys, J1, A1inv, B1) of the last call: iterations that stay in their cells
        self._packed: dict = {}  # window set (shape, x0s, y0s) -> kernel arrays of their selections

    def __len__(self) -> int:
        """Entries (window and phase cell) held."""
        return sum(len(c) for c in self._w.values())

    def clear(self) -> None:
        self._w.clear()
        self._sel.clear()
        self._bytes = 0
        self._last = None
        self._packed.clear()

    def copy(self) -> "PhaseCache":
        """A cache with the same entries (for a copy of the template; the arrays are shared, never written)."""
        out = PhaseCache(self.cells, self.max_bytes, self.select)
        out._w = {k: {c: list(e) for c, e in cells.items()} for k, cells in self._w.items()}
        out._sel = dict(self._sel)
        out._bytes = self._bytes
        return out

    def adopt(self, other: "PhaseCache", x0, y0, to_x0=None, to_y0=None) -> None:
        """Windows ``(to_x0, to_y0)`` (default ``(x0, y0)``) take ``other``'s entries of its windows
        ``(x0, y0)``: their content became that of ``other``'s."""
        src = list(zip(np.atleast_1d(x0).tolist(), np.atleast_1d(y0).tolist()))
        dst = src if to_x0 is None else list(zip(np.atleast_1d(to_x0).tolist(), np.atleast_1d(to_y0).tolist()))
        self.forget([d[0] for d in dst], [d[1] for d in dst])
        for s_, d_ in zip(src, dst):
            cells = other._w.get(s_)
            if cells:
                self._w[d_] = {c: list(e) for c, e in cells.items()}
                self._bytes += sum(e[0].nbytes for e in cells.values())
            if s_ in other._sel:
                self._sel[d_] = other._sel[s_]

    def forget(self, x0, y0) -> None:
        """Drop the entries of the windows with top-left template pixels ``(x0, y0)``."""
        for key in zip(np.atleast_1d(x0).tolist(), np.atleast_1d(y0).tolist()):
            cells = self._w.pop(key, None)
            if cells:
                self._bytes -= sum(e[0].nbytes for e in cells.values())
            self._sel.pop(key, None)
        self._last = None
        self._packed.clear()

    def selection(self, ws: WindowSet) -> list:
        """Per window of ``ws``: its selected flat pixel indices (sorted), or None for the whole window
        (chosen on first use and kept)."""
        keys = list(zip(ws.x0.tolist(), ws.y0.tolist()))
        todo = list({key: k for k, key in enumerate(keys) if key not in self._sel}.values())
        if todo:
            if not self.select:
                self._sel.update((keys[k], None) for k in todo)
            else:
                m = np.asarray(todo)
                V, Vx, Vy = sample_windows(ws.C, ws.x0[m].astype(np.float64), ws.y0[m].astype(np.float64), ws.shape,
                                           batch_invariant=True)
                for j, k in enumerate(todo):
                    self._sel[keys[k]] = select_pixels(V[j], Vx[j], Vy[j])
        return [self._sel[key] for key in keys]

    def _kernel_selection(self, ws: WindowSet, taps: int):
        """``(ns, si, sj, nt, ti, tj)`` of :func:`optivib.track._gn.iterate` for the windows of ``ws``."""
        keys = (ws.shape, tuple(ws.x0.tolist()), tuple(ws.y0.tolist()))
        hit = self._packed.get(keys)
        if hit is not None:
            return hit
        if len(self._packed) >= 64:
            self._packed.clear()
        sel = self.selection(ws)
        arrs = [None if q is None else _selection_arrays(q, ws.shape, taps) for q in sel]
        n = ws.n
        ns = np.array([-1 if q is None else q.size for q in sel], np.int64)
        nt = np.array([0 if a is None else a[2].size for a in arrs], np.int64)
        si = np.zeros((n, max(ns.max(initial=0), 0)), np.int64)
        sj = np.zeros_like(si)
        ti = np.zeros((n, nt.max(initial=0)), np.int64)
        tj = np.zeros_like(ti)
        for k, a in enumerate(arrs):
            if a is not None:
                si[k, :ns[k]], sj[k, :ns[k]], ti[k, :nt[k]], tj[k, :nt[k]] = a
        out = self._packed[keys] = (ns, si, sj, nt, ti, tj)
        return out

    def _compute(self, ws: WindowSet, m: np.ndarray, cx: np.ndarray, cy: np.ndarray) -> None:
        """Entries of windows ``m`` of ``ws`` at cells ``(cx, cy)`` (one batched sampling)."""
        K = self.cells
        sel = self.selection(WindowSet(ws.C, ws.origin_xy_px, ws.x0[m], ws.y0[m], ws.shape))
        V, Vx, Vy = sample_windows(ws.C, ws.x0[m] + cx / K, ws.y0[m] + cy / K, ws.shape, batch_invariant=True)
        h, w = ws.shape
        J1 = np.stack([-Vx, -Vy, V, np.ones_like(V)], axis=1).reshape(m.size, 4, h * w)
        J1 = [J if q is None else np.ascontiguousarray(J[:, q]) for J, q in zip(J1, sel)]
        A1 = np.stack([np.einsum("ip,jp->ij", J, J, optimize=False) for J in J1]).astype(np.float64)  # no BLAS
        try:
            A1inv = np.linalg.inv(A1)
        except np.linalg.LinAlgError:
            A1inv = np.linalg.pinv(A1)
        for j, (x0, y0, c, d) in enumerate(zip(ws.x0[m].tolist(), ws.y0[m].tolist(), cx.tolist(), cy.tolist())):
            self._w.setdefault((x0, y0), {})[(c, d)] = [J1[j], A1inv[j], None]
            self._bytes += J1[j].nbytes

    def fill(self, ws: WindowSet, max_bytes: int = 64 << 20) -> None:
        """Compute every phase cell of every window of ``ws`` now, in batches, if they take at most
        ``max_bytes``: many small windows (features) then never stop for a missing cell.  A window's
        template offsets stay within ``HOLD_PX`` of its top-left pixel (:mod:`optivib.track._gn`), so
        ``2 * ceil(HOLD_PX * cells) + 1`` cells per axis cover them."""
        from ._gn import HOLD_PX

        K = self.cells
        c = np.arange(-int(np.ceil(HOLD_PX * K)), int(np.ceil(HOLD_PX * K)) + 1)
        cxy = np.stack(np.meshgrid(c, c, indexing="ij"), -1).reshape(-1, 2)
        n_cells = len(cxy)
        h, w = ws.shape
        if ws.n * n_cells * 4 * h * w * ws.C.itemsize > min(max_bytes, self.max_bytes - self._bytes):
            return
        win = np.repeat(np.arange(ws.n), n_cells)
        cells = np.tile(cxy, (ws.n, 1))
        batch = max(1, (8 << 20) // (4 * (h + 5) * (w + 5) * 8))  # ~8 MB of temporaries per batch
        for i in range(0, win.size, batch):
            self._compute(ws, win[i:i + batch], cells[i:i + batch, 0], cells[i:i + batch, 1])

    def cell(self, u: np.ndarray, current: np.ndarray | None = None) -> np.ndarray:
        """Phase cell of offsets ``u`` (px): the nearest, or ``current`` where ``u`` is within ``CELL_HOLD``
        (0.75) cells of its centre (the hysteresis keeps an estimate on a cell boundary from switching
        Jacobians at every step; the compiled loop asks for a new cell by the same rule)."""
        from ._gn import CELL_HOLD

        near = np.rint(u * self.cells).astype(np.int64)
        if current is None:
            return near
        return np.where(np.abs(u * self.cells - current) > CELL_HOLD, near, current)

    def get(self, ws: WindowSet, cx: np.ndarray, cy: np.ndarray, prefilter_sigma_px: float = 0.0):
        """``(J1 (n, 4, P), A1inv (n, 4, 4), B1 (n, 4, 4) or None)`` of the windows at phase cells ``(cx, cy)``
        (:meth:`cell`): the template sampled at ``x0 + cx / cells``, ``y0 + cy / cells``.  A window with a
        pixel selection has its selected pixels' columns first and zeros after them; ``P`` is the
        largest number of columns of the windows."""
        keys = list(zip(ws.x0.tolist(), ws.y0.tolist(), cx.tolist(), cy.tolist()))
        w = self._w
        miss = [k for k, (a, b, c, d) in enumerate(keys) if (c, d) not in w.get((a, b), ())]
        if miss:
            if self._bytes > self.max_bytes:
                self.clear()
            m = np.asarray(miss)
            self._compute(ws, m, cx[m], cy[m])
        entries = [w[(a, b)][(c, d)] for a, b, c, d in keys]
        last = self._last
        if last is not None and last[0] == keys and (prefilter_sigma_px <= 0 or last[3] is not None):
            return last[1], last[2], last[3] if prefilter_sigma_px > 0 else None  # the same cells as before
        cols = [e[0].shape[1] for e in entries]
        if len(entries) == 1:
            J1 = entries[0][0][None]
        elif min(cols) == max(cols):
            J1 = np.stack([e[0] for e in entries])
        else:
            J1 = np.zeros((len(entries), 4, max(cols)), entries[0][0].dtype)
            for j, e in enumerate(entries):
                J1[j, :, :cols[j]] = e[0]
        A1inv = np.stack([e[1] for e in entries])
        self._last = (keys, J1, A1inv, None)
        if prefilter_sigma_px <= 0:
            return J1, A1inv, None
        need = [j for j, e in enumerate(entries) if e[2] is None]
        if need:
            # the filtered-noise term over the pixels used: J1 on the whole window, zero off the selection
            h, w = ws.shape
            sel = self.selection(ws)
            Jw = np.zeros((len(need), 4, h * w))
            for i, j in enumerate(need):
                Jw[i][:, slice(None) if sel[j] is None else sel[j]] = entries[j][0]
            KJ = ndimage.gaussian_filter(Jw.reshape(len(need), 4, h, w), (0, 0, prefilter_sigma_px, prefilter_sigma_px),
                                         mode="constant", truncate=3.0).reshape(len(need), 4, h * w)
            B1 = KJ @ KJ.transpose(0, 2, 1)
            for i, j in enumerate(need):
                entries[j][2] = B1[i]
        B1 = np.stack([e[2] for e in entries])
        self._last = (keys, J1, A1inv, B1)
        return J1, A1inv, B1


def warm_up() -> None:
    """Load the compiled registration loop now (Numba's on-disk cache, ~0.5 s; compiled on the first use
    after an install), e.g. before a live stream starts, so the first frames do not wait for it."""
    from ._spline import spline_coefficients

    rng = np.random.default_rng(0)
    T = ndimage.gaussian_filter(rng.normal(0.0, 50.0, (40, 40)), 1.5) + 128.0
    ws = WindowSet(spline_coefficients(T), np.zeros(2), np.array([12]), np.array([12]), (15, 15))
    register_windows(T, ws, np.zeros(2), cache=PhaseCache(select=False))


def register_windows(frame: np.ndarray, ws: WindowSet, p0_xy_px: np.ndarray, *, gain0=None, offset0=None,
                     max_iter: int = 12, tol_px: float = 2e-4, prefilter_sigma_px: float = 0.0,
                     cache: PhaseCache | None = None, prefiltered: bool = False) -> RegistrationResult:
    """Register each template window to ``frame`` by Gauss-Newton, starting from ``p0_xy_px``.

    Parameters
    ----------
    frame : (h, w) ndarray
        Current image (any numeric dtype).
    ws : WindowSet
    p0_xy_px : (n, 2) or (2,) ndarray
        Starting translation of each window (reference -> frame), px.
    max_iter : int
        Maximum Gauss-Newton iterations.
    tol_px : float
        Convergence: the last translation step was below this, px.  Near the
        optimum the remaining error is of the order of the step squared.
    prefilter_sigma_px : float
        Gaussian low-pass applied to the frame windows (the template must
        have been filtered with the same sigma before its spline was made).
        It suppresses the aliased content that no interpolant can shift
        correctly, at a small cost in efficiency; the covariance accounts for
        the filtered (correlated) noise.
    cache : PhaseCache, optional
        The template's Jacobians per sub-pixel phase cell, kept by the caller
        for as long as the template does not change; a fresh one otherwise
        (the Jacobians are then computed for this call only).
    prefiltered : bool
        ``frame`` has already been low-passed with ``prefilter_sigma_px``
        (e.g. once for several window sets); the windows are then only
        gathered, and ``prefilter_sigma_px`` is used for the covariance.

    Returns
    -------
    RegistrationResult

    Notes
    -----
    Each iteration samples the template's spline at the current estimate
    (the exact model) and takes the Jacobian from ``cache`` (see
    :class:`PhaseCache`): no derivative images and no Hessian are computed
    per frame once a window's phase cells have been visited.
    """
    from . import _gn
    from ._spline import ORDER, _weight_polynomials

    n = ws.n
    h, w = ws.shape
    P = h * w
    cache = PhaseCache() if cache is None else cache
    p = np.broadcast_to(np.asarray(p0_xy_px, dtype=np.float64), (n, 2)).copy()
    a = np.ones(n) if gain0 is None else np.broadcast_to(np.asarray(gain0, float), (n,)).astype(np.float64)
    b = np.zeros(n) if offset0 is None else np.broadcast_to(np.asarray(offset0, float), (n,)).astype(np.float64)
    fh, fw = frame.shape
    ox = np.broadcast_to(np.asarray(ws.origin_xy_px[0], np.float64), (n,)).copy()
    oy = np.broadcast_to(np.asarray(ws.origin_xy_px[1], np.float64), (n,)).copy()
    x0, y0 = np.asarray(ws.x0, np.int64), np.asarray(ws.y0, np.int64)
    # frame coordinates of each window's top-left pixel in the reference frame
    fx0, fy0 = ox + x0, oy + y0
    lo = SUPPORT_LO  # sample positions whose spline support stays inside the coefficients
    hi_x, hi_y = ws.C.shape[1] - w - SUPPORT_HI, ws.C.shape[0] - h - SUPPORT_HI
    sigma = 0.0 if prefiltered else prefilter_sigma_px
    M = _weight_polynomials(ORDER)[0]
    ns, si, sj, nt, ti, tj = cache._kernel_selection(ws, M.shape[1])
    npx = np.where(ns < 0, P, ns)  # pixels each window is registered on
    status = np.zeros(n, np.int64)
    n_iter = np.zeros(n, np.int64)
    inside = np.ones(n, bool)
    rr = np.zeros(n)
    sums = np.zeros((n, 5))
    ix = np.clip(np.rint(fx0 + p[:, 0]).astype(np.int64), 0, max(fw - w, 0))  # whole-pixel positions
    iy = np.clip(np.rint(fy0 + p[:, 1]).astype(np.int64), 0, max(fh - h, 0))
    I = np.zeros((n, P), np.float32)
    cx = cy = None
    need_pixels = np.ones(n, bool)
    while True:
        if need_pixels.any():  # the windows that moved by whole pixels: new image samples
            k = np.flatnonzero(need_pixels)
            I[k] = _gather(frame, ix[k], iy[k], ws.shape, sigma).reshape(k.size, P)
        # the phase cells of the template sample positions (window pixel (frame ix + j) minus p)
        sx = np.clip(ix - ox - p[:, 0], lo, hi_x)
        sy = np.clip(iy - oy - p[:, 1], lo, hi_y)
        cx, cy = cache.cell(sx - x0, cx), cache.cell(sy - y0, cy)
        J1, A1inv, _ = cache.get(ws, cx, cy)
        status[status >= _gn.NEED_PIXELS] = _gn.RUNNING
        _gn.iterate(I, ws.C, h, w, ox, oy, x0, y0, fx0, fy0, ix, iy, fw, fh, p, a, b, J1, A1inv, cx, cy,
                    cache.cells, M, lo, hi_x, hi_y, float(tol_px), int(max_iter), n_iter, status, inside, rr, sums,
                    ns, si, sj, nt, ti, tj)
        need_pixels = status == _gn.NEED_PIXELS
        if not (need_pixels | (status == _gn.NEED_CELL)).any():
            break
    converged = status == _gn.CONVERGED
    dof = np.maximum(npx - 4, 1)
    a_cov = np.where(a != 0, a, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        if prefilter_sigma_px > 0:
            # residual r = K n - model error: white noise n of variance s^2 seen through the filter K.
            # E[r^T r] ~ s^2 * P * (sum k^2)^2 (separable kernel), and
            # Cov(p) = s^2 A^-1 (K J)^T (K J) A^-1  (sandwich form for correlated residuals), with
            # A^-1 = D^-1 A1^-1 D^-1 and (K J)^T (K J) = D B1 D, D = diag(a, a, 1, 1)
            k = gaussian_kernel(prefilter_sigma_px)
            s2 = rr / (dof * float(np.sum(k * k)) ** 2)
            _, A1inv, B1 = cache.get(ws, cx, cy, prefilter_sigma_px)
            cov = s2[:, None, None] * (A1inv @ B1 @ A1inv)[:, :2, :2] / (a_cov ** 2)[:, None, None]
            s2 = rr / dof  # reported: residual of the filtered images
        else:
            s2 = rr / dof
            cov = s2[:, None, None] * A1inv[:, :2, :2] / (a_cov ** 2)[:, None, None]
        s_i, s_i2, s_m, s_m2, s_im = sums.T
        ncc = (s_im - s_i * s_m / npx) / np.sqrt((s_i2 - s_i * s_i / npx) * (s_m2 - s_m * s_m / npx))
    return RegistrationResult(p_xy_px=p, cov_px2=cov, gain=a, offset=b, residual_sigma=np.sqrt(s2),
                              ncc=np.nan_to_num(ncc), converged=converged, inside=inside,
                              n_iter=int(n_iter.max(initial=0)), window_xy_px=np.stack([ix, iy], axis=1))
