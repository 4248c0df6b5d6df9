"""``optivib station``: record a total station's angles, distance and tilt over GeoCOM; run a simulator.

Thin wrapper over :func:`optivib.totalstation.connect`,
:func:`optivib.totalstation.record_station` and
:class:`optivib.totalstation.GeoComSimulator`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import signal
import threading
import time

import click

from .._errors import OptivibError, positive_float
from .options import check_output_file, make_output_file_folder

logger = logging.getLogger(__name__)

_CTX = {"help_option_names": ["-h", "--help"]}


def _positive(what: str):
    def check(ctx, param, value):
        if value is None:
            return None
        return positive_float(value, param.opts[0], what)
    return check


def _finite(ctx, param, value):
    if value is not None and not math.isfinite(value):
        raise OptivibError(f"{param.opts[0]} {value!r}: expected a finite number")
    return value


@click.group("station", context_settings=_CTX)
def station() -> None:
    """Total station over GeoCOM: record angles, distance and tilt beside a video; simulate an instrument.

    \b
    Examples:
      optivib station simulate --port 5000 --turn-at 5 --turn-arcsec 20
      optivib station record socket://127.0.0.1:5000 --duration 10 -o run/station.csv
      optivib station record /dev/ttyUSB0 --baud 115200 --distance-every 60 -o station.csv
    """


@contextlib.contextmanager
def _sigint_sets(event: threading.Event):
    """While active, Ctrl-C sets ``event`` (a clean stop) instead of raising KeyboardInterrupt."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGINT)

    def handler(signum, frame):
        if event.is_set():  # a second Ctrl-C: really interrupt
            signal.signal(signal.SIGINT, previous)
            raise KeyboardInterrupt
        event.set()

    signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@station.command("record", context_settings=_CTX)
@click.argument("address", metavar="ADDRESS")
@click.option("--duration", type=float, default=None, metavar="S", callback=_positive("a positive time in s"),
              help="Record this long [default: until Ctrl-C].")
@click.option("--rate", type=float, default=20.0, show_default=True, metavar="HZ",
              callback=_positive("a positive rate in Hz"), help="Angle and tilt polling rate (TMC_GetAngle1).")
@click.option("--distance-every", type=float, default=None, metavar="S", callback=_positive("a positive time in s"),
              help="Repeat the EDM distance this often [default: once, at the start].")
@click.option("--no-distance", is_flag=True, help="Do not measure the distance at all.")
@click.option("--edm-wait", type=float, default=3.0, show_default=True, metavar="S",
              callback=_positive("a positive time in s"), help="Longest wait for one EDM measurement.")
@click.option("--timeout", type=float, default=2.0, show_default=True, metavar="S",
              callback=_positive("a positive time in s"), help="Reply timeout of each RPC.")
@click.option("--baud", type=int, default=9600, show_default=True, metavar="BAUD",
              help="Serial speed (ignored for socket:// addresses).")
@click.option("-o", "--output", required=True, metavar="STATION_CSV",
              help="The log to write; station.json goes beside it.")
@click.pass_context
def record(ctx, address, duration, rate, distance_every, no_distance, edm_wait, timeout, baud, output):
    """Record Hz, V, compensator tilt and the EDM distance from the instrument at ADDRESS.

    ADDRESS is a serial device (/dev/ttyUSB0, COM3) or socket://HOST:PORT.
    Writes STATION_CSV (t_s, utc, hz_rad, v_rad, cross_tilt_rad,
    length_tilt_rad, slope_distance_m, rc, valid, rpc; one row per RPC) and
    its sidecar .json (instrument, UTC start, settings, complete).  A failing
    RPC marks its row invalid; a silent instrument or a lost line stops the
    recording with an error, keeping the rows so far (marked incomplete).
    Ctrl-C stops a recording cleanly.
    """
    from ..totalstation import connect, record_station
    from ._progress import progress_for

    if no_distance and distance_every is not None:
        raise OptivibError("--no-distance --distance-every: expected one of them, not both")
    if baud is not None and baud <= 0:
        raise OptivibError(f"--baud {baud}: expected a positive serial speed")
    out = check_output_file(output)

    stop = threading.Event()
    bar = progress_for(ctx.obj, label="samples")
    with connect(address, timeout_s=timeout, baudrate=baud) as st:
        i = st.info
        logger.info("connected to %s: %s #%s, firmware %s, GeoCOM %s", address, i.name, i.serial_number,
                    i.firmware_version, i.geocom_version)
        try:
            with _sigint_sets(stop):
                summary = record_station(st, make_output_file_folder(out), duration_s=duration, stop_event=stop,
                                         angle_rate_hz=rate, distance_every_s=distance_every,
                                         distance_at_start=not no_distance, edm_wait_s=edm_wait, progress=bar)
        finally:
            bar.close()
    from ..totalstation import load_station_log

    log = load_station_log(summary.path)
    if log.n_distances:
        dist = f"slope distance {log.distance_m:.4f} m ({log.n_distances} measurement" \
               f"{'s' if log.n_distances != 1 else ''}, sigma {1000 * log.sigma_distance_m:.1f} mm)"
    elif no_distance:
        dist = "no distance measured"
    else:
        dist = "no valid distance"
    rate_txt = f"{log.angle_rate_hz:.1f} Hz" if math.isfinite(log.angle_rate_hz) else "-"
    click.echo(f"{summary.path}: {summary.angle_samples} angle samples at {rate_txt} over {summary.recorded_s:.1f} s, "
               f"{summary.invalid_rows} invalid rows, {summary.late_slots} late; {dist}; "
               f"{i.name or '?'} #{i.serial_number if i.serial_number is not None else '?'}")


def _fault(text: str) -> tuple[str, str, int]:
    parts = text.split(":")
    if len(parts) not in (2, 3) or parts[1] not in ("rc", "silent", "garbage", "drop") or \
            (parts[1] == "rc") != (len(parts) == 3):
        raise OptivibError(f"--fail {text!r}: expected RPC:rc:CODE, RPC:silent, RPC:garbage or RPC:drop "
                           "(e.g. TMC_GetSimpleMea:rc:1292)")
    rc = 0
    if len(parts) == 3:
        try:
            rc = int(parts[2])
        except ValueError:
            raise OptivibError(f"--fail {text!r}: return code {parts[2]!r} is not an integer") from None
    return parts[0], parts[1], rc


@station.command("simulate", context_settings=_CTX)
@click.option("--host", default="127.0.0.1", show_default=True, help="Listening address.")
@click.option("--port", type=int, default=0, show_default=True, metavar="N", help="TCP port (0: a free one).")
@click.option("--pty", "use_pty", is_flag=True, help="Also serve a pseudo-terminal (POSIX), opened like a serial port.")
@click.option("--hz-deg", type=float, default=45.0, show_default=True, callback=_finite, help="Horizontal angle, deg.")
@click.option("--v-deg", type=float, default=90.0, show_default=True, callback=_finite, help="Zenith angle V, deg.")
@click.option("--distance-m", type=float, default=50.0, show_default=True,
              callback=_positive("a positive distance in m"), help="Slope distance, m.")
@click.option("--noise-arcsec", type=float, default=0.3, show_default=True, callback=_finite,
              help="Noise of Hz and V, arc seconds.")
@click.option("--tilt-noise-arcsec", type=float, default=0.1, show_default=True, callback=_finite,
              help="Noise of the compensator readings, arc seconds.")
@click.option("--distance-noise-mm", type=float, default=0.5, show_default=True, callback=_finite,
              help="Noise of the EDM distance, mm.")
@click.option("--turn-at", type=float, default=None, metavar="S", callback=_finite,
              help="Time (s after start) at which the instrument turns.")
@click.option("--turn-arcsec", type=float, default=10.0, show_default=True, callback=_finite,
              help="Hz step of that turn, arc seconds.")
@click.option("--tilt-at", type=float, default=None, metavar="S", callback=_finite,
              help="Time (s after start) at which the instrument tilts.")
@click.option("--tilt-arcsec", type=float, default=5.0, show_default=True, callback=_finite,
              help="Cross-tilt step of that tilt, arc seconds.")
@click.option("--latency", type=float, default=0.0, show_default=True, metavar="S", callback=_finite,
              help="Delay before each reply, s.")
@click.option("--fail", "fails", multiple=True, metavar="RPC:KIND[:RC]",
              help="Fault injection, repeatable: TMC_GetSimpleMea:rc:1292, TMC_GetAngle1:silent, ...")
@click.option("--seed", type=int, default=0, show_default=True, help="Noise seed.")
@click.option("--duration", type=float, default=None, metavar="S", callback=_positive("a positive time in s"),
              help="Stop after this long [default: until Ctrl-C].")
def simulate(host, port, use_pty, hz_deg, v_deg, distance_m, noise_arcsec, tilt_noise_arcsec, distance_noise_mm,
             turn_at, turn_arcsec, tilt_at, tilt_arcsec, latency, fails, seed, duration):
    """Run a GeoCOM total-station simulator in the foreground until Ctrl-C.

    Prints its address (socket://HOST:PORT, and the pty device with --pty)
    for `optivib station record` or any GeoCOM client.  Times of --turn-at
    and --tilt-at count from the start of the simulator.
    """
    from ..totalstation import ARCSEC_RAD, GeoComSimulator, SimScenario

    if not 0 <= port <= 65535:
        raise OptivibError(f"--port {port}: expected a TCP port in 0..65535")
    for name, v in (("--noise-arcsec", noise_arcsec), ("--tilt-noise-arcsec", tilt_noise_arcsec),
                    ("--distance-noise-mm", distance_noise_mm), ("--latency", latency)):
        if v < 0:
            raise OptivibError(f"{name} {v:g}: expected a value >= 0")
    faults = [_fault(f) for f in fails]
    scenario = SimScenario(
        hz_rad=math.radians(hz_deg), v_rad=math.radians(v_deg), angle_noise_rad=noise_arcsec * ARCSEC_RAD,
        turn_at_s=turn_at, turn_hz_rad=turn_arcsec * ARCSEC_RAD,
        tilt_noise_rad=tilt_noise_arcsec * ARCSEC_RAD, tilt_at_s=tilt_at, tilt_cross_rad=tilt_arcsec * ARCSEC_RAD,
        slope_distance_m=distance_m, distance_noise_m=distance_noise_mm / 1000.0, latency_s=latency)
    sim = GeoComSimulator(scenario, host=host, port=port, pty=use_pty, seed=seed)
    for rpc, kind, rc in faults:
        sim.inject(rpc, kind, rc=rc)
    stop = threading.Event()
    with sim, _sigint_sets(stop):
        for a in sim.addresses:
            click.echo(f"GeoCOM simulator ({scenario.name} #{scenario.serial_number}) serving {a}")
        click.echo("press Ctrl-C to stop" if duration is None else f"stopping after {duration:g} s")
        t_end = time.monotonic() + (duration if duration is not None else math.inf)
        while not stop.is_set():
            left = t_end - time.monotonic()
            if left <= 0:
                break
            stop.wait(min(left, 0.5))
        n = sum(sim.request_counts.values())
    click.echo(f"simulator stopped after {n} requests")
