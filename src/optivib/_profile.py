"""The image of an edge: a blurred, pixel-integrated interval - the model the renderer draws with and the
checkerboard tracker fits its edges with (a neutral module: the measuring path does not import the simulator)."""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr

__all__ = ["pixel_profile"]

_SQRT_2PI = np.sqrt(2.0 * np.pi)


def _G(v: np.ndarray, s: float) -> np.ndarray:
    if s <= 0:
        return np.maximum(v, 0.0)
    z = v / s
    return v * ndtr(z) + s * np.exp(-0.5 * z * z) / _SQRT_2PI


def pixel_profile(coords: np.ndarray, a: float, b: float, blur_sigma_px: float = 0.0) -> np.ndarray:
    """Blurred, pixel-integrated indicator of the interval ``[a, b]`` at integer pixel centres.

    Parameters
    ----------
    coords : (n,) ndarray
        Pixel centre coordinates (integers), px.
    a, b : float or ndarray
        Interval ends, px, ``a <= b``; arrays broadcast against ``coords`` (e.g. ``(m, 1)`` ends and
        ``(m, n)`` coordinates: ``m`` intervals at once).
    blur_sigma_px : float
        Standard deviation of the Gaussian blur, px (0: none).

    Returns
    -------
    ndarray
        Fraction of each pixel covered (after blur), in ``[0, 1]``, of the broadcast shape.

    Examples
    --------
    >>> pixel_profile(np.arange(4), 0.25, 2.0).round(3).tolist()
    [0.25, 1.0, 0.5, 0.0]
    """
    c = np.asarray(coords, dtype=float)
    s = float(blur_sigma_px)
    return (_G(c + 0.5 - a, s) - _G(c - 0.5 - a, s)) - (_G(c + 0.5 - b, s) - _G(c - 0.5 - b, s))
