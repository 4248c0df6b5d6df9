"""Accuracy of the trackers across camera image models (:mod:`optivib.synth._optics`): RMS / CRLB and sigma honesty.

One case = one tracker x one image model x one motion x one noise level.  The scene is rendered by
the model family's own renderer, tracked from memory, and compared with the exact motion:

* ``rms_px``: per axis, the RMS of the error about its mean (the mean is the datum: the tracker's
  reference is frame 0's estimate, itself an estimate);
* ``crlb_px``: the Cramer-Rao bound of *that* image model (noise-free frames' exact derivative, gain and
  offset as nuisance parameters, 8-bit rounding as variance 1/12), RMS over 8 frames spread over the
  record, on the pixels the tracker uses (checkerboard: its target window; circle: the frame; points:
  each point's window);
* ``honesty``: per axis, std((error - mean error) / reported sigma).

For points, every point is its own target (3 x 3 points, windows apart) and the ratios are pooled
over the points (RMS of the per-point ratios; honesty over all samples).
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..io import Frame
from ..synth._optics import (BoardScene, DiscScene, ImageModel, clean_frames, large_motion, model_jacobian,
                             render_model, small_motion)
from ._crlb import crlb_from_jacobian

__all__ = ["PsfCase", "psf_case", "crlb_px", "target_errors", "TRACKERS", "MOTIONS"]

TRACKERS = ("checkerboard", "circle", "points")
MOTIONS = {"large": large_motion, "small": small_motion}
FPS_HZ = 60.0
_WINDOW_PX = 21
_POINTS_XY = [(x, y) for y in (24.0, 48.0, 72.0) for x in (24.0, 48.0, 72.0)]


@dataclass(frozen=True)
class PsfCase:
    """Result of one case (per axis x/y where two values)."""

    tracker: str
    model: str
    motion: str
    noise_sigma: float
    rms_px: np.ndarray
    crlb_px: np.ndarray
    ratio: np.ndarray
    honesty: np.ndarray
    valid_fraction: float
    systematic_px: np.ndarray  # the tracker's own estimate of its remaining systematic error (run.json), per axis
    # the slope of the error against the true displacement (a scale error; least squares with an offset), and
    # the tracker's two registrations' disagreement per px of motion where it measured one (run.json), per axis
    scale_error: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    disagreement_per_px: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    # each target's ``Tracks.settings`` (the tracker's choices and the record's locking report; not in as_dict)
    settings: tuple = ()

    def as_dict(self) -> dict:
        return {"tracker": self.tracker, "model": self.model, "motion": self.motion,
                "noise_sigma": self.noise_sigma, "rms_px": self.rms_px.tolist(), "crlb_px": self.crlb_px.tolist(),
                "ratio": self.ratio.tolist(), "honesty": self.honesty.tolist(),
                "valid_fraction": self.valid_fraction, "systematic_px": self.systematic_px.tolist(),
                "scale_error": self.scale_error.tolist(), "disagreement_per_px": self.disagreement_per_px.tolist()}


def crlb_px(I0: np.ndarray, gx: np.ndarray, gy: np.ndarray, noise_sigma: float, mask=None) -> np.ndarray:
    """The bound of an 8-bit frame (:func:`model_jacobian`'s ``I0, gx, gy``): white noise of ``noise_sigma``
    plus the rounding's variance 1/12, over the pixels of ``mask`` (default all), px."""
    return crlb_from_jacobian(I0, gx, gy, noise_sigma ** 2 + 1.0 / 12.0, mask)


#: the checkerboard's centre in the benchmark, px (its edges at sub-pixel phase 0.37 / 0.71)
BOARD_CENTER_XY_PX = (64.37, 63.71)


def _scene(tracker: str, seed: int, board_pitch_px: float = 20.0, board_center_xy_px=BOARD_CENTER_XY_PX):
    if tracker == "checkerboard":
        return BoardScene(tuple(board_center_xy_px), square_px=board_pitch_px), (128, 128)
    if tracker == "circle":
        return DiscScene(((40.37, 39.71, 10.0, -150.0),), background=200.0), (80, 80)
    if tracker == "points":
        return DiscScene.speckle((96, 96), 200, seed + 101), (96, 96)  # texture SNR >= 25 in every window
    raise ValueError(f"tracker {tracker!r}: expected one of {', '.join(TRACKERS)}")


@functools.lru_cache(maxsize=8)  # the same scene and motion at other noise levels, seeds and tracker settings
def _jacobians(scene, model: ImageModel, shape: tuple[int, int], offsets_xy_px: tuple[tuple[float, float], ...]):
    """:func:`model_jacobian` at each of the offsets (read-only arrays)."""
    out = []
    for d in offsets_xy_px:
        arrays = model_jacobian(scene, model, shape, np.array(d))
        for a in arrays:
            a.flags.writeable = False
        out.append(arrays)
    return tuple(out)


def _track(tracker: str, frames: np.ndarray, correct_locking: bool = True, **tracker_kw):
    from ..track import CheckerboardTracker, CircleTracker, FeatureTracker, run_trackers

    video = [Frame(index=k, t_s=k / FPS_HZ, image=np.ascontiguousarray(f)) for k, f in enumerate(frames)]
    if tracker == "checkerboard":
        tr = CheckerboardTracker((3, 3), **tracker_kw)
    elif tracker == "circle":
        tr = CircleTracker(n_targets=1, **tracker_kw)
    else:
        tr = FeatureTracker(points_xy=_POINTS_XY, window_px=_WINDOW_PX, group=False, **tracker_kw)
    return run_trackers(video, [tr], correct_locking=correct_locking)[0]


def _masks(tracker: str, tracks, shape):
    if tracker == "checkerboard":
        x, y, w, h = (int(v) for v in tracks[0].settings["target_window_xywh_px"])
        m = np.zeros(shape, bool)
        m[y:y + h, x:x + w] = True
        return [m]
    if tracker == "circle":
        return [np.ones(shape, bool)]
    r = _WINDOW_PX // 2
    out = []
    for x, y in _POINTS_XY:
        m = np.zeros(shape, bool)
        m[int(y) - r:int(y) + r + 1, int(x) - r:int(x) + r + 1] = True
        out.append(m)
    return out


def target_errors(tracks, truth_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The error of a target's valid samples about its mean (the datum: the reference is frame 0's own
    estimate) and that error over the reported sigma, ``(n_valid, 2)`` each, against ``truth_px`` (relative
    to frame 0, one row per frame)."""
    v = tracks.target_valid
    e = tracks.target_dxy_px[v] - truth_px[v]
    e = e - e.mean(axis=0)
    sig = np.sqrt(np.stack([tracks.target_cov_px2[v, 0, 0], tracks.target_cov_px2[v, 1, 1]], axis=1))
    return e, e / sig


def psf_case(tracker: str, model: ImageModel, motion: str, noise_sigma: float, *, n_frames: int = 240,
             seed: int = 0, clean: np.ndarray | None = None, correct_locking: bool = True,
             board_pitch_px: float = 20.0, tracker_kw: dict | None = None,
             board_center_xy_px=BOARD_CENTER_XY_PX) -> PsfCase:
    """Render, track and score one case (``clean``: the noise-free frames, when already rendered;
    ``correct_locking``: remove the record's pixel-locking bias, as the trackers do by default;
    ``board_pitch_px``: the checkerboard's square, px - a whole number puts every edge at one sub-pixel
    phase, the worst case; 20.4 spreads them over the pixel, as a real board's pitch does;
    ``tracker_kw``: passed to the tracker, e.g. ``prefilter_sigma_px``; ``board_center_xy_px``: where the
    checkerboard is, px, which sets its edges' sub-pixel phases)."""
    scene, shape = _scene(tracker, seed, board_pitch_px, board_center_xy_px)
    offsets = MOTIONS[motion](n_frames, FPS_HZ)
    if clean is None:
        clean = clean_frames(scene, model, shape, offsets)
    frames = render_model(scene, model, shape, offsets, noise_sigma=noise_sigma, seed=seed, clean=clean,
                          fps_hz=FPS_HZ)
    tracks = _track(tracker, frames, correct_locking, **(tracker_kw or {}))
    truth = offsets - offsets[0]
    ks = np.unique(np.linspace(0, n_frames - 1, 8).round().astype(int))
    jac = _jacobians(scene, model, tuple(shape), tuple(tuple(float(v) for v in offsets[k]) for k in ks))
    ratios, errs_sig, rms_all, crlb_all, valid, sysm, scale, dis = [], [], [], [], [], [], [], []
    for tr, mask in zip(tracks, _masks(tracker, tracks, shape)):
        crlb = np.sqrt(np.mean([crlb_px(*j, noise_sigma, mask) ** 2 for j in jac], axis=0))
        e, z = target_errors(tr, truth)
        rms = np.sqrt((e ** 2).mean(axis=0))
        ratios.append(rms / crlb)
        errs_sig.append(z)
        rms_all.append(rms)
        crlb_all.append(crlb)
        valid.append(tr.target_valid.mean())
        sysm.append(np.asarray(tr.settings.get("systematic_px", [np.nan, np.nan]), float))
        scale.append([np.polyfit(truth[tr.target_valid, ax], e[:, ax], 1)[0] for ax in range(2)])
        axes = tr.settings.get("pixel_locking", {}).get("axes", [{}, {}])
        dis.append([float(a.get("disagreement_per_px", np.nan)) for a in axes])
    ratio = np.sqrt(np.mean(np.square(ratios), axis=0))
    honesty = np.concatenate(errs_sig).std(axis=0)
    with warnings.catch_warnings():  # no disagreement measured (circles, points, large motions): NaN, as intended
        warnings.simplefilter("ignore", RuntimeWarning)
        dis_mean = np.nanmean(np.array(dis, float), axis=0)
    return PsfCase(tracker, model.name, motion, float(noise_sigma), np.sqrt(np.mean(np.square(rms_all), axis=0)),
                   np.sqrt(np.mean(np.square(crlb_all), axis=0)), ratio, honesty, float(np.mean(valid)),
                   np.nanmax(np.array(sysm), axis=0) if np.isfinite(sysm).any() else np.full(2, np.nan),
                   np.mean(scale, axis=0), dis_mean, tuple(tr.settings for tr in tracks))
