"""Result objects of the tracking stage."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._reason import Reason

__all__ = ["Reason", "Tracks"]


@dataclass(frozen=True)
class Tracks:
    """Tracked marker: its points and the whole target, per frame.

    Displacements are relative to the reference: for a checkerboard the
    *reference template* (see :func:`optivib.track.track_checkerboard`),
    aligned to the reference frame; for a circle its centre in the frame
    where it was acquired (:func:`optivib.track.track_circles`).  Positions
    are ``ref + displacement``.  A circle has one point, its centre.

    Attributes
    ----------
    target : str
        Name of the target.
    frame : (n_frames,) int ndarray
        Frame numbers in the source.
    t_s : (n_frames,) ndarray
        Timestamps, s.
    point_ref_xy_px : (n_points, 2) ndarray
        Reference position of each point (corner), px.
    point_dxy_px : (n_frames, n_points, 2) ndarray
        Displacement of each point, px (NaN when invalid).
    point_sigma_px : (n_frames, n_points) ndarray
        Standard deviation of each coordinate of the point, px
        (``sqrt(trace(cov) / 2)``).
    point_valid : (n_frames, n_points) bool ndarray
    point_reason : (n_frames, n_points) int ndarray of :class:`Reason`
    target_ref_xy_px : (2,) ndarray
        Reference position of the target (centroid of its points), px.
    target_dxy_px : (n_frames, 2) ndarray
        Displacement of the whole target, px.
    target_cov_px2 : (n_frames, 2, 2) ndarray
        Its covariance, px^2.
    target_valid : (n_frames,) bool ndarray
    target_reason : (n_frames,) int ndarray of :class:`Reason`
    board_size : (int, int) or None
        Inner corners ``(cols, rows)`` (checkerboard only).
    square_px : float
        Mean square side in the reference frame, px (checkerboard only, else NaN).
    truncated : bool
        The video ended early (see ``truncation_message``).
    settings : dict
        Settings actually used.
    kind : {"checkerboard", "circle"}
    ellipse_px : (n_frames, 5) ndarray or None
        Circle: the adjusted ellipse per frame ``(x0, y0, a, b, phi)``, px and rad.
    ellipse_sigma : (n_frames, 5) ndarray or None
        Their standard deviations (phi's NaN when it is undetermined: a circle).
    """

    target: str
    frame: np.ndarray
    t_s: np.ndarray
    point_ref_xy_px: np.ndarray
    point_dxy_px: np.ndarray
    point_sigma_px: np.ndarray
    point_valid: np.ndarray
    point_reason: np.ndarray
    target_ref_xy_px: np.ndarray
    target_dxy_px: np.ndarray
    target_cov_px2: np.ndarray
    target_valid: np.ndarray
    target_reason: np.ndarray
    board_size: tuple[int, int] | None = None
    square_px: float = float("nan")
    truncated: bool = False
    truncation_message: str = ""
    settings: dict = field(default_factory=dict)
    kind: str = "checkerboard"
    ellipse_px: np.ndarray | None = None
    ellipse_sigma: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return int(self.frame.size)

    @property
    def n_points(self) -> int:
        return int(self.point_ref_xy_px.shape[0])

    @property
    def point_xy_px(self) -> np.ndarray:
        """Point positions ``(n_frames, n_points, 2)``, px."""
        return self.point_ref_xy_px[None] + self.point_dxy_px

    @property
    def target_xy_px(self) -> np.ndarray:
        """Target positions ``(n_frames, 2)``, px."""
        return self.target_ref_xy_px[None] + self.target_dxy_px

    @property
    def target_sigma_px(self) -> np.ndarray:
        """Standard deviation per coordinate of the target position, ``sqrt(trace(cov) / 2)``, px."""
        return np.sqrt(np.trace(self.target_cov_px2, axis1=1, axis2=2) / 2.0)

    @property
    def fps_hz(self) -> float:
        """Mean frame rate from the timestamps, Hz (NaN for fewer than 2 frames)."""
        if self.t_s.size < 2:
            return float("nan")
        return float((self.t_s.size - 1) / (self.t_s[-1] - self.t_s[0]))
