"""Sensor fusion: vision displacement with an accelerometer (Kalman filter + RTS smoother).

Exports are listed explicitly, module by module, so that further fusion modules
(e.g. pose fusion) can be added next to this one.
"""

from ._imu_vision import FusedDisplacement, estimate_accel_noise, fuse_imu_vision, imu_only, vision_only

__all__ = ["FusedDisplacement", "estimate_accel_noise", "fuse_imu_vision", "imu_only", "vision_only"]
