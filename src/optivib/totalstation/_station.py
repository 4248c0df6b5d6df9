"""GeoCOM client: a Leica total station's angles, compensator tilt and EDM distance in SI units.

A thin layer over `geocompy <https://geocompy.readthedocs.io>`_ (its
``GeoCom`` protocol handler and ``SerialConnection``).  The port is opened
with pyserial's ``serial.serial_for_url``, so ``socket://host:port`` (a
GeoCOM-over-TCP bridge, a WLAN/LAN instrument, the simulator) and a serial
device (``/dev/ttyUSB0``, ``COM3``) work alike.

Every failure is one :class:`~optivib.OptivibError` line naming the address
and the RPC, e.g. ``"socket://127.0.0.1:5000: no reply to TMC_GetAngle1
within 2 s"``.
"""

from __future__ import annotations

import contextlib
import math
import re
import socket
import threading
import time
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone

from .._errors import OptivibError

__all__ = ["TotalStation", "AngleReading", "DistanceReading", "InstrumentInfo", "connect",
           "StationCommError", "StationTimeoutError", "rc_name", "TMC_WARNINGS"]

#: TMC return codes that are warnings: the values in the reply are measured but carry a caveat
TMC_WARNINGS = frozenset({1283, 1284, 1285, 1288, 1289})
_COM_CANT_DECODE = 3074
_COM_TR_ID_MISMATCH = 3093
_TRID = re.compile(r"^%R1P,\d+,(\d+)")


class StationCommError(OptivibError):
    """The line to the instrument failed: no connection, connection lost, or no reply."""


class StationTimeoutError(StationCommError):
    """The instrument did not reply within the timeout."""


def rc_name(rc: int) -> str:
    """GeoCOM name of a return code (``1284`` -> ``"TMC_ACCURACY_GUARANTEE"``), from geocompy's table."""
    try:
        from geocompy.geo.gctypes import GeoComCode

        return GeoComCode(int(rc)).name
    except Exception:
        from ._protocol import RC_NAMES

        return RC_NAMES.get(int(rc), "unknown")


def _rpc_name(rpc: int) -> str:
    try:
        from geocompy.geo.gctypes import rpcnames

        return rpcnames.get(int(rpc), f"RPC {rpc}")
    except Exception:
        from ._protocol import RPC_NAMES

        return RPC_NAMES.get(int(rpc), f"RPC {rpc}")


@dataclass(frozen=True)
class InstrumentInfo:
    """What the instrument says about itself on connect (``None`` where it did not answer)."""

    name: str | None
    serial_number: int | None
    firmware_version: str | None
    geocom_version: str | None
    double_precision: int


@dataclass(frozen=True)
class AngleReading:
    """One ``TMC_GetAngle1`` reading: telescope angles and compensator tilt, rad.

    ``t_s`` is the host ``time.monotonic()`` at the middle of the request /
    reply exchange, ``utc`` the matching UTC time.  ``face`` is 1 (face
    left, V in (0, pi)) or 2.  The accuracies are the instrument's own
    estimates of that reading.  ``rc`` is the GeoCOM
    return code (0 = OK; a warning code keeps the values, an error code or
    an undecodable reply gives NaN).  Unpacks like a tuple:
    ``hz_rad, v_rad, cross_tilt_rad, length_tilt_rad = station.read_angles()``.
    """

    t_s: float
    utc: datetime
    hz_rad: float
    v_rad: float
    cross_tilt_rad: float
    length_tilt_rad: float
    angle_accuracy_rad: float
    tilt_accuracy_rad: float
    face: int | None
    rc: int
    rpc: str = "TMC_GetAngle1"

    @property
    def valid(self) -> bool:
        return self.rc == 0

    def __iter__(self):
        return iter((self.hz_rad, self.v_rad, self.cross_tilt_rad, self.length_tilt_rad))


@dataclass(frozen=True)
class DistanceReading:
    """One EDM measurement (``TMC_DoMeasure`` + ``TMC_GetSimpleMea``): slope distance in m, with Hz and V.

    ``float(reading)`` is the slope distance.  ``rpc`` names the call that
    set ``rc``.
    """

    t_s: float
    utc: datetime
    slope_distance_m: float
    hz_rad: float
    v_rad: float
    rc: int
    rpc: str = "TMC_GetSimpleMea"

    @property
    def valid(self) -> bool:
        return self.rc == 0

    def __float__(self) -> float:
        return float(self.slope_distance_m)


def _require_geocompy():
    try:
        import geocompy  # noqa: F401
        import serial  # noqa: F401
    except ImportError as exc:
        raise OptivibError(f"the total-station link needs geocompy and pyserial ({exc.name} is missing): "
                           "pip install 'optivib[totalstation]'") from None


def _clean_reason(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    text = re.sub(r"(?i)could not open port \S+: ", "", text)
    text = re.sub(r"\[Errno -?\d+\]\s*", "", text)
    return " ".join(text.split()) or type(exc).__name__


def _make_link_class():
    from geocompy.communication import SerialConnection

    class _Link(SerialConnection):
        """geocompy's serial connection that remembers the last exception and skips stale replies.

        geocompy turns every exception of an exchange into a COM return code;
        keeping the exception lets the error message say what really happened
        (timeout, hang-up, line noise).  A reply whose transaction id is not
        the one just sent is a late reply to an earlier, timed-out request:
        it is dropped and the next line read, which re-synchronises the line.
        """

        def __init__(self, port):
            super().__init__(port)
            self.last_error: BaseException | None = None
            self.stale_replies = 0

        def __del__(self):  # the station closes the port explicitly
            pass

        def exchange(self, cmd: str) -> str:
            self.last_error = None
            try:
                want = cmd.split(":", 1)[0].split(",")
                want_trid = int(want[2]) if len(want) > 2 else None
                self.send(cmd)
                for _ in range(16):
                    answer = self.receive()
                    m = _TRID.match(answer)
                    if want_trid is not None and m and int(m.group(1)) != want_trid:
                        self.stale_replies += 1
                        continue
                    return answer
                return answer
            except BaseException as exc:
                self.last_error = exc
                raise

    return _Link


def _make_geocom_class():
    from geocompy.communication import DUMMYLOGGER
    from geocompy.geo import GeoCom
    from geocompy.geo.com import GeoComCOM
    from geocompy.geo.csv import GeoComCSV
    from geocompy.geo.tmc import GeoComTMC

    class _GeoCom(GeoCom):
        """geocompy's ``GeoCom`` without its connect-time handshake.

        ``GeoCom.__init__`` verifies the line with ``COM_NullProc`` and then
        sleeps a second, and reports any failure as a bare
        ``ConnectionRefusedError``; :func:`connect` does the same handshake
        itself with precise errors and no sleep.  Only the subsystems used
        here (COM, CSV, TMC) are created.
        """

        def __init__(self, connection, logger=None):  # noqa: D107 - deliberately not calling super()
            self.transaction_counter = 0
            self._conn = connection
            self._logger = logger or DUMMYLOGGER
            self._checksum = False
            self.precision = 15
            self.com = GeoComCOM(self)
            self.csv = GeoComCSV(self)
            self.tmc = GeoComTMC(self)

    return _GeoCom


class TotalStation:
    """An open GeoCOM line to a total station; create with :func:`connect`.

    Thread-safe: calls from several threads are serialised.  Use as a
    context manager or call :meth:`close`.

    Attributes
    ----------
    address : str
        The address it was opened with.
    timeout_s : float
        Reply timeout of every RPC (the EDM wait time is added for
        :meth:`measure_distance`).
    info : InstrumentInfo
        Name, serial number and firmware read on connect.
    geocom : geocompy.geo.GeoCom
        The underlying geocompy handler with the ``com``, ``csv`` and ``tmc``
        subsystems, for other RPCs.
    """

    def __init__(self, address: str, port, link, geocom, timeout_s: float):
        self.address = address
        self.timeout_s = float(timeout_s)
        self._port = port
        self._link = link
        self.geocom = geocom
        self._lock = threading.RLock()
        self._closed = False
        # UTC time of a monotonic clock reading: fixed once, so t_s and utc never disagree
        self._utc0 = datetime.now(timezone.utc)
        self._mono0 = time.monotonic()
        self.info = InstrumentInfo(None, None, None, None, 15)

    # ----------------------------------------------------------------- plumbing
    def utc_of(self, t_monotonic_s: float) -> datetime:
        """UTC time of a host ``time.monotonic()`` reading (anchored once, at connect)."""
        return self._utc0 + timedelta(seconds=t_monotonic_s - self._mono0)

    def _call(self, method, *args, rpc: str, strict: bool, extra_timeout_s: float = 0.0):
        """Run one geocompy call; (rc, params).  Line failures raise; return codes raise only if ``strict``."""
        if self._closed:
            raise OptivibError(f"{self.address}: connection is closed")
        old = self._port.timeout
        timeout = old + extra_timeout_s
        if extra_timeout_s:
            self._port.timeout = timeout
        try:
            resp = method(*args)
        finally:
            if extra_timeout_s:
                self._port.timeout = old
        exc = self._link.last_error
        code = int(resp.error)
        if code == 0:
            return 0, resp.params
        if isinstance(exc, TimeoutError):
            raise StationTimeoutError(f"{self.address}: no reply to {rpc} within {timeout:g} s")
        if exc is not None and not isinstance(exc, UnicodeDecodeError):
            raise StationCommError(f"{self.address}: connection lost during {rpc} ({_clean_reason(exc)})")
        if exc is not None or code == _COM_CANT_DECODE:
            if strict:
                what = "not ASCII" if exc is not None else repr(resp.response[:60])
                raise OptivibError(f"{self.address}: undecodable reply to {rpc} ({what}; not GeoCOM, "
                                   "or a wrong baud rate?)")
            return _COM_CANT_DECODE, None
        if code == _COM_TR_ID_MISMATCH:
            if strict:
                raise OptivibError(f"{self.address}: reply to {rpc} has the wrong transaction id "
                                   f"({resp.response[:40]!r}); the line is out of sync")
            return code, None
        if strict:
            raise OptivibError(f"{self.address}: instrument returned RC {code} ({rc_name(code)}) to {rpc}")
        return code, resp.params

    def _handshake(self) -> None:
        gc = self.geocom
        try:
            self._port.write(b"\n")  # clears the instrument's receive buffer; it does not answer
        except Exception as exc:
            raise StationCommError(f"{self.address}: cannot send ({_clean_reason(exc)})") from None
        self._call(gc.com.nullprocess, rpc="COM_NullProc", strict=True)
        rc, prec = self._call(gc.com.get_double_precision, rpc="COM_GetDoublePrecision", strict=False)
        if rc == 0 and isinstance(prec, int):
            gc.precision = prec
        name = self._optional(gc.csv.get_instrument_name, "CSV_GetInstrumentName")
        serial_no = self._optional(gc.csv.get_serial_number, "CSV_GetInstrumentNo")
        fw = self._optional(gc.csv.get_firmware_version, "CSV_GetSWVersion")
        gv = self._optional(gc.com.get_geocom_version, "COM_GetSWVersion")
        self.info = InstrumentInfo(
            name=name if isinstance(name, str) else None,
            serial_number=serial_no if isinstance(serial_no, int) else None,
            firmware_version=".".join(map(str, fw)) if isinstance(fw, tuple) else None,
            geocom_version=".".join(map(str, gv)) if isinstance(gv, tuple) else None,
            double_precision=gc.precision)

    def _optional(self, method, rpc: str):
        rc, value = self._call(method, rpc=rpc, strict=False)
        return value if rc == 0 else None

    # ----------------------------------------------------------------- measurements
    def ping(self) -> float:
        """Round-trip time of ``COM_NullProc``, s."""
        with self._lock:
            t = time.monotonic()
            self._call(self.geocom.com.nullprocess, rpc="COM_NullProc", strict=True)
            return time.monotonic() - t

    def read_angles(self, *, strict: bool = True) -> AngleReading:
        """Hz, V and the compensator's cross / length tilt now (``TMC_GetAngle1``, automatic inclination mode).

        Parameters
        ----------
        strict : bool
            ``True``: any non-zero return code raises.  ``False``: an
            instrument return code or an undecodable reply comes back in
            ``rc`` (values NaN unless the code is a TMC warning, which keeps
            them); only a timeout or a lost connection raises.

        Raises
        ------
        OptivibError
            ``"<address>: instrument returned RC 1284 (TMC_ACCURACY_GUARANTEE)
            to TMC_GetAngle1"``; :class:`StationTimeoutError` /
            :class:`StationCommError` for a silent instrument or a lost line.
        """
        with self._lock:
            t_a = time.monotonic()
            rc, p = self._call(self.geocom.tmc.get_angle_inclination, rpc="TMC_GetAngle1", strict=strict)
            t_b = time.monotonic()
        t = 0.5 * (t_a + t_b)
        nan = math.nan
        if isinstance(p, tuple) and len(p) == 9 and (rc == 0 or rc in TMC_WARNINGS):
            hz, v, acc, _, cross, length, acc_inc, _, face = p
            return AngleReading(t, self.utc_of(t), float(hz), float(v), float(cross), float(length), float(acc),
                                float(acc_inc), int(getattr(face, "value", face)) + 1, rc)
        return AngleReading(t, self.utc_of(t), nan, nan, nan, nan, nan, nan, None, rc)

    def measure_distance(self, *, wait_s: float = 3.0, strict: bool = True) -> DistanceReading:
        """One EDM measurement with the instrument's current EDM mode: slope distance, m.

        Starts it with ``TMC_DoMeasure`` (``TMC_DEF_DIST``, automatic
        inclination) and collects it with ``TMC_GetSimpleMea``, letting the
        instrument wait up to ``wait_s`` for the EDM (the reply timeout is
        extended by as much).  ``t_s`` is the middle of the whole sequence.

        Raises
        ------
        OptivibError
            A non-zero return code (``strict``; e.g. 1292 TMC_DIST_ERROR: no
            target), a timeout or a lost connection (always).
        """
        if not (math.isfinite(wait_s) and wait_s >= 0):
            raise OptivibError(f"wait_s {wait_s!r}: expected a time >= 0 in s")
        nan = math.nan
        with self._lock:
            t_a = time.monotonic()
            rc, _ = self._call(self.geocom.tmc.do_measurement, rpc="TMC_DoMeasure", strict=strict)
            if rc != 0:
                t = 0.5 * (t_a + time.monotonic())
                return DistanceReading(t, self.utc_of(t), nan, nan, nan, rc, "TMC_DoMeasure")
            rc, p = self._call(self.geocom.tmc.get_simple_measurement, wait_s, rpc="TMC_GetSimpleMea",
                               strict=strict, extra_timeout_s=wait_s)
            t_b = time.monotonic()
        t = 0.5 * (t_a + t_b)
        if isinstance(p, tuple) and len(p) == 3:
            hz, v, d = float(p[0]), float(p[1]), float(p[2])
            if rc not in (0, 1283, 1284):  # other codes: angles only, the distance field is not a measurement
                d = nan
            return DistanceReading(t, self.utc_of(t), d, hz, v, rc)
        return DistanceReading(t, self.utc_of(t), nan, nan, nan, rc)

    # ----------------------------------------------------------------- lifecycle
    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Close the line (idempotent)."""
        with self._lock:
            if not self._closed:
                self._closed = True
                _close_port(self._port)

    def __enter__(self) -> TotalStation:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        i = self.info
        return (f"TotalStation({self.address!r}, {i.name or '?'} #{i.serial_number or '?'}"
                f"{', closed' if self._closed else ''})")


def _close_port(port) -> None:
    """Close a pyserial port, quietly.

    pyserial's ``socket://`` ``close()`` sleeps 0.3 s "for quick
    reconnects"; the socket is shut down directly instead.
    """
    try:
        sock = getattr(port, "_socket", None)
        if isinstance(sock, socket.socket):
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()
            port._socket = None
            port.is_open = False
        port.close()
    except Exception:  # pragma: no cover - closing a dead line
        pass


def connect(address: str, *, timeout_s: float = 2.0, baudrate: int = 9600, logger=None) -> TotalStation:
    """Open a GeoCOM line and check that an instrument answers.

    Parameters
    ----------
    address : str
        A pyserial URL or device: ``socket://192.168.0.10:1212``,
        ``/dev/ttyUSB0``, ``COM3``, a pty of the simulator.
    timeout_s : float
        Reply timeout of each RPC, s.
    baudrate : int
        Serial speed (ignored for ``socket://``); the instrument's GeoCOM port
        setting (Leica's default is 9600, 115200 is common).
    logger : logging.Logger, optional
        Passed to geocompy, which logs every request and reply at DEBUG.

    Returns
    -------
    TotalStation
        With :attr:`TotalStation.info` read from the instrument
        (``COM_NullProc``, ``COM_GetDoublePrecision``,
        ``CSV_GetInstrumentName``, ``CSV_GetInstrumentNo``,
        ``CSV_GetSWVersion``, ``COM_GetSWVersion``).

    Raises
    ------
    OptivibError
        ``"<address>: cannot connect (Connection refused)"``, ``"<address>:
        no reply to COM_NullProc within 2 s"`` and the like.
    """
    address = str(address).strip()
    if not address:
        raise OptivibError("address '': expected a serial device or socket://host:port")
    if not (isinstance(timeout_s, (int, float)) and math.isfinite(timeout_s) and timeout_s > 0):
        raise OptivibError(f"timeout_s {timeout_s!r}: expected a positive time in s")
    _require_geocompy()
    import serial

    try:
        port = serial.serial_for_url(address, baudrate=int(baudrate), timeout=float(timeout_s),
                                     write_timeout=float(timeout_s))
    except (serial.SerialException, OSError, ValueError) as exc:
        raise StationCommError(f"{address}: cannot connect ({_clean_reason(exc)})") from None
    try:
        link = _make_link_class()(port)
        gc = _make_geocom_class()(link, logger=logger)
        station = TotalStation(address, port, link, gc, timeout_s)
        station._handshake()
    except BaseException as exc:
        _close_port(port)
        if isinstance(exc, OptivibError):
            raise exc.with_traceback(None) from None
        raise
    return station
