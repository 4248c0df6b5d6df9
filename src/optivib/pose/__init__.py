"""6-DOF TCP pose (Mäkinen et al.): trajectories and their formats, marker pose from video, frame calibration,
conditioning (GMA on SO(3)), confidence-weighted fusion with fallback, error tables.

Quaternions are scalar-last ``(qx, qy, qz, qw)`` everywhere (SciPy's order, and TUM's).
"""

from ._calibrate import FrameFit, LeverArm, align_trajectories, apply_lever_arm, fit_similarity, icp, lever_arm
from ._errors_table import ErrorTable, errors_markdown, pose_errors
from ._formats import (read_euroc, read_kitti, read_motive_csv, read_pose_csv, read_trajectory, read_tum, write_kitti,
                       write_motive_csv, write_pose_csv, write_tum)
from ._fusion import (FusedPose, Weights, cov_trace_below, fuse, resample, rotation_error, weights_from_covariance,
                      weights_from_reference)
from ._gma import GMA_ALPHA, gma, gma_rotation, gma_trajectory
from ._marker import MARKER_KINDS, left_jacobian_so3, marker_dictionary, marker_poses, render_planar_marker
from ._online import OnlineFusion
from ._trajectory import Trajectory

__all__ = [
    "Trajectory",
    "read_tum", "write_tum", "read_kitti", "write_kitti", "read_motive_csv", "write_motive_csv",
    "read_pose_csv", "write_pose_csv", "read_euroc", "read_trajectory",
    "MARKER_KINDS", "marker_poses", "marker_dictionary", "left_jacobian_so3", "render_planar_marker",
    "FrameFit", "LeverArm", "fit_similarity", "align_trajectories", "icp", "lever_arm", "apply_lever_arm",
    "GMA_ALPHA", "gma", "gma_rotation", "gma_trajectory",
    "Weights", "FusedPose", "resample", "weights_from_reference", "weights_from_covariance", "fuse",
    "cov_trace_below", "rotation_error", "OnlineFusion",
    "ErrorTable", "pose_errors", "errors_markdown",
]
