"""The record chooses: the registration with the anti-aliasing pre-filter, or the one without.

Why: a Gaussian low-pass of template and frames before the registration (the checkerboard tracker's
pre-filter, sized from a fit of the edges' blur) suppresses what aliases, and so the pixel locking,
at a cost in noise.  Whether that trade pays depends on how the camera formed the image, which one
frame cannot show (:mod:`optivib.track._locking`): on the image-model family
(:mod:`optivib.synth._optics`) the filtered estimate is 1.2-1.3 x the bound where the image is
band-limited or sharpened, the unfiltered one 1.0-1.2 x after the record's locking correction; on a
discrete kernel after sampling, a small fill factor or a colour lattice the unfiltered one locks so
much that even corrected it is worse (1.44-1.51 against 1.12-1.35 x).

So the tracker registers every frame both ways (the unfiltered one from the filtered estimate, one or
two Gauss-Newton steps), and the record reports the unfiltered one only where it can see that it is the
better: where the record measured the locking on both axes of both (every sub-pixel phase visited and
followed; :func:`~optivib.track._locking.correct_pixel_locking` removed it or found none significant),
the one whose *corrected* record scatters less about a smooth fit of the motion (the noise plus what
the correction left, summed over the axes).  On the family it picks the better one on 23 of 24 axes
(the exception within 4 %).

A small motion cannot show it: there the locking is a scale error that no smooth fit shows, and a
record's scatter says nothing of it.  The difference of the two estimates of the same frames (the
motion cancels) does show the difference of their scale errors
(:func:`~optivib.track._locking.registration_disagreement`).  Where the motion is small on both axes
(under 1.5 px) and the two agree in scale to 0.5 % of the motion, their standard error thrice included
(what the unfiltered one's own scale error reaches on band-limited optics), neither locks much more
than the other, and the unfiltered one is reported where its scatter about a smooth fit of the motion
plus its possible extra scale error (the disagreement and two standard errors, times the motion) is a
fifth below the filtered one's scatter: on the family's sharpened optics at 0.15 px and noise 2 (1.22 ->
1.12 x the bound; at noise 1 the two were within 11 % and a plain comparison took the unfiltered one,
1.17 -> 1.26 x, and defocus 1.29 -> 1.35 x).  Where they disagree the filter is kept, and the
disagreement goes into sigma where the camera aliases.  An earlier rule weighed the unfiltered one's
extra locking against the noise the filter adds on every motion the record could not measure; on the
demo (a board filmed through H.264, moving 53 px too fast for the time spline) it chose the unfiltered
one, whose error was the larger (3.55 against 3.08 um RMS).  Over many pixels the locking is periodic,
not a scale error, so a motion that is not small keeps the filter.

The unfiltered registration must also hold on (nearly) every frame the filtered one holds on.  The
choice and its numbers are in ``settings["prefilter_choice"]``; the locking messages of the record not
chosen are dropped.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from ._locking import _DISAGREE_SE, _MIN_DISAGREEMENT, _MIN_PERIODS, _NOT_SIGNIFICANT, _best_knots
from ._result import Tracks

__all__ = ["choose_registration"]

log = logging.getLogger(__name__)

_MIN_SAMPLES = 30
_MIN_VALID_RATIO = 0.99  # the unfiltered registration holds on at least this share of the filtered one's frames
# on a small motion the unfiltered registration is reported only where it cuts the estimated error variance
# (its scatter plus its possible extra scale error) by a fifth: each scatter over 240 frames is uncertain by
# ~9 % (sqrt(2/240)), and the disagreement is only a lower bound of how much more it locks
_CLEAR_WIN = 0.8


def _resolved(t: Tracks) -> bool:
    """The record measured the locking on both axes (removed it, or found none significant)."""
    axes = t.settings.get("pixel_locking", {}).get("axes", [])
    return len(axes) == 2 and all(a.get("applied") or a.get("not_applied") == _NOT_SIGNIFICANT for a in axes)


def _scatter_px2(t: Tracks) -> np.ndarray | None:
    """Per axis, the mean-square residual of the record about a smooth fit of the motion (the time spline
    of the lowest AICc), px^2."""
    v = np.asarray(t.target_valid, bool) & np.all(np.isfinite(t.target_dxy_px), axis=1)
    if v.sum() < _MIN_SAMPLES:
        return None
    k = np.asarray(t.frame, float)[v]
    out = []
    for ax in range(2):
        x = np.asarray(t.target_dxy_px, float)[v, ax]
        best = _best_knots(k, x, np.ones_like(x), np.zeros((x.size, 0)))
        if best is None:
            return None
        _, _, r, m, _ = best
        out.append(float(r @ r) / max(x.size - m, 1))
    return np.array(out)


def _agree_on_small_motion(f: Tracks, disagreement) -> bool:
    """The motion is under 1.5 px on both axes and the two registrations agree in scale to
    ``_MIN_DISAGREEMENT``, three standard errors included (``disagreement``: ``[[slope, se], ...]``)."""
    if disagreement is None:
        return False
    g, se = np.asarray(disagreement, float).T
    axes = f.settings.get("pixel_locking", {}).get("axes", [])
    small = len(axes) == 2 and all(a.get("span_px", np.inf) < _MIN_PERIODS for a in axes)
    return bool(small and np.all(np.isfinite(g)) and np.all(np.abs(g) + _DISAGREE_SE * se < _MIN_DISAGREEMENT))


def choose_registration(f_raw: Tracks, u_raw: Tracks, f: Tracks, u: Tracks,
                        disagreement=None) -> tuple[Tracks, bool]:
    """The record to report of one target: ``f`` (filtered) or ``u`` (unfiltered), both after the locking
    correction (``f_raw``, ``u_raw`` before it), with ``settings["prefilter_choice"]``; and whether ``u``
    was chosen.  ``disagreement``: per axis, the slope of ``u_raw - f_raw`` against the motion and its
    standard error (:func:`~optivib.track._locking.registration_disagreement`), for a small motion.
    See the module docstring."""
    nf = int(np.sum(f_raw.target_valid))
    nu = int(np.sum(np.asarray(u_raw.target_valid) & np.asarray(f_raw.target_valid)))
    info = {"prefilter_sigma_px": f.settings.get("prefilter_sigma_px"), "chosen": "prefiltered"}
    use_u = False
    if nf == 0 or nu < _MIN_VALID_RATIO * nf:
        info["reason"] = f"the unfiltered registration held on {nu} of the {nf} frames the filtered one held on"
    elif _resolved(f) and _resolved(u) and (sf := _scatter_px2(f)) is not None and (su := _scatter_px2(u)) is not None:
        use_u = float(su.sum()) < float(sf.sum())
        info.update(method="scatter about a smooth fit of the motion after the locking correction",
                    prefiltered_rms_px=np.sqrt(sf).tolist(), unfiltered_rms_px=np.sqrt(su).tolist())
    elif (_agree_on_small_motion(f, disagreement) and (sf := _scatter_px2(f)) is not None
          and (su := _scatter_px2(u)) is not None):
        # the unfiltered one may lock more by what the two disagree by (two standard errors more): a scale
        # error of the motion, which its scatter does not show, weighed against the noise the filter adds
        g, se = np.asarray(disagreement, float).T
        v = np.asarray(f.target_valid, bool) & np.all(np.isfinite(f.target_dxy_px), axis=1)
        bias2 = (np.abs(g) + 2.0 * se) ** 2 * np.var(np.asarray(f.target_dxy_px, float)[v], axis=0)
        use_u = float((su + bias2).sum()) < _CLEAR_WIN * float(sf.sum())
        info.update(method="scatter about a smooth fit of the motion, and the unfiltered one's possible extra "
                           "scale error: a small motion, on which the two agree in scale",
                    prefiltered_rms_px=np.sqrt(sf).tolist(), unfiltered_rms_px=np.sqrt(su).tolist(),
                    unfiltered_bias_px=np.sqrt(bias2).tolist(), disagreement_per_px=g.tolist())
    else:
        info["reason"] = ("the record did not measure the locking of both (a motion that does not visit every "
                          "sub-pixel phase, or one the time spline cannot follow), nor do the two agree in scale on "
                          "a small motion: the filter is kept")
    if use_u:
        info["chosen"] = "unfiltered"
        log.info("%s: the registration without the anti-aliasing filter is reported: after the pixel-locking "
                 "correction it scatters %.2g px RMS about a smooth motion, the filtered one %.2g px",
                 f.target, float(np.sqrt(su.sum())), float(np.sqrt(sf.sum())))
    chosen = u if use_u else f
    return dataclasses.replace(chosen, settings={**chosen.settings, "prefilter_choice": info}), use_u


class CapturedLog(logging.Handler):
    """Collects the records of a logger while installed (:meth:`replay` passes them on), so that only the
    chosen record's locking messages are emitted."""

    def __init__(self, logger: logging.Logger):
        super().__init__(logging.DEBUG)
        self.logger, self.records = logger, []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def __enter__(self):
        self._propagate = self.logger.propagate
        self.logger.addHandler(self)
        self.logger.propagate = False
        return self

    def __exit__(self, *exc) -> None:
        self.logger.removeHandler(self)
        self.logger.propagate = self._propagate

    def replay(self) -> None:
        for record in self.records:
            self.logger.handle(record)
