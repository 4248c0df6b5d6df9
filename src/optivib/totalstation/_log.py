"""Recording the total station beside the video (``station.csv``), reading it back, stability control.

``station.csv`` has one row per RPC result::

    t_s,utc,hz_rad,v_rad,cross_tilt_rad,length_tilt_rad,slope_distance_m,rc,valid,rpc

``t_s`` is host ``time.monotonic()`` relative to the start of the recording
(the sidecar gives the absolute value, ``host_monotonic_start_s``, so a video
grabbed by another process on the same host can be put on the same axis);
``utc`` the ISO 8601 UTC time of the sample.  Angle rows (``TMC_GetAngle1``)
carry Hz, V and the two compensator tilts and ``slope_distance_m = nan``;
distance rows (``TMC_DoMeasure`` + ``TMC_GetSimpleMea``) carry the slope
distance with Hz and V and NaN tilts.  ``rc`` is the GeoCOM return code,
``valid`` is 1 when it is 0.  The sidecar ``station.json`` holds the
instrument's name, serial number and firmware, the UTC start time, the
settings, and ``complete`` (false when the instrument went silent or the
line was lost and the file holds the rows up to there).
"""

from __future__ import annotations

import csv
import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .._errors import OptivibError
from ..io import atomic_write
from ..io._csvfile import csv_records
from ._protocol import ARCSEC_RAD
from ._station import StationCommError

__all__ = ["STATION_COLUMNS", "record_station", "RecordSummary", "load_station_log", "StationLog", "Stability",
           "sidecar_path", "ANGLE_PRECISION_RAD", "TILT_PRECISION_RAD", "DEFAULT_TURN_THRESHOLD_ARCSEC",
           "DEFAULT_TILT_THRESHOLD_ARCSEC", "EDM_SPEC_M", "EDM_SPEC_PPM"]

STATION_COLUMNS = ("t_s", "utc", "hz_rad", "v_rad", "cross_tilt_rad", "length_tilt_rad", "slope_distance_m", "rc",
                   "valid", "rpc")
_REQUIRED = STATION_COLUMNS[:-1]  # ``rpc`` is informative
_FLOAT_COLUMNS = ("hz_rad", "v_rad", "cross_tilt_rad", "length_tilt_rad", "slope_distance_m")

#: Leica MS50 specifications (paper, Section 2): angles 1", compensator 0.5", EDM 2 mm + 2 ppm
ANGLE_PRECISION_RAD = 1.0 * ARCSEC_RAD
TILT_PRECISION_RAD = 0.5 * ARCSEC_RAD
EDM_SPEC_M = 0.002
EDM_SPEC_PPM = 2.0
#: stability thresholds: 3 x the angle precision, 3 x the compensator precision
DEFAULT_TURN_THRESHOLD_ARCSEC = 3.0
DEFAULT_TILT_THRESHOLD_ARCSEC = 1.5


def sidecar_path(csv_path) -> Path:
    """``station.csv`` -> ``station.json`` (the metadata written beside the log)."""
    p = Path(csv_path)
    return p.with_suffix(".json") if p.suffix.lower() == ".csv" else p.with_name(p.name + ".json")


def _num(v: float) -> str:
    return repr(float(v)) if math.isfinite(v) else "nan"


@dataclass(frozen=True)
class RecordSummary:
    """What :func:`record_station` wrote.

    ``complete`` is false when the recording ended on a line failure
    (``error``) or a ``KeyboardInterrupt``; ``stopped_by`` is
    ``"duration"``, ``"stop_event"``, ``"error"`` or ``"interrupt"``.
    ``late_slots``: angle samples skipped because the instrument answered
    slower than the rate.
    """

    path: Path
    sidecar_path: Path
    utc_start: datetime
    recorded_s: float
    rows: int
    angle_samples: int
    invalid_rows: int
    distances: int
    late_slots: int
    complete: bool
    stopped_by: str
    error: str | None = None


def _versions() -> dict:
    from ..io._tables import package_versions

    return package_versions(("optivib", "geocompy", "pyserial", "numpy"))


def _check_recording(duration_s, stop_event, angle_rate_hz, distance_every_s) -> None:
    """The arguments of :func:`record_station` that say when to poll and stop, checked."""
    if duration_s is None and stop_event is None:
        raise OptivibError("record_station: expected duration_s or stop_event (else it would never stop)")
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        raise OptivibError(f"duration_s {duration_s!r}: expected a positive time in s")
    if not (math.isfinite(angle_rate_hz) and 0 < angle_rate_hz <= 1000):
        raise OptivibError(f"angle_rate_hz {angle_rate_hz!r}: expected a rate in (0, 1000] Hz")
    if distance_every_s is not None and not (math.isfinite(distance_every_s) and distance_every_s > 0):
        raise OptivibError(f"distance_every_s {distance_every_s!r}: expected a positive time in s")


def _sidecar(station, out: Path, utc0, t0: float, t_end: float, *, angle_rate_hz, distance_every_s,
             distance_at_start, duration_s, rows, angle_samples, invalid_rows, distances, late_slots, complete,
             stopped_by, error) -> dict:
    """The ``station.json`` record of a recording by :func:`record_station`."""
    info = getattr(station, "info", None)
    return {
        "format": "optivib-station-log",
        "format_version": 1,
        "csv": out.name,
        "address": getattr(station, "address", None),
        "instrument": {
            "name": getattr(info, "name", None),
            "serial_number": getattr(info, "serial_number", None),
            "firmware_version": getattr(info, "firmware_version", None),
            "geocom_version": getattr(info, "geocom_version", None),
            "double_precision": getattr(info, "double_precision", None),
        },
        "utc_start": utc0.isoformat(timespec="microseconds"),
        "host_monotonic_start_s": t0,
        "angle_rate_hz": angle_rate_hz,
        "distance_every_s": distance_every_s,
        "distance_at_start": distance_at_start,
        "duration_s": duration_s,
        "recorded_s": t_end,
        "rows": rows,
        "angle_samples": angle_samples,
        "invalid_rows": invalid_rows,
        "distances": distances,
        "late_slots": late_slots,
        "complete": complete,
        "stopped_by": stopped_by,
        "error": error,
        "rpcs": {"angles": "TMC_GetAngle1 (2003), automatic inclination",
                 "distance": "TMC_DoMeasure (2008, TMC_DEF_DIST) + TMC_GetSimpleMea (2108)"},
        "units": {"t_s": "s (host monotonic clock, from host_monotonic_start_s)", "utc": "ISO 8601",
                  "hz_rad": "rad", "v_rad": "rad", "cross_tilt_rad": "rad", "length_tilt_rad": "rad",
                  "slope_distance_m": "m", "rc": "GeoCOM return code", "valid": "1 if rc == 0"},
        "versions": _versions(),
    }


def record_station(station, out_csv, *, duration_s: float | None = None, stop_event: threading.Event | None = None,
                   angle_rate_hz: float = 20.0, distance_every_s: float | None = None, distance_at_start: bool = True,
                   edm_wait_s: float = 3.0, progress: Callable[[int, int | None], None] | None = None,
                   timeout_s: float = 2.0) -> RecordSummary:
    """Poll angles and tilt at ``angle_rate_hz``, measure the distance, write ``station.csv`` + ``station.json``.

    Parameters
    ----------
    station : TotalStation or str
        An open station (:func:`connect`), or an address to connect to (with
        ``timeout_s``) and close afterwards.
    out_csv : path
        The log; the sidecar goes beside it (``station.json``).  Both are
        written atomically: the CSV grows under a temporary name and is
        renamed when the recording ends.
    duration_s : float, optional
        Stop after this long (s from the start).
    stop_event : threading.Event, optional
        Stop when set (e.g. by the thread grabbing the video).  At least one
        of ``duration_s`` and ``stop_event`` is required.
    angle_rate_hz : float
        ``TMC_GetAngle1`` polling rate (20 Hz: the MS50's angle rate; the
        compensator updates at 4 Hz and is read with every sample).  A slot
        missed because the instrument answered late is skipped, not caught up.
    distance_every_s : float, optional
        Repeat the EDM measurement this often; by default only once, at the
        start (``distance_at_start``).  Angle polling pauses while the EDM
        measures (``edm_wait_s`` at most).
    progress : callable, optional
        ``progress(angle_samples, expected_or_None)`` after every sample.

    Returns
    -------
    RecordSummary

    Raises
    ------
    OptivibError
        Bad arguments, an unwritable output, or a line failure.  An RPC that
        fails with a return code or an undecodable reply only marks its row
        invalid (``rc``, ``valid = 0``); when the instrument goes silent for
        longer than the station's timeout or the connection is lost, the
        recording stops: the rows so far are kept in ``out_csv``, the sidecar
        says ``"complete": false`` and the error, and the error is raised.
    """
    _check_recording(duration_s, stop_event, angle_rate_hz, distance_every_s)
    if isinstance(station, (str, Path)):
        from ._station import connect

        with connect(str(station), timeout_s=timeout_s) as st:
            return record_station(st, out_csv, duration_s=duration_s, stop_event=stop_event,
                                  angle_rate_hz=angle_rate_hz, distance_every_s=distance_every_s,
                                  distance_at_start=distance_at_start, edm_wait_s=edm_wait_s, progress=progress)

    out = Path(out_csv)
    side = sidecar_path(out)
    period = 1.0 / angle_rate_hz
    expected = int(round(duration_s * angle_rate_hz)) if duration_s is not None else None
    n_rows = n_angle = n_invalid = n_dist = n_late = 0
    error: str | None = None
    stopped_by = "duration"
    interrupted = False
    t_end = 0.0

    with atomic_write(out) as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(STATION_COLUMNS)
        t0 = time.monotonic()
        utc0 = station.utc_of(t0)
        last_flush = t0

        def row(r, tilt: bool) -> None:
            nonlocal n_rows, n_invalid
            n_rows += 1
            n_invalid += r.rc != 0
            dist = getattr(r, "slope_distance_m", math.nan)
            w.writerow([f"{r.t_s - t0:.6f}", r.utc.isoformat(timespec="microseconds"), _num(r.hz_rad), _num(r.v_rad),
                        _num(r.cross_tilt_rad) if tilt else "nan", _num(r.length_tilt_rad) if tilt else "nan",
                        _num(dist), int(r.rc), int(r.rc == 0), r.rpc])

        next_dist = 0.0 if distance_at_start else (distance_every_s if distance_every_s else math.inf)
        next_slot = 0.0
        try:
            while True:
                now = time.monotonic() - t0
                if duration_s is not None and now >= duration_s:
                    stopped_by = "duration"
                    break
                if stop_event is not None and stop_event.is_set():
                    stopped_by = "stop_event"
                    break
                if now >= next_dist:
                    d = station.measure_distance(wait_s=edm_wait_s, strict=False)
                    row(d, tilt=False)
                    n_dist += d.rc == 0 and math.isfinite(d.slope_distance_m)
                    after = time.monotonic() - t0
                    next_dist = max(next_dist + distance_every_s, after) if distance_every_s else math.inf
                    next_slot = max(next_slot, after)  # polling paused for the EDM: start afresh, not late
                    continue
                if now < next_slot:
                    wait = min(next_slot, next_dist) - now
                    if duration_s is not None:
                        wait = min(wait, duration_s - now)
                    if stop_event is not None:
                        stop_event.wait(max(wait, 0.0))
                    else:
                        time.sleep(max(wait, 0.0))
                    continue
                a = station.read_angles(strict=False)
                row(a, tilt=True)
                n_angle += 1
                next_slot += period
                after = time.monotonic() - t0
                while after >= next_slot + period:  # more than a whole period late: skip the missed slots
                    next_slot += period
                    n_late += 1
                if progress is not None:
                    progress(n_angle, expected)
                if after + t0 - last_flush > 1.0:
                    f.flush()  # the temporary file holds the data should the process be killed
                    last_flush = after + t0
        except StationCommError as exc:
            error, stopped_by = str(exc), "error"
        except KeyboardInterrupt:
            interrupted, stopped_by = True, "interrupt"
        t_end = time.monotonic() - t0

    complete = error is None and not interrupted
    meta = _sidecar(station, out, utc0, t0, t_end, angle_rate_hz=angle_rate_hz, distance_every_s=distance_every_s,
                    distance_at_start=distance_at_start, duration_s=duration_s, rows=n_rows, angle_samples=n_angle,
                    invalid_rows=n_invalid, distances=n_dist, late_slots=n_late, complete=complete,
                    stopped_by=stopped_by, error=error)
    with atomic_write(side) as fj:
        json.dump(meta, fj, indent=2)
        fj.write("\n")
    summary = RecordSummary(out, side, utc0, t_end, n_rows, n_angle, n_invalid, n_dist, n_late, complete,
                            stopped_by, error)
    if interrupted:
        raise KeyboardInterrupt
    if error is not None:
        raise StationCommError(f"{error}; recording stopped at t = {t_end:.2f} s: the {n_rows} rows so far are "
                               f"in {out}, marked incomplete in {side.name}")
    return summary


# ---------------------------------------------------------------------------------------------- reading back
@dataclass(frozen=True, eq=False)
class Stability:
    """Instrument stability at video times: angle and tilt changes against the reference, and flags.

    All arrays have the length of the video times ``t_s``.  Changes are in
    rad, interpolated linearly between the valid angle samples of the log;
    NaN and all flags false where ``covered`` is false (outside the log's
    span, or in a gap of the log longer than ``max_gap_s``).

    Attributes
    ----------
    t_s, log_t_s : ndarray
        Video times and the same on the log's axis (``t_s + time_offset_s``).
    dhz_rad, dv_rad, dcross_tilt_rad, dlength_tilt_rad : ndarray
        Changes against the reference (Hz unwrapped across 0 / 2 pi).
    turned : ndarray of bool
        ``|dhz| > turn_threshold_rad`` or ``|dv| > turn_threshold_rad``.
    tilted : ndarray of bool
        ``|dcross| > tilt_threshold_rad`` or ``|dlength| > tilt_threshold_rad``.
    covered : ndarray of bool
        The log has valid samples around that time.
    """

    t_s: np.ndarray
    log_t_s: np.ndarray
    dhz_rad: np.ndarray
    dv_rad: np.ndarray
    dcross_tilt_rad: np.ndarray
    dlength_tilt_rad: np.ndarray
    turned: np.ndarray
    tilted: np.ndarray
    covered: np.ndarray
    reference_t_s: float
    turn_threshold_rad: float
    tilt_threshold_rad: float
    max_gap_s: float

    @property
    def stable(self) -> np.ndarray:
        """Covered, not turned and not tilted."""
        return self.covered & ~self.turned & ~self.tilted

    @property
    def first_turned_s(self) -> float | None:
        """Earliest video time flagged ``turned`` (``None``: never)."""
        k = np.flatnonzero(self.turned)
        return float(self.t_s[k[0]]) if k.size else None

    @property
    def first_tilted_s(self) -> float | None:
        """Earliest video time flagged ``tilted`` (``None``: never)."""
        k = np.flatnonzero(self.tilted)
        return float(self.t_s[k[0]]) if k.size else None


@dataclass(frozen=True, eq=False)
class StationLog:
    """A ``station.csv`` read back (:func:`load_station_log`): columns as arrays, plus the sidecar.

    Attributes
    ----------
    path : Path
    t_s : ndarray
        Host time since the start of the recording, s.
    utc : ndarray of datetime64[us]
        UTC time of each row.
    hz_rad, v_rad, cross_tilt_rad, length_tilt_rad, slope_distance_m : ndarray
    rc : ndarray of int
    valid : ndarray of bool
    rpc : tuple of str or None
        The RPC of each row (``None`` if the file has no such column).
    meta : dict
        The sidecar ``station.json`` (empty if there is none).
    """

    path: Path
    t_s: np.ndarray
    utc: np.ndarray
    hz_rad: np.ndarray
    v_rad: np.ndarray
    cross_tilt_rad: np.ndarray
    length_tilt_rad: np.ndarray
    slope_distance_m: np.ndarray
    rc: np.ndarray
    valid: np.ndarray
    rpc: tuple[str, ...] | None = None
    meta: dict = field(default_factory=dict)

    @property
    def n_rows(self) -> int:
        return int(self.t_s.size)

    @property
    def complete(self) -> bool | None:
        """The sidecar's ``complete`` flag (``None`` without a sidecar)."""
        c = self.meta.get("complete")
        return None if c is None else bool(c)

    @property
    def angle_mask(self) -> np.ndarray:
        """Rows usable for stability control: valid, with Hz, V and both tilts."""
        return self.valid & np.isfinite(self.hz_rad) & np.isfinite(self.v_rad) & \
            np.isfinite(self.cross_tilt_rad) & np.isfinite(self.length_tilt_rad)

    @property
    def distance_mask(self) -> np.ndarray:
        """Rows with a valid EDM slope distance."""
        return self.valid & np.isfinite(self.slope_distance_m)

    @property
    def n_distances(self) -> int:
        return int(np.count_nonzero(self.distance_mask))

    @property
    def distance_m(self) -> float:
        """Median of the valid EDM slope distances, m.

        Raises
        ------
        OptivibError
            If the log holds no valid distance.
        """
        d = self.slope_distance_m[self.distance_mask]
        if d.size == 0:
            raise OptivibError(f"{self.path}: no valid slope distance in the log")
        return float(np.median(d))

    @property
    def sigma_distance_m(self) -> float:
        """Standard deviation of one EDM distance, m: the scatter of the valid distances (ddof 1)
        when there are two or more, else the instrument spec 2 mm + 2 ppm."""
        d = self.slope_distance_m[self.distance_mask]
        if d.size >= 2:
            return float(np.std(d, ddof=1))
        return EDM_SPEC_M + EDM_SPEC_PPM * 1e-6 * self.distance_m

    @property
    def angle_rate_hz(self) -> float:
        """Median sampling rate of the valid angle samples, Hz (NaN with fewer than two)."""
        t = self.t_s[self.angle_mask]
        if t.size < 2:
            return math.nan
        return float(1.0 / np.median(np.diff(t)))

    @property
    def instrument(self) -> dict:
        return dict(self.meta.get("instrument") or {})

    def stability(self, t_s, *, turn_threshold_arcsec: float = DEFAULT_TURN_THRESHOLD_ARCSEC,
                  tilt_threshold_arcsec: float = DEFAULT_TILT_THRESHOLD_ARCSEC, time_offset_s: float = 0.0,
                  reference_samples: int = 1, max_gap_s: float | None = None) -> Stability:
        """Did the instrument turn or tilt at the video times ``t_s``?

        Parameters
        ----------
        t_s : array_like
            Video times, s; video time 0 is log time ``time_offset_s``.
        turn_threshold_arcsec : float
            Hz or V change that counts as a turn; default 3", three times the
            MS50's 1" angle precision.
        tilt_threshold_arcsec : float
            Cross or length tilt change that counts as a tilt; default 1.5",
            three times the 0.5" compensator precision.
        time_offset_s : float
            Log time of video time 0.
        reference_samples : int
            The reference is the mean of this many first valid angle samples
            (1: the first one).
        max_gap_s : float, optional
            Longest gap between valid samples that still counts as covered;
            default five times their median interval.

        Returns
        -------
        Stability

        Raises
        ------
        OptivibError
            Bad thresholds or times, or a log without valid angle samples.
        """
        for name, v in (("turn_threshold_arcsec", turn_threshold_arcsec),
                        ("tilt_threshold_arcsec", tilt_threshold_arcsec)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise OptivibError(f"{name} {v!r}: expected a positive angle in arc seconds")
        if not math.isfinite(time_offset_s):
            raise OptivibError(f"time_offset_s {time_offset_s!r}: expected a finite time in s")
        if int(reference_samples) < 1:
            raise OptivibError(f"reference_samples {reference_samples!r}: expected an integer >= 1")
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        if t.ndim != 1 or not np.all(np.isfinite(t)):
            raise OptivibError("t_s: expected a 1-D array of finite video times in s")
        m = self.angle_mask
        if not np.any(m):
            raise OptivibError(f"{self.path}: no valid angle samples (TMC_GetAngle1 rows with valid = 1)")
        ts = self.t_s[m]
        series = [np.unwrap(self.hz_rad[m]), self.v_rad[m], self.cross_tilt_rad[m], self.length_tilt_rad[m]]
        k = min(int(reference_samples), ts.size)
        if max_gap_s is None:
            max_gap_s = 5.0 * float(np.median(np.diff(ts))) if ts.size >= 2 else 0.0
        elif not (math.isfinite(max_gap_s) and max_gap_s >= 0):
            raise OptivibError(f"max_gap_s {max_gap_s!r}: expected a time >= 0 in s")
        lt = t + float(time_offset_s)
        hi = np.clip(np.searchsorted(ts, lt, side="left"), 0, ts.size - 1)
        lo = np.clip(np.searchsorted(ts, lt, side="right") - 1, 0, ts.size - 1)
        gap = ts[hi] - ts[lo]
        covered = (lt >= ts[0]) & (lt <= ts[-1]) & (gap <= max_gap_s + 1e-9)
        deltas = []
        for s in series:
            d = np.interp(lt, ts, s - float(np.mean(s[:k])))
            d[~covered] = np.nan
            deltas.append(d)
        dhz, dv, dc, dl = deltas
        turn_thr = float(turn_threshold_arcsec) * ARCSEC_RAD
        tilt_thr = float(tilt_threshold_arcsec) * ARCSEC_RAD
        with np.errstate(invalid="ignore"):
            turned = covered & ((np.abs(dhz) > turn_thr) | (np.abs(dv) > turn_thr))
            tilted = covered & ((np.abs(dc) > tilt_thr) | (np.abs(dl) > tilt_thr))
        return Stability(t, lt, dhz, dv, dc, dl, turned, tilted, covered, float(ts[0]), turn_thr, tilt_thr,
                         float(max_gap_s))


def _bad(path: Path, row: int, line: int, column: str, what: str) -> OptivibError:
    return OptivibError(f"{path}: row {row} (line {line}), column {column}: {what}")


def load_station_log(path) -> StationLog:
    """Read a ``station.csv`` written by :func:`record_station` (and its sidecar, if present).

    Raises
    ------
    OptivibError
        One line naming the file, and the row and column where it applies:
        a missing file, an empty file, missing columns, a non-numeric value,
        a ``valid`` that is not 0/1, times that go backwards, a broken sidecar.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise OptivibError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise OptivibError(f"{p}: is a folder, expected a station.csv file") from None
    except UnicodeDecodeError:
        raise OptivibError(f"{p}: not a text file (expected a station.csv)") from None
    except OSError as exc:
        raise OptivibError(f"{p}: cannot read ({exc.strerror or exc})") from None
    records = csv_records(p, text, comment="#")
    first = next(records, None)
    if first is None:
        raise OptivibError(f"{p}: empty file (expected a header {','.join(STATION_COLUMNS)})")
    header = [h.strip() for h in first[1]]
    rows = list(records)
    missing = [c for c in _REQUIRED if c not in header]
    if missing:
        raise OptivibError(f"{p}: missing column{'s' if len(missing) > 1 else ''} {', '.join(missing)} "
                           f"(a station log has {','.join(STATION_COLUMNS)})")
    if not rows:
        raise OptivibError(f"{p}: no data rows after the header")
    col = {name: header.index(name) for name in header}
    n = len(rows)
    t = np.empty(n)
    vals = {c: np.empty(n) for c in _FLOAT_COLUMNS}
    rc = np.empty(n, dtype=np.int64)
    valid = np.empty(n, dtype=bool)
    utc = np.empty(n, dtype="datetime64[us]")
    rpc = [] if "rpc" in col else None
    for i, (line, fields) in enumerate(rows):
        r = i + 1
        if len(fields) != len(header):
            raise OptivibError(f"{p}: row {r} (line {line}): {len(fields)} fields, expected {len(header)}")
        s = fields[col["t_s"]].strip()
        try:
            t[i] = float(s)
        except ValueError:
            raise _bad(p, r, line, "t_s", f"expected a time in s, got {s!r}") from None
        if not math.isfinite(t[i]):
            raise _bad(p, r, line, "t_s", f"expected a finite time in s, got {s!r}")
        if i and t[i] < t[i - 1]:
            raise _bad(p, r, line, "t_s", f"{t[i]:g} is earlier than the previous row's {t[i - 1]:g}")
        for c in _FLOAT_COLUMNS:
            s = fields[col[c]].strip()
            try:
                vals[c][i] = float(s) if s else math.nan
            except ValueError:
                raise _bad(p, r, line, c, f"expected a number (or nan), got {s!r}") from None
        s = fields[col["rc"]].strip()
        try:
            rc[i] = int(s)
        except ValueError:
            raise _bad(p, r, line, "rc", f"expected an integer GeoCOM return code, got {s!r}") from None
        s = fields[col["valid"]].strip().lower()
        if s in ("1", "true"):
            valid[i] = True
        elif s in ("0", "false"):
            valid[i] = False
        else:
            raise _bad(p, r, line, "valid", f"expected 0 or 1, got {s!r}")
        s = fields[col["utc"]].strip()
        try:
            dt = datetime.fromisoformat(s.replace("Z", "+00:00"))
        except ValueError:
            raise _bad(p, r, line, "utc", f"expected an ISO 8601 time, got {s!r}") from None
        if dt.tzinfo is not None:
            dt = dt.astimezone(timezone.utc).replace(tzinfo=None)
        utc[i] = np.datetime64(dt, "us")
        if rpc is not None:
            rpc.append(fields[col["rpc"]].strip())
    meta: dict = {}
    side = sidecar_path(p)
    if side.is_file():
        try:
            meta = json.loads(side.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise OptivibError(f"{side}: broken sidecar of {p.name} ({exc})") from None
        if not isinstance(meta, dict):
            raise OptivibError(f"{side}: broken sidecar of {p.name} (expected a JSON object)")
    return StationLog(p, t, utc, vals["hz_rad"], vals["v_rad"], vals["cross_tilt_rad"], vals["length_tilt_rad"],
                      vals["slope_distance_m"], rc, valid, tuple(rpc) if rpc is not None else None, meta)

