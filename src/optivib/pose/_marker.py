"""6-DOF pose of a planar fiducial marker per video frame: detect, PnP, resolve the flip, covariance.

The marker-based TCP route of Mäkinen et al. (eye-to-hand tracking of a
fiducial near the TCP), with a single calibrated camera and a planar marker:
a checkerboard (optivib's :func:`~optivib.detect.find_checkerboard`), a
ChArUco board (``cv2.aruco.CharucoDetector``) or a single ArUco / AprilTag
marker (``cv2.aruco.ArucoDetector`` with an OpenCV dictionary; AprilTag is
``DICT_APRILTAG_36h11`` etc.).

Frames
------
* ``camera``: OpenCV's, x right, y down, z along the optical axis.  The
  trajectory's pose maps marker to camera coordinates,
  ``p_cam = R(q) p_marker + position_m``, so ``position_m`` is the marker
  origin in the camera frame.
* ``marker`` (all right-handed, z into the marker, away from a camera that
  sees its printed side):

  - checkerboard: origin at the first inner corner OpenCV reports, x along the
    board's columns, y along its rows
    (:func:`~optivib.detect.checkerboard_object_points`);
  - ChArUco: OpenCV's board frame (origin at the outer corner next to
    ChArUco corner 0's square, x along the columns, y along the rows);
  - ArUco / AprilTag: origin at the marker centre, x towards the marker's
    right edge, y towards its bottom edge (as in the generated image).  This
    is OpenCV's ``estimatePoseSingleMarkers`` frame turned 180 deg about x
    (OpenCV's is y up, z out of the marker).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .._errors import OptivibError
from ._trajectory import Trajectory

__all__ = ["MARKER_KINDS", "marker_poses", "marker_dictionary", "left_jacobian_so3", "render_planar_marker"]

logger = logging.getLogger(__name__)

MARKER_KINDS = ("checkerboard", "charuco", "aruco", "apriltag")

_DEFAULT_DICT = {"aruco": "DICT_4X4_50", "charuco": "DICT_4X4_50", "apriltag": "DICT_APRILTAG_36h11"}
#: two refined candidates closer than this (rad) are the same solution
_SAME_RAD = 1e-3
_MIN_POINTS = 4


# ---------------------------------------------------------------------------
# small helpers


def left_jacobian_so3(rvec) -> np.ndarray:
    """Left Jacobian ``J_l`` of SO(3) at the rotation vector ``rvec``.

    ``exp([rvec + d]x) ~= exp([J_l d]x) exp([rvec]x)`` to first order, so a
    covariance ``C`` of the rotation vector becomes ``J_l C J_l^T`` for the
    small rotation ``dr`` applied in the frame (the :class:`Trajectory` convention).

    >>> np.allclose(left_jacobian_so3([0.0, 0.0, 0.0]), np.eye(3))
    True
    """
    phi = np.asarray(rvec, float).reshape(3)
    th = float(np.linalg.norm(phi))
    S = np.array([[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]])
    if th < 1e-6:
        return np.eye(3) + 0.5 * S + S @ S / 6.0
    return np.eye(3) + (1 - np.cos(th)) / th ** 2 * S + (th - np.sin(th)) / th ** 3 * (S @ S)


def _angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def marker_dictionary(name: str):
    """The ``cv2.aruco`` predefined dictionary called ``name`` (e.g. ``DICT_4X4_50``, ``DICT_APRILTAG_36h11``).

    Case-insensitive; the ``DICT_`` prefix may be left out.

    Raises
    ------
    OptivibError
        If OpenCV has no such dictionary.
    """
    import cv2

    names = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
    key = str(name).strip().upper()
    if not key.startswith("DICT_"):
        key = "DICT_" + key
    match = [n for n in names if n.upper() == key]
    if not match:
        raise OptivibError(f"--dictionary {name!r}: unknown marker dictionary; expected an OpenCV cv2.aruco name "
                           f"such as DICT_4X4_50, DICT_6X6_250, DICT_ARUCO_ORIGINAL or DICT_APRILTAG_36h11 "
                           f"({len(names)} known)")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, match[0]))


def _camera_arrays(camera):
    try:
        K = np.asarray(camera.camera_matrix, float)
        D = np.asarray(camera.dist_coeffs, float).ravel()
    except (AttributeError, TypeError, ValueError):
        raise OptivibError("camera: expected a CameraModel (with camera_matrix and dist_coeffs)") from None
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or not np.all(np.isfinite(D)):
        raise OptivibError("camera: expected a finite 3x3 camera_matrix and finite dist_coeffs")
    return K, D


def _positive(name, value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if not (np.isfinite(v) and v > 0):
        raise OptivibError(f"{name} {value!r}: expected a positive number")
    return v


# ---------------------------------------------------------------------------
# detectors: image (uint8) -> (object points (n, 3) m, image points (n, 2) px, square?) or None


class _Detector:
    square = False  # IPPE_SQUARE applies (4 corners of one square marker, centred frame)

    def __call__(self, img):  # pragma: no cover - interface
        raise NotImplementedError


class _CheckerboardDetector(_Detector):
    def __init__(self, board, square_m):
        from ..detect import checkerboard_object_points

        self.board = board
        self.obj = checkerboard_object_points(board, square_m)

    def __call__(self, img):
        from ..detect import find_checkerboard

        det = find_checkerboard(img, self.board)
        if not det.found:
            return None
        return self.obj, np.asarray(det.xy_px, float)


class _ArucoDetector(_Detector):
    square = True

    def __init__(self, dictionary, marker_m, marker_id):
        import cv2

        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self.det = cv2.aruco.ArucoDetector(dictionary, params)
        h = marker_m / 2.0
        # optivib marker frame: centre, x right, y down (image of the marker), z into it; corner order of cv2.aruco
        self.obj = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], float)
        self.marker_id = marker_id

    def __call__(self, img):
        corners, ids, _ = self.det.detectMarkers(img)
        if ids is None or len(ids) == 0:
            return None
        ids = np.asarray(ids).ravel()
        if self.marker_id is None:
            self.marker_id = int(ids.min())  # first frame with markers decides (documented)
            if len(set(ids.tolist())) > 1:
                logger.info("several markers (ids %s) in view; following id %d (pass marker_id to choose)",
                            sorted(set(ids.tolist())), self.marker_id)
        hit = np.flatnonzero(ids == self.marker_id)
        if hit.size != 1:  # absent, or the id seen twice (cannot tell which)
            return None
        return self.obj, np.asarray(corners[hit[0]], float).reshape(4, 2)


class _CharucoDetector(_Detector):
    def __init__(self, dictionary, board, square_m, marker_m):
        import cv2

        self.board = cv2.aruco.CharucoBoard(tuple(int(v) for v in board), square_m, marker_m, dictionary)
        self.det = cv2.aruco.CharucoDetector(self.board)
        self.corners3d = np.asarray(self.board.getChessboardCorners(), float).reshape(-1, 3)

    def __call__(self, img):
        cc, cid, _, _ = self.det.detectBoard(img)
        if cid is None or len(cid) < _MIN_POINTS:
            return None
        cid = np.asarray(cid).ravel()
        return self.corners3d[cid], np.asarray(cc, float).reshape(-1, 2)


def _make_detector(marker, board, square_mm, marker_mm, dictionary, marker_id):
    kind = str(marker).lower()
    if kind not in MARKER_KINDS:
        raise OptivibError(f"--marker {marker!r}: expected one of {', '.join(MARKER_KINDS)}")
    if marker_id is not None:
        try:
            marker_id = int(marker_id)
        except (TypeError, ValueError):
            marker_id = -1
        if marker_id < 0:
            raise OptivibError("--id: expected a non-negative marker id")

    def board_size():
        if board is None:
            raise OptivibError(f"--board: required for --marker {kind} (COLSxROWS)")
        if isinstance(board, str):
            from ..detect import parse_board

            return parse_board(board)
        try:
            cols, rows = (int(v) for v in board)
        except (TypeError, ValueError):
            raise OptivibError(f"--board {board!r}: expected (cols, rows)") from None
        if cols < 2 or rows < 2:
            raise OptivibError(f"--board {board!r}: expected at least 2x2")
        return cols, rows

    if kind == "checkerboard":
        if square_mm is None:
            raise OptivibError("--square: required for --marker checkerboard (side of one square, mm)")
        return kind, _CheckerboardDetector(board_size(), _positive("--square", square_mm) / 1e3)
    dic = marker_dictionary(dictionary if dictionary is not None else _DEFAULT_DICT[kind])
    if kind == "charuco":
        if square_mm is None or marker_mm is None:
            raise OptivibError("--square and --marker-size: both required for --marker charuco (mm)")
        sq, mk = _positive("--square", square_mm), _positive("--marker-size", marker_mm)
        if mk >= sq:
            raise OptivibError(f"--marker-size {marker_mm}: must be smaller than --square {square_mm} for ChArUco")
        return kind, _CharucoDetector(dic, board_size(), sq / 1e3, mk / 1e3)
    if marker_mm is None:
        raise OptivibError(f"--marker-size: required for --marker {kind} (side of the black square, mm)")
    return kind, _ArucoDetector(dic, _positive("--marker-size", marker_mm) / 1e3, marker_id)


# ---------------------------------------------------------------------------
# per-frame PnP candidates


@dataclass(frozen=True)
class _Cand:
    rvec: np.ndarray
    t: np.ndarray
    R: np.ndarray
    sse: float  # sum of squared residuals, px^2
    J: np.ndarray  # (2n, 6) d proj / d (rvec, t)


_FLIP = np.diag([1.0, -1.0, -1.0])  # optivib square-marker frame <-> cv2 IPPE_SQUARE frame


def _candidates(cv2, obj, img, K, D, square):
    """Both IPPE solutions, each refined by Levenberg-Marquardt; distinct, in front of the camera."""
    sols = []
    try:
        if square:
            h = obj[1, 0]
            obj_cv = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], float)
            n, rv, tv, _ = cv2.solvePnPGeneric(obj_cv, img, K, D, flags=cv2.SOLVEPNP_IPPE_SQUARE)
            for r, t in zip(rv[:n], tv[:n]):
                R = cv2.Rodrigues(np.asarray(r, float))[0] @ _FLIP
                sols.append((cv2.Rodrigues(R)[0].ravel(), np.asarray(t, float).ravel()))
        else:
            n, rv, tv, _ = cv2.solvePnPGeneric(obj, img, K, D, flags=cv2.SOLVEPNP_IPPE)
            sols = [(np.asarray(r, float).ravel(), np.asarray(t, float).ravel()) for r, t in zip(rv[:n], tv[:n])]
    except cv2.error as exc:  # degenerate (e.g. collinear) points
        logger.debug("IPPE failed: %s", exc)
        return []
    out: list[_Cand] = []
    for r0, t0 in sols:
        try:
            r1, t1 = cv2.solvePnPRefineLM(obj, img, K, D, r0.reshape(3, 1).copy(), t0.reshape(3, 1).copy())
        except cv2.error as exc:
            logger.debug("solvePnPRefineLM failed: %s", exc)
            continue
        r1, t1 = np.asarray(r1, float).ravel(), np.asarray(t1, float).ravel()
        if not (np.all(np.isfinite(r1)) and np.all(np.isfinite(t1))):
            continue
        R = cv2.Rodrigues(r1)[0]
        if np.any((obj @ R.T + t1)[:, 2] <= 0):
            continue
        proj, J = cv2.projectPoints(obj, r1, t1, K, D)
        res = img - proj.reshape(-1, 2)
        c = _Cand(r1, t1, R, float(np.sum(res ** 2)), np.asarray(J[:, :6], float))
        if not any(_angle(c.R, u.R) < _SAME_RAD for u in out):
            out.append(c)
    out.sort(key=lambda c: c.sse)
    return out


def _covariance(c: _Cand, sigma_px: float) -> np.ndarray | None:
    """``sigma^2 (J^T J)^-1`` in (rvec, t), converted to the trajectory's (dp, dr) order and convention."""
    N = c.J.T @ c.J
    d = np.sqrt(np.diag(N))
    if not np.all(np.isfinite(N)) or not np.all(d > 0):
        return None
    Nn = N / np.outer(d, d)
    if np.linalg.eigvalsh(Nn)[0] < 1e-12:
        return None
    C = np.linalg.inv(Nn) / np.outer(d, d) * sigma_px ** 2  # order rx ry rz tx ty tz
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)  # dp = dt
    A[3:, :3] = left_jacobian_so3(c.rvec)  # dr = J_l d rvec
    C = A @ C @ A.T
    return 0.5 * (C + C.T)


# ---------------------------------------------------------------------------
# frames


def _frames(video, fps_hz):
    """Yield ``(t_s, image)`` from a path, a VideoSource / iterable of Frames, or an (n, h, w) array."""
    if isinstance(video, (str, os.PathLike)):
        from ..io import open_video

        src = open_video(video, fps_hz=fps_hz)
        total = src.n_frames
        return total, ((f.t_s, f.image) for f in src)
    if isinstance(video, np.ndarray):
        if video.ndim not in (3, 4):
            raise OptivibError(f"video: expected an (n_frames, height, width) array, got shape {video.shape}")
        rate = 1.0 if fps_hz is None else _positive("--fps", fps_hz)
        return video.shape[0], ((k / rate, video[k]) for k in range(video.shape[0]))
    total = getattr(video, "n_frames", None)
    if fps_hz is not None:
        rate = _positive("--fps", fps_hz)
        return total, (((getattr(f, "index", k)) / rate, f.image) for k, f in enumerate(video))
    return total, ((f.t_s, f.image) for f in video)


def _to_gray(image, mapping):
    import cv2

    from ..detect._checkerboard import uint8_mapping

    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3:
        img = cv2.cvtColor(img.astype(np.uint8), cv2.COLOR_BGR2GRAY)
    if mapping[0] is None:
        mapping[0] = uint8_mapping(img)
    return np.ascontiguousarray(mapping[0](img))


# ---------------------------------------------------------------------------
# public


def marker_poses(video, camera, *, marker: str = "checkerboard", board=None, square_mm: float | None = None,
                 marker_mm: float | None = None, dictionary: str | None = None, marker_id: int | None = None,
                 fps_hz: float | None = None, corner_sigma_px: float | None = None,
                 decisive_ratio: float = 2.0, decisive_chi2: float = 9.0, ambiguous_rot_ratio: float = 0.5,
                 progress: Callable[[int, int | None], None] | None = None) -> Trajectory:
    """6-DOF pose of a planar marker in every frame, with the planar flip resolved and a covariance.

    Per frame:

    1. detect the marker's points: checkerboard inner corners (optivib's
       :func:`~optivib.detect.find_checkerboard`), ChArUco corners
       (``cv2.aruco.CharucoDetector``) or the 4 corners of one ArUco /
       AprilTag marker (``cv2.aruco.ArucoDetector``, sub-pixel corner refinement);
    2. solve PnP with IPPE [1]_ (``cv2.solvePnPGeneric``; ``SOLVEPNP_IPPE_SQUARE``
       for a single square marker, ``SOLVEPNP_IPPE`` for boards), keeping
       **both** solutions of the planar two-fold ambiguity, and refine each
       with Levenberg-Marquardt (``cv2.solvePnPRefineLM``) through the full
       camera model (distortion included);
    3. choose between them (below);
    4. covariance ``sigma^2 (J^T J)^-1`` with ``J`` the ``2n x 6`` Jacobian of
       the projected points with respect to ``(rvec, t)`` from
       ``cv2.projectPoints``, converted to the :class:`Trajectory`'s
       ``(dp, dr)`` with ``dr = J_l(rvec) d rvec`` (:func:`left_jacobian_so3`).

    Choosing the solution.  With ``sse_a <= sse_b`` the squared reprojection
    errors of the two refined solutions (px^2) the lower-error one is
    *decisive* if both ``rms_b / rms_a >= decisive_ratio`` and
    ``(sse_b - sse_a) / sigma^2 >= decisive_chi2``: the ratio alone is not
    enough for a 4-corner marker, whose residual has 2 degrees of freedom, so
    two noise-level errors often differ by a large factor.  Otherwise the
    choice is by temporal consistency: the solution whose rotation is closest
    to the last accepted pose.  Each run of consecutive frames with the marker
    is anchored at its frame with the most decisive error difference (for a
    run whose frames are all alike, its first frame), where the lower-error
    solution is taken, and resolved from there forwards and backwards in time.
    A frame whose two solutions are about equally close to the last accepted
    rotation (the closer one not within ``ambiguous_rot_ratio`` times the
    other's angle) is ``ambiguous``: the motion since the last accepted frame
    is comparable to the flip.  Both solutions of every frame are kept in
    ``meta`` (``alt_position_m``, ``alt_quat_xyzw``).

    Corner-noise model.  One isotropic standard deviation ``sigma`` (px, per
    coordinate) for every corner of the record: ``corner_sigma_px`` if given,
    else pooled from the residuals of all accepted frames,
    ``sigma^2 = sum(sse) / sum(2 n - 6)``; per-frame residuals of a 4-corner
    marker (2 degrees of freedom) are too few to scale its own covariance.
    The value used is ``meta["corner_sigma_px"]``.

    Parameters
    ----------
    video : str, path-like, VideoSource, iterable of Frame, or (n, h, w) ndarray
        Anything :func:`optivib.io.open_video` opens (a video, a folder of
        images, a ``.npy`` stack), its result, or an array of frames.
    camera : CameraModel
        Intrinsics and distortion (``camera_matrix``, ``dist_coeffs``).
    marker : {"checkerboard", "charuco", "aruco", "apriltag"}
    board : (cols, rows) or "COLSxROWS"
        Checkerboard: inner corners.  ChArUco: squares (as ``cv2.aruco.CharucoBoard``).
    square_mm : float
        Checkerboard / ChArUco: side of one square, mm.
    marker_mm : float
        ArUco / AprilTag: side of the marker's black square (outer edge), mm;
        ChArUco: side of the markers inside the squares.
    dictionary : str or None
        ``cv2.aruco`` dictionary name; default ``DICT_4X4_50`` (aruco,
        charuco) or ``DICT_APRILTAG_36h11`` (apriltag).
    marker_id : int or None
        ArUco / AprilTag: the marker to follow; None: the lowest id in the
        first frame where any marker is seen.
    fps_hz : float or None
        Frame-rate override, Hz (arrays without it: 1 Hz).
    corner_sigma_px : float or None
        Corner noise, px (see above).
    decisive_ratio, decisive_chi2, ambiguous_rot_ratio : float
        Thresholds of the choice (see above).
    progress : callable or None
        ``progress(done, total)`` after each frame (``total`` may be None).

    Returns
    -------
    Trajectory
        ``frame="camera"``, ``name="marker"``, ``cov`` ``(n, 6, 6)`` in the
        order ``x, y, z, rx, ry, rz`` (m, rad; NaN where invalid).  ``reason``
        is ``ok``, ``not_found`` (marker not detected, fewer than 4 corners or
        degenerate PnP) or ``ambiguous``.  ``meta`` holds ``reproj_rms_px``,
        ``n_points``, ``error_ratio`` (``rms_b / rms_a``, inf with one
        solution), ``decisive``, ``corner_sigma_px``, ``marker``, ``marker_id``,
        ``alt_position_m``, ``alt_quat_xyzw`` (the other solution) and
        ``chose_higher_error`` (True where consistency overruled the lower error).

    Raises
    ------
    OptivibError
        Unknown marker kind or dictionary, missing or non-positive sizes, a
        bad camera, or a video that cannot be read.

    Notes
    -----
    The covariance is first order and leaves out the intrinsics' uncertainty
    (a common systematic error of the whole record).  For a small, nearly
    fronto-parallel marker the rotation is poorly determined and its error
    distribution is far from Gaussian; the flip rule above keeps it on one
    branch but cannot tell which branch is right when no frame is decisive.

    References
    ----------
    .. [1] Collins, T., Bartoli, A. (2014). Infinitesimal plane-based pose
       estimation. IJCV 109(3), 252-286. https://doi.org/10.1007/s11263-014-0725-5
    .. [2] Mäkinen, P. et al. Redundant TCP pose estimation of long-reach
       manipulators (SLAM and marker tracking).
    """
    import cv2
    from scipy.spatial.transform import Rotation

    K, D = _camera_arrays(camera)
    kind, detector = _make_detector(marker, board, square_mm, marker_mm, dictionary, marker_id)
    if corner_sigma_px is not None:
        corner_sigma_px = _positive("--corner-sigma", corner_sigma_px)
    total, frames = _frames(video, fps_hz)

    # pass 1: detection and both refined solutions per frame
    t_list, cands, npts = [], [], []
    mapping = [None]
    for k, (t, image) in enumerate(frames):
        t_list.append(float(t))
        det = detector(_to_gray(image, mapping))
        c = []
        if det is not None and len(det[0]) >= _MIN_POINTS:
            obj, img = np.ascontiguousarray(det[0]), np.ascontiguousarray(det[1])
            c = _candidates(cv2, obj, img, K, D, detector.square)
            npts.append(len(obj))
        else:
            npts.append(0)
        cands.append(c)
        if progress is not None:
            progress(k + 1, total)
    n = len(t_list)
    npts = np.asarray(npts, int)
    found = np.array([len(c) > 0 for c in cands], bool)
    dof = 2 * npts - 6

    def pooled(sel, sse):
        d = int(np.sum(dof[sel]))
        return float(np.sqrt(np.sum(sse[sel]) / d)) if d > 0 else float("nan")

    chosen_sse = np.array([c[0].sse if c else np.nan for c in cands])
    sigma = corner_sigma_px if corner_sigma_px is not None else pooled(found & (dof > 0), chosen_sse)
    if not np.isfinite(sigma) or sigma <= 0:
        sigma = 1e-3  # noise-free data (or only 4-point frames without dof): tiny but positive

    ratio = np.full(n, np.nan)
    gain = np.full(n, -np.inf)  # chi2 difference of decisive frames
    decisive = np.zeros(n, bool)
    for k, c in enumerate(cands):
        if len(c) == 1:
            ratio[k], decisive[k], gain[k] = np.inf, True, np.inf
        elif len(c) >= 2:
            ea, eb = c[0].sse, c[1].sse
            ratio[k] = np.sqrt(eb / ea) if ea > 0 else np.inf
            dchi2 = (eb - ea) / sigma ** 2
            gain[k] = dchi2
            decisive[k] = ratio[k] >= decisive_ratio and dchi2 >= decisive_chi2

    # pass 2: resolve the flip per run of consecutive detections
    choice = np.full(n, -1)  # index into cands[k]; -1 not found / ambiguous
    ambiguous = np.zeros(n, bool)
    k = 0
    while k < n:
        if not found[k]:
            k += 1
            continue
        end = k
        while end < n and found[end]:
            end += 1
        run = np.arange(k, end)
        anchor = int(run[np.argmax(gain[run])])
        choice[anchor] = 0
        for order in (range(anchor + 1, end), range(anchor - 1, k - 1, -1)):
            ref = cands[anchor][0].R
            for j in order:
                c = cands[j]
                if decisive[j]:
                    choice[j] = 0
                else:
                    da, db = _angle(c[0].R, ref), _angle(c[1].R, ref)
                    close, far = (0, 1) if da <= db else (1, 0)
                    dc, dfar = min(da, db), max(da, db)
                    if dc > ambiguous_rot_ratio * dfar:
                        ambiguous[j] = True
                        continue
                    choice[j] = close
                ref = c[choice[j]].R
        k = end

    ok = choice >= 0
    chosen_sse = np.array([cands[k][choice[k]].sse if ok[k] else np.nan for k in range(n)])
    if corner_sigma_px is None:
        s2 = pooled(ok & (dof > 0), chosen_sse)
        if np.isfinite(s2) and s2 > 0:
            sigma = s2

    pos = np.full((n, 3), np.nan)
    quat = np.full((n, 4), np.nan)
    alt_pos = np.full((n, 3), np.nan)
    alt_quat = np.full((n, 4), np.nan)
    cov = np.full((n, 6, 6), np.nan)
    rms = np.full(n, np.nan)
    reason = np.array(["not_found"] * n, dtype=object)
    reason[ambiguous] = "ambiguous"

    def q_of(R):
        q = Rotation.from_matrix(R).as_quat()
        return -q if q[3] < 0 else q

    for k in range(n):
        c = cands[k]
        if ambiguous[k] or ok[k]:
            i = choice[k] if ok[k] else 0
            if len(c) > 1:
                alt_pos[k] = c[1 - i].t
                alt_quat[k] = q_of(c[1 - i].R)
        if not ok[k]:
            continue
        s = c[choice[k]]
        C = _covariance(s, sigma)
        if C is None:
            ok[k] = False
            continue
        pos[k], quat[k], cov[k] = s.t, q_of(s.R), C
        rms[k] = np.sqrt(s.sse / npts[k])
        reason[k] = "ok"
    if not ok.any():
        logger.warning("marker (%s) not found in any of %d frames", kind, n)
    elif (~ok).any():
        logger.info("marker pose: %d of %d frames valid (%d not found, %d ambiguous)", int(ok.sum()), n,
                    int(np.sum(reason == "not_found")), int(ambiguous.sum()))
    meta = {"reproj_rms_px": rms, "n_points": npts, "error_ratio": ratio, "decisive": decisive,
            "corner_sigma_px": float(sigma), "marker": kind,
            "marker_id": getattr(detector, "marker_id", None), "alt_position_m": alt_pos,
            "alt_quat_xyzw": alt_quat, "chose_higher_error": ok & (choice == 1)}
    return Trajectory(t_s=np.asarray(t_list, float), position_m=pos, quat_xyzw=quat, valid=ok, reason=reason,
                      frame="camera", name="marker", cov=cov, meta=meta)


def render_planar_marker(texture, pixel_m: float, R, t_m, camera, image_shape, *, supersample: int = 8,
                         background: float = 128.0) -> np.ndarray:
    """Perspective image (float, grey levels) of a planar texture at a known pose: exact homography, box-filtered.

    Texture pixel ``(u, v)`` (centre, integers) is the marker-frame point
    ``((u - u0) * pixel_m, (v - v0) * pixel_m, 0)`` with ``(u0, v0)`` the
    texture's centre, so a marker image centred in the texture has the
    optivib marker frame.  The image is warped with the homography
    ``K [r1 r2 t]`` at ``supersample`` times the resolution
    (``cv2.warpPerspective``, bilinear) and reduced with ``cv2.resize``
    (``INTER_AREA``): nearly, but not exactly, the pixel-integrated image.
    Distortion is ignored (a homography cannot carry it).  For test data.
    """
    import cv2

    K = np.asarray(camera.camera_matrix, float) if hasattr(camera, "camera_matrix") else np.asarray(camera, float)
    tex = np.asarray(texture, np.float32)
    ht, wt = tex.shape
    u0, v0 = (wt - 1) / 2.0, (ht - 1) / 2.0
    A = np.array([[pixel_m, 0, -u0 * pixel_m], [0, pixel_m, -v0 * pixel_m], [0, 0, 1.0]])
    R = np.asarray(R, float)
    H = K @ np.column_stack([R[:, 0], R[:, 1], np.asarray(t_m, float).ravel()]) @ A
    ss = int(supersample)
    S = np.array([[ss, 0, (ss - 1) / 2.0], [0, ss, (ss - 1) / 2.0], [0, 0, 1.0]])
    h, w = image_shape
    big = cv2.warpPerspective(tex, S @ H, (w * ss, h * ss), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=float(background))
    return cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)
