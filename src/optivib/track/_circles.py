"""Tracking circular targets through a video: detection per frame, identity by predicted position."""

from __future__ import annotations

import logging
import time
from typing import Callable, Iterable, Sequence

import numpy as np

from .._errors import OptivibError
from ._pipeline import FrameTracker, run_trackers
from ._result import Reason, Tracks

__all__ = ["CircleTracker", "track_circles"]

log = logging.getLogger(__name__)

_REASONS = {"ok": Reason.OK, "touches_border": Reason.OUT_OF_FRAME, "center_sigma": Reason.CENTER_SIGMA,
            "not_converged": Reason.NOT_CONVERGED}


class _Target:
    """State of one target between frames."""

    def __init__(self, name: str, det):
        self.name = name
        self.ref = np.asarray(det.center_xy_px, float).copy()
        self.axes = np.asarray(det.semi_axes_px, float).copy()
        self.last: np.ndarray | None = self.ref.copy()
        self.prev: np.ndarray | None = None
        self.lost = 0
        self.rows: list[tuple] = []

    def predict(self) -> np.ndarray:
        if self.last is None:
            return self.ref
        if self.prev is not None and self.lost == 0:
            return self.last + (self.last - self.prev)
        return self.last

    def search_radius_px(self, search_px: float | None) -> float:
        """Search radius around the prediction: ``search_px`` (default: half the target's radius plus 4 px),
        doubled every frame the target stays lost."""
        base = search_px if search_px is not None else 0.5 * float(self.axes[0]) + 4.0
        return base * (2.0 ** min(self.lost, 5))


def _det_row(det, reason: Reason):
    fit = det.fit
    ell = np.r_[det.center_xy_px, det.semi_axes_px, det.angle_rad]
    if fit is not None:
        sig = np.r_[fit.center_sigma_px, fit.semi_axes_sigma_px, fit.angle_sigma_rad]
    else:
        sig = np.full(5, np.nan)
    return det.center_xy_px.copy(), det.center_cov_px2.copy(), ell, sig, reason


#: discs at least this large (px) are adjusted in one round per tracked frame (see fit_circle_target)
_ONE_ROUND_DIAMETER_PX = 10.0

_NAN_ROW = (np.full(2, np.nan), np.full((2, 2), np.nan), np.full(5, np.nan), np.full(5, np.nan))


class CircleTracker(FrameTracker):
    """Circular targets, frame by frame (:class:`~optivib.track._pipeline.FrameTracker`); see :func:`track_circles`."""

    independent_frames = True  # each frame's ellipse fit is its own

    def __init__(self, *, rois: Sequence | None = None, names: Sequence[str] | None = None,
                 n_targets: int | None = None, threshold="otsu", dark: bool = True,
                 min_diameter_px: float = 6.0, max_diameter_px: float | None = None,
                 min_axis_ratio: float = 0.2, subpixel: bool = True, max_center_sigma_px: float = 0.1,
                 search_px: float | None = None, source_name: str = "video"):
        self.rois, self.names, self.n_targets = rois, names, n_targets
        self.threshold, self.dark = threshold, dark
        self.min_diameter_px, self.max_diameter_px = min_diameter_px, max_diameter_px
        self.min_axis_ratio, self.subpixel, self.max_center_sigma_px = min_axis_ratio, subpixel, max_center_sigma_px
        self.search_px, self.source_name = search_px, source_name
        self.targets: list[_Target] = []
        self.frames: list[int] = []
        self.times: list[float] = []

    def start(self, frames) -> None:
        from ..detect import find_circles

        self.t_start = time.perf_counter()
        first = frames[0]
        img0 = np.asarray(first.image)
        source_name, rois, names = self.source_name, self.rois, self.names
        opts = dict(threshold=self.threshold, dark=self.dark, min_diameter_px=self.min_diameter_px,
                    max_diameter_px=self.max_diameter_px, min_axis_ratio=self.min_axis_ratio,
                    subpixel=self.subpixel, max_center_sigma_px=self.max_center_sigma_px)

        def explain(found) -> str:
            bad = sorted({d.reason for d in found if not d.valid})
            return (f" ({len(found)} candidate(s), invalid: {', '.join(bad)})" if bad else
                    " (check --threshold, --polarity and --min-diameter/--max-diameter)")

        if rois:
            dets = []
            for i, roi in enumerate(rois):
                found = find_circles(img0, roi=roi, **opts)
                ok = [d for d in found if d.valid]
                if not ok:
                    raise OptivibError(f"{source_name}: no circular target found in --roi {i + 1} "
                                       f"({','.join(f'{v:g}' for v in roi)}) of frame {first.index}{explain(found)}")
                if len(ok) > 1:
                    raise OptivibError(f"{source_name}: {len(ok)} circular targets in --roi {i + 1} "
                                       f"({','.join(f'{v:g}' for v in roi)}) of frame {first.index}, expected one")
                dets.append(ok[0])
        else:
            found = find_circles(img0, **opts)
            dets = [d for d in found if d.valid]
            if not dets:
                raise OptivibError(f"{source_name}: no circular target found in frame {first.index}{explain(found)}")
            if self.n_targets is not None and len(dets) != self.n_targets:
                at = "; ".join(f"({d.center_xy_px[0]:.1f}, {d.center_xy_px[1]:.1f})" for d in dets[:8])
                raise OptivibError(f"{source_name}: {len(dets)} circular targets found in frame {first.index}, "
                                   f"expected {self.n_targets} (found at {at}); use --roi per target")
        if names is None:
            names = [f"c{i + 1}" for i in range(len(dets))]
        names = list(names)
        if len(names) != len(dets):
            raise OptivibError(f"--name given {len(names)} time(s) but {len(dets)} target(s) are tracked")
        if len(set(names)) != len(names):
            raise OptivibError(f"--name: target names must differ, got {', '.join(names)}")
        self.targets = [_Target(nm, d) for nm, d in zip(names, dets)]
        for tg, d in zip(self.targets, dets):
            tg.rows.append(_det_row(d, Reason.OK))
        self.frames = [int(first.index)]
        self.times = [float(first.t_s)]
        self.reference_frame = int(first.index)
        self.shape = img0.shape
        for fr in frames[1:]:
            self.step(fr)

    def step(self, fr) -> None:
        from scipy.optimize import linear_sum_assignment

        from ..detect._circles import _invalid, _shifted, candidate_contours, fit_circle_target, threshold_image

        im = np.asarray(fr.image)
        h, w = self.shape
        targets = self.targets
        threshold, dark, subpixel = self.threshold, self.dark, self.subpixel
        min_diameter_px, max_diameter_px = self.min_diameter_px, self.max_diameter_px
        cands = []  # (centre, CircleDetection) found near any target
        search = [(tg.predict(), tg.search_radius_px(self.search_px)) for tg in targets]
        for tg, (p, rad) in zip(targets, search):
            half = float(tg.axes[0]) + rad + 6.0
            x0, y0 = max(int(np.floor(p[0] - half)), 0), max(int(np.floor(p[1] - half)), 0)
            x1, y1 = min(int(np.ceil(p[0] + half)) + 1, w), min(int(np.ceil(p[1] + half)) + 1, h)
            if x1 - x0 < 5 or y1 - y0 < 5:
                continue
            crop = im[y0:y1, x0:x1]
            binary = threshold_image(crop, threshold, dark=dark,
                                     block_px=int(3 * max_diameter_px) if max_diameter_px else None)
            for pts, e, on_border in candidate_contours(binary, min_diameter_px=min_diameter_px,
                                                        max_diameter_px=max_diameter_px,
                                                        min_axis_ratio=self.min_axis_ratio):
                c = np.asarray(e.center_xy_px) + [x0, y0]
                if any(np.hypot(*(c - cc[0])) < 1.0 for cc in cands):
                    continue  # the same blob seen from two windows
                # the image border (not the window's) makes a target invalid; a window edge cutting a
                # blob only means the blob reaches outside this window
                bounds = (-x0, -y0, w - 1 - x0, h - 1 - y0)
                origin = np.array([x0, y0], float)
                if any(on_border):
                    at_image = (x0 == 0, y0 == 0, x1 == w, y1 == h)
                    if any(side and edge for side, edge in zip(on_border, at_image)):
                        cands.append((c, _shifted(_invalid(e, pts, subpixel, "touches_border"), origin)))
                    continue
                # one adjustment round from the direct fit; two for small discs, whose start is relatively
                # worse (an 18 m replay of 5.6 px discs: frame averages 0.002" -> 0.004" with one)
                rounds = 1 if 2.0 * min(e.semi_axes_px) >= _ONE_ROUND_DIAMETER_PX else 2
                det = fit_circle_target(crop, pts, e, subpixel=subpixel, max_center_sigma_px=self.max_center_sigma_px,
                                        bounds=bounds, rounds=rounds)
                det = _shifted(det, origin)
                cands.append((det.center_xy_px.copy(), det))
        n_t, n_c = len(targets), len(cands)
        assigned: dict[int, int] = {}
        ambiguous: set[int] = set()
        if n_c:
            big = 1e9
            cost = np.full((n_t, n_c), big)
            for i, (tg, (p, rad)) in enumerate(zip(targets, search)):
                a = float(tg.axes[0])
                for j, (c, det) in enumerate(cands):
                    dist = float(np.hypot(*(c - p)))
                    size_ok = abs(float(det.semi_axes_px[0]) - a) <= 0.25 * a + 1.0
                    if dist <= rad and size_ok:
                        cost[i, j] = dist
            rows, cols = linear_sum_assignment(cost)
            for i, j in zip(rows, cols):
                if cost[i, j] < big:
                    assigned[int(i)] = int(j)
            taken = set(assigned.values())
            for i in range(n_t):
                # another candidate, claimed by no other target, inside this target's radius: the
                # assignment could be a swap, so the sample is not trusted
                free = [j for j in np.flatnonzero(cost[i] < big) if j not in taken or assigned.get(i) == j]
                if len(free) > 1:
                    ambiguous.add(i)
        for i, tg in enumerate(targets):
            if i in ambiguous:
                tg.rows.append((*_NAN_ROW, Reason.AMBIGUOUS))
                tg.lost += 1
                continue
            if i not in assigned:
                tg.rows.append((*_NAN_ROW, Reason.NOT_ACQUIRED))
                tg.lost += 1
                continue
            c, det = cands[assigned[i]]
            reason = _REASONS.get(det.reason, Reason.NOT_CONVERGED)
            row = _det_row(det, reason)
            if reason in (Reason.OUT_OF_FRAME, Reason.NOT_CONVERGED):
                row = (*_NAN_ROW, reason)
            tg.rows.append(row)
            if np.all(np.isfinite(det.center_xy_px)) and reason != Reason.OUT_OF_FRAME:
                if tg.lost:
                    log.info("%s: target %s re-acquired at frame %d", self.source_name, tg.name, fr.index)
                tg.prev, tg.last = (tg.last if tg.lost == 0 else None), det.center_xy_px.copy()
                tg.lost = 0
            else:
                tg.lost += 1
        self.frames.append(int(fr.index))
        self.times.append(float(fr.t_s))

    def _forget_recorded(self) -> None:
        self.frames, self.times = [], []
        for tg in self.targets:
            tg.rows = []

    def finish(self, truncated: bool = False, message: str = "") -> list[Tracks]:
        msg = message
        frames, times = self.frames, self.times
        elapsed = time.perf_counter() - self.t_start
        threshold, rois = self.threshold, self.rois
        settings = dict(method="circle", threshold=threshold if isinstance(threshold, str) else float(threshold),
                        polarity="dark" if self.dark else "bright", min_diameter_px=self.min_diameter_px,
                        max_diameter_px=self.max_diameter_px, min_axis_ratio=self.min_axis_ratio,
                        subpixel_edges=self.subpixel, max_center_sigma_px=self.max_center_sigma_px,
                        search_px=self.search_px, rois=None if not rois else [list(r) for r in rois],
                        reference_frame=self.reference_frame, adjustment="Gauss-Helmert ellipse (x0, y0, a, b, phi)",
                        elapsed_s=elapsed)
        out = []
        for tg in self.targets:
            xy = np.array([r[0] for r in tg.rows])
            cov = np.array([r[1] for r in tg.rows])
            ell = np.array([r[2] for r in tg.rows])
            sig = np.array([r[3] for r in tg.rows])
            reason = np.array([int(r[4]) for r in tg.rows], dtype=np.int8)
            valid = reason == Reason.OK
            dxy = np.where(valid[:, None], xy - tg.ref, np.nan)
            cov = np.where(valid[:, None, None], cov, np.nan)
            psig = np.sqrt(np.trace(cov, axis1=1, axis2=2) / 2.0)
            out.append(Tracks(
                target=tg.name, frame=np.array(frames, dtype=np.int64), t_s=np.array(times, dtype=np.float64),
                point_ref_xy_px=tg.ref[None].copy(), point_dxy_px=dxy[:, None, :], point_sigma_px=psig[:, None],
                point_valid=valid[:, None], point_reason=reason[:, None], target_ref_xy_px=tg.ref.copy(),
                target_dxy_px=dxy, target_cov_px2=cov, target_valid=valid, target_reason=reason,
                truncated=truncated, truncation_message=msg, settings=dict(settings, target=tg.name),
                kind="circle", ellipse_px=np.where(valid[:, None], ell, np.nan),
                ellipse_sigma=np.where(valid[:, None], sig, np.nan)))
        return out


def track_circles(video: Iterable, *, rois: Sequence | None = None, names: Sequence[str] | None = None,
                  n_targets: int | None = None, threshold="otsu", dark: bool = True,
                  min_diameter_px: float = 6.0, max_diameter_px: float | None = None,
                  min_axis_ratio: float = 0.2, subpixel: bool = True, max_center_sigma_px: float = 0.1,
                  search_px: float | None = None, source_name: str = "video",
                  progress: Callable[[int, int | None], None] | None = None) -> list[Tracks]:
    """Track one or more circular targets; one :class:`Tracks` per target (one point: the centre).

    In the first frame the targets are found by :func:`optivib.detect.find_circles`
    (one per ROI if ``rois`` are given, else every valid one; ``n_targets``
    checks how many).  In every later frame each target is searched for in a
    window around its predicted position (constant velocity from its last two
    positions), every candidate there is adjusted (Gauss-Helmert, sub-pixel
    edges), and candidates are assigned to targets one to one by distance
    (Hungarian assignment), within the search radius and with a similar size.
    A target with no candidate is invalid (``not_acquired``) and is searched
    for in a window that doubles every frame; one with two candidates inside
    its radius is invalid (``ambiguous``) rather than risk a swap.  (The
    window stops growing at 32 times the search radius.)  Its
    displacement is relative to its centre in the first frame.

    Parameters
    ----------
    video : iterable of Frame
    rois : list of (x, y, w, h), optional
        One search region per target in the first frame, px.
    names : list of str, optional
        Target names (default ``c1, c2, ...`` in ROI order or by position, rows first).
    n_targets : int, optional
        Number of targets expected in the first frame (without ``rois``).
    threshold, dark, min_diameter_px, max_diameter_px, min_axis_ratio, subpixel, max_center_sigma_px
        See :func:`optivib.detect.find_circles`.
    search_px : float, optional
        Search radius around the prediction, px (default: half the target
        radius plus 4 px; it doubles while a target is lost).
    """
    tracker = CircleTracker(rois=rois, names=names, n_targets=n_targets, threshold=threshold, dark=dark,
                            min_diameter_px=min_diameter_px, max_diameter_px=max_diameter_px,
                            min_axis_ratio=min_axis_ratio, subpixel=subpixel, max_center_sigma_px=max_center_sigma_px,
                            search_px=search_px, source_name=source_name)
    return run_trackers(video, [tracker], source_name=source_name, progress=progress)[0]
