"""``optivib track``: a thin wrapper over :func:`optivib.measure.measure_video`."""

from __future__ import annotations

import click

from ._cluster_options import cluster_for, cluster_options
from .main import EXIT_INCOMPLETE
from ._measure_options import config_from_options, measure_options


@click.command("track")
@click.argument("video", nargs=-1, required=True)
@measure_options
@click.option("-o", "--output", "outdir", required=True, type=click.Path(), metavar="OUTDIR",
              help="Output folder for points.csv, targets.csv, run.json.")
@click.option("--config", "config_path", type=click.Path(), metavar="RUN.YAML",
              help="Configuration file (sections target, checkerboard, features, circle, scale, station, input; "
                   "or a run.json, whose config is the run's): options given here override it.")
@cluster_options
@click.pass_context
def track(ctx, video, config_path, outdir, workers, scheduler, **options):
    """Track markers in VIDEO (a video file, image folder, glob pattern, image files or .npy stack).

    \b
    Examples:
      optivib track boom.mp4 --board 3x3 --scale 0.5 -o run
      optivib track bridge.mp4 --target circle --name tip --name ground --reference ground \\
          --angular-resolution 1.963 --distance 31.4 -o run
      optivib track frame.mp4 --target features --reference static --scale 0.2 -o run
      optivib track frame.mp4 --target points --at "120,80;300,95" -o run
      optivib track boom2.mp4 --config run/run.json -o run2
      optivib track long.mp4 --board 3x3 --workers 2 -o run   # chunks on 2 processes, same numbers
    """
    from ..measure import measure_video
    from ._progress import progress_for

    config = config_from_options(ctx, config_path, options)
    source = list(video) if len(video) > 1 else video[0]
    with cluster_for(ctx, workers, scheduler) as cluster:
        bar = progress_for(ctx.obj, "frames")
        try:
            res = measure_video(source, outdir, config, progress=bar, cluster=cluster)
        finally:
            bar.close()
    tr = res.tracks[0]
    quiet = (ctx.obj or {}).get("quiet", 0)
    if not quiet:
        s = res.run_info["summary"]
        sig = s["median_sigma_px"]
        valid = ", ".join(f"{t.target} {int(t.target_valid.sum())}" for t in res.tracks)
        click.echo(f"{tr.n_frames} frames; valid: {valid}; "
                   + (f"median sigma {sig:.2g} px" if sig is not None else "no valid sample")
                   + (f" = {s['median_sigma_mm']:.3g} mm" if s.get("median_sigma_mm") else "")
                   + f"; {res.run_info['timing']['frames_per_s']:.1f} frames/s")
        par = res.run_info["parallel"]
        if par["mode"] == "chunks":
            click.echo(f"tracked in {len(par['chunks'])} chunks on {par['workers']} workers"
                       + (f" ({len(par['repaired'])} tracked again from the previous chunk's end)"
                          if par["repaired"] else ""))
        elif par.get("why"):
            click.echo(f"tracked serially: {par['why']}")
        click.echo(f"wrote {res.files['points']}, {res.files['targets']}, {res.files['run']}")
    if tr.truncated:
        # the outputs are kept (they hold every frame that could be read) but marked incomplete,
        # and the exit status says so: a script must not take them for the whole recording
        click.echo(f"optivib track: warning: {tr.truncation_message or 'the video ended early'}; "
                   f"outputs hold the {tr.n_frames} frames read (run.json: complete=false)", err=True)
        ctx.exit(EXIT_INCOMPLETE)
