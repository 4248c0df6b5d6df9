"""Checkerboard detection: inner corners located with OpenCV, refined to sub-pixel.

Used by calibration (many views of a large board) and by marker tracking (a
small board on the structure, searched for in the first frame and again after
an occlusion).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._errors import OptivibError

__all__ = ["CheckerboardDetection", "find_checkerboard", "checkerboard_object_points", "parse_board"]


def parse_board(text: str) -> tuple[int, int]:
    """Parse ``"COLSxROWS"`` (inner corners) into ``(cols, rows)``.

    >>> parse_board("9x6")
    (9, 6)
    """
    try:
        cols, rows = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise OptivibError(f"--board {text!r}: expected COLSxROWS inner corners, e.g. 9x6") from None
    if cols < 2 or rows < 2:
        raise OptivibError(f"--board {text!r}: a checkerboard needs at least 2x2 inner corners")
    return cols, rows


def checkerboard_object_points(board_size: tuple[int, int], square_size: float = 1.0) -> np.ndarray:
    """Marker-frame coordinates of the inner corners, ``(cols*rows, 3)``, in the order OpenCV reports them.

    Point ``i = r * cols + c`` is at ``(c * square_size, r * square_size, 0)``:
    the marker's x axis runs along the board's columns, y along its rows, z
    into the board (right-handed, like the camera frame when the board faces it).

    >>> checkerboard_object_points((3, 2), 20.0)[:, :2].tolist()
    [[0.0, 0.0], [20.0, 0.0], [40.0, 0.0], [0.0, 20.0], [20.0, 20.0], [40.0, 20.0]]
    """
    cols, rows = board_size
    c, r = np.meshgrid(np.arange(cols), np.arange(rows))
    xyz = np.zeros((rows * cols, 3))
    xyz[:, 0] = c.ravel() * square_size
    xyz[:, 1] = r.ravel() * square_size
    return xyz


@dataclass(frozen=True)
class CheckerboardDetection:
    """Result of :func:`find_checkerboard`.

    Attributes
    ----------
    found : bool
        False if the board was not found (then ``xy_px`` is all NaN).
    xy_px : (cols*rows, 2) ndarray
        Inner corners, ``(x, y)`` px, OpenCV order (row-major).
    board_size : (int, int)
        ``(cols, rows)`` inner corners.
    """

    found: bool
    xy_px: np.ndarray
    board_size: tuple[int, int]

    def __bool__(self) -> bool:
        return self.found


class _Uint8Mapping:
    """``im -> uint8``: identity (``lo`` None) or ``(im - lo) * scale`` clipped to 0-255 (picklable: a
    tracker sent to a worker takes it along)."""

    def __init__(self, lo: float | None = None, scale: float = 1.0):
        self.lo, self.scale = lo, scale

    def __call__(self, im: np.ndarray) -> np.ndarray:
        if self.lo is None:
            return im
        return np.clip((im.astype(np.float32) - self.lo) * self.scale, 0, 255).astype(np.uint8)


def uint8_mapping(image: np.ndarray):
    """A grey mapping to uint8 fitted to ``image``: identity for uint8, else its 0.5-99.5 % range to 0-255.

    Returned as a function so a tracker can apply the first frame's mapping to every frame.
    """
    if image.dtype == np.uint8:
        return _Uint8Mapping()
    lo, hi = np.percentile(image, [0.5, 99.5]).astype(float)
    if hi <= lo:
        hi = lo + 1.0
    return _Uint8Mapping(float(lo), 255.0 / (hi - lo))


def _to_uint8(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3:
        import cv2

        img = cv2.cvtColor(img.astype(np.uint8) if img.dtype != np.uint8 else img, cv2.COLOR_BGR2GRAY)
    return uint8_mapping(img)(img)


def _harris_snap(img: np.ndarray, corners: np.ndarray, board_size) -> np.ndarray | None:
    """Move each corner to the Harris-response maximum within a quarter of its square; None if one is weak."""
    import cv2

    cols, rows = board_size
    # local square size of each corner: distance to its nearest grid neighbour (perspective varies it)
    d = np.linalg.norm(corners[:, None, :] - corners[None, :, :], axis=-1)
    d[d == 0] = np.inf
    local = d.min(axis=1)
    radii = np.maximum(2, (0.25 * local).astype(int))
    r = int(radii.max())
    block = 3  # neighbourhood of the autocorrelation matrix M: small, so the response peaks at the junction
    lo = np.floor(corners.min(axis=0) - 2 * r - block).astype(int)
    hi = np.ceil(corners.max(axis=0) + 2 * r + block).astype(int)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [img.shape[1] - 1, img.shape[0] - 1])
    sub = np.ascontiguousarray(img[lo[1]:hi[1] + 1, lo[0]:hi[0] + 1], dtype=np.float32)
    R = cv2.cornerHarris(sub, block, 3, 0.04)
    out = corners.copy()
    peaks = np.empty(len(corners))
    for i, (x, y) in enumerate(corners - lo):
        xi, yi = int(round(x)), int(round(y))
        r = int(radii[i])
        y0, y1, x0, x1 = max(yi - r, 0), min(yi + r + 1, R.shape[0]), max(xi - r, 0), min(xi + r + 1, R.shape[1])
        patch = R[y0:y1, x0:x1]
        if patch.size == 0:
            return None
        k = int(np.argmax(patch))
        py, px = divmod(k, patch.shape[1])
        peaks[i] = patch[py, px]
        out[i] = (x0 + px + lo[0], y0 + py + lo[1])
    # the response grows with the 4th power of the local contrast: a real corner under uneven light can
    # be far weaker than the strongest one, an edge or a flat patch is <= 0
    if not np.all(peaks > 1e-3 * peaks.max()):
        return None
    return out.astype(np.float32)


def find_checkerboard(image: np.ndarray, board_size: tuple[int, int], *, roi=None,
                      subpix_window_px: int = 5, subpix_criteria=(30, 1e-3),
                      flags: int | None = None, max_search_px: int = 1400,
                      harris: bool = False) -> CheckerboardDetection:
    """Find the inner corners of a checkerboard and refine them to sub-pixel precision.

    OpenCV's ``findChessboardCorners`` finds the board (on a downscaled copy
    when the search area is larger than ``max_search_px``), then
    ``cornerSubPix`` (a gradient-orthogonality refinement, [1]_) refines each
    corner on the full-resolution image.  With ``harris=True`` (the marker
    tracker) each corner is first moved to the maximum of the Harris corner
    response ``det M - k (trace M)^2`` of the autocorrelation matrix ``M``
    (Yang et al., eqns. 3-4; ``cv2.cornerHarris``) within a quarter of its
    (local) square (the response is computed over 3x3 neighbourhoods, so that it peaks
    at the junction), and a corner with no clear positive response (below
    0.1 % of the board's strongest; an edge or a flat patch gives <= 0) makes
    the detection fail: the board must be made of real corners, not of
    blurred or occluded ones.

    Parameters
    ----------
    image : (h, w) ndarray
        Grey image (uint8, uint16 or float; colour is converted).
    board_size : (int, int)
        Inner corners ``(cols, rows)``.
    roi : (x, y, w, h) or None
        Search only inside this rectangle (px).  Corners are returned in full
        image coordinates.
    subpix_window_px : int
        Half-size of the ``cornerSubPix`` window (5 means an 11x11 window).
    subpix_criteria : (int, float)
        Maximum iterations and epsilon of the refinement.
    flags : int or None
        ``cv2.CALIB_CB_*`` flags; default ADAPTIVE_THRESH | NORMALIZE_IMAGE.
    max_search_px : int
        Larger search areas are downscaled to this size for the board search.
    harris : bool
        Localise the corners on the Harris response before the sub-pixel
        refinement, and check them.

    Returns
    -------
    CheckerboardDetection
        Falsy when the board is not found.

    References
    ----------
    .. [1] Förstner, W., Gülch, E. (1987). A fast operator for detection and
       precise location of distinct points, corners and centres of circular
       features. ISPRS Intercommission Workshop, Interlaken.
    """
    import cv2

    img = _to_uint8(image)
    h, w = img.shape
    x0 = y0 = 0
    if roi is not None:
        x0, y0, rw, rh = (int(round(v)) for v in roi)
        if rw <= 0 or rh <= 0 or x0 < 0 or y0 < 0 or x0 + rw > w or y0 + rh > h:
            raise OptivibError(f"--roi {x0},{y0},{rw},{rh}: outside the {w}x{h} image "
                               "(expected X,Y,W,H with 0 <= X, X+W <= width, 0 <= Y, Y+H <= height)")
        img = img[y0:y0 + rh, x0:x0 + rw]
    if flags is None:
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    cols, rows = board_size
    scale = 1.0
    search = img
    if max(img.shape) > max_search_px:
        scale = max_search_px / max(img.shape)
        search = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    found, corners = cv2.findChessboardCorners(search, (cols, rows), flags=flags)
    if not found:
        return CheckerboardDetection(False, np.full((cols * rows, 2), np.nan), (cols, rows))
    corners = corners.reshape(-1, 2).astype(np.float32)
    if scale != 1.0:
        # pixel centres at integers: x_full = (x_small + 0.5) / scale - 0.5
        corners = (corners + 0.5) / scale - 0.5
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, int(subpix_criteria[0]), float(subpix_criteria[1]))
    win = int(subpix_window_px)
    if harris:
        corners = _harris_snap(img, corners, (cols, rows))
        if corners is None:
            return CheckerboardDetection(False, np.full((cols * rows, 2), np.nan), (cols, rows))
    if scale != 1.0:
        # first pull the upsampled corners onto the true corners with a wider window
        corners = cv2.cornerSubPix(img, corners.reshape(-1, 1, 2), (max(win, int(2 / scale)),) * 2, (-1, -1), crit)
    corners = cv2.cornerSubPix(img, corners.reshape(-1, 1, 2), (win, win), (-1, -1), crit).reshape(-1, 2)
    xy = corners.astype(float) + np.array([x0, y0], dtype=float)
    return CheckerboardDetection(True, xy, (cols, rows))
