"""Contact sensors: time-stamped sensor tables (IMU, joint encoders) and IMU vibration displacement.

* :func:`read_sensor_table` reads a CSV or Parquet table, checks the time
  stamps and converts every channel to SI units (:class:`SensorTable`).
* :func:`static_interval` finds (or checks) the interval in which the IMU
  stood still and gives the mean specific force there (:class:`StaticInit`).
* :func:`integrate_displacement` turns acceleration into vibration
  displacement by a zero-phase Butterworth band-pass and double integration
  in the frequency domain (Yang et al., Section 4, Eq. 7-8);
  :func:`integrate_time_domain` integrates in the time domain for comparison
  (:class:`ImuVibration`).
* :func:`rotate_to_world`, :func:`mount_rotation` and
  :func:`orientation_from_quaternions` rotate the measured axes into the
  world frame when the IMU rotates with the boom.
"""

from ._imu import (ImuVibration, StaticInit, integrate_displacement, integrate_time_domain, mount_rotation,
                   orientation_from_quaternions, rotate_to_world, static_interval)
from ._table import STANDARD_GRAVITY_M_S2, SensorTable, read_sensor_table, unit_factor

__all__ = ["STANDARD_GRAVITY_M_S2", "ImuVibration", "SensorTable", "StaticInit", "integrate_displacement",
           "integrate_time_domain", "mount_rotation", "orientation_from_quaternions", "read_sensor_table",
           "rotate_to_world", "static_interval", "unit_factor"]
