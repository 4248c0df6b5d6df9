"""Signal analysis of displacement series: loading, spectra, peak frequencies and damping.

Everything takes an explicit sampling rate ``fs_hz`` (or uniform times ``t_s``) and treats time as axis 0.
"""

from ._damping import Damping, estimate_damping
from ._peaks import Peaks, find_peaks
from ._per_point import (OperatingShape, PerPointSpectra, PointSpectrum, operating_deflection_shape,
                         per_point_spectra)
from ._series import Series, load_series, unit_from_column
from ._spectrum import Spectrum, amplitude_spectrum

__all__ = ["Damping", "OperatingShape", "Peaks", "PerPointSpectra", "PointSpectrum", "Series", "Spectrum",
           "amplitude_spectrum", "estimate_damping", "find_peaks", "load_series", "operating_deflection_shape",
           "per_point_spectra", "unit_from_column"]
