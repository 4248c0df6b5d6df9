"""Link to the total station (Leica GeoCOM) beside the video: angles, tilt and distance.

An image-assisted total station (IATS) films the structure through its
telescope; its own sensors say whether the instrument stayed put while it
did (Ehrhart & Lienhart, Section 2): the telescope angles Hz and V (20 Hz on
an MS50, 1"), the compensator's cross and length tilt (4 Hz, 0.5") and the
EDM slope distance ``d`` (2 mm + 2 ppm), which turns an image angle into a
length, ``b = d tan(beta)``.

* :func:`connect` opens a GeoCOM line (``socket://host:port`` or a serial
  device) through geocompy and pyserial and returns a :class:`TotalStation`
  with :meth:`~TotalStation.read_angles` and
  :meth:`~TotalStation.measure_distance` (SI units, host timestamps);
* :func:`record_station` polls it beside the video and writes
  ``station.csv`` + ``station.json``; :func:`load_station_log` reads them
  back as a :class:`StationLog` whose :meth:`~StationLog.stability` flags
  video times at which the instrument had turned or tilted;
* :class:`GeoComSimulator` is a scriptable instrument speaking the same
  protocol on loopback TCP or a pseudo-terminal, for tests and dry runs.

geocompy and pyserial come with the ``totalstation`` extra
(``pip install 'optivib[totalstation]'``); the simulator and the log reader
need neither.

Examples
--------
>>> from optivib.totalstation import GeoComSimulator, SimScenario, connect
>>> with GeoComSimulator(SimScenario(hz_rad=1.25, slope_distance_m=42.0)) as sim:
...     with connect(sim.address, timeout_s=1.0) as station:
...         hz_rad, v_rad, cross_tilt_rad, length_tilt_rad = station.read_angles()
...         d = station.measure_distance()
>>> round(hz_rad, 6), round(d.slope_distance_m, 3), station.info.name
(1.25, 42.0, 'MS50')
"""

from ._log import (DEFAULT_TILT_THRESHOLD_ARCSEC, DEFAULT_TURN_THRESHOLD_ARCSEC, STATION_COLUMNS, RecordSummary,
                   Stability, StationLog, load_station_log, record_station, sidecar_path)
from ._protocol import ARCSEC_RAD
from ._simulator import Fault, GeoComSimulator, SimReply, SimScenario
from ._station import (AngleReading, DistanceReading, InstrumentInfo, StationCommError, StationTimeoutError,
                       TotalStation, connect, rc_name)

__all__ = ["connect", "TotalStation", "AngleReading", "DistanceReading", "InstrumentInfo", "StationCommError",
           "StationTimeoutError", "rc_name",
           "record_station", "RecordSummary", "load_station_log", "StationLog", "Stability", "STATION_COLUMNS",
           "sidecar_path", "DEFAULT_TURN_THRESHOLD_ARCSEC", "DEFAULT_TILT_THRESHOLD_ARCSEC",
           "GeoComSimulator", "SimScenario", "SimReply", "Fault", "ARCSEC_RAD"]
