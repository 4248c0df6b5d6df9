"""Pixel -> world: scale, angular resolution or marker pose (PnP), with sigma propagated.

Three ways to turn the tracker's pixel output into lengths:

* :func:`scale_to_mm` -- a fixed object-space scale (mm/px);
* :func:`angular_to_mm` -- angular resolution and distance, ``b = d tan(beta)``
  (image-assisted total station);
* :func:`estimate_marker_poses` + :func:`marker_displacement` -- the full pose
  of a marker of known geometry seen by a calibrated camera.

:class:`Extrinsics` (``frame.yaml``) then maps camera-frame results to a
named world frame (:func:`to_world`, :func:`displacement_to_world`,
:func:`image_displacement_to_world`).  :func:`to_physical` applies the mode
the user chose to a whole :class:`optivib.track.Tracks`, and
:func:`relative_to_references` removes camera / instrument motion seen by
static reference targets.
"""

from ._compensate import relative_to_references
from ._convert import Displacement, to_physical
from ._frames import (Extrinsics, displacement_to_world, image_displacement_to_world, to_camera,
                      to_world)
from ._pnp import POSE_PARAMS, MarkerDisplacement, MarkerPoses, estimate_marker_poses, marker_displacement
from ._scale import ARCSEC_TO_RAD, angular_to_mm, scale_to_mm

__all__ = [
    "ARCSEC_TO_RAD", "POSE_PARAMS",
    "scale_to_mm", "angular_to_mm",
    "MarkerPoses", "MarkerDisplacement", "estimate_marker_poses", "marker_displacement",
    "Displacement", "to_physical", "relative_to_references",
    "Extrinsics", "to_world", "to_camera", "displacement_to_world", "image_displacement_to_world",
]
