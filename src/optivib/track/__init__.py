"""Tracking: drift-free marker tracking with per-sample uncertainty.

Every tracker is a :class:`FrameTracker` (one frame at a time); :func:`run_trackers` runs trackers
over a recording, and ``track_*`` are the one-call forms.
"""

from ._checkerboard import CheckerboardTracker, track_checkerboard
from ._circles import CircleTracker, track_circles
from ._features import FeatureTracker, group_points, track_features
from ._pipeline import FrameTracker, run_trackers
from ._result import Reason, Tracks

__all__ = ["CheckerboardTracker", "CircleTracker", "FeatureTracker", "FrameTracker", "Reason", "Tracks",
           "group_points", "run_trackers", "track_checkerboard", "track_circles", "track_features"]
