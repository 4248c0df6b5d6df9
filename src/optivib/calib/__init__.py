"""Camera calibration (Zhang's method via OpenCV), the camera model file, and the angular
resolution of a telescope camera from known telescope rotations."""

from ._angular import (AngularAxisFit, AngularCalibration, AngularTable, LineFit, ResolutionTest, calibrate_angular,
                       read_angular_table, resolution_test, york_fit)
from ._camera import STD_INTRINSICS_NAMES, CameraModel
from ._zhang import CalibrationResult, calibrate_camera, calibrate_from_corners, calibration_flags

__all__ = ["AngularAxisFit", "AngularCalibration", "AngularTable", "LineFit", "ResolutionTest", "calibrate_angular",
           "read_angular_table", "resolution_test", "york_fit", "CalibrationResult", "CameraModel",
           "STD_INTRINSICS_NAMES", "calibrate_camera", "calibrate_from_corners", "calibration_flags"]
