"""Synthetic recordings with exact anti-aliasing and ground truth, and contact-sensor recordings of a boom (for tests, demo and benchmarks)."""

from ._boom import BoomMotion, sensor_recordings, solve_joint_step
from ._render import (CheckerboardTarget, CircleTarget, Rectangle, Scene, pixel_profile, render_disc,
                      render_rectangles, sinusoid, stationary)
from ._truth import TRUTH_COLUMNS, write_ground_truth, write_npy, write_video

__all__ = ["CheckerboardTarget", "CircleTarget", "Rectangle", "Scene", "pixel_profile", "render_disc",
           "render_rectangles", "sinusoid", "stationary", "TRUTH_COLUMNS", "write_ground_truth", "write_npy",
           "write_video", "BoomMotion", "sensor_recordings", "solve_joint_step"]
