"""Marker detection: checkerboards and circular targets (with the ellipse adjustment behind them)."""

from ._checkerboard import CheckerboardDetection, checkerboard_object_points, find_checkerboard, parse_board
from ._circles import CircleDetection, find_circles
from ._ellipse import Ellipse, EllipseError, EllipseFit, ellipse_distance, fit_ellipse_direct, fit_ellipse_gh

__all__ = ["CheckerboardDetection", "checkerboard_object_points", "find_checkerboard", "parse_board",
           "CircleDetection", "find_circles",
           "Ellipse", "EllipseError", "EllipseFit", "ellipse_distance", "fit_ellipse_direct", "fit_ellipse_gh"]
