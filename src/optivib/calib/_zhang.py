"""Camera calibration from checkerboard views: Zhang's planar method via OpenCV.

Each view of a planar board with known square size gives a homography
between the board plane and the image; Zhang's closed-form solution [1]_
initialises ``K`` from these homographies and a Levenberg-Marquardt
adjustment of all intrinsics, distortion coefficients and per-view poses
then minimises the reprojection error (``cv2.calibrateCameraExtended``,
which also returns standard deviations and per-view errors).

Two entry points with a plain handoff between them:

* :func:`calibrate_camera` -- images (files or arrays) -> detection
  (:func:`optivib.detect.find_checkerboard`) -> calibration;
* :func:`calibrate_from_corners` -- the calibration core on corners that were
  already detected (or generated, in tests).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .._errors import OptivibError
from ..detect import checkerboard_object_points, find_checkerboard
from ._camera import STD_INTRINSICS_NAMES, CameraModel

__all__ = ["CalibrationResult", "calibrate_camera", "calibrate_from_corners", "calibration_flags"]

logger = logging.getLogger(__name__)

#: fewest views :func:`calibrate_from_corners` accepts: Zhang's closed form
#: needs 3 views for a general ``K`` (Zhang 2000); OpenCV fixes the skew at 0, which
#: would make 2 enough in theory, but 2 views leave distortion barely determined
MIN_VIEWS = 3

_I_FX, _I_FY = STD_INTRINSICS_NAMES.index("fx"), STD_INTRINSICS_NAMES.index("fy")


@dataclass(frozen=True)
class CalibrationResult:
    """Result of :func:`calibrate_camera` / :func:`calibrate_from_corners`.

    Attributes
    ----------
    camera : CameraModel
        Intrinsics, distortion, ``image_shape`` ``(h, w)``, overall RMS
        reprojection error ``rms_px`` (as returned by OpenCV), per-view RMS
        errors ``per_view_rms_px``, ``std_intrinsics``, ``view_names``,
        ``skipped_views``, ``board_size``, ``square_size_mm`` and ``flags``.
    rvecs : (n_views, 3) ndarray
        Rodrigues rotation vectors, rad.  With ``R = Rodrigues(rvecs[i])`` a
        board point maps into the camera frame as
        ``p_cam = R @ p_board + tvecs_m[i]`` (i.e. the pose ``T_cam_board``).
    tvecs_m : (n_views, 3) ndarray
        Translations ``t_cam_board``, m.
    corners_px : list of (n_corners, 2) ndarray
        Detected inner corners ``(x, y)`` px of each view used, OpenCV
        (row-major) order, matching ``checkerboard_object_points``.
    std_extrinsics : (n_views, 6) ndarray
        Standard deviations of ``rvecs`` (rad, columns 0-2) and ``tvecs_m``
        (m, columns 3-5).
    """

    camera: CameraModel
    rvecs: np.ndarray
    tvecs_m: np.ndarray
    corners_px: list
    std_extrinsics: np.ndarray

    @property
    def n_views(self) -> int:
        """Number of views used."""
        return int(self.rvecs.shape[0])

    @property
    def rms_px(self) -> float:
        """Overall RMS reprojection error, px (``camera.rms_px``)."""
        return self.camera.rms_px


def calibration_flags(*, fix_aspect_ratio: bool = False, zero_tangent_dist: bool = False,
                      n_radial: int = 3) -> int:
    """The ``cv2.CALIB_*`` flags for the chosen distortion model.

    Parameters
    ----------
    fix_aspect_ratio : bool
        Estimate one focal length: ``fx / fy`` stays at its initial value
        (``CALIB_FIX_ASPECT_RATIO``; :func:`calibrate_from_corners` starts at 1).
    zero_tangent_dist : bool
        Fix ``p1 = p2 = 0`` (``CALIB_ZERO_TANGENT_DIST``).
    n_radial : int, 0..6
        Number of radial coefficients estimated.  0-3 use the polynomial
        model ``1 + k1 r^2 + k2 r^4 + k3 r^6`` with the higher ones fixed at 0
        (2 sets ``CALIB_FIX_K3``, 3 is OpenCV's default); 4-6 use OpenCV's
        rational model (``CALIB_RATIONAL_MODEL``), whose denominator
        ``1 + k4 r^2 + k5 r^4 + k6 r^6`` adds ``k4``, then ``k5``, then ``k6``.

    Returns
    -------
    int

    Raises
    ------
    OptivibError
        If ``n_radial`` is not an integer in 0..6.

    Examples
    --------
    >>> import cv2
    >>> calibration_flags(n_radial=2) == cv2.CALIB_FIX_K3
    True
    >>> calibration_flags(n_radial=5) == cv2.CALIB_RATIONAL_MODEL | cv2.CALIB_FIX_K6
    True
    """
    import cv2

    if isinstance(n_radial, bool) or not isinstance(n_radial, (int, np.integer)) or not 0 <= n_radial <= 6:
        raise OptivibError(f"n_radial={n_radial!r}: expected an integer 0..6 (number of radial distortion coefficients)")
    fixed = (cv2.CALIB_FIX_K1, cv2.CALIB_FIX_K2, cv2.CALIB_FIX_K3,
             cv2.CALIB_FIX_K4, cv2.CALIB_FIX_K5, cv2.CALIB_FIX_K6)
    flags = 0
    if n_radial > 3:
        flags |= cv2.CALIB_RATIONAL_MODEL
        for f in fixed[n_radial:]:
            flags |= f
    else:
        for f in fixed[n_radial:3]:
            flags |= f
    if fix_aspect_ratio:
        flags |= cv2.CALIB_FIX_ASPECT_RATIO
    if zero_tangent_dist:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    return int(flags)


def calibrate_from_corners(corners_px: Sequence[np.ndarray], image_shape: tuple[int, int],
                           board_size: tuple[int, int], square_size_mm: float, *,
                           fix_aspect_ratio: bool = False, zero_tangent_dist: bool = False,
                           n_radial: int = 3, view_names: Sequence[str] | None = None,
                           skipped_views: Sequence[str] = ()) -> CalibrationResult:
    """Calibrate a camera from checkerboard corners already found in each view (Zhang's method).

    The core of :func:`calibrate_camera`: Zhang's closed-form initialisation
    from the board-to-image homographies [1]_, then Levenberg-Marquardt
    refinement of all parameters (OpenCV ``calibrateCameraExtended`` [2]_).

    Parameters
    ----------
    corners_px : sequence of (cols*rows, 2) array_like
        Inner corners ``(x, y)`` px of each view, in OpenCV order (row-major,
        as returned by :func:`optivib.detect.find_checkerboard`).
    image_shape : (int, int)
        ``(height, width)`` of the images, px.
    board_size : (int, int)
        Inner corners ``(cols, rows)``.
    square_size_mm : float
        Side of one square, mm (converted to m once, so ``tvecs_m`` is in m).
    fix_aspect_ratio, zero_tangent_dist, n_radial
        Distortion model, see :func:`calibration_flags`.  With
        ``fix_aspect_ratio`` the ratio is held at ``fx / fy = 1``.
    view_names : sequence of str, optional
        One name per view (default ``"view000"``, ...).
    skipped_views : sequence of str
        Names of views dropped earlier (stored in ``camera.skipped_views``).

    Returns
    -------
    CalibrationResult

    Raises
    ------
    OptivibError
        Fewer than 3 views, a view with the wrong number of corners, or a
        non-positive square size.

    Notes
    -----
    * ``camera.rms_px`` is OpenCV's return value,
      ``sqrt(sum of squared residual norms / n_corners_total)``.
    * ``camera.per_view_rms_px`` is OpenCV's ``perViewErrors``: despite the
      name it is the **RMS** residual norm of each view,
      ``sqrt(mean_i |x_i - proj(X_i)|^2)``, not a mean error.
    * ``camera.rms_px`` is a 2-D residual norm: with independent corner noise
      of ``sigma`` px per coordinate it is about ``sqrt(2) * sigma``.
    * ``std_intrinsics`` are OpenCV's standard deviations, computed from the
      Jacobian at the solution scaled by the residual variance
      ``sum e^2 / (2 n_corners - n_params)`` (Hartley & Zisserman 2004,
      sec. 5.1.3), i.e. they assume independent corner errors of equal
      variance.  OpenCV releases before opencv/opencv#22992 (2022) divided by
      ``n_corners - n_params`` and overstated them by about ``sqrt(2)``.  Fixed parameters have standard
      deviation 0.  OpenCV reports 0 for ``fx`` when the aspect ratio is fixed
      (it estimates only ``fy``); here ``std(fx)`` is set to
      ``(fx / fy) * std(fy)``, its actual value.

    References
    ----------
    .. [1] Zhang, Z. (2000). A flexible new technique for camera calibration.
       IEEE Transactions on Pattern Analysis and Machine Intelligence 22(11),
       1330-1334. https://doi.org/10.1109/34.888718
    .. [2] Bradski, G., Kaehler, A. (2008). Learning OpenCV: Computer Vision
       with the OpenCV Library, ch. 11. O'Reilly.  (``cv::calibrateCamera``.)

    Examples
    --------
    Exact corners of a board seen by a known camera are recovered exactly:

    >>> import cv2, numpy as np
    >>> from optivib.detect import checkerboard_object_points
    >>> K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    >>> obj = checkerboard_object_points((9, 6), 0.03)
    >>> poses = [((0.3, 0.0, 0.0), (-0.12, -0.08, 0.6)), ((0.0, 0.4, 0.1), (-0.12, -0.08, 0.6)),
    ...          ((-0.3, -0.3, 0.2), (-0.10, -0.06, 0.7))]
    >>> views = [cv2.projectPoints(obj, np.array(r), np.array(t), K, None)[0].reshape(-1, 2)
    ...          for r, t in poses]
    >>> res = calibrate_from_corners(views, (480, 640), (9, 6), 30.0, n_radial=0, zero_tangent_dist=True)
    >>> np.round([res.camera.fx, res.camera.fy, res.camera.cx, res.camera.cy], 3)
    array([800., 800., 320., 240.])
    >>> res.rms_px < 1e-3
    True
    """
    import cv2

    flags = calibration_flags(fix_aspect_ratio=fix_aspect_ratio, zero_tangent_dist=zero_tangent_dist,
                              n_radial=n_radial)
    cols, rows = (int(v) for v in board_size)
    square_size_mm = float(square_size_mm)
    if not (np.isfinite(square_size_mm) and square_size_mm > 0):
        raise OptivibError(f"square_size_mm={square_size_mm!r}: expected a positive square size in mm")
    h, w = (int(v) for v in image_shape)
    n = len(corners_px)
    names = tuple(f"view{i:03d}" for i in range(n)) if view_names is None else tuple(str(v) for v in view_names)
    if len(names) != n:
        raise OptivibError(f"view_names: expected {n} names (one per view), got {len(names)}")
    if n < MIN_VIEWS:
        raise OptivibError(f"corners_px: {n} views given, at least {MIN_VIEWS} are needed for calibration")
    obj = (checkerboard_object_points((cols, rows), 1.0) * (square_size_mm / 1000.0)).astype(np.float32)
    img_pts = []
    for name, xy in zip(names, corners_px):
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2) if np.size(xy) else np.zeros((0, 2))
        if xy.shape[0] != cols * rows or not np.all(np.isfinite(xy)):
            raise OptivibError(f"{name}: expected {cols * rows} finite corners ({cols}x{rows} board), "
                               f"got {xy.shape[0]}" + ("" if np.all(np.isfinite(xy)) else " with NaN"))
        img_pts.append(xy.astype(np.float32).reshape(-1, 1, 2))

    size_wh = (w, h)
    K0 = np.eye(3)  # only fx/fy = 1 is used (CALIB_FIX_ASPECT_RATIO); no USE_INTRINSIC_GUESS
    n_dist = 8 if flags & cv2.CALIB_RATIONAL_MODEL else 5
    D0 = np.zeros((n_dist, 1))
    rms, K, D, rvecs, tvecs, std_int, std_ext, per_view = cv2.calibrateCameraExtended(
        [obj] * n, img_pts, size_wh, K0, D0, flags=flags)

    std_int = np.asarray(std_int, dtype=float).ravel()
    if std_int.size < len(STD_INTRINSICS_NAMES):
        std_int = np.concatenate([std_int, np.zeros(len(STD_INTRINSICS_NAMES) - std_int.size)])
    if flags & cv2.CALIB_FIX_ASPECT_RATIO:
        # OpenCV estimates fy and ties fx = a * fy, and reports std(fx) = 0
        std_int[_I_FX] = abs(K[0, 0] / K[1, 1]) * std_int[_I_FY]

    camera = CameraModel(
        camera_matrix=K,
        # OpenCV may return 14 coefficients (s1..s4, tau_x, tau_y stay 0: those models are not used)
        dist_coeffs=np.asarray(D, dtype=float).ravel()[:n_dist],
        image_shape=(h, w),
        rms_px=float(rms),
        per_view_rms_px=np.asarray(per_view, dtype=float).ravel(),
        std_intrinsics=std_int,
        view_names=names,
        skipped_views=tuple(str(v) for v in skipped_views),
        board_size=(cols, rows),
        square_size_mm=square_size_mm,
        flags=flags,
    )
    result = CalibrationResult(
        camera=camera,
        rvecs=_readonly(np.asarray(rvecs, dtype=float).reshape(n, 3)),
        tvecs_m=_readonly(np.asarray(tvecs, dtype=float).reshape(n, 3)),
        corners_px=[_readonly(p.reshape(-1, 2).astype(float)) for p in img_pts],
        std_extrinsics=_readonly(np.asarray(std_ext, dtype=float).reshape(n, 6)),
    )
    logger.info("calibrated from %d views (%d skipped): RMS %.4f px, fx %.2f fy %.2f cx %.2f cy %.2f px",
                n, len(camera.skipped_views), camera.rms_px, camera.fx, camera.fy, camera.cx, camera.cy)
    return result


def calibrate_camera(images: Sequence[str | os.PathLike | np.ndarray], board_size: tuple[int, int],
                     square_size_mm: float, *, fix_aspect_ratio: bool = False, zero_tangent_dist: bool = False,
                     n_radial: int = 3, subpix_window_px: int = 5,
                     subpix_criteria: tuple[int, float] = (30, 1e-3),
                     progress: Callable[[int, int | None], None] | None = None) -> CalibrationResult:
    """Calibrate a camera from images of a checkerboard (Zhang's method via OpenCV).

    Finds the board's inner corners in every image
    (:func:`optivib.detect.find_checkerboard`: ``findChessboardCorners`` with
    ADAPTIVE_THRESH | NORMALIZE_IMAGE, then ``cornerSubPix``), drops the
    views where it is not found, and calibrates with
    :func:`calibrate_from_corners` (Zhang's closed form [1]_ refined by
    Levenberg-Marquardt in ``cv2.calibrateCameraExtended``).

    Parameters
    ----------
    images : sequence of path or ndarray
        Image files (read as grey, 8 or 16 bit) or arrays ``(h, w)`` /
        ``(h, w, 3)`` (BGR), or an ``(n, h, w)`` stack.  All must have the
        same size.
    board_size : (int, int)
        Inner corners ``(cols, rows)``, e.g. ``(9, 6)``.
    square_size_mm : float
        Side of one square, mm.
    fix_aspect_ratio, zero_tangent_dist, n_radial
        Camera model, see :func:`calibration_flags`.
    subpix_window_px : int
        Half-size of the ``cornerSubPix`` search window, px (OpenCV's
        ``winSize``: 5 means an 11 x 11 px window).  Keep it below about
        half a square's size in the image.
    subpix_criteria : (int, float)
        Maximum iterations and epsilon (px) of the sub-pixel refinement.
    progress : callable, optional
        Called as ``progress(done, total)`` after each image.

    Returns
    -------
    CalibrationResult
        ``camera.view_names`` are the file paths as given (``"image[i]"`` for
        arrays); ``camera.skipped_views`` the images where the board was not
        found.  See :func:`calibrate_from_corners` for what the errors and
        standard deviations mean.

    Raises
    ------
    OptivibError
        A missing or unreadable image, images of different sizes, or fewer
        than 3 views with the board found.

    Notes
    -----
    Views where the board is not found are skipped, not fatal; they are
    listed in ``camera.skipped_views`` and in one log warning.  A wrong
    ``board_size`` (counting squares instead of inner corners is the usual
    mistake) makes every view fail and raises.

    References
    ----------
    .. [1] Zhang, Z. (2000). A flexible new technique for camera calibration.
       IEEE Transactions on Pattern Analysis and Machine Intelligence 22(11),
       1330-1334. https://doi.org/10.1109/34.888718
    """
    cols, rows = (int(v) for v in board_size)
    # validate the model options before the (slow) detection
    calibration_flags(fix_aspect_ratio=fix_aspect_ratio, zero_tangent_dist=zero_tangent_dist, n_radial=n_radial)
    if not (np.isfinite(float(square_size_mm)) and float(square_size_mm) > 0):
        raise OptivibError(f"square_size_mm={square_size_mm!r}: expected a positive square size in mm")
    if int(subpix_window_px) < 1:
        raise OptivibError(f"subpix_window_px={subpix_window_px!r}: expected a half-window size >= 1 px")
    if isinstance(images, (str, os.PathLike)):
        images = [images]
    elif isinstance(images, np.ndarray) and images.ndim < 3:
        raise OptivibError(f"images: expected a sequence of images (or an (n, h, w) stack), "
                           f"got one array of shape {images.shape}")
    images = list(images)
    total = len(images)
    if total == 0:
        raise OptivibError("images: no images given")

    shape0: tuple[int, int] | None = None
    name0 = ""
    corners, names, skipped = [], [], []
    for i, item in enumerate(images):
        name, img = _load_image(item, i)
        shape = img.shape[:2]
        if shape0 is None:
            shape0, name0 = shape, name
        elif shape != shape0:
            raise OptivibError(f"{name}: image size {shape[1]}x{shape[0]} px differs from "
                               f"{shape0[1]}x{shape0[0]} px of {name0} (all views must have the same size, w x h)")
        det = find_checkerboard(img, (cols, rows), subpix_window_px=int(subpix_window_px),
                                subpix_criteria=subpix_criteria)
        if det.found:
            corners.append(det.xy_px)
            names.append(name)
        else:
            skipped.append(name)
            logger.debug("%s: %dx%d board not found", name, cols, rows)
        if progress is not None:
            progress(i + 1, total)

    if len(corners) < MIN_VIEWS:
        raise OptivibError(f"board of {cols}x{rows} inner corners found in only {len(corners)} of {total} images "
                           f"(at least {MIN_VIEWS} needed; board size counts inner corners, cols x rows)")
    if skipped:
        logger.warning("%d of %d views skipped (%dx%d board not found): %s", len(skipped), total, cols, rows,
                       ", ".join(skipped))
    assert shape0 is not None
    res = calibrate_from_corners(corners, shape0, (cols, rows), square_size_mm,
                                 fix_aspect_ratio=fix_aspect_ratio, zero_tangent_dist=zero_tangent_dist,
                                 n_radial=n_radial, view_names=names, skipped_views=skipped)
    # camera.yaml records every setting the result depends on: the corner refinement's window too
    return replace(res, camera=replace(res.camera, subpix_window_px=int(subpix_window_px)))


# -- helpers ---------------------------------------------------------------------

def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def _load_image(item, index: int) -> tuple[str, np.ndarray]:
    """``(name, image)`` for a path (read as grey, keeping 16 bit) or an array."""
    if isinstance(item, np.ndarray):
        name = f"image[{index}]"
        if item.ndim not in (2, 3) or (item.ndim == 3 and item.shape[2] not in (1, 3, 4)) or min(item.shape[:2]) < 1:
            raise OptivibError(f"{name}: expected an (h, w) grey or (h, w, 3) BGR image array, got shape {item.shape}")
        if item.ndim == 3 and item.shape[2] == 1:
            item = item[:, :, 0]
        elif item.ndim == 3 and item.shape[2] == 4:
            item = item[:, :, :3]
        return name, item
    import cv2

    path = Path(item)
    name = os.fspath(item)
    if not path.is_file():
        raise OptivibError(f"{name}: image file not found")
    try:
        buf = np.fromfile(path, dtype=np.uint8)  # imdecode, unlike imread, copes with non-ASCII paths
    except OSError as exc:
        raise OptivibError(f"{name}: cannot read image ({exc.strerror or exc})") from None
    img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE | cv2.IMREAD_ANYDEPTH) if buf.size else None
    if img is None:
        raise OptivibError(f"{name}: cannot decode image (not an image format OpenCV reads, or a corrupt file)")
    return name, img
