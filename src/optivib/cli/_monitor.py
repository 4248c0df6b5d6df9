"""``optivib monitor``: a thin wrapper over :func:`optivib.monitor.run_monitor`."""

from __future__ import annotations

import click

from ._measure_options import config_from_options, measure_options


@click.command("monitor")
@click.argument("source")
@click.option("--store", "store_path", required=True, type=click.Path(), metavar="STORE.SQLITE",
              help="The SQLite store the results go to (created if absent).")
@measure_options
@click.option("--config", "config_path", type=click.Path(), metavar="MONITOR.YAML",
              help="Configuration: the sections of optivib track's --config, plus monitor, alarms and sinks; "
                   "options given here override it.")
@click.option("--resume", is_flag=True,
              help="Continue the last run of SOURCE in the store (after a crash or a stop): files and folders "
                   "from the first frame not stored, streams as a new segment.")
@click.option("--realtime", is_flag=True, default=None,
              help="A replayed file is delivered at its own frame rate (default: as fast as possible).")
@click.option("--idle-stop", "idle_stop_s", type=float, metavar="S",
              help="Stop when no frame arrived for S seconds (folders, streams) [default: run until stopped].")
@click.option("--listen", is_flag=True, default=None,
              help="rtsp:// SOURCE: wait for a camera that pushes its stream here (be the RTSP server).")
@click.option("--spectrum-window", "window_s", type=float, metavar="S",
              help="Rolling spectrum window, s of source time [default: 60, or monitor.window_s].")
@click.pass_context
def monitor(ctx, source, store_path, config_path, resume, realtime, idle_stop_s, listen, window_s, **options):
    """Monitor SOURCE into a store: a file (replayed), a folder a camera writes images into, /dev/videoN,
    or a stream (udp://, tcp://, rtsp://, http(s)://).

    \b
    Examples:
      optivib monitor udp://127.0.0.1:5000 --board 3x3 --scale 0.5 --store site.sqlite
      optivib monitor /data/cam1 --target circle --circles 2 --store bridge.sqlite --config monitor.yaml
      optivib monitor boom.mp4 --board 3x3 --store test.sqlite --realtime
      optivib monitor boom.mp4 --board 3x3 --store test.sqlite --resume
    """
    import dataclasses
    import logging

    from ..monitor import load_monitor_config, make_sinks, run_monitor

    mc = load_monitor_config(config_path)
    config = config_from_options(ctx, config_path, options, base=mc.measure)
    changes = {k: v for k, v in (("realtime", realtime), ("idle_stop_s", idle_stop_s), ("window_s", window_s),
                                 ("listen", listen)) if v is not None}
    mon = dataclasses.replace(mc.options, **changes)
    sinks = make_sinks(mc.sinks, logging.getLogger("optivib.monitor"))
    quiet = (ctx.obj or {}).get("quiet", 0)
    res = run_monitor(source, store_path, config, mon, alarms=mc.alarms, sinks=sinks, fusion=mc.fusion, resume=resume)
    if not quiet:
        lat = res.latency_s
        pct = ("" if lat.get("p50") is None else
               f"; latency p50 {lat['p50'] * 1e3:.0f} ms, p95 {lat['p95'] * 1e3:.0f} ms, "
               f"p99 {lat['p99'] * 1e3:.0f} ms")
        click.echo(f"run {res.run_id}: {res.status} ({res.stop_reason}); {res.frames_stored} frames stored, "
                   f"{res.dropped_frames} dropped{pct}")
    if res.status == "failed":
        ctx.exit(1)
