"""Pixel locking measured from the record itself, removed, and its uncertainty put into sigma.

Why: a sub-pixel registration (or edge fit) of a sampled image has a systematic error that is a
periodic function of the target's position on the pixel grid - "pixel locking" (Westerweel 1997 for
PIV; Schreier, Braasch & Sutton 2000 for DIC).  Its size depends on how the camera formed the image:
optics, the pixel's fill factor, a discrete filter after sampling (sharpening, demosaicing, scaling),
and none of it can be read from one frame: a sampled image that was aliased and then filtered looks
just like a band-limited one.  A parametric blur model fitted to the edges (what the checkerboard
tracker's anti-aliasing filter uses) removes the bias only when the camera is that model.

What the record shows without any model of the optics: a rigid target translated by ``u`` is imaged
identically after a shift of one pixel (two on a Bayer sensor, whose colour lattice repeats every
2 px), so the error is ``e(u) = e(u + P)``, ``P`` = 1 or 2 px, per axis.  A record whose motion
visits every phase, and whose true motion is smooth on the scale of a few frames, separates the two::

    x_k = s(t_k) + sum_j a_j sin(2 pi f_j u_k) + b_j cos(2 pi f_j u_k) + noise,

with ``s`` a cubic B-spline in time and the harmonics ``f_j`` of the position: knots every ``dk``
frames (2 to 48) and the harmonic order (1-3 cycles/px with 0.5, 1.5; or 1-6 with 0.5-2.5: sharp optics
and small fill factors need the higher ones) chosen together by AICc, fitted by weighted least squares
(weights ``1/sigma^2``) per axis on the whole target.  Harmonics of a period are used only where the
motion spans 1.5 periods and every tenth of it holds samples.  An edge's error depends on its own axis'
phase only, but a round feature on a colour lattice (Bayer) has an x error that depends on its y phase
too: a third candidate adds, with period 2 px (0.5, 1, 1.5 cycles/px), the harmonics of the other axis'
position and the products of the two axes' (24 terms), offered where the motions of both axes cover
the plane of the two phases (5 x 5 cells of 3 samples or more).  On the speckle benchmark's Bayer
camera it takes the points tracker from 2.6 to 1.4-1.65 x the bound, with honest sigma; the AICc
leaves the checkerboard's and the circle's edges with the one-axis terms.

The bias is removed only where the record *resolves* the motion, because when the spline cannot
follow the motion, the harmonics of the position take up its misfit instead (a 3 Hz vibration at 50
frames/s spanning one pixel: a 15 % "correction" of its amplitude).  So, besides significance: the F
test at p < 1e-3 divided by the number of models (terms x knot spacings) the AICc chose from, since the
model chosen is the one that fits the noise best (Bonferroni), and with the coefficients' variance from
the residual's autocorrelation along the fitted function (:func:`_correlation_inflation`; a lossy codec's
error persists over frames: at H.264 crf 23 the plain F test took it for a phase function, and the
"correction" raised the circle's error from 8.5 to 10.1 x the bound); the AICc's knot spacing is not the
densest offered; refitted with the next denser knots, the
phase function changes by no more than 20 % plus three times its own uncertainty; the residual is not a
smooth misfit (Ljung-Box p < 1e-3 with a lag autocorrelation > 0.5); the amplitude is below 0.1 px.
``settings["pixel_locking"]["axes"][i]["not_applied"]`` says which failed.

Sigma then follows the record.  Where the bias is removed, the per-frame sigma (from the registration
residual, which held the template's misfit at other phases) is scaled by the scatter about the fit
(``sqrt(chi2/dof)``, 0.25-10) and the variance of the removed function at each sample is added.  Where
nothing is removed, the scatter about a smooth fit of the motion alone still checks sigma: when it is
significantly larger (chi-square, p < 1e-3) on a resolved motion, sigma is scaled up by it.  That is
what a lossy codec adds to each frame, which is not periodic in position and cannot be removed.  A
scatter significantly smaller lowers sigma where no locking can hide in the smooth motion: for a tracker
that measures every frame on its own (circles: an edge model that misfits the optics the same way in
every frame inflates each frame's sigma alike), and for any tracker where the record found no locking
over every phase or the target's edges spread over the sub-pixel phases (a registration's sigma comes
from its residual, which also holds the template's misfit at other phases; that misfit then costs the
position nothing).  Each point of the target is corrected with its own coefficients on the same spline
spacing.

When the record cannot measure the bias (a motion under 1.5 px, or not resolved), nothing is removed
and ``settings["pixel_locking"]`` says so.  What then decides is the target's geometry: each edge's
locking is a function of its own phase, so a target whose edges spread over the phases (a board turned
a few degrees, or of 20.4 px squares) averages it out, by the factor :func:`edge_phase_coherence`
measures on the template (1 when every edge sits at one phase).  A target whose edge blur was measured
gets the a-priori estimate :func:`a_priori_locking_px`, times that factor, added to its sigma, relative
to the reference (``sqrt(2) A |sin(pi d)|``; negligible for edges blurred beyond 0.6 px), with a warning
that names it where it adds more than 4 % to sigma.  Processing after sampling (a discrete kernel,
demosaicing) makes edges look blurred while the bias stays large; no frame and no small motion can show
it (any set of samples of an edge at one phase fits some smooth edge, and stretching that edge around
each sample changes the motion's scale, not the frames).  So where a motion under 1.5 px meets edges
that sit at one phase (coherence > 0.5) and look sharper than a total edge blur of 1 px, and the
a-priori estimate is too small to be warned of, a warning says that the locking is neither measured nor
averaged out and that sigma assumes band-limited optics.  A motion over many pixels that the spline cannot follow
meets the locking as an error of a few mpx at most, not as a bias of a few per cent of the motion: an
info line says that nothing was removed.

One thing still shows the locking of a small motion where a tracker registers every frame twice (the
checkerboard: with and without its anti-aliasing filter, :mod:`optivib.track._prefilter`): the two lock
differently and see the same motion, so over a small motion the slope of their difference against the
motion is the difference of their scale errors (:func:`registration_disagreement`).  On the family's
band-limited optics they agree to 0.1-0.2 % of the motion; where the camera aliases they disagree by
1.7-3.8 %.  On an axis whose edges sit at one phase, a disagreement that is significant (3 standard
errors), beyond what the a-priori estimate allows (20 x its slope ``2 pi A``) and over 0.5 % is put into
sigma as a scale error ``|g d|`` (at most ``g / pi``, a sinusoidal phase function's largest difference)
and named in the warning.  It is a measured size, not the reported registration's own error: on the
discrete kernel that is 2.8 / 0.4 % (x / y) where the two disagree by 3.6 / 1.7 %, on Bayer 3.4 / 5.9 %
against 3.8 / 3.5 %.  Where the edges spread over the phases the filtered registration's locking averages
out far more than the unfiltered one's (Bayer on a board of 20.4 px squares: they disagree by 4-5 % while
the reported one is within 1.3 x its bound), and the disagreement is not used.  A colour lattice's locking
also has a period of 2 px, and edges spread over the phases of 1 px can sit at one of its phases (squares
of 20.2 px: coherence 0.15 / 0.06 over 1 px, 0.65 over 2 px, Bayer's small motion 2.7 / 3.4 x its bound
with std(e/sigma) 2.2 / 2.7 and no warning when only 1 px counted); so where the tracker gives the
coherence over 2 px too, either over 0.5 counts as at one phase (0.91 / 1.71 there, warned).

References
----------
J. Westerweel (1997). Fundamentals of digital particle image velocimetry. Meas. Sci. Technol. 8, 1379.
H. W. Schreier, J. R. Braasch, M. A. Sutton (2000). Systematic errors in digital image correlation caused
by intensity interpolation. Opt. Eng. 39(11), 2915-2921.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
from scipy import stats
from scipy.interpolate import BSpline

from ._result import Tracks

__all__ = ["correct_pixel_locking", "a_priori_locking_px", "edge_phase_coherence", "registration_disagreement",
           "ALIASING_EDGE_PX", "LOCKING_FREQS_PER_PX", "CROSS_FREQS_PER_PX"]

log = logging.getLogger(__name__)

#: harmonics of the phase function, cycles/px, by order (chosen by AICc): period 1 (1..3 or 1..6) and
#: period 2 (0.5, 1.5, or up to 2.5); sharp optics and small fill factors need the higher ones (AICc)
LOCKING_FREQS_PER_PX = ((1.0, 2.0, 3.0, 0.5, 1.5), (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 0.5, 1.5, 2.5))
_KNOT_FRAMES = (2, 3, 4, 6, 8, 12, 16, 24, 32, 48)
_MIN_SAMPLES = 60
_P_SIGNIFICANT = 1e-3
_BINS = 10
_LAGS = 10
_P_COLOURED = 1e-3
_MAX_AUTOCORR = 0.5
_MAX_LOCKING_PX = 0.1  # no estimator's pixel locking comes near this (a sharp point's centroid: ~0.1 px)
_MIN_PERIODS = 1.5  # harmonics of a period only when the motion spans 1.5 periods (else: a smooth function of time)


def _harmonics(u: np.ndarray, freqs) -> np.ndarray:
    return np.concatenate([np.stack([np.sin(2 * np.pi * f * u), np.cos(2 * np.pi * f * u)], axis=1)
                           for f in freqs], axis=1) if freqs else np.zeros((u.size, 0))


#: harmonics (cycles/px) of the two-dimensional phase function: period 2 px in both axes (a Bayer lattice)
CROSS_FREQS_PER_PX = (0.5, 1.0, 1.5)


@dataclasses.dataclass(frozen=True)
class _Basis:
    """The phase function's terms along one axis: harmonics ``freqs`` (cycles/px) of the position ``u`` on
    that axis, and with ``cross`` also of the position ``v`` on the other axis and their products (a
    target whose x error depends on its y phase too: round features on a colour lattice)."""

    freqs: tuple
    cross: bool = False

    def design(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        hu = _harmonics(u, self.freqs)
        if not self.cross:
            return hu
        hv = _harmonics(v, self.freqs)
        prod = [hu[:, 2 * j + a] * hv[:, 2 * j + b] for j in range(len(self.freqs)) for a in (0, 1) for b in (0, 1)]
        return np.concatenate([hu, hv, np.stack(prod, axis=1)], axis=1)

    def relative(self, u: np.ndarray, v: np.ndarray, u_ref: float, v_ref: float) -> np.ndarray:
        """The terms at ``(u, v)`` minus those at the reference position: the bias relative to the template's."""
        return self.design(u, v) - self.design(np.array([u_ref]), np.array([v_ref]))

    def grid(self) -> np.ndarray:
        """The terms over one period of the phase (of both axes with ``cross``)."""
        if not self.cross:
            return self.design(_PHASES, np.zeros_like(_PHASES))
        uu, vv = np.meshgrid(_PHASES[::5], _PHASES[::5])
        return self.design(uu.ravel(), vv.ravel())

    def as_dict(self) -> dict:
        return {"freqs_per_px": list(self.freqs), "cross_axis": self.cross}


def _covered_jointly(u: np.ndarray, v: np.ndarray, period: float = 2.0, bins: int = 5) -> bool:
    """Both axes' motions cover ``period`` (:func:`_covered`) and every cell of a ``bins`` x ``bins`` grid
    of the two phases holds at least 3 samples."""
    if not (_covered(u, period) and _covered(v, period)):
        return False
    iu = np.floor((u / period % 1.0) * bins).astype(int) % bins
    iv = np.floor((v / period % 1.0) * bins).astype(int) % bins
    return bool(np.bincount(iu * bins + iv, minlength=bins * bins).min() >= 3)


def _covered(u: np.ndarray, period: float) -> bool:
    """The motion spans 1.5 periods and every 1/10 of the period holds at least 2 % of the samples (and 3)."""
    if np.ptp(u) < _MIN_PERIODS * period:
        return False
    h = np.bincount(np.floor((u / period % 1.0) * _BINS).astype(int) % _BINS, minlength=_BINS)
    return bool(h.min() >= max(3, 0.02 * u.size))


_BASES: dict = {}  # the cubic B-spline design matrices of recent records (:func:`_spline_basis`)


def _spline_basis(k: np.ndarray, dk: int):
    """The cubic B-spline design matrix (CSR) of frames ``k``, knots every ``dk`` frames; the same record's
    matrices are built once (each axis and each point of a target, each phase-function model, fit on them)."""
    key = (k.size, float(k[0]), float(k[-1]), hash(k.tobytes()), int(dk))
    B = _BASES.get(key)
    if B is None:
        lo, hi = float(k.min()), float(k.max())
        inner = np.arange(lo, hi + dk, dk, dtype=float)
        inner[-1] = max(inner[-1], hi)
        knots = np.r_[[inner[0]] * 3, inner, [inner[-1]] * 3]
        B = BSpline.design_matrix(k.astype(float), knots, 3).tocsr()
        if len(_BASES) >= 64:
            _BASES.clear()
        _BASES[key] = B
    return B


def _solve(B, F, x, w):
    """Weighted LS of ``x ~ B c + F a``: (a, cov_a (unscaled), weighted residual, n_params); ``x`` may be
    ``(n, k)``, k right-hand sides on one factorisation.

    The normal equations ``N = [[B'WB, B'WF], [F'WB, F'WF]]`` are solved through the Schur complement of
    the spline's block, which is banded (a cubic B-spline: 3 diagonals either side) and factorised by a
    banded Cholesky; the complement ``S = F'WF - F'WB (B'WB)^-1 B'WF`` is small (the phase-function terms),
    and ``S^-1`` is the harmonic coefficients' block of ``N^-1``.  A tiny ridge (``1e-10`` of N's mean
    diagonal) keeps knot intervals without samples (gaps) from making N singular."""
    from scipy.linalg import cho_factor, cho_solve, cho_solve_banded, cholesky_banded

    nb, m = B.shape[1], F.shape[1]
    Bw = B.multiply(w[:, None]).tocsr()
    Fw = F * w[:, None]
    xw = x * (w if x.ndim == 1 else w[:, None])
    BB = (Bw.T @ Bw).tocsr()
    ridge = 1e-10 * (float(BB.diagonal().sum()) + float(np.einsum("ij,ij->", Fw, Fw))) / (nb + m)
    ab = np.zeros((4, nb))  # upper banded form: ab[3 + i - j, j] = BB[i, j]
    for d in range(4):
        ab[3 - d, d:] = BB.diagonal(d)
    ab[3] += ridge
    L = cholesky_banded(ab)
    Yx = cho_solve_banded((L, False), Bw.T @ xw)
    if m:
        G = np.asarray(Bw.T @ Fw)
        YG = cho_solve_banded((L, False), G)
        S = Fw.T @ Fw - G.T @ YG
        S[np.diag_indices(m)] += ridge
        cf = cho_factor(S)
        a = cho_solve(cf, Fw.T @ xw - G.T @ Yx)
        c = Yx - YG @ a
        cov_a = cho_solve(cf, np.eye(m))
        r = xw - Bw @ c - Fw @ a
    else:
        a = np.zeros((0,) + x.shape[1:])
        c = Yx
        cov_a = np.zeros((0, 0))
        r = xw - Bw @ c
    return a, cov_a, r, nb + m


@dataclasses.dataclass
class _AxisFit:
    basis: _Basis
    a: np.ndarray
    cov: np.ndarray
    applied: bool
    p_value: float
    amplitude_px: float
    scale: float  # chi2 / dof of the fit: the scatter about the fitted model relative to the reported variance
    whiteness_p: float  # Ljung-Box p-value of the weighted residual (small: the model did not follow the motion)
    max_autocorr: float  # the largest |autocorrelation| of the weighted residual at lags 1.._LAGS
    finer_change_px: float  # RMS change of the phase function when the spline's knots are twice as dense
    reason: str  # why it was not applied ("" when applied)
    inflation: float  # the coefficients' variance factor for the residual's correlation in time (>= 1)


_PHASES = np.linspace(0.0, 2.0, 201)
_NOT_SIGNIFICANT = "no significant pixel locking"
# the a-priori bound is said in a warning where it adds more than this to sigma (in quadrature: 4 %)
_NOTABLE_BOUND = 0.3
#: total edge blur (optics and pixel, as a Gaussian sigma) under which a sampled edge aliases enough to
#: bias sub-pixel shifts (the checkerboard's anti-aliasing filter aims at it)
ALIASING_EDGE_PX = 1.0
_COHERENT = 0.5  # edge phase coherence above which more than half of one edge's locking survives
# How far the registrations with and without the anti-aliasing filter may disagree (per px of motion) on
# optics the a-priori bound describes, in units of that bound's slope 2 pi A.  Measured on the image-model
# family's whole-pixel board at its benchmark position and 8 random sub-pixel positions: on physical optics
# (fill factors 100 / 50 %, anisotropic blur) up to 8.7 x (a disagreement of 3.3 % where 2 pi A is 0.38 %);
# with a discrete kernel after sampling or a colour lattice 73 x and more.  (5 x, the first choice, from
# the benchmark position alone, put the disagreement into sigma of fill 100 % at other positions, where
# the filtered registration was right: std(e/sigma) 0.48-0.6.)  The bound falls so steeply with the edge
# blur that the factor moves little: 1 % of disagreement contradicts it beyond 0.65 px of edge blur at
# 20 x, 0.61 px at 5 x; physical optics sharper than that are never held to it, blurrier ones whose
# unfiltered registration still locks by 1 % would be (sigma too large, never too small).
_MODEL_SLACK = 20.0
# ... and in any case by this much: the unfiltered registration's own scale error on the family's
# band-limited optics reaches 0.43 % (defocus; Gaussian 0.24 %, sharpened 0.36 %, JPEG 0.31 %), where the
# filtered one's is under 0.4 % and the two disagree by 0.1-0.2 %; where the camera aliases they disagree by
# 1.7-3.8 % (a discrete kernel after sampling, a colour lattice, fill factors)
_MIN_DISAGREEMENT = 0.005
_DISAGREE_SE = 3.0  # a disagreement is significant beyond this many of its standard errors


def a_priori_locking_px(edge_sigma_px: float) -> float:
    """An a-priori estimate of the pixel-locking amplitude of a target whose measured total edge blur
    (optics and pixel, as a Gaussian sigma) is ``edge_sigma_px``: the first alias of a Gaussian edge
    profile sampled at 1 px, ``exp(-2 pi^2 sigma^2) / pi``.

    Used only where the record cannot measure the bias.  It assumes the blur *is* Gaussian; against
    the image-model family (:mod:`optivib.synth._optics`) it exceeds the measured amplitude of the
    sharp Gaussian, fill-factor and sharpened models by 1.6-3x, but it says nothing of processing
    after sampling (a discrete kernel, demosaicing), whose edges look blurred while their bias is large.
    """
    return float(np.exp(-2.0 * np.pi ** 2 * edge_sigma_px ** 2) / np.pi)


def edge_phase_coherence(T: np.ndarray, rel_threshold: float = 0.25, period_px: float = 1.0) -> np.ndarray:
    """How much of one edge's pixel locking survives in the estimate of a whole target, per axis (x, y).

    A target's estimate weighs its edges by their gradient energy, and each edge's locking is a periodic
    function of *its own* sub-pixel phase, so the target's bias is the single edge's bias times
    ``|sum_e w_e exp(2 pi i p_e)| / sum_e w_e`` (first harmonic, period 1 px): 1 when every edge sits at
    one phase (an axis-aligned board of a whole number of pixels per square, the worst case), near 0
    when the phases spread over the pixel (a board turned a few degrees, or a pitch of 20.4 px).  A
    geometric property of the target in the image, independent of the optics.

    The edges are found in ``T`` on each line along the axis: the gradient magnitude's local maxima above
    ``rel_threshold`` of its largest value, at the vertex of the parabola through the logarithms of the
    maximum and its neighbours (a Gaussian peak; biased by the sampling as any sub-pixel estimate, but
    alike for edges at one phase), each weighted by its squared gradient summed over 5 px.
    ``period_px``: the locking's period; 2 for a colour lattice's (Bayer), whose locking also has a period
    of 2 px, and edges that spread over the phases of 1 px can sit at one phase of 2 px (squares of 20.2 px:
    0.15 / 0.06 of 1 px, 0.65 of 2 px, where a colour lattice's small motion was 2.7 / 3.4 x its bound).
    Returns ``(2,)``; NaN for an axis without edges.
    """
    from scipy import ndimage

    T = np.asarray(T, np.float64)
    gy, gx = np.gradient(T)
    out = np.full(2, np.nan)
    for ax, g in enumerate((np.abs(gx), np.abs(gy).T)):  # lines along the axis (rows for x)
        if g.shape[1] < 3 or g.max() <= 0:
            continue
        left, mid, right = g[:, :-2], g[:, 1:-1], g[:, 2:]
        peak = (mid >= left) & (mid > right) & (mid > rel_threshold * g.max())
        if not peak.any():
            continue
        # the vertex of the parabola through the logarithms (exact for a Gaussian profile of the gradient)
        l, m, r = (np.log(np.maximum(a[peak], 1e-12 * g.max())) for a in (left, mid, right))
        curv = l - 2.0 * m + r
        delta = np.where(curv < 0, 0.5 * (l - r) / np.where(curv < 0, curv, -1.0), 0.0)
        pos = np.nonzero(peak)[1] + 1.0 + np.clip(delta, -0.5, 0.5)
        w = ndimage.uniform_filter1d(g ** 2, 5, axis=1, mode="constant")[:, 1:-1][peak]  # the edge's energy
        out[ax] = float(np.abs(np.sum(w * np.exp(2j * np.pi * pos / period_px))) / np.sum(w))
    return out


def registration_disagreement(a: Tracks, b: Tracks) -> np.ndarray:
    """How much two registrations of the same frames disagree in proportion to the motion, per axis:
    ``[[slope, se], ...]`` (2, 2) - the slope of ``b - a`` against ``a``'s displacement (least squares
    with an offset, over the frames valid in both) and its standard error (Newey-West, lags up to 10: a
    codec's error persists over frames); NaN with fewer than 60 such frames.

    Two estimators that lock to the pixel grid differently (a registration with and without an
    anti-aliasing filter) see the same motion, so their difference holds their locking alone.  Over a
    small motion the locking is a scale error, and the slope is the difference of the two scale errors:
    no smooth fit of the motion shows either, but where they differ the camera aliases, and at least one
    of them is off by half that.
    """
    va = np.asarray(a.target_valid, bool) & np.asarray(b.target_valid, bool)
    A, B = np.asarray(a.target_dxy_px, float), np.asarray(b.target_dxy_px, float)
    va &= np.all(np.isfinite(A), axis=1) & np.all(np.isfinite(B), axis=1)
    out = np.full((2, 2), np.nan)
    if va.sum() < _MIN_SAMPLES:
        return out
    for ax in range(2):
        x = A[va, ax] - A[va, ax].mean()
        d = B[va, ax] - A[va, ax]
        sxx = float(x @ x)
        if sxx <= 0:
            continue
        g = float(x @ (d - d.mean())) / sxx
        z = x * (d - d.mean() - g * x)
        L = min(_LAGS, z.size // 5)
        S = float(z @ z) + sum(2.0 * (1.0 - j / (L + 1.0)) * float(z[:-j] @ z[j:]) for j in range(1, L + 1))
        out[ax] = g, float(np.sqrt(max(S, float(z @ z)) / sxx ** 2))
    return out


def _fit_axis(k, x, s, x_ref, dk, basis: _Basis, v, compared: int = 1) -> _AxisFit | None:
    """Fit of ``x`` (one axis; ``v`` the other axis' positions, for a cross-axis ``basis``).  ``compared``:
    how many models the AICc chose it from; the F test's level is divided by it (Bonferroni), since the
    model that fits the noise best is the one chosen."""
    u = x_ref + x
    w = 1.0 / s
    B = _spline_basis(k, dk)
    F = basis.design(u, v)
    a, cov, r1, m1 = _solve(B, F, x, w)
    # on the time spline alone, one factorisation: the motion's residual (column 0) and the terms' (the rest)
    _, _, R0, m0 = _solve(B, np.zeros((x.size, 0)), np.column_stack([x, F]), w)
    r0, Z = R0[:, 0], R0[:, 1:]
    chi1, chi0 = float(r1 @ r1), float(r0 @ r0)
    dof = x.size - m1
    if dof <= 10 or chi1 <= 0:
        return None
    # the reported sigma may be off by a factor: the coefficients' covariance uses the scatter, and its
    # correlation in time along the fitted function (a codec's error persists over frames)
    scale = chi1 / dof
    inflation = _correlation_inflation(r1, Z, a)
    fstat = ((chi0 - chi1) / max(m1 - m0, 1)) / (scale * inflation)
    p = float(stats.f.sf(fstat, max(m1 - m0, 1), dof))
    H = basis.grid()
    g = H @ a
    white_p, rho = _whiteness(r1)
    # The phase function must not depend on how closely the spline may follow the motion: refitted with
    # the next denser knots, it changes by no more than its own uncertainty there (plus 20 %).  When the
    # spline cannot follow the motion, the harmonics take up the misfit instead, and this fails.
    finer = [d for d in _KNOT_FRAMES if d < dk]
    change, reason = float("nan"), ""
    if p >= _P_SIGNIFICANT / max(compared, 1):
        reason = _NOT_SIGNIFICANT
    elif not finer:
        reason = "the motion is too fast for the time spline (it needs the densest knots)"
    else:
        af, covf, rf, mf = _solve(_spline_basis(k, finer[-1]), F, x, w)
        sf = float(rf @ rf) / max(x.size - mf, 1)
        change = float(np.sqrt(np.mean((H @ (af - a)) ** 2)))
        tol = 0.2 * float(np.sqrt(np.mean(g ** 2))) + 3.0 * float(np.sqrt(np.mean(
            np.einsum("ij,jk,ik->i", H, covf * sf, H))))
        if change > tol:
            reason = (f"the phase function changes by {change:.2g} px when the time spline follows the motion "
                      f"more closely: the motion is not resolved")
        elif _smooth_misfit(white_p, rho):
            reason = f"the residual is not white (autocorrelation {rho:.2f}): the motion is not resolved"
        elif 0.5 * np.ptp(g) > _MAX_LOCKING_PX:
            reason = f"fitted amplitude {0.5 * np.ptp(g):.2g} px is beyond pixel locking (> {_MAX_LOCKING_PX} px)"
    return _AxisFit(basis, a, cov * scale * inflation, not reason, p, float(0.5 * np.ptp(g)), float(scale), white_p,
                    rho, change, reason, inflation)


def _correlation_inflation(r: np.ndarray, Z: np.ndarray, a: np.ndarray) -> float:
    """How much more the fitted phase function ``Z a`` varies than white noise of the residual's scatter
    would make it, at least 1: ``r`` the weighted residual, ``Z`` the weighted terms with the time spline's
    part removed (both in time order).  The coefficients' covariance with the residual's autocovariance
    ``gamma_j`` at lags ``|j| <= L`` (Bartlett window; Newey & West 1987) is
    ``V = (Z'Z)^-1 [sum_j w_j gamma_j Z_t' Z_t+j] (Z'Z)^-1``; the factor is the white-noise Wald statistic
    of ``a`` over the one with ``V``.  Noise whose autocorrelation matches the terms' makes a phase function
    look significant where it is not: a lossy codec's error persists over frames, and so does a phase
    function of a target moving a fraction of a pixel per frame."""
    n, m = Z.shape
    L = min(_LAGS, n // 5)
    if m == 0 or L == 0:
        return 1.0
    gamma0 = float(r @ r) / n
    G = Z.T @ Z
    S = gamma0 * G
    for j in range(1, L + 1):
        Zj = Z[:-j].T @ Z[j:]
        S += (1.0 - j / (L + 1.0)) * (float(r[:-j] @ r[j:]) / n) * (Zj + Zj.T)
    Ga = G @ a
    try:
        w_hac = float(Ga @ np.linalg.solve(S, Ga))  # a' V^-1 a, with V^-1 = G S^-1 G
    except np.linalg.LinAlgError:
        return 1.0
    w_white = float(a @ Ga) / gamma0
    return max(w_white / w_hac, 1.0) if w_hac > 0 else 1.0


def _record_scatter(k, x, s, lower: bool = False) -> float | None:
    """The variance factor the record's scatter about a smooth fit of the motion shows, when significantly
    above 1 (chi-square test, p < 1e-3; with ``lower`` also below 1) and the motion is resolved (AICc's
    knots not the densest, the residual not a smooth misfit); else None.  What a lossy codec adds to each
    frame (not periodic in position, so no correction can remove it) appears here and nowhere in the
    per-frame sigma; a per-frame sigma inflated by a model misfit that is the same in every frame (an
    edge model on anisotropic optics) shows as a scatter below it."""
    if x.size < _MIN_SAMPLES:
        return None
    best = _best_knots(k, x, 1.0 / s, np.zeros((x.size, 0)))
    if best is None or best[1] == _KNOT_FRAMES[0]:
        return None
    _, _, r, m, _ = best
    chi, dof = float(r @ r), x.size - m
    if _smooth_misfit(*_whiteness(r)):
        return None
    if stats.chi2.sf(chi, dof) < _P_SIGNIFICANT or (lower and stats.chi2.cdf(chi, dof) < _P_SIGNIFICANT):
        return chi / dof
    return None


def _scale_axis(C, tv, ax, f: float, entry: dict, how: str) -> None:
    """Scale axis ``ax`` of the covariances ``C[tv]`` by the variance factor ``f``, recorded in ``entry``."""
    C[tv, ax, :] *= np.sqrt(f)
    C[tv, :, ax] *= np.sqrt(f)
    entry.update(sigma_scale=float(np.sqrt(f)), sigma_scale_from=how)


def _smooth_misfit(white_p: float, rho: float) -> bool:
    """The residual is a smooth misfit of the motion, not noise: coloured (Ljung-Box p < 1e-3) and strongly
    autocorrelated (|rho| > 0.5) - the time spline did not follow the motion."""
    return white_p < _P_COLOURED and rho > _MAX_AUTOCORR


def _whiteness(r: np.ndarray) -> tuple[float, float]:
    """Ljung-Box test of ``r`` (in time order) at lags 1..10: (p-value, the largest |autocorrelation|)."""
    n = r.size
    r = r - r.mean()
    lags = np.arange(1, min(_LAGS, n // 5) + 1)
    rho = np.array([r[:-j] @ r[j:] for j in lags]) / max(float(r @ r), 1e-300)
    q = n * (n + 2) * np.sum(rho ** 2 / (n - lags))
    return float(stats.chi2.sf(q, lags.size)), float(np.max(np.abs(rho)))


def _best_knots(k, x, w, F):
    """The knot spacing of the lowest AICc for ``x ~ spline + F a`` (weights ``w``): (aicc, dk, weighted
    residual, n_params, the number of spacings compared), or None.  AICc: the small-sample correction
    matters, the densest spline has ~n/2 coefficients."""
    n, best, tried = x.size, None, 0
    for dk in _KNOT_FRAMES:
        if (k.max() - k.min()) / dk < 3:
            break
        _, _, r, m = _solve(_spline_basis(k, dk), F, x, w)
        if n - m - 1 <= 0:
            continue
        tried += 1
        aic = n * np.log(max(float(r @ r), 1e-300) / n) + 2 * m + 2 * m * (m + 1) / (n - m - 1)
        if best is None or aic < best[0]:
            best = (aic, dk, r, m)
    return None if best is None else (*best, tried)


def _choose_model(k, x, s, x_ref, v) -> tuple[int, _Basis | None, int]:
    """Knot spacing (frames) and phase-function terms of the lowest AICc, and how many models (terms x
    knot spacings) were compared; harmonics only where the motion covers their period (:func:`_covered`),
    the cross-axis terms only where the motions of both axes cover the plane of the two phases
    (:func:`_covered_jointly`; none at all: ``(0, None, 0)``)."""
    u = x_ref + x
    candidates = [_Basis(tuple(f for f in order if _covered(u, 1.0 if f >= 1 else 2.0)))
                  for order in LOCKING_FREQS_PER_PX]
    if _covered_jointly(u, v):
        candidates.append(_Basis(CROSS_FREQS_PER_PX, cross=True))
    best, compared = None, 0
    for basis in candidates:
        if not basis.freqs:
            continue
        b = _best_knots(k, x, 1.0 / s, basis.design(u, v))
        if b is not None:
            compared += b[4]
            if best is None or b[0] < best[0]:
                best = (b[0], b[1], basis)
    return (best[1], best[2], compared) if best else (0, None, 0)


def _axis_sigma(cov: np.ndarray, ax: int) -> np.ndarray:
    return np.sqrt(cov[..., ax, ax])


def correct_pixel_locking(tracks: Tracks, *, edge_sigma_px: float | None = None,
                          phase_coherence=None, lower_sigma: bool = False, disagreement=None,
                          lattice_coherence=None) -> Tracks:
    """The record's own pixel-locking bias removed from ``tracks`` (see the module docstring).

    ``settings["pixel_locking"]`` records, per axis: whether the phases were covered (``observable``),
    the fitted amplitude (half the peak-to-peak of the phase function, px), the F test's p-value,
    whether the correction was applied, the spline's knot spacing (frames) and the RMS of the
    systematic sigma added; ``settings["systematic_px"]`` the RMS systematic term per axis (0 when
    nothing was removed; the a-priori bound's when the bias could not be measured; NaN when it could not
    be measured and no edge blur was given).  ``edge_sigma_px``: the target's
    measured total edge blur, for the a-priori bound when the bias cannot be measured;
    ``phase_coherence``: per axis, how much of one edge's locking survives in the target's estimate
    (:func:`edge_phase_coherence`; None: all of it), which scales that bound.
    ``lower_sigma``: the record's scatter may lower sigma too (trackers that measure every frame on
    its own, :attr:`~optivib.track._pipeline.FrameTracker.independent_frames`).
    ``disagreement``: per axis, how much this registration and another of the same frames that locks
    differently disagree per px of motion, ``[[slope, se], ...]`` (:func:`registration_disagreement`);
    on a small motion that the record cannot measure, a disagreement the a-priori bound cannot explain
    is put into sigma instead (see the module docstring).  ``lattice_coherence``: per axis, the edges'
    coherence over the phases of 2 px (:func:`edge_phase_coherence` with ``period_px=2``; None: not
    known): a colour lattice's locking, of period 2 px, does not average out over edges that sit at one of
    its phases, so where either coherence is high the edges count as at one phase (for the disagreement,
    sigma lowered to the scatter, the warning) - not for the a-priori bound, which is an optics' of 1 px.
    """
    k = np.asarray(tracks.frame, float)
    tv = np.asarray(tracks.target_valid, bool) & np.all(np.isfinite(tracks.target_dxy_px), axis=1)
    info = {"method": "record self-calibration (periodic in position, smooth in time)",
            "harmonic_orders_per_px": [list(o) for o in LOCKING_FREQS_PER_PX]}
    if tv.sum() < _MIN_SAMPLES:
        info.update(observable=[False, False], reason=f"fewer than {_MIN_SAMPLES} valid samples")
        return dataclasses.replace(tracks, settings={**tracks.settings, "pixel_locking": info,
                                                     "systematic_px": [float("nan")] * 2})
    D = np.array(tracks.target_dxy_px, float)
    C = np.array(tracks.target_cov_px2, float)
    PD = np.array(tracks.point_dxy_px, float)
    PS = np.array(tracks.point_sigma_px, float)
    ref = np.asarray(tracks.target_ref_xy_px, float)
    pref = np.asarray(tracks.point_ref_xy_px, float)
    D0, PD0 = D.copy(), PD.copy()  # the other axis' positions, as measured
    coh = np.ones(2) if phase_coherence is None else np.where(np.isfinite(phase_coherence), phase_coherence, 1.0)
    # at one phase of 1 px or of a colour lattice's 2 px
    at_one = coh if lattice_coherence is None else np.maximum(
        coh, np.where(np.isfinite(lattice_coherence), lattice_coherence, 0.0))
    axes, sys_rms = [], []
    for ax in range(2):
        ox = 1 - ax
        x = D[tv, ax]
        s = np.maximum(_axis_sigma(C[tv], ax), 1e-12)
        u, v = ref[ax] + x, ref[ox] + D0[tv, ox]
        dk, basis, compared = _choose_model(k[tv], x, s, ref[ax], v)
        entry = {"observable": basis is not None, "span_px": float(np.ptp(x))}
        fit = _fit_axis(k[tv], x, s, ref[ax], dk, basis, v, compared) if basis is not None else None
        if basis is not None and fit is None:
            entry.update(observable=False)
        if fit is not None:
            entry.update(period_px=2.0 if min(basis.freqs) < 1 else 1.0, amplitude_px=fit.amplitude_px,
                         p_value=fit.p_value, applied=fit.applied, knot_frames=int(dk), **basis.as_dict(),
                         residual_whiteness_p=fit.whiteness_p, residual_max_autocorr=fit.max_autocorr,
                         finer_knots_change_px=fit.finer_change_px, correlation_inflation=fit.inflation,
                         models_compared=compared)
            if fit.reason:
                entry["not_applied"] = fit.reason
        if fit is not None and fit.applied:
            g = basis.relative(u, v, ref[ax], ref[ox])
            D[tv, ax] = x - g @ fit.a
            var = np.einsum("ij,jk,ik->i", g, fit.cov, g)
            # the per-frame sigma comes from the registration residual, which held the template's misfit
            # at other phases - the part just removed: the record's scatter about the fit says how much
            # of the variance remains
            _scale_axis(C, tv, ax, float(np.clip(fit.scale, 1.0 / 16.0, 100.0)), entry, "scatter about the fit")
            C[tv, ax, ax] += var
            sys_rms.append(float(np.sqrt(var.mean())))
            # each point: its own phase function on the same spline spacing
            for j in range(PD.shape[1]):
                pv = np.all(np.isfinite(PD[:, j]), axis=1) & np.isfinite(PS[:, j])
                if pv.sum() < _MIN_SAMPLES:
                    continue
                xp, vp = PD[pv, j, ax], pref[j, ox] + PD0[pv, j, ox]
                pf = _fit_axis(k[pv], xp, np.maximum(PS[pv, j], 1e-12), pref[j, ax], dk, basis, vp, compared)
                if pf is not None and pf.applied:
                    gp = basis.relative(pref[j, ax] + xp, vp, pref[j, ax], pref[j, ox])
                    PD[pv, j, ax] = xp - gp @ pf.a
        else:
            insignificant = fit is not None and fit.reason == _NOT_SIGNIFICANT
            sys_rms.append(0.0 if insignificant else float("nan"))
            # nothing removed; sigma still checked against the record's scatter about a smooth motion - and
            # lowered to it too where no locking hides in that smooth motion: none was found over every phase,
            # or the edges' phases spread so that it averages out (a registration's sigma, from its residual,
            # also holds the template's misfit at other phases, which then costs the position nothing)
            free = insignificant or (not entry["observable"] and phase_coherence is not None
                                     and at_one[ax] < _COHERENT)
            scale = _record_scatter(k[tv], x, s, lower_sigma or free)
            if scale is not None:
                _scale_axis(C, tv, ax, scale, entry, "scatter about a smooth fit of the motion")
        axes.append(entry)
    info["axes"] = axes
    # axes whose bias the record could not measure (not merely found insignificant): bounded instead
    unmeasured = [ax for ax, e in enumerate(axes) if not e.get("applied") and e.get("not_applied") != _NOT_SIGNIFICANT]
    known_blur = edge_sigma_px is not None and np.isfinite(edge_sigma_px)
    if phase_coherence is not None:
        info["edge_phase_coherence"] = [float(c) for c in coh]
    if lattice_coherence is not None:
        info["edge_phase_coherence_2px"] = [float(c) for c in lattice_coherence]
    span = "/".join(f"{a['span_px']:.2g}" for a in axes)
    bounded = []  # the axes whose added bias is large enough to be said in the warning
    how = f"edge blur {edge_sigma_px:.2f} px" if known_blur else ""
    if known_blur and phase_coherence is not None:
        how += ", edge phase coherence " + "/".join(f"{coh[ax]:.2f}" for ax in unmeasured)
    said = {"bound": [], "disagreement": []}  # the axes said in the warning, by what sized their term
    for ax in unmeasured:
        var, amp = np.zeros(int(tv.sum())), 0.0
        if known_blur:
            amp = a_priori_locking_px(edge_sigma_px) * float(coh[ax])
            # the bias relative to the reference, RMS over its unknown phase: sqrt(2) A |sin(pi d)| for a
            # displacement d under half a pixel, its largest value sqrt(2) A beyond
            var = 2.0 * amp ** 2 * np.sin(np.pi * np.minimum(np.abs(D[tv, ax]), 0.5)) ** 2
            axes[ax].update(bound_amplitude_px=amp, bound_from=how)
        text, kind = f"{'xy'[ax]}: up to {amp:.2g} px", "bound"
        g, se = (np.nan, np.nan) if disagreement is None else (float(v) for v in np.asarray(disagreement)[ax])
        small = np.isfinite(g) and axes[ax]["span_px"] < _MIN_PERIODS
        if small:
            axes[ax].update(disagreement_per_px=g, disagreement_se_per_px=se)
        if small and at_one[ax] > _COHERENT:
            # a small motion's locking is a scale error (a slope g): |g d| relative to the reference, at most
            # that of a sinusoidal phase function of slope g (amplitude g / 2 pi) anywhere
            var_g = np.minimum(np.abs(g * D[tv, ax]), abs(g) / np.pi) ** 2
            if (abs(g) > _DISAGREE_SE * se and abs(g) > max(_MODEL_SLACK * 2.0 * np.pi * amp, _MIN_DISAGREEMENT)
                    and var_g.mean() > var.mean()):
                var = var_g
                axes[ax].update(bound_from="the registrations with and without the anti-aliasing filter disagree "
                                           f"by {100 * abs(g):.2g} % of the motion")
                text, kind = f"{'xy'[ax]}: {100 * abs(g):.2g} % of the displacement", "disagreement"
        sig2 = np.median(C[tv, ax, ax])
        C[tv, ax, ax] += var
        if known_blur or var.any():
            sys_rms[ax] = float(np.sqrt(var.mean()))
        if var.mean() > _NOTABLE_BOUND ** 2 * sig2:
            bounded.append(ax)
            said[kind].append(text)
    if bounded:
        disagree = bool(said["disagreement"])
        listed = "; ".join(([f"{'; '.join(said['bound'])} ({how})"] if said["bound"] else []) + said["disagreement"])
        info["warning"] = "pixel locking not measurable from this record, its estimated bias added to sigma: " + listed
        log.warning("%s: pixel locking is not measurable from this record (it moves %s px along x/y; every "
                    "sub-pixel phase must be visited, slowly enough to follow); its estimated bias is added "
                    "to sigma - %s%s", tracks.target, span, listed,
                    " (the target's edges sit at one sub-pixel phase, and the registrations with and without "
                    "the anti-aliasing filter disagree that much per px of motion, more than band-limited optics "
                    "allow: the camera aliases or filtered after sampling; turn the target a few degrees, or "
                    "record a motion over every sub-pixel phase)" if disagree else "")
    # small motions only: one over many pixels that the spline cannot follow meets the locking as an error
    # of a few mpx at most, not as a bias of a few per cent of the motion (that is left to the info line)
    coherent = [ax for ax in unmeasured if phase_coherence is not None and at_one[ax] > _COHERENT
                and axes[ax]["span_px"] < _MIN_PERIODS and ax not in bounded]  # 1.5 periods of the 1 px harmonics
    if coherent and known_blur and edge_sigma_px < ALIASING_EDGE_PX:
        # edges that look blurred enough for the a-priori bound to be negligible, all at one phase: the
        # locking neither averages out over the edges nor shows in the record, and a camera that filtered
        # after sampling (a discrete kernel, demosaicing) can have a large one (see the module docstring)
        axs = "/".join("xy"[ax] for ax in coherent)
        cs = "/".join(f"{at_one[ax]:.2f}" for ax in coherent)
        line = (f"pixel locking not measurable from this record and not averaged out over the edges along {axs} "
                f"(edge phase coherence {cs}): sigma assumes band-limited optics")
        info["warning"] = info["warning"] + "; " + line if "warning" in info else line
        log.warning("%s: pixel locking is not measurable from this record (it moves %s px along x/y) and the "
                    "target's edges along %s sit at one sub-pixel phase (coherence %s), so it does not average "
                    "out over them either; sigma assumes band-limited optics (edge blur %.2f px), and a camera "
                    "that aliases (a small fill factor, filtering after sampling, a colour lattice) can bias a "
                    "small motion by several per cent - turn the target a few degrees, or record a motion over "
                    "every sub-pixel phase (1.5 px or more)", tracks.target, span, axs, cs, edge_sigma_px)
    elif unmeasured and not bounded:
        log.info("%s: pixel locking not measurable from this record (it moves %s px along x/y; every sub-pixel "
                 "phase must be visited, slowly enough to follow): not removed", tracks.target, span)
    return dataclasses.replace(tracks, target_dxy_px=D, target_cov_px2=C, point_dxy_px=PD,
                               settings={**tracks.settings, "pixel_locking": info, "systematic_px": sys_rms})
