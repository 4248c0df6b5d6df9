"""``optivib demo``: a thin wrapper over :func:`optivib.report._demo.run_demo`."""

from __future__ import annotations

import dataclasses
import math

import click

from .._errors import OptivibError


@click.command("demo", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("-o", "--output", "outdir", default="optivib-demo", show_default=True, metavar="OUTDIR",
              help="Output folder (created): video, ground truth, tracker outputs, figures, summary.md.")
@click.option("--seed", type=int, default=0, show_default=True, metavar="N", help="Seed of the sensor noise.")
@click.option("--duration", "duration_s", type=float, default=8.0, show_default=True, metavar="SECONDS",
              help="Length of the recording; the motion's start and stop scale with it.")
@click.option("--codec", type=click.Choice(["libx264", "ffv1"]), default="libx264", show_default=True,
              help="Video codec (ffv1 writes a lossless .mkv).")
@click.option("--crf", type=int, default=0, show_default=True, metavar="N",
              help="x264 constant rate factor: 0 is lossless, 15-23 typical camera quality.")
@click.pass_context
def demo(ctx, outdir, seed, duration_s, codec, crf):
    """Render a vibrating boom tip, track it from a real video file, and report against the truth.

    A checkerboard marker on a concrete-pump boom tip lifts by 120 mm; shocks
    at the start and stop of the motion excite damped 3.2 Hz and 11.7 Hz
    modes.  The recording (640x480, 100 fps) is encoded, decoded and tracked
    like a real video; OUTDIR/summary.md tabulates the errors against the
    ground truth and the modal frequencies found in the spectrum.

    \b
    Example:
      optivib demo -o optivib-demo
    """
    from ..report._demo import DemoConfig, run_demo
    from ._progress import progress_for

    if not (math.isfinite(duration_s) and duration_s > 0):
        raise OptivibError(f"--duration {duration_s:g}: expected a positive length in seconds")
    if not 0 <= crf <= 51:
        raise OptivibError(f"--crf {crf}: expected an integer 0..51 (0: lossless)")
    config = DemoConfig().with_duration(duration_s)
    if codec == "ffv1":
        config = dataclasses.replace(config, codec="ffv1", pix_fmt="gray", video_name="recording.mkv")
    else:
        config = dataclasses.replace(config, crf=crf)
    bar = progress_for(ctx.obj, "frames")
    try:
        res = run_demo(outdir, seed=seed, config=config, progress=bar)
    finally:
        bar.close()
    click.echo(f"report: {res.files['report']} (and {res.files['summary']})")
    if (ctx.obj or {}).get("quiet", 0):
        return
    cm = res.comparison_mm
    click.echo(f"dy error {cm.rms[1]:.3g} mm RMS ({cm.rms_about_mean[1]:.3g} about the mean), max "
               f"{cm.max_abs[1]:.3g} mm; median sigma {cm.median_sigma:.3g} mm, sigma-honesty "
               f"{cm.sigma_honesty[1]:.2f}; {cm.n_valid}/{cm.n_frames} frames valid")
    modes = ", ".join(
        f"{f:g} Hz -> " + (f"{fm:.3f} Hz ({100 * (fm - f) / f:+.2f} %)" if math.isfinite(fm) else "not found")
        for f, fm in zip(res.modal_f_hz, res.matched_f_hz))
    click.echo(f"modes: {modes}")
    click.echo(f"{len(res.files)} files in {res.outdir} ({res.timing_s['total_s']:.1f} s)")
