"""Time alignment of measurement streams from their motion, and vision-versus-reference comparison.

:func:`estimate_offset` finds the clock offset (and optionally a linear
drift) between two streams of the same motion sampled at different rates,
e.g. a 60 Hz camera against 1000 Hz encoders or a 500 Hz IMU;
:func:`apply_offset` maps the second stream's times onto the first one's
clock; :func:`compare_series` puts a reference onto the vision times and
summarises their difference.

Convention: ``t_b_aligned = t_b + offset_s + drift * (t_b - t_ref_s)``.
"""

from ._offset import Comparison, TimeOffset, apply_offset, compare_series, estimate_offset

__all__ = ["Comparison", "TimeOffset", "apply_offset", "compare_series", "estimate_offset"]
