"""``optivib report``: a thin wrapper over :func:`optivib.report.write_report`."""

from __future__ import annotations

import click


@click.command("report")
@click.argument("run_dir", metavar="RUN_DIR")
@click.option("-o", "--output", "output", default=None, metavar="REPORT.HTML",
              help="Output file [default: RUN_DIR/report.html].")
@click.pass_context
def report(ctx, run_dir, output):
    """One self-contained HTML page of the run in RUN_DIR (an optivib track output folder).

    Input and completeness, per target its validity, sigma and pixel-locking record, the displacement
    with its ±2σ band, the spectrum and its peaks, the settings, and every other figure and
    peaks/damping table in the folder; figures embedded, no request leaves the page.

    \b
    Examples:
      optivib report run
      optivib report run -o boom-test-12.html
    """
    from ..report import write_report
    from .options import check_output_file

    out = write_report(run_dir, None if output is None else check_output_file(output))
    if not (ctx.obj or {}).get("quiet", 0):
        click.echo(f"wrote {out}")
