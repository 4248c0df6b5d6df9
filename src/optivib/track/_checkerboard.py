"""Drift-free tracking of a checkerboard marker: Harris/LK coarse track + float-precision registration.

The method of Yang et al. (2025) - Harris-type corner detection and pyramidal
Lucas-Kanade tracking of the marker's inner corners - extended so that it
has no drift and reports an honest uncertainty:

1. *Acquire.*  The board is found in the first frame (inside the ROI if
   given) with OpenCV's ``findChessboardCorners``; its inner corners are
   located on the Harris response (the paper's eqns. 3-4) and refined with
   ``cornerSubPix``.
2. *Coarse track.*  Every frame is registered against the **reference
   frame** (never frame-to-frame), with pyramidal Lucas-Kanade
   (``cv2.calcOpticalFlowPyrLK``) on a small crop; the previous estimate
   (extrapolated at constant velocity) is only the starting guess.  A
   forward-backward check (track the points back to the reference, Kalal et
   al. 2010) rejects points that do not return.
3. *Fine registration.*  The whole target, and a window around each inner
   corner, are registered to the reference **template** by Gauss-Newton in
   float with a quintic B-spline interpolant, estimating translation, gain
   and offset (:mod:`optivib.track._register`).  The covariance from the
   residual and the window's structure tensor is the reported sigma.
4. *Template.*  The reference template is the average of the first
   ``n_template_frames`` frames, each registered to the first frame and
   resampled back onto its grid, so the noise of the reference enters the
   estimates ``n_template_frames`` times weaker.  Those frames are then
   registered again to the averaged template.  Displacements are relative to
   this template, which is aligned with the first frame (to within that
   frame's own registration noise).
5. *Lost and found.*  When the coarse track fails, the marker is searched for
   again around its last position (and in the whole frame every few
   attempts); tracking resumes when it reappears.

Because every frame is compared with the same reference, the error at frame
10 000 is distributed like the error at frame 100.

References
----------
S. Yang et al. (2025). A vision-based vibration measurement method for large
hydraulic manipulator (the project's specification, Sections 3.2-3.3).
J.-Y. Bouguet (2000). Pyramidal implementation of the Lucas Kanade feature
tracker. Intel Corporation.
Z. Kalal, K. Mikolajczyk, J. Matas (2010). Forward-backward error: automatic
detection of tracking failures. ICPR 2010. https://doi.org/10.1109/ICPR.2010.675
"""

from __future__ import annotations

import logging
import time
import warnings
from collections import deque
from dataclasses import dataclass, replace
from typing import Callable, Iterable

import numpy as np

from .._errors import OptivibError
from ..detect import find_checkerboard
from ..detect._checkerboard import uint8_mapping
from ._locking import ALIASING_EDGE_PX, edge_phase_coherence
from ._pipeline import FrameTracker, run_trackers
from ._register import PhaseCache, WindowSet, gaussian_kernel, gaussian_radius, register_windows
from ._result import Reason, Tracks
from ._spline import sample_windows, spline_coefficients

__all__ = ["CheckerboardTracker", "track_checkerboard"]

log = logging.getLogger(__name__)

_PAD = 4  # template pixels kept around every window for the spline support
# fast path: a marker valid in the previous frame is registered from its prediction without the coarse LK
# track, and kept if it moved at most this far from the prediction (well inside the fine registration's basin)
_FAST_STEP_PX = 0.5
# what carries from one frame to the next is rounded to binary fractions: the start of the fine registration
# (position 1/32 px, gain 2^-10, offset 1/16 of a grey level; far inside its basin).  A frame's result then
# depends on the previous frames only through these rounded values, so a chunk of the recording that starts a
# few frames early reaches the serial run's state bit for bit (optivib.scaleout)
_START_PX, _START_GAIN, _START_OFFSET = 2.0 ** -5, 2.0 ** -10, 2.0 ** -4
# warm-up frames within this of the pixel grid (per axis) are averaged to measure the edges: their spread
# adds at most 0.15^2 / 2 px^2 to an edge's variance (0.29 -> 0.30 px for an unblurred edge, 0.757 -> 0.762 px)
_EDGE_REST_PX = 0.15


def _rounded(x, step: float):
    return np.round(np.asarray(x, dtype=np.float64) / step) * step


def _blur_target_px(edge_sigma_px: float, coherence=(1.0, 1.0)) -> float:
    """Total edge blur the anti-aliasing filter aims at, px.

    1.0 px for images as sharp as a good lens gives (edge sigma 0.65 px and
    more, including the pixel's own box; the estimate from a noisy frame
    runs a little low).  Sharper images alias more, and content far above
    the Nyquist frequency folds down to mid frequencies that a mild low-pass
    keeps: the target then rises by 1.2 px per px of edge sigma below
    0.65 px, up to 1.4 px, which roughly halves the remaining bias there at a
    cost in noise (measured on rendered boards, optics sigma 0.3-0.7 px).

    The rise is scaled by the edges' phase ``coherence`` (the larger of the
    axes', :func:`~optivib.track._locking.edge_phase_coherence`; NaN counts
    as 1): only where the edges sit at one sub-pixel phase does each edge's
    locking add up in the target's estimate.  Where they spread over the
    phases it averages out, and the stronger filter only costs noise: on the
    image-model family's 20.4 px board (coherence 0.05-0.17) a motion of
    0.15 px went from 1.21-1.38 to 1.17-1.30 x the bound on the sharp-looking
    models (sharpened, fill factors, anisotropic blur), nothing else moved
    (``benchmarks/bench_accuracy.py --psf --board-pitch 20.4``); on the
    whole-pixel board (coherence 0.99) the rise is what keeps a fill factor's
    small motion at 1.60 / 1.88 x instead of 1.76 / 2.14 x.
    """
    c = np.asarray(coherence, float)
    c = 1.0 if not np.isfinite(c).any() else float(np.clip(np.nanmax(c), 0.0, 1.0))
    return float(np.clip(ALIASING_EDGE_PX + 1.2 * c * (0.65 - edge_sigma_px), ALIASING_EDGE_PX,
                         ALIASING_EDGE_PX + 0.4))


def _edge_sigma_px(T: np.ndarray, n_edges: int = 9) -> float:
    """Total edge blur (optics + pixel integration) of a template, px.

    Images sharper than about 1.1 px carry content above the Nyquist
    frequency; it aliases, and no interpolant of the sampled template shifts
    it correctly (the sub-pixel "pixel locking" bias).  The tracker then
    low-passes template and frames with a Gaussian that brings the total blur
    to ``_blur_target_px`` before registering.

    The blur is measured on the strongest edges: a profile of 11 pixels
    across each edge is fitted with the exactly pixel-integrated, Gaussian-
    blurred step of :func:`optivib._profile.pixel_profile` (levels, position and
    optical sigma free); the median optical sigma is combined with the pixel's
    own box (variance 1/12).
    """
    from scipy.optimize import least_squares

    from .._profile import pixel_profile

    gy, gx = np.gradient(T.astype(np.float64))
    mag = np.hypot(gx, gy)
    h, w = T.shape
    r = 5
    mag[:r + 1] = 0
    mag[-r - 1:] = 0
    mag[:, :r + 1] = 0
    mag[:, -r - 1:] = 0
    sigmas = []
    u = np.arange(-r, r + 1, dtype=float)
    for _ in range(n_edges):
        k = int(np.argmax(mag))
        if mag.flat[k] <= 0:
            break
        i, j = divmod(k, w)
        prof = T[i, j - r:j + r + 1] if abs(gx[i, j]) >= abs(gy[i, j]) else T[i - r:i + r + 1, j]
        prof = prof.astype(np.float64)
        mag[max(i - 3, 0):i + 4, max(j - 3, 0):j + 4] = 0  # next edge elsewhere
        lo, hi = prof[:2].mean(), prof[-2:].mean()

        def resid(q):
            return q[0] + (q[1] - q[0]) * pixel_profile(u, q[2], 1e6, abs(q[3])) - prof

        try:
            fit = least_squares(resid, [lo, hi, 0.0, 0.7], x_scale=[10, 10, 0.3, 0.3])
        except ValueError:
            continue
        if fit.success and abs(fit.x[2]) < 2 and 0 <= abs(fit.x[3]) < 4:
            sigmas.append(abs(fit.x[3]))
    if not sigmas:
        return float("inf")
    return float(np.sqrt(np.median(sigmas) ** 2 + 1.0 / 12.0))


def _marker_margins(image: np.ndarray, lo: np.ndarray, hi: np.ndarray, sq: float) -> tuple[int, int, int, int]:
    """How far the marker extends beyond its inner-corner box, per side (left, right, top, bottom), px.

    A printed checkerboard is the board (one square beyond the outer inner
    corners) on a light quiet zone, and the quiet zone ends at the edge of the
    paper or plate.  Everything up to that edge moves with the marker, and
    the edge itself is as informative as a board edge, so the template takes
    it in - but only where it can be seen cleanly: the quiet zone must be
    uniform and bright, the edge must be found within 1.5 squares, and the
    background just beyond it must be as uniform as the quiet zone itself
    (noise only: a static textured background inside the template would
    pull the estimate towards zero motion).
    Otherwise the template stops inside the quiet zone, at most 4 px beyond
    the board (fewer if the quiet zone is narrower).

    Each side is decided on the mean profile across a band as long as the
    board side (inner rows or columns only), which averages the noise away.
    """
    h, w = image.shape[:2]
    img = image.astype(np.float64)
    x0, y0 = int(np.floor(lo[0])), int(np.floor(lo[1]))
    x1, y1 = int(np.ceil(hi[0])), int(np.ceil(hi[1]))
    board = img[max(y0, 0):y1 + 1, max(x0, 0):x1 + 1]
    dark, light = np.percentile(board, [10, 90]) if board.size else (0.0, 1.0)
    contrast = max(light - dark, 1e-9)
    s = int(np.ceil(sq))
    reach = int(np.ceil(1.5 * sq)) + 10
    out = []
    # (axis of the profile, sign, start coordinate beyond the board edge, band along the side)
    sides = (("x", -1, x0 - s, (y0, y1 + 1)), ("x", +1, x1 + s, (y0, y1 + 1)),
             ("y", -1, y0 - s, (x0, x1 + 1)), ("y", +1, y1 + s, (x0, x1 + 1)))
    for axis, sign, start, (b0, b1) in sides:
        b0, b1 = max(b0, 0), min(b1, h if axis == "x" else w)
        means, stds = [], []
        for k in range(reach):
            c = start + sign * k
            if c < 0 or c >= (w if axis == "x" else h) or b1 - b0 < 3:
                break
            line = img[b0:b1, c] if axis == "x" else img[c, b0:b1]
            means.append(line.mean())
            stds.append(line.std())
        means, stds = np.array(means), np.array(stds)
        bright = np.abs(means - light) < 0.25 * contrast
        # the quiet zone: bright from 2 px beyond the board edge (its blur) on
        k_edge = None
        for k in range(2, len(means)):
            if not bright[k]:
                k_edge = k
                break
        margin = s + 4
        if k_edge is not None:
            # uniform beyond the edge: each line as flat as the quiet zone's lines (noise only), and the
            # lines' means level to within a few standard errors of a mean
            noise = float(np.median(stds[2:k_edge])) if k_edge > 2 else float("inf")
            band = max(b1 - b0, 1)
            beyond = slice(k_edge + 3, k_edge + 9)
            m_b, s_b = means[beyond], stds[beyond]
            clean = (len(m_b) == 6 and k_edge <= int(np.ceil(1.5 * sq))
                     and np.max(s_b) < 1.5 * noise + 0.5 and np.ptp(m_b) < 6 * noise / np.sqrt(band) + 0.5)
            margin = s + k_edge + 4 if clean else s + max(0, min(4, k_edge - 3))
        out.append(int(margin))
    return tuple(out)


@dataclass
class _FrameResult:
    target_p: np.ndarray       # (2,)
    target_cov: np.ndarray     # (2, 2)
    target_reason: int
    point_p: np.ndarray        # (n, 2)
    point_sigma: np.ndarray    # (n,)
    point_reason: np.ndarray   # (n,) int
    gain: float
    offset: float
    target_residual: float
    point_residual: np.ndarray
    raw_p: np.ndarray = None   # (2,) best position estimate even when flagged (for prediction); NaN if lost
    duplicate: bool = False    # the frame's marker region is an exact copy of the previous frame's
    # the same frame registered without the anti-aliasing pre-filter (from this result's position;
    # None where it was not made or failed its checks): the record chooses between the two (_prefilter)
    u_target_p: np.ndarray = None    # (2,)
    u_target_cov: np.ndarray = None  # (2, 2)
    u_point_p: np.ndarray = None     # (n, 2), NaN where a corner failed
    u_point_sigma: np.ndarray = None
    u_gain: float = np.nan
    u_offset: float = np.nan

    @property
    def valid(self) -> bool:
        return self.target_reason == Reason.OK

    @property
    def located(self) -> bool:
        """The coarse track held (the marker was found), even if the fine check failed."""
        return self.target_reason not in (Reason.NOT_ACQUIRED, Reason.LK_FAILED, Reason.FORWARD_BACKWARD,
                                          Reason.OUT_OF_FRAME, Reason.TOO_FEW_POINTS)


def _lost(n: int, reason: Reason) -> _FrameResult:
    return _FrameResult(np.full(2, np.nan), np.full((2, 2), np.nan), int(reason), np.full((n, 2), np.nan),
                        np.full(n, np.nan), np.full(n, int(reason)), np.nan, np.nan, np.nan, np.full(n, np.nan),
                        np.full(2, np.nan))


class _Tracker:
    def __init__(self, first_image: np.ndarray, corners: np.ndarray, *, fb_threshold_px: float,
                 min_ncc: float, lk_window_px: int | None,
                 prefilter_sigma_px: float | str = "auto", choose_prefilter: bool = True):
        import cv2

        self.cv2 = cv2
        h, w = first_image.shape[:2]
        self.corners0 = corners.astype(np.float64)
        self.n = corners.shape[0]
        d = np.linalg.norm(corners[:, None, :] - corners[None, :, :], axis=-1)
        d[d == 0] = np.inf
        self.square_px = float(np.median(d.min(axis=1)))
        sq = self.square_px
        self.fb_threshold_px = fb_threshold_px
        self.min_ncc = min_ncc
        self.to8 = uint8_mapping(first_image)  # fixed for the whole video, from the first frame

        # -- template region: inner-corner box + the outer squares + as much of the quiet zone as
        #    belongs to the marker (its outer edge, where it can be seen, carries information too)
        lo = corners.min(axis=0)
        hi = corners.max(axis=0)
        self.margins_px = _marker_margins(first_image, lo, hi, sq)
        mL, mR, mT, mB = self.margins_px
        rx0 = max(int(np.floor(lo[0])) - mL, _PAD)
        ry0 = max(int(np.floor(lo[1])) - mT, _PAD)
        rx1 = min(int(np.ceil(hi[0])) + mR + 1, w - _PAD)
        ry1 = min(int(np.ceil(hi[1])) + mB + 1, h - _PAD)
        if rx1 - rx0 < 8 or ry1 - ry0 < 8:
            raise OptivibError("marker too close to the image border to track")
        self.t_org = np.array([rx0 - _PAD, ry0 - _PAD], dtype=np.float64)  # frame coords of template (0, 0)
        self.t_shape = (ry1 - ry0 + 2 * _PAD, rx1 - rx0 + 2 * _PAD)
        self.T = first_image[ry0 - _PAD:ry1 + _PAD, rx0 - _PAD:rx1 + _PAD].astype(np.float64)
        self.target_win = ((ry1 - ry0), (rx1 - rx0))
        # the core window (board + 4 px, inside the template region) for when the full one leaves the
        # frame near the image border: less information, the same datum
        core = int(np.ceil(sq)) + 4
        kx0 = max(int(np.floor(lo[0])) - core, rx0)
        ky0 = max(int(np.floor(lo[1])) - core, ry0)
        kx1 = min(int(np.ceil(hi[0])) + core + 1, rx1)
        ky1 = min(int(np.ceil(hi[1])) + core + 1, ry1)
        self.core_x0, self.core_y0 = kx0 - rx0 + _PAD, ky0 - ry0 + _PAD  # template pixels
        self.core_win = (ky1 - ky0, kx1 - kx0)
        self.half = max(3, int(np.floor(0.5 * sq)))
        self.last_gain, self.last_offset = 1.0, 0.0  # illumination relative to the template, last frame
        c_int = np.rint(corners).astype(np.int64)
        self.pt_x0 = c_int[:, 0] - self.half - int(self.t_org[0])
        self.pt_y0 = c_int[:, 1] - self.half - int(self.t_org[1])
        ok = ((self.pt_x0 >= _PAD) & (self.pt_y0 >= _PAD)
              & (self.pt_x0 + 2 * self.half + 1 <= self.t_shape[1] - _PAD)
              & (self.pt_y0 + 2 * self.half + 1 <= self.t_shape[0] - _PAD))
        if not ok.all():
            raise OptivibError("marker too close to the image border to track its corners")
        # the edges measured on frame 0 size the pre-filter (the warm-up registers with it); once the
        # warm-up has averaged an unfiltered template, measure_edges measures them again there
        self.edge_phase_coherence = edge_phase_coherence(self.T)
        self.lattice_coherence = edge_phase_coherence(self.T, period_px=2.0)  # a colour lattice's period
        if prefilter_sigma_px == "auto":
            self.edge_sigma_px = self.prefilter_edge_sigma_px = _edge_sigma_px(self.T)
            target = _blur_target_px(self.edge_sigma_px, self.edge_phase_coherence)
            self.prefilter = float(np.sqrt(max(0.0, target ** 2 - self.edge_sigma_px ** 2)))
        else:
            self.edge_sigma_px = self.prefilter_edge_sigma_px = float("nan")
            self.prefilter = float(prefilter_sigma_px)
        # "auto": every frame is also registered without the pre-filter, and the record decides which of
        # the two to report (optivib.track._prefilter); a pre-filter given by the caller is kept
        self.shadow = choose_prefilter and prefilter_sigma_px == "auto" and self.prefilter > 0
        self._set_template(self.T)
        if self.shadow:
            self._set_raw_template(self.T)

        # -- coarse LK crop: template region + search margin
        self.lk_margin = int(max(16, np.ceil(sq)))
        self.lk_box = np.array([rx0 - self.lk_margin, ry0 - self.lk_margin,
                                rx1 + self.lk_margin, ry1 + self.lk_margin])
        self.lk_box[[0, 1]] = np.maximum(self.lk_box[[0, 1]], 0)
        self.lk_box[2] = min(self.lk_box[2], w)
        self.lk_box[3] = min(self.lk_box[3], h)
        bx0, by0, bx1, by1 = self.lk_box
        self.lk_ref = np.ascontiguousarray(self.to8(first_image[by0:by1, bx0:bx1]))
        win = lk_window_px or int(np.clip(2 * (sq // 2) + 1, 11, 31))
        self.lk_win = (win, win)
        self.lk_levels = 3
        self.lk_criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)

    # -- template -------------------------------------------------------------
    def __getstate__(self) -> dict:
        # the phase caches only save recomputation (their entries depend on the template alone): a copy
        # sent to a worker starts them empty
        st = dict(self.__dict__)
        for k in ("_cache_t", "_cache_c", "_cache_p", "_cache_tu", "_cache_cu", "_cache_pu"):
            if k in st:
                st[k] = PhaseCache()
        st.pop("cv2", None)
        return st

    def __setstate__(self, st: dict) -> None:
        import cv2

        self.__dict__.update(st)
        self.cv2 = cv2

    def _lowpass(self, a: np.ndarray) -> np.ndarray:
        if self.prefilter <= 0:
            return a
        # the sampled Gaussian of scipy.ndimage.gaussian_filter(truncate=3, mode="nearest"), applied by
        # OpenCV's separable filter (8x faster on the tracker's crops, equal to 1e-13)
        k = gaussian_kernel(self.prefilter)
        return self.cv2.sepFilter2D(np.asarray(a, np.float64), -1, k, k, borderType=self.cv2.BORDER_REPLICATE)

    def _set_template(self, T: np.ndarray, filtered: bool = False) -> None:
        """Use ``T`` (raw, or already low-passed with ``self.prefilter``) as the reference template."""
        self.Tf = T if filtered else self._lowpass(T)
        self.C = spline_coefficients(self.Tf)
        self._cache_t = PhaseCache()  # Jacobians of the template's windows per phase cell, per window set
        self._cache_c = PhaseCache()
        self._cache_p = PhaseCache()
        self.ws_target = WindowSet(self.C, self.t_org, np.array([_PAD]), np.array([_PAD]), self.target_win)
        self.ws_core = WindowSet(self.C, self.t_org, np.array([self.core_x0]), np.array([self.core_y0]),
                                 self.core_win)
        s = 2 * self.half + 1
        self.ws_points = WindowSet(self.C, self.t_org, self.pt_x0, self.pt_y0, (s, s))

    def _set_raw_template(self, T: np.ndarray) -> None:
        """Use ``T`` (not low-passed) as the reference template of the registration without the pre-filter."""
        self.C_raw = spline_coefficients(T)
        self._cache_tu, self._cache_cu, self._cache_pu = PhaseCache(), PhaseCache(), PhaseCache()

    def shifted_back(self, img: np.ndarray, org: np.ndarray, res: _FrameResult) -> tuple[np.ndarray, np.ndarray] | None:
        """The unfiltered template region of ``img`` moved back by the whole pixels of the estimated
        displacement (no interpolation), photometrically normalised to the reference, and the sub-pixel
        rest of the displacement, px; None where the region leaves the image."""
        q = np.rint(res.target_p)
        h, w = self.t_shape
        x0, y0 = (int(v) for v in self.t_org + q - org)
        if x0 < 0 or y0 < 0 or x0 + w > img.shape[1] or y0 + h > img.shape[0]:
            return None
        return (img[y0:y0 + h, x0:x0 + w].astype(np.float64) - res.offset) / res.gain, res.target_p - q

    def measure_edges(self, T: np.ndarray) -> None:
        """Measure the edge blur and the edges' phase coherence again on ``T``, the warm-up frames moved
        back by whole pixels and averaged (those within ``_EDGE_REST_PX`` of the pixel grid), for the
        record's locking bound and warnings.

        Frame 0's measurement, which sized the pre-filter, reads sharper with noise: the fit follows the
        strongest gradients, which noise raises where it steepens an edge (Gaussian optics of 0.76 px
        total read 0.70 / 0.64 px at noise 2 / 4, a 25 % fill factor's 0.50 px 0.45 / 0.36 px), and the
        a-priori locking bound ``exp(-2 pi^2 sigma^2) / pi`` grows sevenfold over that range.  No
        interpolation enters the average: resampling a sharp edge by a sub-pixel shift blurs it (the
        average of resampled frames reads an unblurred edge's 0.29 px as 0.34 px).
        """
        if np.isfinite(self.edge_sigma_px):
            self.edge_sigma_px = _edge_sigma_px(T)
        self.edge_phase_coherence = edge_phase_coherence(T)
        self.lattice_coherence = edge_phase_coherence(T, period_px=2.0)

    def resample_back(self, img: np.ndarray, org: np.ndarray, res: _FrameResult,
                      raw: bool = False) -> np.ndarray | None:
        """The low-passed template grid resampled from ``img`` at the estimated displacement (``raw``: the
        unfiltered grid at the unfiltered registration's displacement; None where that failed).

        The frame is low-passed *before* it is shifted back: the filtered image
        is nearly band-limited, so the sub-pixel resampling adds no aliasing
        error to the averaged template.  Photometrically normalised to the
        reference (gain 1, offset 0).
        """
        if raw and res.u_target_p is None:
            return None
        p, gain, offset = (res.u_target_p, res.u_gain, res.u_offset) if raw else (res.target_p, res.gain, res.offset)
        h, w = self.t_shape
        x0 = self.t_org[0] + p[0] - org[0]
        y0 = self.t_org[1] + p[1] - org[1]
        kx, ky = int(np.floor(x0)), int(np.floor(y0))
        m = 3 + (0 if raw else gaussian_radius(self.prefilter))
        if kx - m < 0 or ky - m < 0 or kx + w + m + 1 > img.shape[1] or ky + h + m + 1 > img.shape[0]:
            return None
        sub = img[ky - m:ky + h + m + 1, kx - m:kx + w + m + 1].astype(np.float64)
        V = sample_windows(spline_coefficients(sub if raw else self._lowpass(sub)), np.array([x0 - kx + m]),
                           np.array([y0 - ky + m]), (h, w), derivatives=False)[0]
        return (V - offset) / gain

    # -- one frame --------------------------------------------------------------
    def process(self, img: np.ndarray, org: np.ndarray, p_pred: np.ndarray, fast: bool = False) -> _FrameResult:
        """Track one frame.  ``img`` may be a crop whose pixel (0, 0) is at frame coordinates ``org``.

        ``fast``: the marker was valid in the previous frame, so the fine registration starts from the
        prediction without the coarse LK track; the frame takes the full path when the target then
        moves more than ``_FAST_STEP_PX`` from the prediction or fails a check."""
        n = self.n
        if fast:
            res = self._fine(img, org, p_pred, np.full(n, int(Reason.OK)), np.tile(p_pred, (n, 1)), p_pred,
                             fast=True)
            if res is not None:
                return res
        cv2 = self.cv2
        nint = np.rint(p_pred).astype(np.int64)
        bx0, by0, bx1, by1 = self.lk_box
        cx0, cy0 = bx0 + nint[0] - int(org[0]), by0 + nint[1] - int(org[1])
        cx1, cy1 = cx0 + (bx1 - bx0), cy0 + (by1 - by0)
        ih, iw = img.shape[:2]
        ox0, oy0, ox1, oy1 = max(cx0, 0), max(cy0, 0), min(cx1, iw), min(cy1, ih)
        if (ox1 - ox0) * (oy1 - oy0) < 0.5 * (cx1 - cx0) * (cy1 - cy0):
            return _lost(n, Reason.OUT_OF_FRAME)
        cur = np.ascontiguousarray(self.to8(img[oy0:oy1, ox0:ox1]))
        if (ox0, oy0, ox1, oy1) != (cx0, cy0, cx1, cy1):
            # crop partly outside the image: replicate the border so the pyramids keep their size;
            # points that really left the image fail the forward-backward or the fine checks
            cur = cv2.copyMakeBorder(cur, oy0 - cy0, cy1 - oy1, ox0 - cx0, cx1 - ox1, cv2.BORDER_REPLICATE)
        p_ref = (self.corners0 - self.lk_box[:2]).astype(np.float32).reshape(-1, 1, 2)
        guess = (p_ref + (p_pred - nint).astype(np.float32)).reshape(-1, 1, 2)
        fwd, st_f, _ = cv2.calcOpticalFlowPyrLK(self.lk_ref, cur, p_ref, guess.copy(), winSize=self.lk_win,
                                                maxLevel=self.lk_levels, criteria=self.lk_criteria,
                                                flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        bwd, st_b, _ = cv2.calcOpticalFlowPyrLK(cur, self.lk_ref, fwd, p_ref.copy(), winSize=self.lk_win,
                                                maxLevel=self.lk_levels, criteria=self.lk_criteria,
                                                flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        st_f = st_f.ravel().astype(bool)
        st_b = st_b.ravel().astype(bool)
        fb = np.linalg.norm((bwd - p_ref).reshape(-1, 2), axis=1)
        d_coarse = (fwd - p_ref).reshape(-1, 2).astype(np.float64) + nint
        reason = np.full(n, int(Reason.OK))
        reason[~st_f | ~st_b] = Reason.LK_FAILED
        reason[(reason == Reason.OK) & ~(fb < self.fb_threshold_px)] = Reason.FORWARD_BACKWARD
        good = reason == Reason.OK
        if good.sum() < max(2, (n + 1) // 2):
            res = _lost(n, Reason.FORWARD_BACKWARD if st_f.sum() >= (n + 1) // 2 else Reason.LK_FAILED)
            res.point_reason[:] = np.where(reason == Reason.OK, Reason.TOO_FEW_POINTS, reason)
            return res
        p_coarse = np.median(d_coarse[good], axis=0)
        return self._fine(img, org, p_coarse, reason, d_coarse, p_pred)

    def _fine(self, img, org, p_coarse, reason, d_coarse, p_pred, fast: bool = False) -> _FrameResult | None:
        """Fine registration of the target and its corners from the coarse estimate (``fast``: None when the
        target does not pass, so that the frame takes the full path)."""
        n = self.n
        good = reason == Reason.OK
        # low-pass the frame once, on the template region at the coarse position (+ slack for the fine
        # steps and the filter's reach); target and corner windows are all inside it
        slack = 3 + gaussian_radius(self.prefilter)
        q = np.rint(p_coarse).astype(np.int64)
        ih, iw = img.shape[:2]
        for which, ws_full, cache in (("target", self.ws_target, self._cache_t), ("core", self.ws_core, self._cache_c)):
            th, tw = ws_full.shape
            fx0 = int(self.t_org[0] - org[0]) + int(ws_full.x0[0]) + q[0] - slack
            fy0 = int(self.t_org[1] - org[1]) + int(ws_full.y0[0]) + q[1] - slack
            fx1, fy1 = fx0 + tw + 2 * slack, fy0 + th + 2 * slack
            if fx0 >= 0 and fy0 >= 0 and fx1 <= iw and fy1 <= ih:
                break
        else:  # not even the board itself is inside the frame
            return None if fast else _lost(n, Reason.OUT_OF_FRAME)
        crop = img[fy0:fy1, fx0:fx1].astype(np.float64)
        sub = self._lowpass(crop)
        sorg = org + np.array([fx0, fy0], dtype=np.float64)
        ws_t = WindowSet(self.C, self.t_org - sorg, ws_full.x0, ws_full.y0, ws_full.shape)
        rt = register_windows(sub, ws_t, p_coarse, gain0=max(float(_rounded(self.last_gain, _START_GAIN)), _START_GAIN),
                              offset0=float(_rounded(self.last_offset, _START_OFFSET)),
                              prefilter_sigma_px=self.prefilter, prefiltered=True, cache=cache)
        if fast and not (rt.converged[0] and rt.inside[0] and rt.ncc[0] >= self.min_ncc
                         and np.linalg.norm(rt.p_xy_px[0] - p_pred) <= _FAST_STEP_PX):
            return None
        if rt.converged[0] and rt.inside[0] and np.isfinite(rt.gain[0]) and rt.gain[0] > 0:
            self.last_gain, self.last_offset = float(rt.gain[0]), float(rt.offset[0])  # photometric start
        ws_p = WindowSet(self.C, self.t_org - sorg, self.ws_points.x0, self.ws_points.y0, self.ws_points.shape)
        # corners start from the whole-target estimate (a rigid marker: within ~0.01 px of their own
        # optimum, so one or two iterations suffice) unless their own coarse track disagrees
        p_t = rt.p_xy_px[0]
        own = good & (np.linalg.norm(d_coarse - p_t, axis=1) > 0.3) if not fast else np.zeros(n, bool)
        p0 = np.where(own[:, None], d_coarse, p_t)
        rp = register_windows(sub, ws_p, p0, gain0=rt.gain[0], offset0=rt.offset[0],
                              prefilter_sigma_px=self.prefilter, prefiltered=True, cache=self._cache_p)

        def checks(r, start):  # (the residual test against the noise reference comes later: _NoiseReference)
            out = np.full(r.p_xy_px.shape[0], int(Reason.OK))
            out[~r.inside] = Reason.OUT_OF_FRAME
            out[(out == 0) & ~r.converged] = Reason.NOT_CONVERGED
            out[(out == 0) & ~(np.linalg.norm(r.p_xy_px - start, axis=1) <= 1.0)] = Reason.INCONSISTENT
            out[(out == 0) & ~(r.ncc >= self.min_ncc)] = Reason.LOW_CORRELATION
            return out

        reason = np.where(reason == Reason.OK, checks(rp, p0), reason)
        tr = int(checks(rt, p_coarse[None])[0])
        if tr == Reason.OK and (reason == Reason.OK).sum() < (n + 1) // 2:
            tr = int(Reason.TOO_FEW_POINTS)
        pv = reason == Reason.OK
        point_p = np.where(pv[:, None], rp.p_xy_px, np.nan)
        point_sigma = np.where(pv, np.sqrt(np.trace(rp.cov_px2, axis1=1, axis2=2) / 2.0), np.nan)
        ok_t = tr == Reason.OK
        res = _FrameResult(
            target_p=rt.p_xy_px[0] if ok_t else np.full(2, np.nan),
            target_cov=rt.cov_px2[0] if ok_t else np.full((2, 2), np.nan),
            target_reason=tr, point_p=point_p, point_sigma=point_sigma, point_reason=reason,
            gain=float(rt.gain[0]), offset=float(rt.offset[0]), target_residual=float(rt.residual_sigma[0]),
            point_residual=rp.residual_sigma.copy(),
            raw_p=rt.p_xy_px[0].copy() if np.all(np.isfinite(rt.p_xy_px[0])) else p_coarse.copy())
        if self.shadow and ok_t:
            self._register_raw(res, crop, sorg, which, rt, rp, pv, checks)
        return res

    def _register_raw(self, res: _FrameResult, crop, sorg, which: str, rt, rp, pv, checks) -> None:
        """The frame's registration without the pre-filter, from the filtered one's estimates (a few mpx
        away: one or two Gauss-Newton steps), into ``res.u_*``; nothing where the target fails its checks."""
        ws = self.ws_target if which == "target" else self.ws_core
        ws_t = WindowSet(self.C_raw, self.t_org - sorg, ws.x0, ws.y0, ws.shape)
        p_t = rt.p_xy_px[0]
        ut = register_windows(crop, ws_t, p_t, gain0=rt.gain[0], offset0=rt.offset[0],
                              cache=self._cache_tu if which == "target" else self._cache_cu)
        if checks(ut, p_t[None])[0] != Reason.OK:
            return
        wp = self.ws_points
        ws_p = WindowSet(self.C_raw, self.t_org - sorg, wp.x0, wp.y0, wp.shape)
        p0 = np.where(pv[:, None], rp.p_xy_px, ut.p_xy_px[0])
        up = register_windows(crop, ws_p, p0, gain0=ut.gain[0], offset0=ut.offset[0], cache=self._cache_pu)
        upv = pv & (checks(up, p0) == Reason.OK)
        res.u_target_p, res.u_target_cov = ut.p_xy_px[0].copy(), ut.cov_px2[0].copy()
        res.u_point_p = np.where(upv[:, None], up.p_xy_px, np.nan)
        res.u_point_sigma = np.where(upv, np.sqrt(np.trace(up.cov_px2, axis1=1, axis2=2) / 2.0), np.nan)
        res.u_gain, res.u_offset = float(ut.gain[0]), float(ut.offset[0])

    def reacquire(self, img: np.ndarray, board_size, last_p: np.ndarray, full: bool) -> np.ndarray | None:
        """Search for the board again; return the displacement guess or None."""
        h, w = img.shape[:2]
        roi = None
        if not full:
            lo = self.corners0.min(axis=0) + last_p
            hi = self.corners0.max(axis=0) + last_p
            size = hi - lo
            x0, y0 = np.maximum(np.floor(lo - 1.5 * size - 2 * self.square_px), 0).astype(int)
            x1, y1 = np.minimum(np.ceil(hi + 1.5 * size + 2 * self.square_px), [w, h]).astype(int)
            if x1 - x0 < 16 or y1 - y0 < 16:
                return None
            roi = (x0, y0, x1 - x0, y1 - y0)
        det = find_checkerboard(img, board_size, roi=roi, harris=True)
        if not det:
            return None
        return det.xy_px.mean(axis=0) - self.corners0.mean(axis=0)


class _NoiseReference:
    """Running reference of the registration residual (the image noise seen through the model).

    A sample whose residual exceeds ``ratio`` times the median residual of
    the last ``window`` located frames is flagged ``RESIDUAL`` (partial
    occlusion, glare, a smear).  Frames that are bit-identical copies of the
    previous one in the marker region (skipped frames of H.264 and other
    codecs) carry no new noise and are left out; otherwise a still start
    encoded as copies of the first frame would set the reference far too low.
    No test is made until ``min_samples`` frames are in.  The reference is
    at least ``floor`` (1 % of the marker's contrast): on (nearly) noise-free
    images the residual is only the model's own sub-pixel error, which
    varies from frame to frame and would trip a purely relative test.
    """

    def __init__(self, n_points: int, ratio: float, window: int = 101, min_samples: int = 10,
                 floor: float = 0.0):
        self.ratio = float(ratio)
        self.min_samples = min_samples
        self.t: deque = deque(maxlen=window)
        self.p: deque = deque(maxlen=window)
        self.n = n_points
        self.floor = float(floor)
        self._added = 0
        self._cached = None

    def add(self, res: _FrameResult) -> None:
        if res.duplicate or res.target_reason != Reason.OK or not np.isfinite(res.target_residual):
            return
        self.t.append(res.target_residual)
        self.p.append(np.where(res.point_reason == Reason.OK, res.point_residual, np.nan))
        self._added += 1

    def _refs(self):
        # medians refreshed every 10 new samples (they move slowly; nanmedian per frame is costly)
        if self._cached is None or self._added - self._cached[0] >= 10:
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN point columns
                self._cached = (self._added, max(float(np.median(self.t)), self.floor),
                                np.maximum(np.nanmedian(np.array(self.p), axis=0), self.floor))
        return self._cached[1], self._cached[2]

    def check(self, res: _FrameResult) -> _FrameResult:
        if len(self.t) < self.min_samples or not np.isfinite(self.ratio):
            return res
        ref_t, ref_p = self._refs()
        bad_p = (res.point_reason == Reason.OK) & (res.point_residual > self.ratio * ref_p)
        point_reason = np.where(bad_p, int(Reason.RESIDUAL), res.point_reason)
        target_reason = res.target_reason
        if target_reason == Reason.OK and res.target_residual > self.ratio * ref_t:
            target_reason = int(Reason.RESIDUAL)
        if target_reason == Reason.OK and (point_reason == Reason.OK).sum() < (self.n + 1) // 2:
            target_reason = int(Reason.TOO_FEW_POINTS)
        if target_reason == res.target_reason and not bad_p.any():
            return res
        pv = point_reason == Reason.OK
        ok = target_reason == Reason.OK
        return replace(res, target_reason=target_reason, point_reason=point_reason,
                       target_p=res.target_p if ok else np.full(2, np.nan),
                       target_cov=res.target_cov if ok else np.full((2, 2), np.nan),
                       point_p=np.where(pv[:, None], res.point_p, np.nan),
                       point_sigma=np.where(pv, res.point_sigma, np.nan))


class CheckerboardTracker(FrameTracker):
    """A checkerboard marker, frame by frame (:class:`~optivib.track._pipeline.FrameTracker`); see
    :func:`track_checkerboard` for the method and the parameters.  ``choose_prefilter=False`` (with
    ``prefilter_sigma_px="auto"``): no registration without the filter for the record's choice - a live
    monitor, which commits frame by frame and never chooses, saves that work."""

    splittable = True
    run_in_frames = 8  # the rounded start state is the serial run's after one or two frames

    def __init__(self, board_size: tuple[int, int], *, roi=None, name: str = "marker", n_template_frames: int = 30,
                 fb_threshold_px: float = 0.5, min_ncc: float = 0.9, max_residual_ratio: float = 3.0,
                 lk_window_px: int | None = None, reacquire_every: int = 1,
                 prefilter_sigma_px: float | str = "auto", choose_prefilter: bool = True,
                 source_name: str = "video"):
        self.board_size, self.roi, self.name = tuple(board_size), roi, name
        self.choose_prefilter = bool(choose_prefilter)
        self.n_tpl = max(int(n_template_frames), 1)
        self.warmup_frames = self.n_tpl
        self.fb_threshold_px, self.min_ncc, self.max_residual_ratio = fb_threshold_px, min_ncc, max_residual_ratio
        self.lk_window_px, self.reacquire_every = lk_window_px, max(int(reacquire_every), 1)
        self.prefilter_sigma_px, self.source_name = prefilter_sigma_px, source_name
        self.frames: list[int] = []
        self.times: list[float] = []
        self.results: list[_FrameResult] = []
        self.n_checked = 0  # results[:n_checked] have been through the residual test (in finish)

    def start(self, frames) -> None:
        self.t_start = time.perf_counter()
        board_size, roi, source_name = self.board_size, self.roi, self.source_name
        first = frames[0]
        img0 = np.asarray(first.image)
        det = find_checkerboard(img0, board_size, roi=roi, harris=True)
        if not det:
            where = f" inside --roi {','.join(str(int(v)) for v in roi)}" if roi is not None else ""
            raise OptivibError(f"{source_name}: no checkerboard with {board_size[0]}x{board_size[1]} inner corners "
                               f"found in frame {first.index}{where} (check --board: inner corners, not squares)")
        tr = self.tr = _Tracker(img0, det.xy_px, fb_threshold_px=self.fb_threshold_px, min_ncc=self.min_ncc,
                                lk_window_px=self.lk_window_px, prefilter_sigma_px=self.prefilter_sigma_px,
                                choose_prefilter=self.choose_prefilter)
        self.reference_frame = int(first.index)
        zero = np.zeros(2)
        # -- warm-up: register the first frames to frame 0, average them into the template, redo them
        crop_margin = int(np.ceil(4 * tr.square_px)) + tr.lk_margin
        bx0, by0, bx1, by1 = tr.lk_box
        H, W = img0.shape
        cx0, cy0 = max(bx0 - crop_margin, 0), max(by0 - crop_margin, 0)
        cx1, cy1 = min(bx1 + crop_margin, W), min(by1 + crop_margin, H)
        org = np.array([cx0, cy0], dtype=np.float64)
        crops = [(f.index, f.t_s, np.asarray(f.image)[cy0:cy1, cx0:cx1].copy()) for f in frames]
        count = count_u = 1
        if len(crops) > 1:
            acc, acc_u, acc_e = tr.Tf.copy(), tr.T.copy(), tr.T.copy()
            count_e = 1  # frames in acc_e, the edges' measurement (measure_edges)
            p_prev = zero
            for i, t, im in crops[1:]:
                res = tr.process(im, org, p_prev)
                if res.valid:
                    p_prev = res.target_p
                    back = tr.shifted_back(im, org, res)
                    if back is not None and np.all(np.abs(back[1]) <= _EDGE_REST_PX):
                        acc_e += back[0]
                        count_e += 1
                    back = tr.resample_back(im, org, res)
                    if back is not None:
                        acc += back
                        count += 1
                    back = tr.resample_back(im, org, res, raw=True) if tr.shadow else None
                    if back is not None:
                        acc_u += back
                        count_u += 1
            tr._set_template(acc / count, filtered=True)
            if tr.shadow:
                tr._set_raw_template(acc_u / count_u)
            if count_e > 1:
                tr.measure_edges(acc_e / count_e)
            log.debug("reference template: %d of %d frames averaged", count, len(crops))
        self.count, self.count_u = count, count_u
        lo, hi = np.percentile(tr.Tf, [1, 99])
        self.noise = _NoiseReference(tr.n, self.max_residual_ratio, floor=0.01 * float(hi - lo))
        # for the prediction: the best estimates of the last two frames (None where not located) and of the
        # last located frame (kept apart, so a long loss costs nothing per frame)
        self.recent: deque = deque([None, None], maxlen=2)
        self.last_located = zero
        self.prev_crop = None
        p_prev = zero
        for i, t, im in crops:
            res = tr.process(im, org, p_prev)
            res.duplicate = self._is_duplicate(im, org)
            if res.valid:
                p_prev = res.target_p
            self._record(i, t, res)
        self.lost = not self.results[-1].located
        self.attempts = 0

    def _predict(self) -> np.ndarray:
        recent = self.recent
        if recent[0] is not None and recent[1] is not None:
            return _rounded(2 * recent[1] - recent[0], _START_PX)  # constant velocity
        return _rounded(self.last_located, _START_PX)

    def _record(self, index, t_s, res) -> None:
        # the residual test against the running noise reference is made in finish, over the record in
        # order: it does not steer the tracking, so the frames of a chunk do not depend on it
        self.frames.append(int(index))
        self.times.append(float(t_s))
        self.results.append(res)
        self.last_valid = bool(res.valid)
        p = res.raw_p if res.located and np.all(np.isfinite(res.raw_p)) else None
        self.recent.append(p)
        if p is not None:
            self.last_located = p

    def handover_state(self) -> bytes:
        import pickle

        tr = self.tr
        recent = [None if p is None else np.asarray(p, np.float64).tobytes() for p in self.recent]
        return pickle.dumps((recent, np.asarray(self.last_located, np.float64).tobytes(), self.last_valid,
                             self.lost, self.attempts, float(tr.last_gain), float(tr.last_offset),
                             None if self.prev_crop is None else self.prev_crop.tobytes()))

    def recorded(self):
        return self.frames, self.times, self.results

    def extend_recorded(self, records) -> None:
        frames, times, results = records
        self.frames.extend(frames)
        self.times.extend(times)
        self.results.extend(results)

    def _is_duplicate(self, im, o) -> bool:
        """The marker region is bit-identical to the previous frame's (a codec's skipped frame)."""
        tr = self.tr
        x0, y0 = int(tr.t_org[0] - o[0]), int(tr.t_org[1] - o[1])
        h, w = tr.t_shape
        crop = im[max(y0, 0):max(y0 + h, 0), max(x0, 0):max(x0 + w, 0)]
        dup = self.prev_crop is not None and self.prev_crop.shape == crop.shape and np.array_equal(self.prev_crop, crop)
        self.prev_crop = crop.copy()
        return dup

    def step(self, fr) -> None:
        tr, n = self.tr, self.tr.n
        im = np.asarray(fr.image)
        full_org = np.zeros(2)
        p_pred = self._predict()
        res = None
        if self.lost:
            self.attempts += 1
            every = self.reacquire_every
            if (self.attempts - 1) % every == 0:
                full = (self.attempts // every) % 4 == 3
                guess = tr.reacquire(im, self.board_size, p_pred, full)
                if guess is not None:
                    res = tr.process(im, full_org, guess)
                    if res.located:
                        log.info("%s: marker re-acquired at frame %d", self.source_name, fr.index)
            if res is None or not res.located:
                res = _lost(n, Reason.NOT_ACQUIRED)
        else:
            res = tr.process(im, full_org, p_pred, fast=self.last_valid)
        res.duplicate = self._is_duplicate(im, full_org)
        self.lost = not res.located
        if res.target_reason != Reason.NOT_ACQUIRED:
            self.attempts = 0  # found, or just lost: a new re-acquisition schedule starts with the next loss
        self._record(fr.index, fr.t_s, res)

    def _forget_recorded(self) -> None:
        self.frames, self.times, self.results = [], [], []
        self.n_checked = 0

    def finish(self, truncated: bool = False, message: str = "") -> list[Tracks]:
        for k in range(self.n_checked, len(self.results)):
            self.noise.add(self.results[k])
            self.results[k] = self.noise.check(self.results[k])
        self.n_checked = len(self.results)
        return [self._tracks(truncated, message, raw=False)]

    def alternatives(self, truncated: bool = False, message: str = "") -> list[Tracks] | None:
        """The record registered without the anti-aliasing pre-filter (after :meth:`finish`), for the
        choice between the two (:func:`optivib.track._prefilter.choose_registration`); None when the
        pre-filter was given by the caller."""
        return [self._tracks(truncated, message, raw=True)] if self.tr.shadow else None

    def _tracks(self, truncated: bool, message: str, raw: bool) -> Tracks:
        tr, results, roi = self.tr, self.results, self.roi
        elapsed = time.perf_counter() - self.t_start
        settings = dict(method="checkerboard", board_size=list(self.board_size),
                        roi=None if roi is None else list(roi), n_template_frames=self.n_tpl,
                        template_frames_averaged=self.count_u if raw else self.count, fb_threshold_px=self.fb_threshold_px,
                        min_ncc=self.min_ncc, max_residual_ratio=self.max_residual_ratio, lk_window_px=tr.lk_win[0],
                        lk_levels=tr.lk_levels, point_window_px=2 * tr.half + 1,
                        target_window_px=list(tr.target_win[::-1]), interpolant="quintic B-spline",
                        template_margins_px=list(tr.margins_px),
                        target_window_xywh_px=[int(tr.t_org[0]) + _PAD, int(tr.t_org[1]) + _PAD,
                                               int(tr.target_win[1]), int(tr.target_win[0])],
                        prefilter_sigma_px=0.0 if raw else tr.prefilter, edge_sigma_px=tr.edge_sigma_px,
                        prefilter_edge_sigma_px=tr.prefilter_edge_sigma_px,
                        edge_phase_coherence=[float(c) for c in tr.edge_phase_coherence],
                        edge_phase_coherence_2px=[float(c) for c in tr.lattice_coherence],
                        reference_frame=self.reference_frame, elapsed_s=elapsed)
        n = tr.n
        uv = np.array([r.valid for r in results], bool)
        target_reason = np.array([r.target_reason for r in results], dtype=np.int8)
        point_reason = np.array([r.point_reason for r in results], dtype=np.int8).reshape(len(results), n)
        if raw:  # a frame whose unfiltered registration failed its checks is not valid there, nor its corners
            made = np.array([r.u_target_p is not None for r in results], bool)
            target_reason[uv & ~made] = Reason.NOT_CONVERGED
            uv &= made

            def field(name, shape):
                return np.array([getattr(r, name) if ok else np.full(shape, np.nan) for r, ok in zip(results, uv)])

            target_p, target_cov = field("u_target_p", 2), field("u_target_cov", (2, 2))
            point_p, point_sigma = field("u_point_p", (n, 2)), field("u_point_sigma", n)
            point_valid = np.all(np.isfinite(point_p.reshape(len(results), n, 2)), axis=2)
            point_reason[~point_valid & (point_reason == Reason.OK)] = Reason.NOT_CONVERGED
        else:
            target_p = np.array([r.target_p for r in results])
            target_cov = np.array([r.target_cov for r in results])
            point_p = np.array([r.point_p for r in results])
            point_sigma = np.array([r.point_sigma for r in results])
            point_valid = point_reason == Reason.OK
        return Tracks(
            target=self.name,
            frame=np.array(self.frames, dtype=np.int64),
            t_s=np.array(self.times, dtype=np.float64),
            point_ref_xy_px=tr.corners0.copy(),
            point_dxy_px=point_p.reshape(len(results), n, 2),
            point_sigma_px=point_sigma.reshape(len(results), n),
            point_valid=point_valid,
            point_reason=point_reason,
            target_ref_xy_px=tr.corners0.mean(axis=0),
            target_dxy_px=target_p.reshape(len(results), 2),
            target_cov_px2=target_cov.reshape(len(results), 2, 2),
            target_valid=uv,
            target_reason=target_reason,
            board_size=self.board_size,
            square_px=tr.square_px,
            truncated=truncated,
            truncation_message=message,
            settings=settings,
        )


def track_checkerboard(video: Iterable, board_size: tuple[int, int], *, roi=None, name: str = "marker",
                       n_template_frames: int = 30, fb_threshold_px: float = 0.5, min_ncc: float = 0.9,
                       max_residual_ratio: float = 3.0, lk_window_px: int | None = None,
                       reacquire_every: int = 1, prefilter_sigma_px: float | str = "auto",
                       source_name: str = "video",
                       progress: Callable[[int, int | None], None] | None = None) -> Tracks:
    """Track a checkerboard marker through a video without drift, with a per-sample sigma.

    Parameters
    ----------
    video : iterable of :class:`optivib.io.Frame`
        E.g. :func:`optivib.io.open_video` or :meth:`optivib.synth.Scene.frames`.
        Streamed once; memory does not grow with its length.
    board_size : (int, int)
        Inner corners ``(cols, rows)`` of the marker.
    roi : (x, y, w, h) or None
        Where to look for the marker in the first frame, px; anywhere if None.
    name : str
        Target name written to the outputs.
    n_template_frames : int
        Frames averaged into the reference template (1: the first frame only).
    fb_threshold_px : float
        Forward-backward error above which a coarse point is rejected, px.
    min_ncc : float
        Minimum correlation of model and image for a valid sample.
    max_residual_ratio : float
        A sample whose residual noise exceeds this multiple of the reference
        residual noise is invalid (occlusion, glare).
    lk_window_px : int or None
        Lucas-Kanade window; default from the square size (11..31 px).
    reacquire_every : int
        While the marker is lost, search for it every this many frames.
    prefilter_sigma_px : float or "auto"
        Gaussian low-pass of template and frames before the fine
        registration, px.  "auto" brings sharp images to a total edge blur
        of 1.0 px (up to 1.4 px for very sharp ones whose edges sit at one
        sub-pixel phase, see ``_blur_target_px``),
        which removes most of the aliasing bias of sub-pixel shifts; already
        blurred images are not filtered.  With "auto" every frame is also
        registered without the filter, and the record chooses which of the
        two to report (:mod:`optivib.track._prefilter`; ``settings
        ["prefilter_choice"]``, and ``settings["prefilter_sigma_px"]`` is 0
        where the unfiltered one was chosen).  Only
        :func:`optivib.track.run_trackers` and what builds on it choose; a
        tracker's own :meth:`finish` (a live monitor's batches) reports the
        filtered registration.
    source_name : str
        Name of the input used in error messages.
    progress : callable or None
        Called as ``progress(frames_done, frames_total_or_None)``.

    Returns
    -------
    Tracks

    Raises
    ------
    OptivibError
        If the video has no frames or the marker is not found in the first frame.

    Notes
    -----
    The fine registration estimates a translation (plus gain and offset) of
    the whole target; a marker that rotates or changes scale by more than a
    fraction of a pixel across its extent is tracked, but with a model error
    that shows up as a larger residual and sigma.
    """
    tracker = CheckerboardTracker(board_size, roi=roi, name=name, n_template_frames=n_template_frames,
                                  fb_threshold_px=fb_threshold_px, min_ncc=min_ncc,
                                  max_residual_ratio=max_residual_ratio, lk_window_px=lk_window_px,
                                  reacquire_every=reacquire_every, prefilter_sigma_px=prefilter_sigma_px,
                                  source_name=source_name)
    return run_trackers(video, [tracker], source_name=source_name, progress=progress)[0][0]
