"""The pinhole + distortion camera model and its ``camera.yaml`` file.

The file is written with :class:`cv2.FileStorage` (YAML 1.0, ``!!opencv-matrix``)
so OpenCV programs read it directly.  Keys::

    image_width, image_height          int, px
    camera_matrix                      3x3, px (fx, fy, cx, cy; x = column, y = row)
    distortion_coefficients            n x 1 (OpenCV order k1 k2 p1 p2 [k3 [k4 k5 k6 ...]])
    avg_reprojection_error             RMS reprojection error over all corners, px
    per_view_reprojection_errors       n_views x 1, RMS per view, px
    std_deviations_intrinsics          18 x 1 (OpenCV order fx fy cx cy k1 k2 p1 p2 k3 k4 k5 k6 s1..s4 tx ty)
    board_width, board_height          inner corners (cols, rows)
    square_size_mm                     float
    flags                              int, cv2.CALIB_* flags used
    subpix_window_px                   int, half-window of the corner refinement (cornerSubPix), px
    view_names                         string, ';'-separated file names of the views used
    skipped_views                      string, ';'-separated file names where the board was not found

OpenCV's pixel convention (centre of the top-left pixel at (0, 0)) is the
project's, so ``cx, cy`` need no half-pixel shift.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._errors import OptivibError

__all__ = ["CameraModel", "STD_INTRINSICS_NAMES"]

#: names of the entries of OpenCV's ``stdDeviationsIntrinsics``, in order
STD_INTRINSICS_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6",
                        "s1", "s2", "s3", "s4", "tau_x", "tau_y")


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics of a calibrated camera (OpenCV model).

    Attributes
    ----------
    camera_matrix : (3, 3) ndarray
        ``K`` in px.
    dist_coeffs : (n,) ndarray
        OpenCV distortion coefficients ``k1, k2, p1, p2[, k3, ...]``.
    image_shape : (int, int)
        ``(height, width)`` of the calibrated images, px.
    rms_px : float
        RMS reprojection error over all corners, px (NaN if unknown).
    per_view_rms_px : (n_views,) ndarray
        RMS reprojection error of each view, px.
    std_intrinsics : (18,) ndarray
        Standard deviation of each intrinsic parameter (see
        :data:`STD_INTRINSICS_NAMES`); NaN if unknown.
    view_names, skipped_views : tuple of str
        Views used, and views where the board was not found.
    board_size : (int, int) or None
        Inner corners ``(cols, rows)`` of the calibration board.
    square_size_mm : float
    flags : int
        ``cv2.CALIB_*`` flags used.
    subpix_window_px : int or None
        Half-window of the corners' sub-pixel refinement, px (None: not recorded, e.g. a file
        written by another program).
    """

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    image_shape: tuple[int, int]
    rms_px: float = float("nan")
    per_view_rms_px: np.ndarray = field(default_factory=lambda: np.zeros(0))
    std_intrinsics: np.ndarray = field(default_factory=lambda: np.full(18, np.nan))
    view_names: tuple[str, ...] = ()
    skipped_views: tuple[str, ...] = ()
    board_size: tuple[int, int] | None = None
    square_size_mm: float = float("nan")
    flags: int = 0
    subpix_window_px: int | None = None

    def __post_init__(self):
        K = np.asarray(self.camera_matrix, dtype=float)
        if K.shape != (3, 3):
            raise OptivibError(f"camera_matrix: expected a 3x3 matrix, got shape {K.shape}")
        object.__setattr__(self, "camera_matrix", K)
        object.__setattr__(self, "dist_coeffs", np.asarray(self.dist_coeffs, dtype=float).ravel())
        object.__setattr__(self, "per_view_rms_px", np.asarray(self.per_view_rms_px, dtype=float).ravel())
        object.__setattr__(self, "std_intrinsics", np.asarray(self.std_intrinsics, dtype=float).ravel())
        object.__setattr__(self, "image_shape", (int(self.image_shape[0]), int(self.image_shape[1])))

    # -- convenience ---------------------------------------------------------
    @property
    def fx(self) -> float:
        return float(self.camera_matrix[0, 0])

    @property
    def fy(self) -> float:
        return float(self.camera_matrix[1, 1])

    @property
    def cx(self) -> float:
        return float(self.camera_matrix[0, 2])

    @property
    def cy(self) -> float:
        return float(self.camera_matrix[1, 2])

    def std(self, name: str) -> float:
        """Standard deviation of one intrinsic parameter, e.g. ``std("fx")``."""
        return float(self.std_intrinsics[STD_INTRINSICS_NAMES.index(name)])

    # -- file I/O ------------------------------------------------------------
    def to_yaml(self, path: str | os.PathLike) -> None:
        """Write ``camera.yaml`` atomically (readable by ``cv2.FileStorage``)."""
        import cv2

        from ..io import atomic_path

        path = Path(path)
        if not path.parent.is_dir():
            raise OptivibError(f"{path}: output folder {path.parent} does not exist")
        with atomic_path(path) as tmp:
            fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
            if not fs.isOpened():
                raise OptivibError(f"{path}: cannot write")
            fs.write("image_width", int(self.image_shape[1]))
            fs.write("image_height", int(self.image_shape[0]))
            fs.write("camera_matrix", self.camera_matrix)
            fs.write("distortion_coefficients", self.dist_coeffs.reshape(-1, 1))
            fs.write("avg_reprojection_error", float(self.rms_px))
            if self.per_view_rms_px.size:
                fs.write("per_view_reprojection_errors", self.per_view_rms_px.reshape(-1, 1))
            fs.write("std_deviations_intrinsics", self.std_intrinsics.reshape(-1, 1))
            if self.board_size is not None:
                fs.write("board_width", int(self.board_size[0]))
                fs.write("board_height", int(self.board_size[1]))
            fs.write("square_size_mm", float(self.square_size_mm))
            fs.write("flags", int(self.flags))
            if self.subpix_window_px is not None:
                fs.write("subpix_window_px", int(self.subpix_window_px))
            fs.write("view_names", ";".join(self.view_names))
            fs.write("skipped_views", ";".join(self.skipped_views))
            fs.release()

    @classmethod
    def from_yaml(cls, path: str | os.PathLike) -> "CameraModel":
        """Read a ``camera.yaml`` written by :meth:`to_yaml` or by OpenCV's calibration sample.

        Raises
        ------
        OptivibError
            If the file is missing, unreadable, or lacks ``camera_matrix`` /
            ``distortion_coefficients`` / image size.
        """
        import cv2

        path = Path(path)
        if not path.is_file():
            raise OptivibError(f"{path}: camera file not found")
        try:
            fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        except cv2.error:
            raise OptivibError(f"{path}: not a readable OpenCV YAML/XML camera file") from None
        if not fs.isOpened():
            raise OptivibError(f"{path}: not a readable OpenCV YAML/XML camera file")
        try:
            def mat(key):
                node = fs.getNode(key)
                return None if node.empty() else node.mat()

            def num(key, default=float("nan")):
                node = fs.getNode(key)
                return default if node.empty() else node.real()

            def text(key):
                node = fs.getNode(key)
                return "" if node.empty() else node.string()

            K = mat("camera_matrix")
            if K is None:
                raise OptivibError(f"{path}: field 'camera_matrix' missing (expected a 3x3 matrix)")
            D = mat("distortion_coefficients")
            if D is None:
                raise OptivibError(f"{path}: field 'distortion_coefficients' missing")
            w, h = num("image_width"), num("image_height")
            if not (np.isfinite(w) and np.isfinite(h)):
                raise OptivibError(f"{path}: fields 'image_width'/'image_height' missing")
            per_view = mat("per_view_reprojection_errors")
            std = mat("std_deviations_intrinsics")
            bw, bh = num("board_width"), num("board_height")
            names = text("view_names")
            skipped = text("skipped_views")
            sq = num("square_size_mm")
            if not np.isfinite(sq):
                sq_m = num("square_size")  # OpenCV's calibration sample stores metres or board units
                sq = sq_m * 1000.0 if np.isfinite(sq_m) else float("nan")
            return cls(
                camera_matrix=K,
                dist_coeffs=D,
                image_shape=(int(h), int(w)),
                rms_px=float(num("avg_reprojection_error")),
                per_view_rms_px=np.zeros(0) if per_view is None else per_view,
                std_intrinsics=np.full(18, np.nan) if std is None else std,
                view_names=tuple(n for n in names.split(";") if n),
                skipped_views=tuple(n for n in skipped.split(";") if n),
                board_size=(int(bw), int(bh)) if np.isfinite(bw) and np.isfinite(bh) else None,
                square_size_mm=float(sq),
                flags=int(num("flags", 0)),
                subpix_window_px=(int(num("subpix_window_px")) if np.isfinite(num("subpix_window_px")) else None),
            )
        finally:
            fs.release()
