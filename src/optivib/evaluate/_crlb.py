"""Cramér-Rao lower bound of a target's image translation in a synthetic scene.

The bound says how well *any* unbiased estimator can locate the target from
one frame, given the image and its noise; comparing a tracker's scatter with
it gives the tracker's statistical efficiency.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._errors import OptivibError

__all__ = ["crlb_translation"]


def _shifted(scene, target: int, dxy_px):
    """The scene with target ``target`` moved by an extra ``dxy_px`` in every frame."""
    tg = scene.targets[target]
    base = tg.trajectory
    d = np.asarray(dxy_px, dtype=float)

    def traj(t_s):
        return np.asarray(base(t_s), dtype=float) + d

    targets = list(scene.targets)
    targets[target] = dataclasses.replace(tg, trajectory=traj)
    return dataclasses.replace(scene, targets=tuple(targets), _cache={})


def crlb_translation(scene, target: int = 0, frame: int = 0, noise_sigma: float | None = None, *,
                     step_px: float = 1e-3, roi=None) -> np.ndarray:
    """Cramér-Rao lower bound of the translation ``(x, y)`` of a target, from one noise-free frame, px.

    The image model is ``g * I(x, y) + o + noise`` with the target's
    translation ``(x, y)`` to estimate and the gain ``g`` and offset ``o`` as
    nuisance parameters (a tracker must estimate them too: illumination
    changes).  For independent Gaussian noise of variance ``s2`` per pixel the
    Fisher information is ``F = J.T @ J / s2`` with the Jacobian columns
    ``J = [dI/dx, dI/dy, I, 1]`` over all pixels, and the bound is
    ``sqrt(diag(inv(F)))[:2]``.

    Parameters
    ----------
    scene : Scene
        The synthetic recording (its renderer is exact, so the derivatives
        are those of the true image formation: blur and pixel integration).
    target : int, default 0
        Index of the target in ``scene.targets``.
    frame : int, default 0
        Frame whose image is used (position, illumination).
    noise_sigma : float, optional
        Standard deviation of the additive noise, grey levels; default
        ``scene.noise_sigma``.  For a quantised scene (``bit_depth`` 8 or 16)
        the quantisation noise variance ``1/12`` (grey level squared) is added.
    step_px : float, default 1e-3
        Half-step of the central differences, px.  The renderer is analytic
        in the position, so the truncation error is ``O(step_px**2)``
        (< 1e-6 relative for blurred edges).
    roi : (x, y, w, h), optional
        Use only these pixels (e.g. the tracker's window); default: the whole
        frame.

    Returns
    -------
    (2,) ndarray
        Lower bound of the standard deviation of ``x`` and ``y``, px; ``inf``
        for an axis the image carries no information about (e.g. ``y`` of a
        single vertical edge), ``0`` for noise-free unquantised images.

    Raises
    ------
    OptivibError
        Bad ``target``, ``frame``, ``noise_sigma``, ``step_px`` or ``roi``.

    Notes
    -----
    ``diag(inv(F))[a]`` is computed as ``s2 / |(1 - P) J_a|**2``, with ``P``
    the projection onto the other three columns (the Schur complement of the
    columns' Gram matrix, with a pseudo-inverse), which stays well defined
    when a nuisance is not identifiable (a uniform image makes ``I`` and ``1``
    collinear).

    The bound treats quantisation as additive white noise of variance 1/12,
    which holds when the noise spans a few grey levels; pixels saturated in
    the noise-free image (outside ``0 .. 2**bit_depth - 1``) carry no
    information and are left out.  It is a bound for one frame: a tracker
    that also estimates its template from noisy frames (averaging ``N``)
    cannot do better than ``sqrt(1 + 1/N)`` times it.

    References
    ----------
    .. [1] S. M. Kay, *Fundamentals of Statistical Signal Processing: Estimation
       Theory*, Prentice Hall, 1993, Sec. 3.7-3.9 (Fisher information for
       Gaussian noise, nuisance parameters).
    .. [2] D. Robinson, P. Milanfar, "Fundamental performance limits in image
       registration", IEEE Trans. Image Process. 13(9), 1185-1199, 2004.
       doi:10.1109/TIP.2004.832923

    Examples
    --------
    The bound falls as the noise:

    >>> import numpy as np
    >>> from optivib.synth import CheckerboardTarget, Scene
    >>> sc = Scene((64, 64), (CheckerboardTarget((32.3, 31.8), square_px=8.0),), n_frames=1, bit_depth=0)
    >>> b1, b2 = crlb_translation(sc, noise_sigma=1.0), crlb_translation(sc, noise_sigma=2.0)
    >>> np.allclose(b2, 2 * b1, rtol=1e-12, atol=0)
    True
    """
    if not (isinstance(target, (int, np.integer)) and 0 <= target < len(scene.targets)):
        raise OptivibError(f"target {target!r}: the scene has {len(scene.targets)} target(s) (index 0..)")
    if not (isinstance(frame, (int, np.integer)) and 0 <= frame < scene.n_frames):
        raise OptivibError(f"frame {frame!r}: the scene has frames 0..{scene.n_frames - 1}")
    sigma = scene.noise_sigma if noise_sigma is None else noise_sigma
    if not (math.isfinite(float(sigma)) and float(sigma) >= 0):
        raise OptivibError(f"noise_sigma {noise_sigma!r}: expected a standard deviation >= 0 (grey levels)")
    if not (math.isfinite(step_px) and 0 < step_px <= 0.1):
        raise OptivibError(f"step_px {step_px!r}: expected a half-step in (0, 0.1] px")
    quantised = scene.bit_depth in (8, 16)
    var = float(sigma) ** 2 + (1.0 / 12.0 if quantised else 0.0)

    gain, offset = 1.0, 0.0
    if scene.illumination is not None:
        g, o = scene.illumination(np.array([frame / scene.fps_hz]))
        gain, offset = float(np.ravel(g)[0]), float(np.ravel(o)[0])

    def image(dx: float, dy: float) -> np.ndarray:
        sc = scene if dx == 0 and dy == 0 else _shifted(scene, target, (dx, dy))
        return gain * sc.render_clean(frame) + offset

    h = float(step_px)
    I0 = image(0.0, 0.0)
    Ix = (image(h, 0.0) - image(-h, 0.0)) / (2 * h)
    Iy = (image(0.0, h) - image(0.0, -h)) / (2 * h)
    use = np.ones(I0.shape, dtype=bool)
    if roi is not None:
        try:
            x0, y0, w, hh = (int(round(float(v))) for v in roi)
        except (TypeError, ValueError):
            raise OptivibError(f"roi {roi!r}: expected (x, y, w, h) in px") from None
        if w <= 0 or hh <= 0 or x0 < 0 or y0 < 0 or x0 + w > I0.shape[1] or y0 + hh > I0.shape[0]:
            raise OptivibError(f"roi {roi!r}: must lie inside the {I0.shape[1]}x{I0.shape[0]} frame")
        use[:] = False
        use[y0:y0 + hh, x0:x0 + w] = True
    if quantised:
        top = 2.0 ** scene.bit_depth - 1.0
        use &= (I0 >= 0.0) & (I0 <= top)
    return crlb_from_jacobian(I0, Ix, Iy, var, use)


def crlb_from_jacobian(I0: np.ndarray, Ix: np.ndarray, Iy: np.ndarray, variance: float,
                       use: np.ndarray | None = None) -> np.ndarray:
    """Cramér-Rao bound ``(x, y)`` of a translation, gain and offset as nuisance parameters, px.

    ``I0`` is the noise-free image, ``Ix``/``Iy`` its exact derivatives with respect to the
    translation, ``variance`` the noise variance per pixel (grey levels squared, quantisation
    included), ``use`` the pixels to count (default all).  See :func:`crlb_translation`, Notes.
    """
    use = np.ones(I0.shape, dtype=bool) if use is None else np.asarray(use, dtype=bool)
    J = np.stack([Ix[use], Iy[use], I0[use], np.ones(int(use.sum()))], axis=1)
    # the Schur complement from the columns' Gram matrix (4 x 4: one pass over the pixels), the columns
    # scaled to unit length so that a nuisance collinear with another (a uniform image) is a zero singular
    # value that the pseudo-inverse drops, as a least-squares projection would
    G = J.T @ J
    norm = np.sqrt(np.diag(G))
    scale = np.where(norm > 0, norm, 1.0)
    G = G / np.outer(scale, scale)
    out = np.empty(2)
    for a in range(2):
        o = [k for k in range(4) if k != a]
        proj = G[a, o] @ np.linalg.pinv(G[np.ix_(o, o)], rcond=1e-13, hermitian=True) @ G[o, a]
        info = (G[a, a] - proj) * scale[a] ** 2  # |(1 - P) J_a|^2
        if norm[a] == 0.0 or info <= 1e-12 * norm[a] ** 2:
            out[a] = np.inf
        else:
            out[a] = math.sqrt(variance / info)
    return out
