"""Why a sample is invalid: shared by the trackers, the tables they are written to, and the geometry that
compensates them (a neutral module, so that ``io`` and ``geometry`` need not import ``track``)."""

from __future__ import annotations

from enum import IntEnum

__all__ = ["Reason"]


class Reason(IntEnum):
    """Why a tracked sample is invalid (``OK`` when it is valid).

    Written to the CSV files as the lower-case name (``"forward_backward"``).
    """

    OK = 0
    NOT_ACQUIRED = 1       #: marker not (yet, or no longer) found in this frame
    LK_FAILED = 2          #: pyramidal Lucas-Kanade lost the point
    FORWARD_BACKWARD = 3   #: forward-backward check failed (tracked back > threshold from start)
    OUT_OF_FRAME = 4       #: registration window leaves the image
    NOT_CONVERGED = 5      #: fine registration did not converge
    LOW_CORRELATION = 6    #: model and image disagree (occlusion, changed appearance)
    RESIDUAL = 7           #: residual far above the reference noise (partial occlusion, glare)
    INCONSISTENT = 8       #: fine estimate far from the coarse track
    TOO_FEW_POINTS = 9     #: target: fewer than half of its points valid
    TRUNCATED = 10         #: frame missing: the video ended early
    CENTER_SIGMA = 11      #: circle: the adjusted centre's sigma exceeds the quality threshold
    AMBIGUOUS = 12         #: circle: more than one candidate near the predicted position
    INSTRUMENT_MOVED = 13  #: the total station turned or tilted beyond the threshold (stability control)
    REFERENCE_INVALID = 14  #: motion compensation: a reference target is invalid in this frame
