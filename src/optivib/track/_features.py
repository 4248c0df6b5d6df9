"""Drift-free tracking of natural features (no marker): Shi-Tomasi points + float-precision registration.

1. *Acquire.*  Points are found in the first frame with the Shi-Tomasi
   detector (``cv2.goodFeaturesToTrack``) inside the ROIs or over the whole
   frame, or taken from the user.  A point is kept only if its window has
   texture well above the image noise (the smallest eigenvalue of the
   window's structure tensor at least ``_MIN_TEXTURE_SNR`` times what noise
   alone gives).
2. *Coarse track.*  Every frame is compared with the **reference frame**
   (never frame to frame) by pyramidal Lucas-Kanade, started at the
   constant-velocity prediction, with a forward-backward check.
3. *Fine registration.*  Each point's window is registered to the reference
   template by Gauss-Newton (translation + gain + offset,
   :func:`optivib.track._register.register_windows`): illumination flicker
   does not move the points, and the window's covariance is the point's sigma.
4. *Template.*  The reference template of each window is the average of the
   first ``n_template_frames`` frames, each resampled back at its estimated
   displacement and photometrically normalised (so the template's noise
   enters the estimates ``n_template_frames`` times weaker).
5. *Targets.*  With ``group=True`` the points are grouped by their motion
   (:func:`group_points`): points whose displacement tracks are correlated
   form one target (``g1, g2, ...`` by descending motion energy), points whose
   motion is within their noise form ``static``.  A target's position is the
   mean of its valid points, its covariance the propagated one.

References
----------
J. Shi, C. Tomasi (1994). Good features to track. CVPR'94, 593-600.
Z. Kalal, K. Mikolajczyk, J. Matas (2010). Forward-backward error: automatic
detection of tracking failures. ICPR 2010. https://doi.org/10.1109/ICPR.2010.675
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

import numpy as np

from .._errors import OptivibError
from ..detect._checkerboard import uint8_mapping
from ._frames import first_frame, first_frames, truncation
from ._register import WindowSet, register_windows
from ._result import Reason, Tracks
from ._spline import SUPPORT_HI, SUPPORT_LO, sample_windows, spline_coefficients

__all__ = ["track_features", "group_points", "PointGroups"]

_PAD = 4  # template pixels around every window (spline support + sub-pixel slack)
_MIN_TEXTURE_SNR = 10.0  # window's min structure-tensor eigenvalue / the value noise alone gives
_STATIC_ENERGY_RATIO = 4.0  # motion energy below this multiple of the noise energy: static
_MIXED_RESIDUAL_RATIO = 1.25  # a moving window's residual above this multiple of the noise floor: mixed motion
_EDGE_PX = 2  # LK / fine search margin kept from the image border at acquisition


def _noise_sigma(img: np.ndarray) -> float:
    """Robust noise estimate of one image, grey levels (Immerkaer's mask, median form)."""
    from scipy import ndimage

    k = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], float)
    r = ndimage.convolve(img.astype(np.float64), k, mode="reflect")[1:-1, 1:-1]
    return max(float(np.median(np.abs(r))) / (0.6745 * 6.0), 0.29)  # >= 8-bit quantisation noise


def _texture_snr(img: np.ndarray, centres: np.ndarray, half: int, noise: float) -> np.ndarray:
    """Smallest structure-tensor eigenvalue of each window over the one pure noise gives."""
    out = np.zeros(len(centres))
    f = img.astype(np.float64)
    for k, (cx, cy) in enumerate(centres):
        w = f[cy - half - 1:cy + half + 2, cx - half - 1:cx + half + 2]
        gx = 0.5 * (w[1:-1, 2:] - w[1:-1, :-2])
        gy = 0.5 * (w[2:, 1:-1] - w[:-2, 1:-1])
        a, b, c = (gx * gx).sum(), (gx * gy).sum(), (gy * gy).sum()
        lmin = 0.5 * (a + c) - np.sqrt(0.25 * (a - c) ** 2 + b * b)
        out[k] = lmin / (gx.size * noise ** 2 / 2.0)
    return out


def _roi_text(roi) -> str:
    return ",".join(f"{float(v):g}" for v in roi)


def _detect(img0: np.ndarray, to8, rois, max_points: int, quality_level: float, min_distance_px: float,
            half: int, source_name: str) -> tuple[np.ndarray, list[int]]:
    """Shi-Tomasi points (integer centres) and the index of the ROI each came from."""
    import cv2

    H, W = img0.shape
    m = half + _PAD + _EDGE_PX
    noise = _noise_sigma(img0)
    img8 = np.ascontiguousarray(to8(img0))
    regions = [None] if rois is None else list(rois)
    pts, owner = [], []
    for i, roi in enumerate(regions):
        mask = np.zeros((H, W), np.uint8)
        if roi is None:
            x0, y0, x1, y1 = 0, 0, W, H
        else:
            try:
                x, y, w, h = (float(v) for v in roi)
            except (TypeError, ValueError):
                raise OptivibError(f"--roi {roi!r}: expected X,Y,W,H in px") from None
            if w <= 0 or h <= 0 or x >= W or y >= H or x + w <= 0 or y + h <= 0:
                raise OptivibError(f"{source_name}: --roi {_roi_text(roi)} lies outside the {W}x{H} frame")
            x0, y0, x1, y1 = int(np.floor(x)), int(np.floor(y)), int(np.ceil(x + w)), int(np.ceil(y + h))
        x0, y0, x1, y1 = max(x0, m), max(y0, m), min(x1, W - m), min(y1, H - m)
        found = np.zeros((0, 2), np.int64)
        if x1 > x0 and y1 > y0:
            mask[y0:y1, x0:x1] = 255
            c = cv2.goodFeaturesToTrack(img8, maxCorners=int(max_points) * 3, qualityLevel=float(quality_level),
                                        minDistance=float(min_distance_px), mask=mask, blockSize=5)
            if c is not None:
                found = np.rint(c.reshape(-1, 2)).astype(np.int64)
                found = found[_texture_snr(img0, found, half, noise) >= _MIN_TEXTURE_SNR][:int(max_points)]
        if len(found) == 0:
            where = "" if roi is None else f" inside --roi {_roi_text(roi)}"
            raise OptivibError(f"{source_name}: no trackable features{where} in the first frame "
                               f"(no texture above the noise; give --roi or --at on a textured area)")
        pts.append(found)
        owner += [i] * len(found)
    return np.concatenate(pts), owner


class _Template:
    """Per-point reference windows, as one mosaic of spline coefficients (one patch per point)."""

    def __init__(self, centres: np.ndarray, S: int, prefilter: float):
        self.centres = centres  # (n, 2) int
        self.S = S
        self.half = S // 2
        self.prefilter = prefilter
        self.P = S + 2 * _PAD  # patch side
        n = len(centres)
        self.n = n
        # frame coordinates of each patch's pixel (0, 0) in the reference frame
        self.patch_org = (centres - self.half - _PAD).astype(np.float64)  # (n, 2)
        self.y_in_mosaic = np.arange(n) * self.P

    def patches_from(self, img: np.ndarray) -> np.ndarray:
        P = self.P
        return np.stack([img[int(oy):int(oy) + P, int(ox):int(ox) + P].astype(np.float64)
                         for ox, oy in self.patch_org])

    def set(self, patches: np.ndarray) -> None:
        from scipy import ndimage

        if self.prefilter > 0:
            patches = ndimage.gaussian_filter(patches, (0, self.prefilter, self.prefilter), mode="nearest",
                                              truncate=3.0)
        # each patch its own spline (mirror boundary): no leakage between neighbours in the mosaic
        self.C = np.concatenate([spline_coefficients(p) for p in patches], axis=0)
        y0 = self.y_in_mosaic + _PAD
        # WindowSet's origin is used only as origin[0] + x0 and origin[1] + y0 (and subtracted again),
        # so a per-window origin (2, n) places each mosaic patch at its own frame position
        origin = np.stack([self.patch_org[:, 0], self.patch_org[:, 1] - self.y_in_mosaic])
        self.ws = WindowSet(self.C, origin, np.full(self.n, _PAD), y0, (self.S, self.S))


def _resample_back(img: np.ndarray, tpl: _Template, p: np.ndarray, gain: np.ndarray, offset: np.ndarray,
                   use: np.ndarray):
    """Each used point's patch from ``img`` at displacement ``p``, normalised; (patches, ok)."""
    Cf = spline_coefficients(img)
    P = tpl.P
    sx = tpl.patch_org[:, 0] + p[:, 0]
    sy = tpl.patch_org[:, 1] + p[:, 1]
    ok = (use & np.isfinite(sx) & np.isfinite(sy) & (sx >= SUPPORT_LO) & (sy >= SUPPORT_LO)
          & (sx <= Cf.shape[1] - P - SUPPORT_HI) & (sy <= Cf.shape[0] - P - SUPPORT_HI)
          & np.isfinite(gain) & (gain > 0))
    out = np.zeros((tpl.n, P, P))
    if ok.any():
        V = sample_windows(Cf, sx[ok], sy[ok], (P, P), derivatives=False)
        out[ok] = (V - offset[ok, None, None]) / gain[ok, None, None]
    return out, ok


@dataclass(frozen=True)
class _FrameOut:
    p: np.ndarray         # (n, 2) displacement (NaN where invalid)
    cov: np.ndarray       # (n, 2, 2)
    reason: np.ndarray    # (n,) int
    raw: np.ndarray       # (n, 2) best estimate even when flagged (for prediction), NaN if lost
    gain: np.ndarray
    offset: np.ndarray
    residual: np.ndarray  # (n,) residual sigma of the fine registration, grey levels (NaN if not registered)


class _Tracker:
    def __init__(self, img0, centres, S, fb_threshold_px, prefilter):
        import cv2

        self.cv2 = cv2
        self.to8 = uint8_mapping(img0)
        self.ref8 = np.ascontiguousarray(self.to8(img0))
        self.tpl = _Template(centres, S, prefilter)
        self.tpl.set(self.tpl.patches_from(img0))
        self.p_ref = centres.astype(np.float32).reshape(-1, 1, 2)
        self.fb = fb_threshold_px
        self.prefilter = prefilter
        self.win = (max(S, 11) | 1, max(S, 11) | 1)
        self.criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        n = len(centres)
        self.gain = np.ones(n)
        self.offset = np.zeros(n)
        self.shape = img0.shape

    def _window_inside(self, d: np.ndarray) -> np.ndarray:
        H, W = self.shape
        h = self.tpl.half
        c = self.tpl.centres + d
        with np.errstate(invalid="ignore"):
            return ((c[:, 0] - h - 1 >= 0) & (c[:, 1] - h - 1 >= 0) & (c[:, 0] + h + 2 <= W)
                    & (c[:, 1] + h + 2 <= H))

    def process(self, img: np.ndarray, pred: np.ndarray) -> _FrameOut:
        cv2 = self.cv2
        n = self.tpl.n
        cur = np.ascontiguousarray(self.to8(img))
        guess = (self.p_ref + pred.astype(np.float32).reshape(-1, 1, 2)).copy()
        fwd, st_f, _ = cv2.calcOpticalFlowPyrLK(self.ref8, cur, self.p_ref, guess, winSize=self.win, maxLevel=3,
                                                criteria=self.criteria, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        bwd, st_b, _ = cv2.calcOpticalFlowPyrLK(cur, self.ref8, fwd, self.p_ref.copy(), winSize=self.win,
                                                maxLevel=3, criteria=self.criteria,
                                                flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        d_lk = (fwd - self.p_ref).reshape(-1, 2).astype(np.float64)
        fbe = np.linalg.norm((bwd - self.p_ref).reshape(-1, 2), axis=1)
        st = st_f.ravel().astype(bool) & st_b.ravel().astype(bool)
        reason = np.full(n, int(Reason.OK))
        # out of frame first: by the coarse estimate where LK held, else by the prediction
        where = np.where(st[:, None] & np.isfinite(d_lk), d_lk, pred)
        reason[~self._window_inside(where)] = Reason.OUT_OF_FRAME
        reason[(reason == Reason.OK) & ~st] = Reason.LK_FAILED
        reason[(reason == Reason.OK) & ~(fbe < self.fb)] = Reason.FORWARD_BACKWARD
        good = reason == Reason.OK
        p = np.full((n, 2), np.nan)
        cov = np.full((n, 2, 2), np.nan)
        raw = np.where(good[:, None], d_lk, np.nan)
        if good.any():
            rr = register_windows(img, self.tpl.ws, np.where(good[:, None], d_lk, 0.0), gain0=self.gain,
                                  offset0=self.offset, prefilter_sigma_px=self.prefilter)
            fine = np.full(n, int(Reason.OK))
            fine[~rr.inside] = Reason.OUT_OF_FRAME
            fine[(fine == 0) & ~rr.converged] = Reason.NOT_CONVERGED
            fine[(fine == 0) & ~(np.linalg.norm(rr.p_xy_px - d_lk, axis=1) <= 1.0)] = Reason.INCONSISTENT
            fine[(fine == 0) & ~(np.isfinite(rr.gain) & (rr.gain > 0))] = Reason.NOT_CONVERGED
            reason = np.where(good, fine, reason)
            ok = reason == Reason.OK
            p[ok] = rr.p_xy_px[ok]
            cov[ok] = rr.cov_px2[ok]
            raw[good & np.all(np.isfinite(rr.p_xy_px), axis=1)] = rr.p_xy_px[
                good & np.all(np.isfinite(rr.p_xy_px), axis=1)]
            self.gain = np.where(ok, rr.gain, self.gain)
            self.offset = np.where(ok, rr.offset, self.offset)
            gain, offset, res = rr.gain, rr.offset, np.where(good, rr.residual_sigma, np.nan)
        else:
            gain = offset = res = np.full(n, np.nan)
        return _FrameOut(p, cov, reason, raw, gain, offset, res)


@dataclass(frozen=True)
class PointGroups:
    """Result of :func:`group_points`.

    Attributes
    ----------
    names : list of str
        Group names: ``g1, g2, ...`` by descending motion energy, then ``static`` and ``mixed`` (if any):
        ``mixed`` holds points that move with a group but by a different amount (their regression slope on
        the group's median track is outside 0.8..1.25, e.g. windows straddling a moving edge).
    members : list of (m,) int ndarrays
        Point indices of each group.
    energy_px2 : (n_points,) ndarray
        Motion energy of each point (variance of its displacement, x + y), px^2.
    noise_px2 : (n_points,) ndarray
        What noise alone gives (``2 * mean sigma^2``), px^2.
    """

    names: list
    members: list
    energy_px2: np.ndarray
    noise_px2: np.ndarray


def group_points(dxy_px: np.ndarray, sigma_px: np.ndarray, *, threshold: float = 0.5,
                 static_ratio: float = _STATIC_ENERGY_RATIO, residual_ratio: np.ndarray | None = None,
                 max_residual_ratio: float = _MIXED_RESIDUAL_RATIO) -> PointGroups:
    """Group points that move together; points whose motion is within their noise are ``static``.

    Parameters
    ----------
    dxy_px : (n_frames, n_points, 2) ndarray
        Point displacements (NaN where invalid).
    sigma_px : (n_frames, n_points) ndarray
        Their per-coordinate sigma.
    threshold : float
        Average-linkage cut on the distance ``1 - |corr|`` of two points'
        displacement tracks (x and y concatenated, each centred).
    static_ratio : float
        A point is static when its motion energy is below this multiple of its noise energy.
    residual_ratio : (n_points,) ndarray, optional
        Each point's median registration residual over the noise floor; a moving point above
        ``max_residual_ratio`` is ``mixed`` (its window sees parts that move differently).

    Returns
    -------
    PointGroups
    """
    from scipy.cluster.hierarchy import fcluster, linkage

    d = np.asarray(dxy_px, float)
    if d.ndim != 3 or d.shape[2] != 2 or np.shape(sigma_px) != d.shape[:2]:
        raise OptivibError(f"group_points: expected displacements (n_frames, n_points, 2) and sigmas "
                           f"(n_frames, n_points), got {d.shape} and {np.shape(sigma_px)}")
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: points never valid
        energy = np.nansum(np.nanvar(d, axis=0), axis=1)
        noise = 2.0 * np.nanmean(np.asarray(sigma_px, float) ** 2, axis=0)
    energy = np.nan_to_num(energy, nan=0.0)
    noise = np.nan_to_num(noise, nan=np.inf)
    static = energy < static_ratio * noise
    moving = np.flatnonzero(~static)
    groups = []
    if moving.size == 1:
        groups = [moving]
    elif moving.size > 1:
        u = d[:, moving, :] - np.nanmean(d[:, moving, :], axis=0)
        u = np.nan_to_num(u, nan=0.0).transpose(1, 2, 0).reshape(moving.size, -1)
        norm = np.linalg.norm(u, axis=1)
        c = (u @ u.T) / np.outer(norm, norm)
        dist = np.clip(1.0 - np.abs(c), 0.0, 2.0)
        iu = np.triu_indices(moving.size, 1)
        lab = fcluster(linkage(dist[iu], method="average"), t=threshold, criterion="distance")
        groups = [moving[lab == k] for k in np.unique(lab)]
    # a point that moves with its group but by a different amount (its window straddles the edge of a
    # moving part and also sees the static background) would bias the group's mean: it goes to "mixed"
    mixed = []
    kept = []
    if residual_ratio is not None:
        rr_ = np.asarray(residual_ratio, float)
        bad = ~(rr_ <= max_residual_ratio)
        mixed += [k for g in groups for k in g if bad[k]]
        groups = [g[~bad[g]] for g in groups]
    for g in groups:
        if g.size >= 3:
            with warnings.catch_warnings():  # frames where the whole group is invalid give NaN, as intended
                warnings.simplefilter("ignore", RuntimeWarning)
                ref = np.nanmedian(d[:, g, :], axis=1)
                ref = ref - np.nanmean(ref, axis=0)
            rr = float(np.nansum(ref * ref))
            slope = np.array([np.nansum((d[:, k, :] - np.nanmean(d[:, k, :], axis=0)) * ref) / rr for k in g])
            good = (slope > 0.8) & (slope < 1.25)
            mixed += list(g[~good])
            g = g[good]
        if g.size:
            kept.append(g)
    groups = sorted(kept, key=lambda g: -float(np.mean(energy[g])))
    names = [f"g{k + 1}" for k in range(len(groups))]
    if static.any():
        groups.append(np.flatnonzero(static))
        names.append("static")
    if mixed:
        groups.append(np.array(sorted(mixed)))
        names.append("mixed")
    return PointGroups(names=names, members=groups, energy_px2=energy, noise_px2=noise)


def _target_tracks(name, idx, frames, times, ref, P, COV, R, truncated, msg, settings) -> Tracks:
    p, cov, reason = P[:, idx], COV[:, idx], R[:, idx]
    valid = reason == Reason.OK
    m = valid.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        tp = np.where(valid[..., None], p, 0.0).sum(axis=1) / m[:, None]
        tc = np.where(valid[..., None, None], cov, 0.0).sum(axis=1) / (m ** 2)[:, None, None]
    tv = m >= max(1, (len(idx) + 1) // 2)
    tr = np.where(tv, int(Reason.OK), np.where(m == 0, int(Reason.LK_FAILED), int(Reason.TOO_FEW_POINTS)))
    if (m == 0).any():  # all points lost: say why (the commonest point reason)
        for k in np.flatnonzero(m == 0):
            vals, cnt = np.unique(reason[k], return_counts=True)
            tr[k] = int(vals[np.argmax(cnt)])
    tp[~tv] = np.nan
    tc[~tv] = np.nan
    sig = np.sqrt(np.trace(cov, axis1=2, axis2=3) / 2.0)
    return Tracks(target=name, frame=frames, t_s=times, point_ref_xy_px=ref[idx].copy(),
                  point_dxy_px=p.copy(), point_sigma_px=np.where(valid, sig, np.nan), point_valid=valid,
                  point_reason=reason.astype(np.int8), target_ref_xy_px=ref[idx].mean(axis=0),
                  target_dxy_px=tp, target_cov_px2=tc, target_valid=tv, target_reason=tr.astype(np.int8),
                  truncated=truncated, truncation_message=msg, settings=dict(settings, points=[int(i) for i in idx]),
                  kind="features")


def track_features(video: Iterable, *, rois: Sequence | None = None, points_xy=None, max_points: int = 50,
                   quality_level: float = 0.01, min_distance_px: float = 10, window_px: int = 21,
                   fb_threshold_px: float = 0.5, group: bool = True, group_threshold: float = 0.5,
                   n_template_frames: int = 10, prefilter_sigma_px: float = 0.0, names: Sequence[str] | None = None,
                   source_name: str = "video",
                   progress: Callable[[int, int | None], None] | None = None) -> list[Tracks]:
    """Track natural features (texture, no marker) without drift, with a per-point sigma.

    Parameters
    ----------
    video : iterable of :class:`optivib.io.Frame`
    rois : list of (x, y, w, h), optional
        Look for features only there (one target per ROI when ``group`` is False).
    points_xy : (n, 2) array-like, optional
        Track these points instead of detected ones (``x`` = column, ``y`` = row), px.
    max_points : int
        Most features per ROI (or in the frame).
    quality_level, min_distance_px
        Of ``cv2.goodFeaturesToTrack``.
    window_px : int
        Side of each point's registration window, px (odd, >= 5).
    fb_threshold_px : float
        Forward-backward error limit of the coarse LK track, px.
    group : bool
        Group points into targets by their motion (:func:`group_points`):
        ``g1, g2, ...`` and ``static``.  Otherwise one target per ROI
        (``roi1, ...``), per user point (``p1, ...``) or ``features``.
    group_threshold : float
        Cut of the grouping (distance ``1 - |corr|``).
    n_template_frames : int
        Frames averaged into each point's reference window.
    prefilter_sigma_px : float
        Gaussian low-pass of template and frames before the fine registration, px (0: none).
    names : list of str, optional
        Target names when not grouping.
    source_name : str
    progress : callable, optional
        ``progress(frames_done, frames_total_or_None)``.

    Returns
    -------
    list of Tracks
        One per target, ``kind="features"``; displacements relative to the reference frame.

    Raises
    ------
    OptivibError
        No frames, no trackable feature (in the frame or an ROI), bad points or settings.
    """
    t_start = time.perf_counter()
    S = int(window_px)
    if S < 5 or S % 2 == 0:
        raise OptivibError(f"--window {window_px}: expected an odd window side >= 5 px")
    if int(max_points) < 1:
        raise OptivibError(f"--max-points {max_points}: expected at least 1")
    if not 0 < float(quality_level) < 1:
        raise OptivibError(f"--quality-level {quality_level}: expected a fraction in (0, 1)")
    if not float(min_distance_px) >= 0:
        raise OptivibError(f"--min-distance {min_distance_px}: expected a distance >= 0 px")
    if names and group:
        raise OptivibError("names: grouped targets are named g1, g2, ..., static (pass group=False to name them)")
    it, first, img0, total = first_frame(video, source_name)
    H, W = img0.shape
    half = S // 2
    to8 = uint8_mapping(img0)
    if points_xy is not None:
        pts = np.atleast_2d(np.asarray(points_xy, float))
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0 or not np.all(np.isfinite(pts)):
            raise OptivibError("--at: expected points X,Y[;X,Y...] in px")
        centres = np.rint(pts).astype(np.int64)
        m = half + _PAD + _EDGE_PX
        for (x, y), (cx, cy) in zip(pts, centres):
            if not (m <= cx < W - m and m <= cy < H - m):
                raise OptivibError(f"{source_name}: point {x:g},{y:g}: its {S}x{S} window is not inside the "
                                   f"{W}x{H} frame (keep {m} px from the border)")
        snr = _texture_snr(img0, centres, half, _noise_sigma(img0))
        for (x, y), s in zip(pts, snr):
            if s < _MIN_TEXTURE_SNR:
                raise OptivibError(f"{source_name}: point {x:g},{y:g}: no trackable features in its {S}x{S} "
                                   f"window (no texture above the noise)")
        ref = pts.copy()
        owner = list(range(len(pts)))
    else:
        centres, owner = _detect(img0, to8, rois, max_points, quality_level, min_distance_px, half, source_name)
        ref = centres.astype(np.float64)
    n = len(centres)
    tr = _Tracker(img0, centres, S, fb_threshold_px, float(prefilter_sigma_px))

    # -- warm-up: average the first frames (registered to frame 0) into each point's reference window
    n_tpl = max(int(n_template_frames), 1)
    buf = first_frames(first, img0, it, n_tpl)
    count = np.ones(n)
    if len(buf) > 1:
        acc = tr.tpl.patches_from(img0)
        pred = np.zeros((n, 2))
        for _, _, im in buf[1:]:
            out = tr.process(im, pred)
            ok = out.reason == Reason.OK
            pred = np.where(ok[:, None], out.p, pred)
            back, used = _resample_back(im, tr.tpl, out.p, out.gain, out.offset, ok)
            acc[used] += back[used]
            count += used
        tr.tpl.set(acc / count[:, None, None])
        tr.gain[:] = 1.0
        tr.offset[:] = 0.0

    frames, times, Ps, COVs, Rs, RES = [], [], [], [], [], []
    last = np.zeros((n, 2))   # last located estimate
    vel = np.zeros((n, 2))    # its velocity, px/frame (from two consecutive located frames)
    age = np.zeros(n)         # frames since it was located
    prev_ok = np.zeros(n, bool)

    def step(index, t_s, im):
        nonlocal last, vel, age, prev_ok
        pred = last + vel * (age + 1)[:, None]  # constant velocity, also through a loss (out_of_frame)
        out = tr.process(im, pred)
        frames.append(int(index))
        times.append(float(t_s))
        Ps.append(out.p)
        COVs.append(out.cov)
        Rs.append(out.reason)
        RES.append(out.residual)
        located = np.all(np.isfinite(out.raw), axis=1)
        vel = np.where((located & prev_ok)[:, None], out.raw - last, vel)
        last = np.where(located[:, None], out.raw, last)
        age = np.where(located, 0, age + 1)
        prev_ok = located
        if progress is not None:
            progress(len(frames), total)

    for index, t_s, im in buf:
        step(index, t_s, im)
    del buf
    for fr in it:
        im = np.asarray(fr.image)
        if im.shape != img0.shape:
            raise OptivibError(f"{source_name}: frame {fr.index} has shape {im.shape}, expected {img0.shape}")
        step(fr.index, fr.t_s, im)

    truncated, msg = truncation(video)
    P, COV, R = np.array(Ps), np.array(COVs), np.array(Rs, dtype=np.int64)
    frames_a, times_a = np.array(frames, np.int64), np.array(times, np.float64)
    settings = dict(method="features", rois=None if rois is None else [list(map(float, r)) for r in rois],
                    points_xy=None if points_xy is None else ref.tolist(), max_points=int(max_points),
                    quality_level=float(quality_level), min_distance_px=float(min_distance_px), window_px=S,
                    fb_threshold_px=float(fb_threshold_px), group=bool(group), group_threshold=float(group_threshold),
                    n_template_frames=n_tpl, template_frames_averaged=[int(c) for c in count],
                    prefilter_sigma_px=float(prefilter_sigma_px), interpolant="quintic B-spline",
                    reference_frame=int(first.index), n_points_total=n,
                    elapsed_s=time.perf_counter() - t_start)
    sig = np.sqrt(np.trace(COV, axis1=2, axis2=3) / 2.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        level = np.nanmedian(np.array(RES, float), axis=0)
    # the residual of a clean window is the image noise: the lower decile over the points is that floor
    res_ratio = level / np.nanpercentile(level, 10) if np.isfinite(level).any() else level
    settings["residual_ratio"] = [float(v) for v in res_ratio]
    if group:
        g = group_points(np.where((R == Reason.OK)[..., None], P, np.nan), sig, threshold=group_threshold,
                         residual_ratio=res_ratio)
        labels, members = g.names, g.members
        settings["energy_px2"] = g.energy_px2.tolist()
    else:
        owner = np.asarray(owner)
        members = [np.flatnonzero(owner == k) for k in np.unique(owner)]
        if points_xy is not None:
            labels = [f"p{k + 1}" for k in range(len(members))]
        elif rois is not None:
            labels = [f"roi{k + 1}" for k in range(len(members))]
        else:
            labels = ["features"]
        if names:
            if len(names) != len(members):
                raise OptivibError(f"--name given {len(names)} times for {len(members)} targets")
            labels = list(names)
    return [_target_tracks(nm, idx, frames_a, times_a, ref, P, COV, R, truncated, msg, settings)
            for nm, idx in zip(labels, members)]
