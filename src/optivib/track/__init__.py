"""Tracking: drift-free marker tracking with per-sample uncertainty."""

from ._checkerboard import track_checkerboard
from ._circles import track_circles
from ._features import group_points, track_features
from ._result import Reason, Tracks

__all__ = ["Reason", "Tracks", "group_points", "track_checkerboard", "track_circles", "track_features"]
