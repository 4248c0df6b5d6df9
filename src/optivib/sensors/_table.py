"""Read a time-stamped sensor table (IMU, joint encoders, anything with a time column) into SI units.

A sensor table is a CSV (or Parquet) file with one row per sample: a time
column (``t_s`` by default) and one column per channel.  :func:`read_sensor_table`
checks the time stamps, converts every channel to SI units, flags impossible
samples and describes the sampling (rate, jitter, gaps), so that the
integration in :mod:`optivib.sensors._imu` and the kinematics downstream get
one checked, uniform kind of input.
"""

from __future__ import annotations

import logging
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._errors import OptivibError
from ..io._stamps import ns_stamps_s

__all__ = ["STANDARD_GRAVITY_M_S2", "SensorTable", "read_sensor_table", "unit_factor"]

logger = logging.getLogger(__name__)

#: standard gravity, m/s^2 (the ``g`` unit)
STANDARD_GRAVITY_M_S2 = 9.80665
#: a table needs at least this many rows
MIN_SAMPLES = 8
#: default plausibility limits: 50 g (MEMS accelerometers saturate at 2-200 g) and 50 rad/s (2865 deg/s)
MAX_ABS_ACCEL_M_S2 = 50.0 * STANDARD_GRAVITY_M_S2
MAX_ABS_RATE_RAD_S = 50.0
#: default: at most this fraction of the rows may be invalid
MAX_INVALID_FRACTION = 0.2

#: unit name as written -> (quantity, SI unit name, factor to SI)
_UNITS: dict[str, tuple[str, str, float]] = {
    "m/s2": ("accel", "m/s2", 1.0), "m/s^2": ("accel", "m/s2", 1.0), "m_s2": ("accel", "m/s2", 1.0),
    "mm/s2": ("accel", "m/s2", 1e-3), "g": ("accel", "m/s2", STANDARD_GRAVITY_M_S2),
    "rad/s": ("rate", "rad/s", 1.0), "rad_s": ("rate", "rad/s", 1.0),
    "deg/s": ("rate", "rad/s", math.pi / 180.0), "deg_s": ("rate", "rad/s", math.pi / 180.0),
    "rad": ("angle", "rad", 1.0), "deg": ("angle", "rad", math.pi / 180.0),
    "m": ("length", "m", 1.0), "mm": ("length", "m", 1e-3),
    "": ("none", "", 1.0), "1": ("none", "", 1.0),
}
_ACCEL_UNITS = ("m/s2", "g")
_RATE_UNITS = ("rad/s", "deg/s")
_ANGLE_UNITS = ("rad", "deg")
#: unit suffixes of column names (checked longest first): az_m_s2, ax_g, gx_deg_s, q1_rad, x_mm
_SUFFIXES = (("_m_s2", "m/s2"), ("_mm_s2", "mm/s2"), ("_rad_s", "rad/s"), ("_deg_s", "deg/s"),
             ("_rad", "rad"), ("_deg", "deg"), ("_mm", "mm"), ("_m", "m"), ("_g", "g"))
_ACCEL_NAME = re.compile(r"^(a|acc|accel)[_-]?([xyz]|[0-9])$", re.IGNORECASE)
_RATE_NAME = re.compile(r"^(g|gyr|gyro|w|omega)[_-]?([xyz]|[0-9])$", re.IGNORECASE)
_TIME_SUFFIX = {"_s": 1.0, "_ms": 1e-3, "_us": 1e-6, "_ns": 1e-9}
#: columns that are never channels
_NOT_CHANNELS = {"valid", "reason"}
_TRUE = {"1", "true", "yes", "1.0"}
_FALSE = {"0", "false", "no", "0.0"}
KINDS = ("imu", "encoder", "generic")


def unit_factor(unit: str) -> tuple[str, float]:
    """SI unit name and factor to SI of a unit name (``"g"`` -> ``("m/s2", 9.80665)``).

    >>> unit_factor("deg/s")
    ('rad/s', 0.017453292519943295)
    """
    key = str(unit).strip().replace("²", "2").replace(" ", "")
    if key not in _UNITS:
        raise OptivibError(f"unit {unit!r}: expected one of {', '.join(u for u in _UNITS if u not in ('1',))}")
    _, si, factor = _UNITS[key]
    return si, factor


@dataclass(frozen=True)
class SensorTable:
    """A sensor table in SI units: the result of :func:`read_sensor_table`.

    Attributes
    ----------
    path : str
        File read.
    t_s : (n,) ndarray of float64
        Time stamps, s, strictly increasing.
    channels : dict of str -> (n,) ndarray of float64
        Channel values in SI units (``units``), keyed by column name, in file order.
        Invalid samples keep their value (NaN where the cell was empty or NaN).
    units : dict of str -> str
        SI unit of each channel: ``"m/s2"``, ``"rad/s"``, ``"rad"``, ``"m"``, or
        ``""`` (read as given, not converted).
    valid : (n,) ndarray of bool
        False for a row with a NaN/empty/infinite channel value, a physically
        impossible value or ``valid = 0`` in the file.
    reason : (n,) ndarray of str
        ``"ok"``, ``"nan"`` (a channel is NaN, empty or infinite),
        ``"implausible"`` (\\|acceleration\\| or \\|angular rate\\| above the limit),
        ``"flagged"`` (the file's ``valid`` column is 0); the first that applies.
    fs_hz : float
        Sampling rate, ``1 / median(dt)``, Hz.
    jitter : float
        ``max |dt - median(dt)| / median(dt)`` over the intervals that are not gaps.
    gaps : tuple of (t0_s, t1_s)
        Intervals with ``dt > max_gap_factor * median(dt)`` (time stamps of the
        samples before and after the gap).
    kind : str
        ``"imu"``, ``"encoder"`` or ``"generic"`` (how the channel units were chosen).
    source_units : dict of str -> str
        Unit of each channel in the file (``"g"``, ``"deg/s"``, ...).
    time_column : str
        Name of the time column in the file.
    """

    path: str
    t_s: np.ndarray
    channels: dict
    units: dict
    valid: np.ndarray
    reason: np.ndarray
    fs_hz: float
    jitter: float
    gaps: tuple
    kind: str = "generic"
    source_units: dict = field(default_factory=dict)
    time_column: str = "t_s"

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def names(self) -> tuple[str, ...]:
        """Channel names in file order."""
        return tuple(self.channels)

    def column(self, name: str) -> np.ndarray:
        """Values of channel ``name`` in SI units (``name == time_column`` or ``"t_s"`` gives ``t_s``).

        Raises
        ------
        OptivibError
            Naming the file and listing the available columns, if there is no such channel.
        """
        if name in self.channels:
            return self.channels[name]
        if name in (self.time_column, "t_s"):
            return self.t_s
        raise OptivibError(f"{self.path}: no column {name!r}; available: "
                           f"{', '.join([self.time_column, *self.channels])}")

    def select(self, mask) -> "SensorTable":
        """The rows selected by ``mask`` (boolean (n,) or integer indices), with rate, jitter and gaps recomputed.

        Selecting with a time window, e.g. ``table.select((table.t_s >= 10) & (table.t_s < 20))``,
        or the valid rows, ``table.select(table.valid)`` (removing rows can create gaps).
        """
        idx = np.asarray(mask)
        if idx.dtype == bool:
            if idx.shape != self.t_s.shape:
                raise OptivibError(f"{self.path}: select mask has shape {idx.shape}, expected ({len(self)},)")
            idx = np.flatnonzero(idx)
        elif idx.dtype.kind in "iu":
            idx = np.sort(idx.ravel())
            if idx.size and (idx[0] < -len(self) or idx[-1] >= len(self)):
                raise OptivibError(f"{self.path}: select index out of range (table has {len(self)} rows)")
            idx = np.unique(np.where(idx < 0, idx + len(self), idx))
        else:
            raise OptivibError(f"{self.path}: select expects a boolean mask or integer row indices")
        if idx.size < 2:
            raise OptivibError(f"{self.path}: selection holds {idx.size} rows, at least 2 are needed")
        t = self.t_s[idx]
        fs_hz, jitter, gaps = _sampling(t, self._gap_factor)
        return SensorTable(path=self.path, t_s=t, channels={k: v[idx] for k, v in self.channels.items()},
                           units=dict(self.units), valid=self.valid[idx], reason=self.reason[idx],
                           fs_hz=fs_hz, jitter=jitter, gaps=gaps, kind=self.kind,
                           source_units=dict(self.source_units), time_column=self.time_column,
                           _gap_factor=self._gap_factor)

    # not part of the repr or of equality: the gap threshold used, kept for select()
    _gap_factor: float = field(default=5.0, repr=False, compare=False)


def _sampling(t: np.ndarray, max_gap_factor: float) -> tuple[float, float, tuple]:
    """``(fs_hz, jitter, gaps)`` of strictly increasing time stamps."""
    dt = np.diff(t)
    med = float(np.median(dt))
    is_gap = dt > max_gap_factor * med
    gaps = tuple((float(t[i]), float(t[i + 1])) for i in np.flatnonzero(is_gap))
    regular = dt[~is_gap]
    jitter = float(np.max(np.abs(regular - med)) / med) if regular.size else 0.0
    return 1.0 / med, jitter, gaps


def read_sensor_table(path: str | os.PathLike, *, channels=None, time_column: str = "t_s",
                      accel_unit: str = "m/s2", angle_unit: str = "deg", gyro_unit: str = "deg/s",
                      units: dict | None = None, max_gap_factor: float = 5.0, max_jitter: float = 0.2,
                      kind: str = "generic", max_abs_accel_m_s2: float = MAX_ABS_ACCEL_M_S2,
                      max_abs_rate_rad_s: float = MAX_ABS_RATE_RAD_S,
                      max_invalid_fraction: float = MAX_INVALID_FRACTION) -> SensorTable:
    """Read a CSV or Parquet sensor table, check it and convert it to SI units.

    Parameters
    ----------
    path : path
        ``.csv`` (comma-separated, header row) or ``.parquet``/``.pq`` (needs
        ``pyarrow``: ``pip install optivib[parquet]``), chosen by the suffix.
    channels : sequence of str, optional
        Columns to read, in this order.  Default: for ``kind="imu"`` the
        columns recognised as accelerations or angular rates (see Notes),
        otherwise every column except the time column, ``valid`` and
        ``reason``.  Columns not read are not parsed (they may hold text).
    time_column : str, default "t_s"
        Time column.  Its unit comes from the suffix: ``_s``, ``_ms``,
        ``_us``, ``_ns``; any other name is taken as seconds.
    accel_unit : {"m/s2", "g"}, default "m/s2"
        Unit of the acceleration columns (1 g = 9.80665 m/s^2).
    angle_unit : {"deg", "rad"}, default "deg"
        Unit of the angle columns (``kind="encoder"``).
    gyro_unit : {"deg/s", "rad/s"}, default "deg/s"
        Unit of the angular-rate columns.
    units : dict of str -> str, optional
        Unit of individual columns, overriding every rule below, e.g.
        ``{"acc_vertical": "g", "boom": "deg"}``.  Units: ``m/s2`` (also
        ``m/s^2``), ``mm/s2``, ``g``, ``rad/s``, ``deg/s``, ``rad``,
        ``deg``, ``m``, ``mm``, or ``""`` (no unit: read as given).
    max_gap_factor : float, default 5.0
        An interval ``dt > max_gap_factor * median(dt)`` is a gap: recorded
        in ``gaps`` and logged as a warning.
    max_jitter : float, default 0.2
        ``jitter`` above this (fraction of the median interval) is logged as
        a warning.
    kind : {"generic", "imu", "encoder"}, default "generic"
        How the unit of a column without an entry in ``units`` is chosen (Notes).
    max_abs_accel_m_s2 : float, default 50 g
        An acceleration sample whose magnitude exceeds this is flagged
        ``"implausible"``.
    max_abs_rate_rad_s : float, default 50 rad/s
        Likewise for angular rates.
    max_invalid_fraction : float, default 0.2
        More invalid rows than this fraction is an error.

    Returns
    -------
    SensorTable

    Raises
    ------
    OptivibError
        One line naming the file, and the row (CSV: ``line N`` of the file,
        header = line 1; Parquet: ``row N``, first data row = 1) and column
        where it applies: file missing or unreadable, no time column or no
        requested channel (lists the columns), a non-numeric cell, an empty
        or NaN time stamp, time stamps that decrease or repeat, an unknown
        unit, a column whose unit cannot be told (``kind="imu"``), fewer
        than 8 rows, or more than ``max_invalid_fraction`` invalid rows.

    Notes
    -----
    The unit of a column is, in this order of precedence:

    1. ``units[name]``;
    2. a unit suffix of the name: ``_m_s2`` and ``_mm_s2``, ``_g``
       (accelerations), ``_rad_s``, ``_deg_s`` (rates), ``_rad``, ``_deg``,
       ``_m``, ``_mm``; e.g. ``az_m_s2``, ``ax_g``, ``gyro_z_deg_s``, ``q1_deg``;
    3. by ``kind``:

       * ``"imu"`` and ``"generic"``: accelerations (``accel_unit``) are
         named ``a``/``acc``/``accel`` + an optional ``_`` + one axis letter
         or digit (``ax``, ``acc_y``, ``accelz``, ``a1``); angular rates
         (``gyro_unit``) ``g``/``gyr``/``gyro``/``w``/``omega`` + axis
         (``gx``, ``gyro_y``, ``wz``), case-insensitive.  For ``"imu"`` any
         other requested column is an error (give its unit in ``units``);
         for ``"generic"`` it is read as given (unit ``""``);
       * ``"encoder"``: every column is an angle in ``angle_unit``.

    A row is invalid (``valid`` False) when any channel read is NaN, empty
    or infinite (``"nan"``), an acceleration or rate exceeds the
    plausibility limit (``"implausible"``), or a ``valid`` column in the
    file is 0 (``"flagged"``).  Invalid rows are kept; their count is logged.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "imu.csv"
    >>> rows = ["t_s,ax,ay,az,gz"] + [f"{i / 500:.3f},0,0,1,{90 if i == 3 else 0}" for i in range(10)]
    >>> _ = p.write_text("\\n".join(rows) + "\\n")
    >>> tab = read_sensor_table(p, kind="imu", accel_unit="g")
    >>> tab.fs_hz, tab.units["az"], round(float(tab.column("az")[0]), 5), round(float(tab.column("gz")[3]), 4)
    (500.0, 'm/s2', 9.80665, 1.5708)
    """
    path = Path(path)
    if kind not in KINDS:
        raise OptivibError(f"kind {kind!r}: expected one of {', '.join(KINDS)}")
    for name, value, allowed in (("accel_unit", accel_unit, _ACCEL_UNITS), ("gyro_unit", gyro_unit, _RATE_UNITS),
                                 ("angle_unit", angle_unit, _ANGLE_UNITS)):
        key = str(value).strip().replace("²", "2")
        if key == "m/s^2":
            key = "m/s2"
        if key not in allowed:
            raise OptivibError(f"{name} {value!r}: expected {' or '.join(allowed)}")
    for name, value in (("max_gap_factor", max_gap_factor), ("max_jitter", max_jitter),
                        ("max_abs_accel_m_s2", max_abs_accel_m_s2), ("max_abs_rate_rad_s", max_abs_rate_rad_s)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise OptivibError(f"{name} {value!r}: expected a positive number")
    if not 0.0 <= max_invalid_fraction <= 1.0:
        raise OptivibError(f"max_invalid_fraction {max_invalid_fraction!r}: expected a fraction from 0 to 1")
    units = dict(units or {})
    if channels is not None:
        if isinstance(channels, str):
            channels = [channels]
        channels = list(dict.fromkeys(str(c) for c in channels))
        if not channels:
            raise OptivibError(f"{path}: channels is empty; name at least one column")

    reader = _reader(path)
    for name, u in reader.default_units.items():  # ROS joint positions are rad: unless the caller says otherwise
        units.setdefault(name, u)
    if time_column not in reader.header and reader.time_column:
        time_column = reader.time_column  # EuRoC / ROS: the time stamps have a fixed name
    header = reader.header
    if time_column not in header:
        raise OptivibError(f"{path}: no time column {time_column!r}; available: {', '.join(header)}")

    if channels is not None:
        missing = [c for c in channels if c not in header]
        if missing:
            raise OptivibError(f"{path}: no column {', '.join(repr(c) for c in missing)}; "
                               f"available: {', '.join(header)}")
    for name in units:
        if name not in header:
            raise OptivibError(f"{path}: units names column {name!r}, which is not in the file; "
                               f"available: {', '.join(header)}")

    # which columns, with which unit
    candidates = [h for h in header if h != time_column and h.lower() not in _NOT_CHANNELS]
    if channels is None:
        if kind == "imu":
            chosen = [h for h in candidates if _unit_of(h, units, kind, accel_unit, gyro_unit, angle_unit)
                      not in (None, "")]
            if not chosen:
                raise OptivibError(f"{path}: no acceleration or angular-rate column (ax, acc_y, gz, gyro_x, "
                                   f"az_m_s2, ...); columns: {', '.join(header)}; name them with channels= "
                                   "and units=")
        else:
            chosen = candidates
        if not chosen:
            raise OptivibError(f"{path}: no channel column besides {time_column!r}")
    else:
        if time_column in channels:
            raise OptivibError(f"{path}: {time_column!r} is the time column, not a channel")
        chosen = channels
    src_units: dict[str, str] = {}
    for name in chosen:
        u = _unit_of(name, units, kind, accel_unit, gyro_unit, angle_unit)
        if u is None:
            raise OptivibError(f"{path}: cannot tell the unit of column {name!r} in an IMU table (accelerations "
                               "are named ax/acc_x/..., rates gx/gyro_x/...); give it with units={...}")
        src_units[name] = u

    # time stamps
    reader.parse([time_column, *chosen])
    t = reader.floats(time_column)
    n = t.shape[0]
    if n < MIN_SAMPLES:
        raise OptivibError(f"{path}: {n} rows; at least {MIN_SAMPLES} samples are needed")
    suffix = next((s for s in sorted(_TIME_SUFFIX, key=len, reverse=True) if time_column.endswith(s)), None)
    t = t * (_TIME_SUFFIX[suffix] if suffix else 1.0)
    bad_t = np.flatnonzero(~np.isfinite(t))
    if bad_t.size:
        i = int(bad_t[0])
        raise OptivibError(f"{path} {reader.where(i)}: column {time_column!r} is {reader.cell(time_column, i)!r}; "
                           "expected a time stamp (a finite number)")
    dt = np.diff(t)
    back = np.flatnonzero(dt < 0)
    if back.size:
        i = int(back[0]) + 1
        raise OptivibError(f"{path} {reader.where(i)}: {time_column} = {reader.cell(time_column, i)} is earlier than "
                           f"the previous row ({reader.cell(time_column, i - 1)}); expected increasing time stamps")
    dup = np.flatnonzero(dt == 0)
    if dup.size:
        i = int(dup[0]) + 1
        raise OptivibError(f"{path} {reader.where(i)}: duplicated time stamp {time_column} = "
                           f"{reader.cell(time_column, i)} (same as the previous row); "
                           f"{dup.size} duplicated in all")

    # channels, in SI, with plausibility flags
    reason = np.full(n, "ok", dtype=object)
    nan_row = np.zeros(n, bool)
    bad_row = np.zeros(n, bool)
    values: dict[str, np.ndarray] = {}
    si_units: dict[str, str] = {}
    for name in chosen:
        quantity, si, factor = _UNITS[src_units[name]]
        v = reader.floats(name) * factor
        values[name] = v
        si_units[name] = si
        finite = np.isfinite(v)
        nan_row |= ~finite
        if quantity == "accel":
            bad_row |= finite & (np.abs(v) > max_abs_accel_m_s2)
        elif quantity == "rate":
            bad_row |= finite & (np.abs(v) > max_abs_rate_rad_s)
    flagged = reader.valid_flags()
    valid = ~(nan_row | bad_row)
    if flagged is not None:
        valid &= flagged
        reason[~flagged] = "flagged"
    reason[bad_row] = "implausible"
    reason[nan_row] = "nan"
    reason = reason.astype(str)

    n_bad = int(np.count_nonzero(~valid))
    if n_bad:
        counts = ", ".join(f"{r}: {int(np.count_nonzero(reason == r))}" for r in ("nan", "implausible", "flagged")
                           if np.any(reason == r))
        if n_bad > max_invalid_fraction * n:
            first = int(np.flatnonzero(~valid)[0])
            raise OptivibError(f"{path}: {n_bad} of {n} rows ({100.0 * n_bad / n:.1f} %) are invalid ({counts}; "
                               f"first at {reader.where(first)}); at most {100.0 * max_invalid_fraction:.0f} % "
                               "are accepted")
        logger.warning("%s: %d of %d rows invalid (%s)", path, n_bad, n, counts)

    fs_hz, jitter, gaps = _sampling(t, max_gap_factor)
    if gaps:
        longest = max(gaps, key=lambda g: g[1] - g[0])
        logger.warning("%s: %d gaps in the time stamps (dt > %g x the median %.6g s); the longest %.6g s "
                       "from t = %.6g s", path, len(gaps), max_gap_factor, 1.0 / fs_hz,
                       longest[1] - longest[0], longest[0])
    if jitter > max_jitter:
        logger.warning("%s: irregular sampling: time-stamp jitter %.1f %% of the median interval %.6g s "
                       "(more than %.0f %%)", path, 100.0 * jitter, 1.0 / fs_hz, 100.0 * max_jitter)
    return SensorTable(path=str(path), t_s=t, channels=values, units=si_units, valid=valid, reason=reason,
                       fs_hz=fs_hz, jitter=jitter, gaps=gaps, kind=kind, source_units=src_units,
                       time_column=time_column, _gap_factor=float(max_gap_factor))


def _norm_unit(u: str) -> str:
    key = str(u).strip().replace("²", "2").replace(" ", "")
    return "m/s2" if key in ("m/s^2", "m_s2") else key


def _unit_of(name: str, units: dict, kind: str, accel_unit: str, gyro_unit: str, angle_unit: str) -> str | None:
    """Unit (a key of ``_UNITS``) of column ``name``; None when it cannot be told (IMU table)."""
    if name in units:
        u = _norm_unit(units[name])
        if u not in _UNITS:
            raise OptivibError(f"units[{name!r}] = {units[name]!r}: expected one of "
                               f"{', '.join(k for k in _UNITS if k not in ('1', 'm/s^2', 'm_s2', 'rad_s', 'deg_s'))}")
        return u
    low = name.lower()
    for suffix, u in _SUFFIXES:
        if low.endswith(suffix) and len(low) > len(suffix):
            return u
    if kind == "encoder":
        return _norm_unit(angle_unit)
    if _ACCEL_NAME.match(name):
        return _norm_unit(accel_unit)
    if _RATE_NAME.match(name):
        return _norm_unit(gyro_unit)
    return None if kind == "imu" else ""


def _reader(path: Path) -> "_Columns":
    """The column reader of ``path``: ``BAG#TOPIC`` (ROS), Parquet by suffix, EuRoC CSV by its header, CSV."""
    from ..io._rosbag import split_ros_spec

    ros = split_ros_spec(path)
    if ros is not None:
        return _RosColumns(*ros)
    if path.suffix.lower() in (".parquet", ".pq"):
        return _ParquetColumns(path)
    csv = _CsvColumns(path)
    if csv.header and csv.header[0].lstrip().startswith("#timestamp"):
        return _EurocColumns(csv)
    return csv


class _Columns:
    """What the CSV and Parquet column readers share: a unique header, and the optional ``valid`` column."""

    path: Path
    header: list
    default_units: dict = {}
    time_column: str | None = None

    def _check_unique_header(self) -> None:
        dups = sorted({h for h in self.header if self.header.count(h) > 1})
        if dups:
            raise OptivibError(f"{self.path}: column {', '.join(map(repr, dups))} appears more than once in the header")

    def parse(self, names) -> None:
        """Convert the columns ``names`` to numbers in one pass where the format allows it (CSV)."""

    def valid_flags(self) -> np.ndarray | None:
        """The file's ``valid`` column (any case) as booleans, or None without one."""
        name = next((h for h in self.header if h.lower() == "valid"), None)
        if name is None:
            return None
        from ..io._csvfile import match_words

        values = self._raw(name)
        out, bad = match_words(values, _TRUE, _FALSE)
        if bad.size:
            i = int(bad[0])
            raise OptivibError(f"{self.path} {self.where(i)}: column {name!r} is {values[i]!r}, expected 1 or 0")
        return out


class _CsvColumns(_Columns):
    """Columns of a CSV file (:func:`optivib.io._csvfile.read_csv_columns`), with the file line of each row."""

    def __init__(self, path: Path):
        from ..io._csvfile import read_csv_columns

        self.path = path
        self.table = read_csv_columns(path)
        self.header = self.table.header
        self._check_unique_header()

    def parse(self, names) -> None:
        self.table.parse(names)

    def where(self, i: int) -> str:
        return f"line {self.table.line[i]}"

    def cell(self, name: str, i: int) -> str:
        return self.table.cell(name, i).strip()

    def floats(self, name: str) -> np.ndarray:
        bad = self.table.bad(name)
        if bad.size:
            i = int(bad[0])
            raise OptivibError(f"{self.path} line {self.table.line[i]}: column {name!r} is "
                               f"{self.table.cell(name, i)!r}, expected a number")
        return self.table.floats(name)

    def _raw(self, name: str):
        return self.table.text(name)


_EUROC_NAMES = {"w": "gyro", "a": "acc"}
_EUROC_UNITS = {"rad s^-1": "rad_s", "m s^-2": "m_s2"}


class _EurocColumns(_Columns):
    """An EuRoC / ASL CSV (``imu0/data.csv``: ``#timestamp [ns], w_RS_S_x [rad s^-1], ..., a_RS_S_x [m s^-2],
    ...``): the time as ``t_s`` (from the integer ns, exactly), ``w_*_x`` as ``gyro_x_rad_s``, ``a_*_x`` as
    ``acc_x_m_s2``; other columns by their name without the unit."""

    time_column = "t_s"

    def __init__(self, csv: _CsvColumns):
        import re

        self.path, self.csv = csv.path, csv
        self.raw = {}
        for j, h in enumerate(csv.header):
            m = re.fullmatch(r"\s*([A-Za-z])_\w*_([xyz])\s*\[([^]]*)\]\s*", h)
            if j == 0:
                name = "t_s"
            elif m and m.group(1) in _EUROC_NAMES and m.group(3).strip() in _EUROC_UNITS:
                name = f"{_EUROC_NAMES[m.group(1)]}_{m.group(2)}_{_EUROC_UNITS[m.group(3).strip()]}"
            else:
                name = h.split("[")[0].strip()
            self.raw[name] = h
        self.header = list(self.raw)
        self._check_unique_header()

    def parse(self, names) -> None:
        self.csv.parse([self.raw[n] for n in names if n != "t_s"])

    def where(self, i: int) -> str:
        return self.csv.where(i)

    def cell(self, name: str, i: int) -> str:
        return self.csv.cell(self.raw[name], i)

    def floats(self, name: str) -> np.ndarray:
        if name != "t_s":
            return self.csv.floats(self.raw[name])
        return ns_stamps_s(self.csv._raw(self.raw["t_s"]),
                           lambda i, c: f"{self.path} {self.where(i)}: column {self.raw['t_s']!r}")[1]

    def _raw(self, name: str):
        return self.csv._raw(self.raw[name])


class _RosColumns(_Columns):
    """``sensor_msgs/Imu`` (``acc_x_m_s2`` .. ``gyro_z_rad_s``) or ``sensor_msgs/JointState`` (one column
    per joint position, rad unless ``units`` says m) of a bag topic, as columns; ``t_s`` the header stamps."""

    time_column = "t_s"

    def __init__(self, bag: Path, topic: str, chain):
        from ..io._rosbag import ros_messages, stamp_s

        spec = f"{bag}#{topic}"
        self.path = Path(spec)
        if chain:
            raise OptivibError(f"{spec}:{chain}: a chain is only for TF topics")
        msgtype, msgs, _ = ros_messages(bag, topic, ("sensor_msgs/msg/Imu", "sensor_msgs/msg/JointState"))
        if not msgs:
            raise OptivibError(f"{spec}: no messages")
        t = np.array([stamp_s(m, tr) for tr, m in msgs])
        o = np.argsort(t, kind="stable")
        msgs = [msgs[k][1] for k in o]
        cols = {"t_s": t[o]}
        if msgtype == "sensor_msgs/msg/Imu":
            for ax in "xyz":
                cols[f"acc_{ax}_m_s2"] = np.array([getattr(m.linear_acceleration, ax) for m in msgs], float)
            for ax in "xyz":
                cols[f"gyro_{ax}_rad_s"] = np.array([getattr(m.angular_velocity, ax) for m in msgs], float)
        else:
            names = list(dict.fromkeys(n for m in msgs for n in m.name))
            for n in names:
                cols[n] = np.array([float(m.position[list(m.name).index(n)]) if n in m.name else np.nan
                                    for m in msgs], float)
            self.default_units = {n: "rad" for n in names}
        self.cols, self.header = cols, list(cols)
        self._check_unique_header()

    def where(self, i: int) -> str:
        return f"message {i + 1}"

    def cell(self, name: str, i: int) -> str:
        return repr(float(self.cols[name][i]))

    def floats(self, name: str) -> np.ndarray:
        return self.cols[name]

    def _raw(self, name: str):
        return [str(v) for v in self.cols[name]]


class _ParquetColumns(_Columns):
    """Columns of a Parquet file (pyarrow)."""

    def __init__(self, path: Path):
        self.path = path
        if not path.exists():
            raise OptivibError(f"{path}: file not found")
        try:
            import pyarrow.parquet as pq
        except ImportError:
            raise OptivibError(f"{path}: reading Parquet needs pyarrow (pip install 'optivib[parquet]')") from None
        try:
            self.table = pq.read_table(path)
        except Exception as exc:  # pyarrow raises ArrowInvalid, OSError, ... for a file that is not Parquet
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise OptivibError(f"{path}: not a readable Parquet file ({msg})") from None
        self.header = [str(h) for h in self.table.column_names]
        self._check_unique_header()

    def where(self, i: int) -> str:
        return f"row {i + 1}"

    def _raw(self, name: str):
        return self.table.column(name).to_pylist()

    def cell(self, name: str, i: int) -> str:
        v = self.table.column(name)[i].as_py()
        return "" if v is None else str(v)

    def floats(self, name: str) -> np.ndarray:
        import pyarrow as pa

        col = self.table.column(name)
        typ = col.type
        if pa.types.is_integer(typ) or pa.types.is_floating(typ) or pa.types.is_boolean(typ) \
                or pa.types.is_decimal(typ):
            return np.array([np.nan if v is None else float(v) for v in col.to_pylist()], dtype=np.float64) \
                if col.null_count else col.to_numpy().astype(np.float64)
        values = col.to_pylist()
        out = np.empty(len(values))
        for i, v in enumerate(values):
            if v is None or (isinstance(v, str) and v.strip() == ""):
                out[i] = np.nan
                continue
            try:
                out[i] = float(v)
            except (TypeError, ValueError):
                raise OptivibError(f"{self.path} row {i + 1}: column {name!r} is {v!r} ({typ}), "
                                   "expected a number") from None
        return out

