"""``optivib batch``: a thin wrapper over :func:`optivib.scaleout.read_manifest` and :func:`optivib.scaleout.run_batch`."""

from __future__ import annotations

import time

import click

from ._cluster_options import cluster_for, cluster_options
from .main import EXIT_INCOMPLETE


@click.command("batch")
@click.argument("manifest", metavar="MANIFEST")
@click.option("-o", "--output", "outroot", required=True, type=click.Path(), metavar="OUTROOT",
              help="Output folder: one folder per recording (as optivib track writes it), summary.csv, summary.parquet.")
@cluster_options
@click.pass_context
def batch(ctx, manifest, outroot, workers, scheduler):
    """Track every recording of MANIFEST (YAML) into OUTROOT/<name>/ and summarise the campaign.

    MANIFEST lists the recordings (video: FILE or glob: PATTERN, optional name:) with their
    optivib track options (track: sections of a run.yaml) and the peak search of the summary
    (spectrum: column, peaks, fmin_hz, fmax_hz, ...), over optional defaults:.  Everything is
    checked before anything starts.  A failing recording is recorded with its error and the others
    go on; a rerun skips the recordings already complete with the same input and settings, so an
    interrupted batch is finished by running it again.  Exit status 4 if a recording failed.

    \b
    Example manifest:
      defaults:
        track: {target: {board: 3x3}, scale: {mm_per_px: 0.5}}
        spectrum: {peaks: 3, fmax_hz: 30}
      recordings:
        - video: boom-01.mp4
        - video: boom-02.mp4
          track: {input: {fps_hz: 240}}
        - glob: "bridge/*.mp4"

    \b
    Examples:
      optivib batch campaign.yaml -o results
      optivib batch campaign.yaml -o results --workers 2
      optivib batch campaign.yaml -o results --scheduler tcp://10.0.0.5:8786
    """
    from ..scaleout import read_manifest, run_batch
    from ._progress import progress_for

    recordings = read_manifest(manifest)
    quiet = (ctx.obj or {}).get("quiet", 0)
    t0 = time.perf_counter()
    with cluster_for(ctx, workers, scheduler) as cluster:
        bar = progress_for(ctx.obj, "recordings", rate=False)

        def progress(done, total, frames):
            bar(done, total, f"{frames / max(time.perf_counter() - t0, 1e-9):.1f} frames/s")

        try:
            res = run_batch(recordings, outroot, cluster=cluster, progress=progress)
        finally:
            bar.close()
    if not quiet:
        for r in res.rows:
            peaks = ", ".join(f"{r[f'peak{k}_hz']:.4g} Hz" for k in (1, 2, 3) if r[f"peak{k}_hz"] is not None)
            text = (f"{r['recording']}: {r['status']}" + (f", {r['frames']} frames, {100 * r['valid_fraction']:.1f} % valid"
                                                           if r["frames"] is not None else "")
                    + (f", peaks {peaks}" if peaks else "") + (f" ({r['error']})" if r["error"] else ""))
            click.echo(text)
        click.echo(f"{res.n_done} tracked, {res.n_skipped} already complete, {res.n_failed} failed; "
                   f"wrote {res.files['csv']}" + (f", {res.files['parquet']}" if res.files['parquet'].exists() else ""))
    if res.n_failed:
        click.echo(f"optivib batch: warning: {res.n_failed} of {len(res.rows)} recordings failed (see summary.csv)",
                   err=True)
        ctx.exit(EXIT_INCOMPLETE)
