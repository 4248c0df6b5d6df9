"""Accuracy planner for circular targets seen through a telescope camera (Ehrhart & Lienhart, Fig. 7).

Given the distance, the target diameter and the camera's angular
resolution, the target's image is rendered exactly (:class:`optivib.synth.CircleTarget`)
and the Cramér-Rao bound of its centre is computed from the noise model
(:func:`optivib.evaluate.crlb_translation`): no unbiased estimator can
locate the centre better from one frame.  Optionally the real detector is
run on rendered noisy frames (Monte Carlo) to give the precision optivib
actually reaches.  Angles become lengths by ``b = d tan(beta)``; an average
of N frames divides the random part by ``sqrt(N)``.  Air turbulence, the
dominant error over long sight lines outdoors, is not in the image model:
``turbulence_arcsec`` adds it as a random per-frame image motion (it
averages down like noise, which is optimistic for slow turbulence).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .._errors import OptivibError, positive_float

__all__ = ["Plan", "plan_precision", "recommend_diameter", "diameter_px", "MIN_DIAMETER_PX"]

ARCSEC = math.pi / (180.0 * 3600.0)

#: smallest target diameter the detector is meant for, px (the paper: ~7 px "is not sufficient")
MIN_DIAMETER_PX = 8.0


def diameter_px(distance_m: float, target_diameter_mm: float, arcsec_per_px: float) -> float:
    """Image diameter of a fronto-parallel target, px: ``atan(D / d) / alpha``."""
    return math.atan(target_diameter_mm / 1000.0 / distance_m) / (arcsec_per_px * ARCSEC)


@dataclass(frozen=True)
class Plan:
    """Predicted precision (one standard deviation per image axis) of a circular target's centre.

    Attributes
    ----------
    distance_m, target_diameter_mm, arcsec_per_px, n_frames : the inputs
    diameter_px : float
        The target's image diameter, px.
    crlb_px : float
        Cramér-Rao bound of one frame, px (per axis, the larger of x and y).
    single_arcsec, single_mm : float
        One frame: ``sqrt(crlb^2 * alpha^2 + turbulence^2)`` (or the Monte-Carlo value), in arcsec and mm.
    averaged_arcsec, averaged_mm : float
        The mean of ``n_frames`` frames.
    monte_carlo_px : float or None
        Standard deviation of the detector's centre over rendered noisy frames, px (if run).
    detectable : bool
        The image diameter reaches :data:`MIN_DIAMETER_PX`.
    settings : dict
        Noise model.
    """

    distance_m: float
    target_diameter_mm: float
    arcsec_per_px: float
    n_frames: int
    diameter_px: float
    crlb_px: float
    single_arcsec: float
    single_mm: float
    averaged_arcsec: float
    averaged_mm: float
    monte_carlo_px: float | None
    detectable: bool
    settings: dict = field(default_factory=dict)


def _scene(d_px: float, contrast: float, background: float, noise_sigma: float, blur_sigma_px: float,
           n_frames: int = 1, seed: int = 0, bit_depth: int = 0):
    from ..synth import CircleTarget, Scene

    plate = 2.0 * d_px + 8.0
    size = int(math.ceil(plate + 8))
    c = size / 2.0 + 0.31  # a generic sub-pixel position
    tg = CircleTarget(center_xy_px=(c, c - 0.17), diameter_px=d_px, dark=background - contrast / 2.0,
                      light=background + contrast / 2.0, plate_px=plate)
    return Scene((size, size), (tg,), n_frames=n_frames, background=background + contrast / 2.0,
                 blur_sigma_px=blur_sigma_px, noise_sigma=noise_sigma, bit_depth=bit_depth, seed=seed)


def _crlb_px(d_px: float, contrast: float, noise_sigma: float, blur_sigma_px: float) -> float:
    from ._crlb import crlb_translation

    sc = _scene(d_px, contrast, 128.0, noise_sigma, blur_sigma_px)
    return float(np.max(crlb_translation(sc, noise_sigma=noise_sigma)))


def _monte_carlo_px(d_px: float, contrast: float, noise_sigma: float, blur_sigma_px: float, n: int,
                    subpixel: bool = True) -> float:
    from ..detect import find_circles

    sc = _scene(d_px, contrast, 128.0, noise_sigma, blur_sigma_px, n_frames=n, seed=12345, bit_depth=8)
    truth = sc.target_xy_px()[0]
    err = []
    for k in range(n):
        dets = [d for d in find_circles(sc.render(k), subpixel=subpixel, max_center_sigma_px=np.inf,
                                        min_diameter_px=min(6.0, 0.8 * d_px)) if d.valid]
        if len(dets) == 1:
            err.append(dets[0].center_xy_px - truth)
    if len(err) < max(5, n // 2):
        return float("nan")
    e = np.asarray(err)
    return float(np.sqrt(np.mean(np.var(e, axis=0))))


def plan_precision(distance_m: float, target_diameter_mm: float, arcsec_per_px: float, *, noise_sigma: float = 2.0,
                   contrast: float = 150.0, blur_sigma_px: float = 0.8, n_frames: int = 100,
                   turbulence_arcsec: float = 0.0, monte_carlo: int = 0) -> Plan:
    """Predict single-frame and averaged precision of a circular target's centre.

    Parameters
    ----------
    distance_m : float
        Slope distance to the target, m.
    target_diameter_mm : float
        Diameter of the printed disc, mm.
    arcsec_per_px : float
        Angular resolution of the camera, arcsec/px.
    noise_sigma : float, default 2.0
        Image noise, grey levels (standard deviation per pixel).
    contrast : float, default 150
        Grey-level difference between the plate and the disc.
    blur_sigma_px : float, default 0.8
        Optics blur (Gaussian sigma), px.
    n_frames : int, default 100
        Frames averaged (the paper: 10 s at 10 fps).
    turbulence_arcsec : float, default 0
        Random per-frame image motion from the air, arcsec (not in the image model).
    monte_carlo : int, default 0
        If > 0, also render this many noisy 8-bit frames and measure the detector's scatter;
        the prediction then uses the larger of that and the bound.
    """
    d = positive_float(distance_m, "--distance", "a distance in m")
    dia = positive_float(target_diameter_mm, "--target-diameter", "a diameter in mm")
    a = positive_float(arcsec_per_px, "--angular-resolution", "arcsec per pixel")
    positive_float(noise_sigma, "--noise", "a noise standard deviation in grey levels")
    positive_float(contrast, "--contrast", "a grey-level difference")
    if blur_sigma_px < 0 or not math.isfinite(blur_sigma_px):
        raise OptivibError(f"--blur {blur_sigma_px:g}: expected a sigma >= 0 in px")
    if n_frames < 1:
        raise OptivibError(f"--frames {n_frames}: expected at least 1")
    if turbulence_arcsec < 0 or not math.isfinite(turbulence_arcsec):
        raise OptivibError(f"--turbulence {turbulence_arcsec:g}: expected an angle >= 0 in arcsec")
    dpx = diameter_px(d, dia, a)
    if dpx > 4000:
        raise OptivibError(f"the target is {dpx:.0f} px across at {d:g} m: larger than any image")
    crlb = _crlb_px(dpx, contrast, noise_sigma, blur_sigma_px) if dpx >= 2.0 else float("inf")
    mc = _monte_carlo_px(dpx, contrast, noise_sigma, blur_sigma_px, monte_carlo) if monte_carlo > 0 else None
    image_px = crlb if mc is None or not math.isfinite(mc) else max(crlb, mc)
    single = math.hypot(image_px * a, turbulence_arcsec)
    averaged = single / math.sqrt(n_frames)
    to_mm = lambda arcsec: d * math.tan(arcsec * ARCSEC) * 1000.0  # noqa: E731
    return Plan(distance_m=d, target_diameter_mm=dia, arcsec_per_px=a, n_frames=int(n_frames), diameter_px=dpx,
                crlb_px=crlb, single_arcsec=single, single_mm=to_mm(single), averaged_arcsec=averaged,
                averaged_mm=to_mm(averaged), monte_carlo_px=mc, detectable=dpx >= MIN_DIAMETER_PX,
                settings=dict(noise_sigma=noise_sigma, contrast=contrast, blur_sigma_px=blur_sigma_px,
                              turbulence_arcsec=turbulence_arcsec, monte_carlo_frames=monte_carlo,
                              min_diameter_px=MIN_DIAMETER_PX))


def recommend_diameter(required_mm: float, distance_m: float, arcsec_per_px: float, *, averaged: bool = False,
                       max_diameter_mm: float = 1000.0, **model) -> Plan | None:
    """The smallest target diameter (mm) whose predicted precision reaches ``required_mm``.

    The single-frame precision (or the ``n_frames`` average with ``averaged``)
    falls monotonically with the diameter, so the diameter is found by
    bisection (to 1 %), starting at the smallest detectable size.  Returns
    the plan for that diameter, or None when even ``max_diameter_mm`` does
    not reach it (turbulence, for instance, sets a floor no target size
    removes).
    """
    req = positive_float(required_mm, "--required", "a precision in mm")
    key = (lambda p: p.averaged_mm) if averaged else (lambda p: p.single_mm)
    # the smallest detectable diameter, mm
    lo_mm = math.tan(MIN_DIAMETER_PX * arcsec_per_px * ARCSEC) * distance_m * 1000.0
    p_lo = plan_precision(distance_m, lo_mm, arcsec_per_px, **model)
    if key(p_lo) <= req:
        return p_lo
    hi_mm = min(max_diameter_mm, lo_mm * 2.0)
    while True:
        p_hi = plan_precision(distance_m, hi_mm, arcsec_per_px, **model)
        if key(p_hi) <= req:
            break
        if hi_mm >= max_diameter_mm:
            return None
        lo_mm, hi_mm = hi_mm, min(max_diameter_mm, hi_mm * 2.0)
    while hi_mm / lo_mm > 1.01:
        mid = math.sqrt(lo_mm * hi_mm)
        p = plan_precision(distance_m, mid, arcsec_per_px, **model)
        if key(p) <= req:
            hi_mm, p_hi = mid, p
        else:
            lo_mm = mid
    return p_hi
