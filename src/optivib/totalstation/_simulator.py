"""A scriptable Leica GeoCOM instrument on loopback TCP or a pseudo-terminal.

The simulator speaks the GeoCOM ASCII protocol as a TPS1200/Viva-class total
station does: one request line ``%R1Q,<rpc>[,<trid>[,<crc>]]:<params>`` in,
one reply line ``%R1P,<com_rc>,<trid>[,<crc>]:<rc>[,<values>]`` out, both
terminated by CR LF; a bare LF (or any empty line) is ignored, as the
instrument does when a client clears its receive buffer.  Doubles are printed
with a fixed number of decimals, the *double precision* that
``COM_GetDoublePrecision`` reports and ``COM_SetDoublePrecision`` changes.
A CRC-16/ARC field in the request is answered by a CRC field in the reply.

It needs neither geocompy nor pyserial: it is a plain socket / pty server,
used by the tests, by ``optivib station simulate`` and for dry runs of a
measurement set-up.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import logging
import math
import os
import re
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .._errors import OptivibError
from ._protocol import ARCSEC_RAD, RPC_NAMES

__all__ = ["GeoComSimulator", "SimScenario", "SimReply", "Fault"]

logger = logging.getLogger(__name__)

_RPC_NUMBERS = {name.lower(): num for num, name in RPC_NAMES.items()}


#: TMC return codes that are warnings: the reply still carries the measured values
TMC_WARNINGS = frozenset({1283, 1284, 1285, 1288, 1289})

_REQUEST = re.compile(r"^%R1Q,(\d+)(?:,(\d+))?(?:,(\d+))?:(.*)$")
_GARBAGE = b"\x15#?~R1P;;\xbf@@noise"  # line noise, e.g. a wrong baud rate; not valid GeoCOM, not ASCII

Value = float | Callable[[float], float]


def _crc16_arc(data: bytes) -> int:
    """CRC-16/ARC (reflected polynomial 0xA001, init 0), the checksum GeoCOM uses."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def _rpc_number(rpc: int | str | None) -> int | None:
    if rpc is None or isinstance(rpc, int):
        return rpc
    key = str(rpc).strip().lower()
    if key.isdigit():
        return int(key)
    if key not in _RPC_NUMBERS:
        raise OptivibError(f"RPC {rpc!r}: expected an RPC number or one of {', '.join(RPC_NAMES.values())}")
    return _RPC_NUMBERS[key]


@dataclass(frozen=True)
class SimScenario:
    """What the simulated instrument sees and how it behaves.

    Angles are in rad, distances in m, times in s since the simulator started
    (:meth:`GeoComSimulator.elapsed_s`).  Every quantity may be a constant or
    a function of that time; steps (``turn_*``, ``tilt_*``) are added on top.

    Attributes
    ----------
    hz_rad, v_rad : float or callable
        Telescope direction; replies are reduced to ``[0, 2 pi)``.
    angle_noise_rad : float
        Standard deviation of the white noise on each Hz and V reading.
    turn_at_s, turn_hz_rad, turn_v_rad : float
        At ``turn_at_s`` the instrument turns: Hz and V jump by these amounts
        (a knocked tripod, a motor move).  ``None``: no turn.
    cross_tilt_rad, length_tilt_rad : float or callable
        Compensator readings (cross / length inclination).
    tilt_noise_rad : float
        Noise on each compensator update.
    tilt_at_s, tilt_cross_rad, tilt_length_rad : float
        A tilt step (a sinking tripod leg).  ``None``: none.
    incline_rate_hz : float or None
        Compensator update rate (4 Hz on an MS50): the inclination in a reply
        is the one of the latest update, held in between.  ``None``:
        continuous.
    slope_distance_m : float or callable
        EDM slope distance; ``distance_noise_m`` its noise.
    edm_time_s : float
        Time a distance measurement takes after ``TMC_DoMeasure``.
    latency_s : float
        Delay before every reply.
    double_precision : int
        Decimals of the printed doubles (the real instruments default to 15).
    name, serial_number, firmware, geocom_version
        What ``CSV_GetInstrumentName``, ``CSV_GetInstrumentNo``,
        ``CSV_GetSWVersion`` and ``COM_GetSWVersion`` return.
    """

    hz_rad: Value = 1.0
    v_rad: Value = 0.5 * math.pi
    angle_noise_rad: float = 0.0
    turn_at_s: float | None = None
    turn_hz_rad: float = 0.0
    turn_v_rad: float = 0.0
    cross_tilt_rad: Value = 0.0
    length_tilt_rad: Value = 0.0
    tilt_noise_rad: float = 0.0
    tilt_at_s: float | None = None
    tilt_cross_rad: float = 0.0
    tilt_length_rad: float = 0.0
    incline_rate_hz: float | None = 4.0
    slope_distance_m: Value = 50.0
    distance_noise_m: float = 0.0
    edm_time_s: float = 0.0
    latency_s: float = 0.0
    double_precision: int = 15
    name: str = "MS50"
    serial_number: int = 1234567
    firmware: tuple[int, int, int] = (5, 60, 0)
    geocom_version: tuple[int, int, int] = (1, 50, 0)

    def truth(self, t_s: float) -> dict[str, float]:
        """Noise-free state at simulator time ``t_s`` (inclination not held at the update rate)."""
        def ev(v: Value) -> float:
            return float(v(t_s)) if callable(v) else float(v)

        hz, v = ev(self.hz_rad), ev(self.v_rad)
        if self.turn_at_s is not None and t_s >= self.turn_at_s:
            hz += self.turn_hz_rad
            v += self.turn_v_rad
        cross, length = ev(self.cross_tilt_rad), ev(self.length_tilt_rad)
        if self.tilt_at_s is not None and t_s >= self.tilt_at_s:
            cross += self.tilt_cross_rad
            length += self.tilt_length_rad
        return {"hz_rad": hz, "v_rad": v, "cross_tilt_rad": cross, "length_tilt_rad": length,
                "slope_distance_m": ev(self.slope_distance_m)}


@dataclass
class Fault:
    """A scripted failure: requests for ``rpc`` (``None``: any) get ``kind`` instead of the normal reply.

    ``kind`` is ``"rc"`` (reply with return code ``rc``; the values are still
    sent for TMC warning codes, as the instrument does), ``"silent"`` (no
    reply at all), ``"garbage"`` (a line of non-GeoCOM noise) or ``"drop"``
    (the connection is closed; on a pty the line is hung up for good).  The
    first ``after`` matching requests pass normally; then the fault hits
    ``count`` times (``None``: until :meth:`GeoComSimulator.clear_faults`).
    ``at_s``: only from this simulator time on.
    """

    rpc: int | None
    kind: str
    rc: int = 0
    count: int | None = None
    after: int = 0
    at_s: float | None = None
    hits: int = 0


@dataclass(frozen=True)
class SimReply:
    """One request as the simulator handled it (see :attr:`GeoComSimulator.replies`).

    ``values`` are the numbers sent, as printed (``None`` for no reply).
    """

    t_s: float
    rpc: int
    trid: int
    rc: int | None
    values: tuple[float, ...] | None
    line: str | None
    fault: str | None = None


class _Channel:
    """One client line: a TCP connection or the pty master."""

    def __init__(self, kind: str, fd_or_sock):
        self.kind = kind
        self.obj = fd_or_sock
        self.closed = False
        self.lock = threading.Lock()

    def fileno(self) -> int:
        return self.obj if self.kind == "pty" else self.obj.fileno()

    def recv(self, timeout: float) -> bytes | None:
        """Bytes available within ``timeout`` (``b""`` if none), ``None`` at end of stream."""
        if self.closed:
            return None
        try:
            ready, _, _ = select.select([self.fileno()], [], [], timeout)
        except (OSError, ValueError):
            return None
        if not ready:
            return b""
        try:
            data = os.read(self.obj, 4096) if self.kind == "pty" else self.obj.recv(4096)
        except BlockingIOError:
            return b""
        except OSError:
            return None
        return data or None

    def send(self, data: bytes) -> None:
        with self.lock:
            if self.closed:
                return
            try:
                if self.kind == "pty":
                    view = memoryview(data)
                    while view:
                        n = os.write(self.obj, view)
                        view = view[n:]
                else:
                    self.obj.sendall(data)
            except OSError:
                pass

    def close(self) -> None:
        with self.lock:
            if self.closed:
                return
            self.closed = True
            with contextlib.suppress(OSError):
                if self.kind == "pty":
                    os.close(self.obj)
                else:
                    with contextlib.suppress(OSError):
                        self.obj.shutdown(socket.SHUT_RDWR)
                    self.obj.close()


class GeoComSimulator:
    """A GeoCOM total station in a background thread, on loopback TCP and/or a pty.

    Parameters
    ----------
    scenario : SimScenario, optional
        The instrument's state and behaviour; change it while running with
        :meth:`update`.
    host, port : str, int
        TCP listening address; port 0 picks a free port.
    tcp : bool
        Listen on TCP (``address`` is then ``socket://host:port``, which
        pyserial's ``serial_for_url`` opens).
    pty : bool
        Also (or only) serve a pseudo-terminal, POSIX only; ``pty_path`` is
        the device a serial client opens (``/dev/pts/N``).
    seed : int
        Seed of the noise generator.

    Examples
    --------
    >>> with GeoComSimulator(SimScenario(hz_rad=0.25)) as sim:
    ...     sim.address.startswith("socket://127.0.0.1:")
    True
    """

    def __init__(self, scenario: SimScenario | None = None, *, host: str = "127.0.0.1", port: int = 0,
                 tcp: bool = True, pty: bool = False, seed: int = 0):
        if not (tcp or pty):
            raise OptivibError("GeoComSimulator: expected tcp=True and/or pty=True")
        self._scenario = scenario or SimScenario()
        self._host, self._port, self._tcp, self._pty = host, int(port), tcp, pty
        self._rng = np.random.default_rng(seed)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._channels: list[_Channel] = []
        self._listener: socket.socket | None = None
        self._pty_fds: tuple[int, int] | None = None
        self._pty_path: str | None = None
        self._t0: float | None = None
        self._faults: list[Fault] = []
        self._precision = int(self._scenario.double_precision)
        self._incline_epoch: int | None = None
        self._incline_value: tuple[float, float, float] = (0.0, 0.0, 0.0)  # cross, length, time of update
        self._dist: float | None = None
        self._dist_started: float | None = None
        self._dist_ready_at: float = 0.0
        self._boot_s = 3600.0  # the instrument was switched on an hour ago (for the ms time fields)
        self.replies: collections.deque[SimReply] = collections.deque(maxlen=100_000)
        self.request_counts: collections.Counter[int] = collections.Counter()

    # ----------------------------------------------------------------- lifecycle
    def start(self) -> GeoComSimulator:
        """Open the listening socket / pty and start serving; returns ``self``."""
        if self._t0 is not None:
            return self
        self._stop.clear()
        try:
            if self._tcp:
                ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                ls.bind((self._host, self._port))
                ls.listen(8)
                ls.settimeout(0.1)
                self._listener = ls
                self._port = ls.getsockname()[1]
            if self._pty:
                self._open_pty()
        except OSError as exc:
            self.stop()
            where = f"{self._host}:{self._port}" if self._tcp and self._listener is None else "pty"
            raise OptivibError(f"GeoCOM simulator {where}: cannot open ({exc.strerror or exc})") from None
        self._t0 = time.monotonic()
        if self._listener is not None:
            self._spawn(self._accept_loop, "geocom-sim-accept")
        if self._pty_fds is not None:
            ch = _Channel("pty", self._pty_fds[0])
            self._channels.append(ch)
            self._spawn(self._serve, "geocom-sim-pty", ch)
        logger.info("GeoCOM simulator serving %s", ", ".join(self.addresses))
        return self

    def _open_pty(self) -> None:
        if os.name != "posix" or not hasattr(os, "openpty"):
            raise OSError("pseudo-terminals need a POSIX system")
        import termios
        import tty

        master, slave = os.openpty()
        try:
            tty.setraw(slave, termios.TCSANOW)  # no echo, no CR/LF translation: a clean 8-bit line
        except Exception:
            os.close(master)
            os.close(slave)
            raise
        # keep the slave end open ourselves, so the master does not see a hang-up between clients
        self._pty_fds = (master, slave)
        self._pty_path = os.ttyname(slave)

    def _spawn(self, target, name, *args) -> None:
        th = threading.Thread(target=target, args=args, name=name, daemon=True)
        th.start()
        self._threads.append(th)

    def stop(self) -> None:
        """Stop serving, close every connection, the listening socket and the pty."""
        self._stop.set()
        if self._listener is not None:
            with contextlib.suppress(OSError):
                self._listener.close()
        for ch in list(self._channels):
            ch.close()
        for th in self._threads:
            if th is not threading.current_thread():
                th.join(timeout=2.0)
        self._threads.clear()
        self._channels.clear()
        if self._pty_fds is not None:
            with contextlib.suppress(OSError):
                os.close(self._pty_fds[1])
            self._pty_fds = None
        self._listener = None
        self._t0 = None

    def __enter__(self) -> GeoComSimulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ----------------------------------------------------------------- public state
    @property
    def address(self) -> str:
        """``socket://host:port`` (or the pty path when TCP is off)."""
        return self.addresses[0]

    @property
    def addresses(self) -> list[str]:
        out = []
        if self._tcp and self._listener is not None:
            out.append(f"socket://{self._host}:{self._port}")
        if self._pty_path is not None:
            out.append(self._pty_path)
        if not out:
            raise OptivibError("GeoComSimulator: not started (use it as a context manager or call start())")
        return out

    @property
    def port(self) -> int:
        return self._port

    @property
    def pty_path(self) -> str | None:
        """The pseudo-terminal a serial client opens (``None`` without ``pty=True``)."""
        return self._pty_path

    @property
    def scenario(self) -> SimScenario:
        return self._scenario

    def update(self, **changes) -> SimScenario:
        """Change fields of the running scenario (``sim.update(turn_at_s=sim.elapsed_s() + 1)``)."""
        with self._lock:
            self._scenario = dataclasses.replace(self._scenario, **changes)
            if "double_precision" in changes:
                self._precision = int(self._scenario.double_precision)
            self._incline_epoch = None
            return self._scenario

    def elapsed_s(self) -> float:
        """Simulator time: seconds since :meth:`start` (the time axis of the scenario)."""
        return 0.0 if self._t0 is None else time.monotonic() - self._t0

    def sim_time_of(self, host_monotonic_s: float) -> float:
        """Simulator time of a host ``time.monotonic()`` reading."""
        if self._t0 is None:
            raise OptivibError("GeoComSimulator: not started")
        return host_monotonic_s - self._t0

    @property
    def t0_monotonic_s(self) -> float:
        """Host ``time.monotonic()`` at which the simulator time is 0."""
        if self._t0 is None:
            raise OptivibError("GeoComSimulator: not started")
        return self._t0

    def inject(self, rpc: int | str | None, kind: str = "rc", *, rc: int = 1284, count: int | None = None,
               after: int = 0, at_s: float | None = None) -> Fault:
        """Script a failure of ``rpc`` (number, GeoCOM name, or ``None`` for every RPC); see :class:`Fault`."""
        if kind not in ("rc", "silent", "garbage", "drop"):
            raise OptivibError(f"fault kind {kind!r}: expected rc, silent, garbage or drop")
        fault = Fault(_rpc_number(rpc), kind, rc=int(rc), count=count, after=int(after), at_s=at_s)
        with self._lock:
            self._faults.append(fault)
        return fault

    def clear_faults(self) -> None:
        with self._lock:
            self._faults.clear()

    def drop_connections(self) -> None:
        """Close every current client connection now (the server keeps listening)."""
        for ch in list(self._channels):
            if ch.kind == "tcp":
                ch.close()

    # ----------------------------------------------------------------- serving
    def _accept_loop(self) -> None:
        assert self._listener is not None
        while not self._stop.is_set():
            try:
                conn, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                break
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            ch = _Channel("tcp", conn)
            self._channels = [c for c in self._channels if not c.closed] + [ch]
            self._spawn(self._serve, "geocom-sim-client", ch)

    def _serve(self, ch: _Channel) -> None:
        buf = b""
        while not self._stop.is_set():
            data = ch.recv(0.1)
            if data is None:
                break
            buf += data
            while b"\n" in buf:
                raw, buf = buf.split(b"\n", 1)
                line = raw.rstrip(b"\r").strip()
                if not line:
                    continue  # a bare LF clears the instrument's buffer: no reply
                reply, delay = self._handle(line)
                if delay > 0:
                    time.sleep(delay)
                if reply is _DROP:
                    ch.close()
                    return
                if reply is not None and not self._stop.is_set():
                    ch.send(reply)
        ch.close()

    def _handle(self, line: bytes) -> tuple[bytes | None, float]:
        """(reply bytes or None for silence or _DROP, delay before sending)."""
        try:
            text = line.decode("ascii")
        except UnicodeDecodeError:
            text = ""
        m = _REQUEST.match(text)
        if not m:
            return self._format(3080, 0, 0, (), None)[0], 0.0
        rpc, trid = int(m.group(1)), int(m.group(2) or 0)
        crc_asked = m.group(3) is not None
        params = [p.strip() for p in m.group(4).split(",")] if m.group(4).strip() else []
        with self._lock:
            t = self.elapsed_s()
            sc = self._scenario
            self.request_counts[rpc] += 1
            fault = self._match_fault(rpc, t)
            if fault is not None and fault.kind != "rc":
                self.replies.append(SimReply(t, rpc, trid, None, None, None, fault.kind))
                if fault.kind == "silent":
                    return None, 0.0
                if fault.kind == "drop":
                    return _DROP, 0.0
                return _GARBAGE + b"\r\n", sc.latency_s
            try:
                rc, values, wait = self._execute(rpc, params, t, sc)
            except (ValueError, IndexError):
                rc, values, wait = 2, (), 0.0  # IVPARAM
            com = 0
            if rc == 3081:
                com, rc = 3081, 0
            if fault is not None:
                rc = fault.rc
                if rc not in TMC_WARNINGS:
                    values = ()
            reply, fields = self._format(com, trid, rc, values, crc_asked)
            printed = tuple(float(f) for f, (_, kind) in zip(fields, values) if kind != "s")
            self.replies.append(SimReply(t, rpc, trid, rc, printed, reply.decode("ascii").rstrip(),
                                         fault.kind if fault else None))
        return reply, sc.latency_s + wait

    def _match_fault(self, rpc: int, t: float) -> Fault | None:
        for f in self._faults:
            if f.rpc is not None and f.rpc != rpc:
                continue
            if f.at_s is not None and t < f.at_s:
                continue
            if f.after > 0:
                f.after -= 1
                continue
            f.hits += 1
            if f.count is not None:
                f.count -= 1
                if f.count <= 0:
                    self._faults.remove(f)
            return f
        return None

    def _format(self, com: int, trid: int, rc: int, values, crc_asked: bool | None) -> tuple[bytes, list[str]]:
        prec = self._precision
        fields = [f"{v:.{prec}f}" if kind == "d" else f'"{v}"' if kind == "s" else f"{int(v):d}"
                  for v, kind in values]
        body = f":{rc:d}" + "".join("," + f for f in fields)
        head = f"%R1P,{com:d},{trid:d}"
        if crc_asked:
            crc = _crc16_arc((head + body).encode("ascii"))
            head += f",{crc:d}"
        return (head + body + "\r\n").encode("ascii"), fields

    # ----------------------------------------------------------------- instrument model
    def _angles(self, t: float, sc: SimScenario) -> tuple[float, float]:
        st = sc.truth(t)
        hz, v = st["hz_rad"], st["v_rad"]
        if sc.angle_noise_rad > 0:
            hz += sc.angle_noise_rad * self._rng.standard_normal()
            v += sc.angle_noise_rad * self._rng.standard_normal()
        return hz % (2 * math.pi), v % (2 * math.pi)

    def _incline(self, t: float, sc: SimScenario) -> tuple[float, float, float]:
        """(cross, length, time of the compensator update) held at ``incline_rate_hz``."""
        rate = sc.incline_rate_hz
        if not rate:
            st = sc.truth(t)
            n = sc.tilt_noise_rad
            return (st["cross_tilt_rad"] + n * self._rng.standard_normal() if n > 0 else st["cross_tilt_rad"],
                    st["length_tilt_rad"] + n * self._rng.standard_normal() if n > 0 else st["length_tilt_rad"], t)
        epoch = math.floor(t * rate)
        if epoch != self._incline_epoch:
            t_upd = epoch / rate
            st = sc.truth(t_upd)
            n = sc.tilt_noise_rad
            cross = st["cross_tilt_rad"] + (n * self._rng.standard_normal() if n > 0 else 0.0)
            length = st["length_tilt_rad"] + (n * self._rng.standard_normal() if n > 0 else 0.0)
            self._incline_epoch, self._incline_value = epoch, (cross, length, t_upd)
        return self._incline_value

    def _ms(self, t: float) -> int:
        return int(round((self._boot_s + t) * 1000.0))

    def _measure_distance(self, t: float, sc: SimScenario) -> float:
        d = sc.truth(t)["slope_distance_m"]
        if sc.distance_noise_m > 0:
            d += sc.distance_noise_m * self._rng.standard_normal()
        return d

    def _distance_result(self, t: float, wait_s: float) -> tuple[int, float, float]:
        """(rc, distance, extra wait) for TMC_GetSimpleMea / TMC_GetFullMeas."""
        if self._dist is None:
            return 1285, 0.0, 0.0  # TMC_ANGLE_OK: angles only, no distance measured
        late = self._dist_ready_at - t
        if late <= 0:
            return 0, self._dist, 0.0
        if late <= wait_s:
            return 0, self._dist, late
        return 1293, 0.0, wait_s  # TMC_BUSY: still measuring when the wait time ran out

    def _execute(self, rpc: int, params: list[str], t: float, sc: SimScenario):
        """(rc, ((value, 'd'|'l'), ...), extra delay) of one RPC."""
        D, L = "d", "l"
        if rpc == 0:
            return 0, (), 0.0
        if rpc == 108:
            return 0, ((self._precision, L),), 0.0
        if rpc == 107:
            digits = int(params[0])
            if not 0 <= digits <= 15:
                return 2, (), 0.0
            self._precision = digits
            return 0, (), 0.0
        if rpc == 110:
            return 0, tuple((x, L) for x in sc.geocom_version), 0.0
        if rpc == 5034:
            return 0, tuple((x, L) for x in sc.firmware), 0.0
        if rpc == 5003:
            return 0, ((sc.serial_number, L),), 0.0
        if rpc == 5004:
            return 0, (_Str(sc.name),), 0.0
        if rpc == 2007:
            return 0, ((1, L),), 0.0  # compensator on
        if rpc in (2003, 2107):
            hz, v = self._angles(t, sc)
            if rpc == 2107:
                return 0, ((hz, D), (v, D)), 0.0
            cross, length, t_inc = self._incline(t, sc)
            face = 0 if 0.0 < v < math.pi else 1
            return 0, ((hz, D), (v, D), (1.0 * ARCSEC_RAD, D), (self._ms(t), L), (cross, D), (length, D),
                       (0.5 * ARCSEC_RAD, D), (self._ms(t_inc), L), (face, L)), 0.0
        if rpc == 2008:
            cmd = int(params[0]) if params else 1
            if cmd == 3:  # TMC_CLEAR
                self._dist = None
            elif cmd != 0:  # DEF_DIST, TRK_DIST, ...: start a measurement
                self._dist = self._measure_distance(t + sc.edm_time_s, sc)
                self._dist_started, self._dist_ready_at = t, t + sc.edm_time_s
            return 0, (), 0.0
        if rpc in (2108, 2167):
            wait_s = int(params[0]) / 1000.0 if params else 0.0
            rc, dist, wait = self._distance_result(t, wait_s)
            hz, v = self._angles(t + wait, sc)
            if rpc == 2108:
                return rc, ((hz, D), (v, D), (dist, D)), wait
            cross, length, _ = self._incline(t + wait, sc)
            dist_ms = 1000.0 * sc.edm_time_s if rc == 0 else 0.0
            return rc, ((hz, D), (v, D), (1.0 * ARCSEC_RAD, D), (cross, D), (length, D), (0.5 * ARCSEC_RAD, D),
                        (dist, D), (dist_ms, D)), wait
        if rpc == 2117:
            self._dist = self._measure_distance(t + sc.edm_time_s, sc)
            self._dist_started, self._dist_ready_at = t, t + sc.edm_time_s
            hz, v = self._angles(t + sc.edm_time_s, sc)
            return 0, ((hz, D), (v, D), (self._dist, D)), sc.edm_time_s
        return 3081, (), 0.0  # COM_PROC_UNAVAIL: unknown RPC


class _Str(tuple):
    """A string reply field, printed in double quotes."""

    def __new__(cls, s: str):
        return super().__new__(cls, (s, "s"))


_DROP = b"<drop>"
